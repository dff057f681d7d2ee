"""The horizon program below the Drake systems: the task and its feasibility
(``task``), one program over a window of knots (``program``), the scheme of windows
(``optimiser``). Shared by the MPC (systems/controllers/mpc.py) and the studies
(studies/optimal.py, search.py, bound.py, families.py); imports maths/, laws/ and
solvers.py only."""
