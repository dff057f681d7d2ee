"""Entry point of ``python -m drake_constrained`` and of the console script."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from drake_constrained.cli import run

    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
