"""The horizon program below the Drake systems: the task and its feasibility
(``task``), one program over a window of knots (``program``), the scheme of windows
(``optimiser``), the configuration families of a task and the starts into them
(``families``). Shared by the controllers (the MPC, systems/controllers/mpc.py) and
the studies (optimal.py, search.py, bound.py); imports maths/, laws/ and solvers.py
only."""
