"""The safepi error hierarchy; the CLI turns these into exit codes."""

from __future__ import annotations


class SafepiError(Exception):
    """Base class of every error safepi reports to a user."""

    exit_code = 1


class InputError(SafepiError):
    """A problem file, expression or result file is malformed (exit code 2)."""

    exit_code = 2


class ParseError(InputError):
    """An expression could not be parsed into a polynomial."""


class InfeasibleError(SafepiError):
    """A certificate could not be found at the requested degrees (exit code 1)."""

    def __init__(self, message: str, condition: str = "", suggestion: str = "") -> None:
        super().__init__(message)
        self.condition = condition
        self.suggestion = suggestion


class SolverFailure(SafepiError):
    """The numerical solver failed (crash, numerical error) and no fallback worked."""


class OutputError(SafepiError):
    """A result or figure could not be written (exit code 2): the message names the path."""

    exit_code = 2


class NotVerified(SafepiError):
    """A result file does not verify, so a command that would use it refuses (exit code 1)."""
