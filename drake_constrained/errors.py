"""The package's exception tree: every error a user can cause derives from one type."""

from __future__ import annotations


class DrakeConstrainedError(Exception):
    """Root of every exception this package raises on purpose."""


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
