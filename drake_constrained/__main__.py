"""Entry point of ``python -m drake_constrained`` and of the console script."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from drake_constrained.cli import run

    # The process's own entry (the console script, ``python -m``): argv from sys.argv.
    return run(argv, process=argv is None)


if __name__ == "__main__":
    sys.exit(main())
