"""Control laws as functions of (problem, inputs, state, settings), below the Drake systems
(:mod:`drake_constrained.systems.controllers` holds their Drake shell)."""
