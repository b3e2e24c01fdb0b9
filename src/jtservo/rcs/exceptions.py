"""Errors of the process model: configuration, buffers, executors and child processes."""

from __future__ import annotations

from jtservo.exceptions import InvalidInputError, JtservoError


class RcsError(JtservoError):
    """Base class of the process model's errors."""


class ConfigError(InvalidInputError, RcsError):
    """A process, processor or timing setting is invalid; raised before anything starts."""


class BufferUsageError(RcsError):
    """A common-memory buffer was misused (unknown record, unknown field, wrong shape)."""


class ReadTimeoutError(RcsError):
    """A seqlock read could not get a consistent copy before its deadline."""


class ProcessFailedError(RcsError):
    """A child OS process of the real-time executor failed; carries its traceback.

    Attributes:
        who: the processor or plant process that failed.
        remote_traceback: the child's formatted traceback.
    """

    def __init__(self, who: str, remote_traceback: str) -> None:
        self.who = who
        self.remote_traceback = remote_traceback
        super().__init__(f"{who} failed:\n{remote_traceback}")


class StartTimeoutError(RcsError):
    """A child process did not report ready before its start deadline."""
