"""The command line: ``drake-constrained <command> ...``.

Each command lives in :mod:`drake_constrained.commands` as a module with
``add_arguments(parser)`` and ``run(args) -> int``; this file only dispatches and
turns the package's errors into one line on stderr and an exit code: 2 for bad
input, 1 when the environment failed the work (a full disk, a lost scheduler:
``DrakeConstrainedError.exit_code``), 130 on Ctrl-C and 128 + the signal's number
on SIGTERM (143) or SIGHUP (129), which are handled like Ctrl-C.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import importlib
import logging
import os
import signal
import sys
import threading

from drake_constrained.errors import DrakeConstrainedError, Stopped

#: Command name -> (module under drake_constrained.commands, one-line help).
COMMANDS = {
    "inspect": ("inspect", "kinematics, constraint and indices at one configuration"),
    "maps": ("maps", "the paper's Figures 5 and 6: w_k and w_r over joint grids"),
    "simulate": ("simulate", "run one closed-loop simulation of a scenario"),
    "pareto": ("pareto", "sweep alpha and draw the Pareto front of (W_k, W_r)"),
    "optimal": ("optimal", "the horizon-optimal trajectory of a scenario, replayed"),
    "reproduce": ("reproduce", "the paper's section 7, both cases, with a report"),
}

EXIT_USAGE = 2

#: The exit code of a command whose module does not import (a bug).
EXIT_BROKEN = 1


class CommandImportError(ImportError):
    """A command's module failed to import: ``str`` is the one line the CLI prints
    (the command, its module and the import error's own last line)."""

    def __init__(self, command: str, module: str, error: ImportError):
        super().__init__(
            f"the module of command {command!r}, {module}, does not import "
            f"({type(error).__name__}: {error}): a bug, please report it"
        )
        self.command = command


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump) and exit code 2."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="drake-constrained",
        description="Redundant-arm tracking under a holonomic constraint, on Drake.",
    )
    parser.add_argument(
        "--version",
        action="version",
        version=version_line(),
        help="print the package's version and Drake's, and exit",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        # Every command's module must import: one that fails is a bug, never a
        # command quietly missing from the list (CommandImportError).
        qualified = f"drake_constrained.commands.{module_name}"
        try:
            module = importlib.import_module(qualified)
        except ImportError as error:
            raise CommandImportError(name, qualified, error) from error
        command = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def version_line() -> str:
    """``drake-constrained X.Y.Z (drake A.B.C)``: the installed distributions'
    versions (the package's own ``__version__`` when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    from drake_constrained import __version__

    try:
        package = version("drake-constrained")
    except PackageNotFoundError:
        package = __version__
    try:
        drake = version("drake")
    except PackageNotFoundError:  # a Drake built from source, not from PyPI
        import pydrake

        drake = getattr(pydrake, "__version__", "unknown")
    return f"drake-constrained {package} (drake {drake})"


class _WarningLines(logging.StreamHandler):
    """The package's warnings (e.g. a mesh replaced) as one stderr line each."""


def _show_warnings(command: str) -> None:
    """Route the ``drake_constrained`` logger to this run's stderr, in the format of
    the error line (a previous run's handler may hold a stream since replaced)."""
    logger = logging.getLogger("drake_constrained")
    for old in [h for h in logger.handlers if isinstance(h, _WarningLines)]:
        logger.removeHandler(old)
    handler = _WarningLines(sys.stderr)
    handler.setFormatter(logging.Formatter(f"drake-constrained {command}: warning: %(message)s"))
    logger.addHandler(handler)
    logger.propagate = False


#: The signals handled like Ctrl-C: the exit code is 128 + the signal's number
#: (143 for SIGTERM, 129 for SIGHUP), as a shell reports a process they killed.
STOP_SIGNALS = ("SIGTERM", "SIGHUP")


def _stop(signum, frame):
    # Once: a second signal during the clean-up must not interrupt the clean-up.
    for name in STOP_SIGNALS:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    raise Stopped(signum)


@contextlib.contextmanager
def _signals_as_interrupts():
    """SIGTERM and SIGHUP raise :class:`Stopped` (a KeyboardInterrupt) in the main
    thread while the command runs; the previous handlers come back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    previous = {}
    for name in STOP_SIGNALS:
        number = getattr(signal, name, None)
        if number is not None:
            previous[number] = signal.signal(number, _stop)
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _interrupted(command: str, error: KeyboardInterrupt) -> int:
    """The one line of an interrupted command, and its exit code."""
    if isinstance(error, Stopped):
        what, code = f"stopped by {signal.Signals(error.signum).name}", 128 + error.signum
    else:
        what, code = "interrupted", 130
    saved = getattr(error, "saved", None)  # the sweep's count of what is on disk
    tail = f": {saved}; run the same command again to resume" if saved else ""
    print(f"drake-constrained {command}: {what}{tail}", file=sys.stderr)
    return code


#: The commands whose process ends without the interpreter's teardown once they have
#: returned normally (exit code 0 or 1), when the CLI is the process (:func:`run`'s
#: ``process``): every file is written by then (atomically, closed), the pools shut
#: down; the teardown of a process with Drake, numba and matplotlib loaded is ~0.3 s
#: of CPU on the command's critical path (issue 24).
EXIT_FAST = frozenset({"reproduce"})


#: The exit code :func:`_end_now` ends the process with (set once a command of
#: :data:`EXIT_FAST` has returned it; empty: the interpreter's usual end).
_fast_end: list[int] = []


def _end_now() -> None:
    """The process's last exit handler: once every other one has run (among them
    multiprocessing's, which unlinks the pools' semaphores: else the resource
    tracker warns of leaked ones; dask's, any a command registered), the logging
    handlers and stdout/stderr flushed, the process ends with the command's code
    and without the teardown of its modules (:data:`EXIT_FAST`). Nothing to do when
    no such code was set."""
    if not _fast_end:
        return
    logging.shutdown()  # registered before this handler (cli imports logging): run here
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            stream.flush()
    os._exit(_fast_end[-1])


def _arm_end_now() -> bool:
    """Register :func:`_end_now` before anything registers its own exit handler
    (atexit runs the last registered first: this one runs last); ``False`` (no
    fast end) when multiprocessing's is registered already, as it would then run
    after the process had ended."""
    if "multiprocessing.util" in sys.modules:
        return False
    atexit.unregister(_end_now)
    atexit.register(_end_now)
    return True


def run(argv: list[str] | None = None, *, process: bool = False) -> int:
    """Run one command; its exit code. ``process``: the CLI is the process
    (:mod:`drake_constrained.__main__`), so that a command of :data:`EXIT_FAST` may
    end it at once."""
    # Before the commands' modules are imported (they import multiprocessing).
    armed = process and _arm_end_now()
    try:
        parser = build_parser()
    except CommandImportError as error:
        print(f"drake-constrained: error: {error}", file=sys.stderr)
        return EXIT_BROKEN
    args = parser.parse_args(argv)
    code = _dispatch(args)
    # Not with a dask scheduler: its client's own exit handler closes the connection.
    fast = armed and args.command in EXIT_FAST and getattr(args, "scheduler", None) is None
    if fast and code in (0, 1):
        _fast_end.append(code)  # the caller's sys.exit(code) ends at _end_now
    return code


def _dispatch(args) -> int:
    from drake_constrained.systems.controllers import importing_allowed

    _show_warnings(args.command)
    try:
        with _signals_as_interrupts(), importing_allowed(getattr(args, "allow_import", False)):
            return int(args._run(args) or 0)
    except DrakeConstrainedError as error:
        saved = getattr(error, "saved", None)  # a sweep stopped by it: what is on disk
        tail = f" ({saved}; run the same command again to resume)" if saved else ""
        print(f"drake-constrained {args.command}: error: {error}{tail}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt as error:
        return _interrupted(args.command, error)
