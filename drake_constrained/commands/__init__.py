"""One module per CLI command: ``add_arguments(parser)`` and ``run(args) -> int``.

Commands stay thin: parse, call the package's Python API, write files.
"""
