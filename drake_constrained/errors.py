"""The package's exception tree: every error a user can cause derives from one type."""

from __future__ import annotations


class DrakeConstrainedError(Exception):
    """Root of every exception this package raises on purpose.

    ``exit_code``: the CLI's exit code for it (2: bad input; 1: the environment
    failed the work, e.g. a full disk or a lost scheduler).
    """

    exit_code = 2


class ValidationError(DrakeConstrainedError, ValueError):
    """Bad input: a setting, a file or an argument outside what is allowed.

    The message is one line that names the field, the value and what is allowed,
    so the CLI can print it as is.
    """

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}: got {value!r}; {allowed}")


class OutputError(DrakeConstrainedError):
    """A result could not be written (no room, too large, no permission, a read-only
    or failing file system). No partial file is left (the writes are atomic).

    The message is one line naming the file and the reason.
    """

    exit_code = 1

    def __init__(self, path, error: OSError):
        import errno as errno_names

        self.path = str(path)
        self.errno = error.errno
        name = errno_names.errorcode.get(error.errno, "") if error.errno else ""
        reason = error.strerror or type(error).__name__
        self.reason = f"{reason} ({name})" if name else reason
        super().__init__(f"cannot write {self.path}: {self.reason}")


class SchedulerLost(DrakeConstrainedError):
    """The dask scheduler of a sweep went away while runs were in flight."""

    exit_code = 1


class Stopped(KeyboardInterrupt):
    """A termination signal (SIGTERM, SIGHUP) turned into an interrupt, so that it is
    handled like Ctrl-C; ``signum`` is the signal's number."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum
