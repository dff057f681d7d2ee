"""The Drake systems a closed loop is wired from: the trajectory source, the controllers
(each a ``LeafSystem`` with a periodic discrete update), the internal loops, the monitor
and the MeshCat visualisation."""
