"""Exception types of pbrmap.

Every error a user can cause (a bad file, a bad option, a log without what a
command needs) is a :class:`PbrmapError`. The command line prints it as one
line, ``pbrmap: <path>: <problem>``, and exits with :attr:`PbrmapError.exit_code`;
anything else is a bug and is shown with its traceback only under ``--debug``.
"""

from __future__ import annotations

from pathlib import Path


class PbrmapError(Exception):
    """A problem with the user's input or environment, reported in one line."""

    exit_code: int = 1

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = None if path is None else str(path)

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class UsageError(PbrmapError):
    """Bad command-line usage (exit status 2)."""

    exit_code = 2


class ConfigError(PbrmapError):
    """An unknown configuration key or a value outside its allowed range."""

    exit_code = 2


class LogError(PbrmapError):
    """A flight log that cannot be read: missing, truncated, corrupt, unknown types."""


class MissingRoleError(LogError):
    """A log that lacks a topic a command needs (poses, camera info, detections...)."""


class ScenarioError(PbrmapError):
    """A simulation scenario that is malformed or describes an impossible world."""


class RunFolderError(PbrmapError):
    """A RUN folder that is missing files, damaged, or from another layout version."""


class OutputError(PbrmapError):
    """An output that cannot be written (read-only folder, full disk...)."""


class BadMessage(PbrmapError):
    """One message that cannot be used (NaN, zero-norm quaternion, bad encoding...).

    Stages count and skip these; they never end a run.
    """
