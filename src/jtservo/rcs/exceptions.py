"""Errors of the process model: configuration, buffers, executors and child processes."""

from __future__ import annotations

from typing import Any

from jtservo.exceptions import InvalidInputError, JtservoError


class RcsError(JtservoError):
    """Base class of the process model's errors."""


class ConfigError(InvalidInputError, RcsError):
    """A process, processor or timing setting is invalid; raised before anything starts."""


class BufferUsageError(RcsError):
    """A common-memory buffer was misused (unknown record, unknown field, wrong shape)."""


class ClockDomainError(RcsError):
    """A time on one clock was compared with a time on another (an age across hosts, or
    across runs): the difference would mean nothing."""


class ReadTimeoutError(RcsError):
    """A seqlock read could not get a consistent copy before its deadline."""


class ProcessFailedError(RcsError):
    """A child OS process of the real-time executor failed; carries its error.

    Attributes:
        who: the processor or plant process that failed.
        remote_traceback: the child's formatted traceback (or what is known of its end,
            for a child that died without a word).
        error_type: the qualified name of the child's exception (empty if it died
            without one: killed, crashed).
        message: the child's exception message.
    """

    def __init__(
        self, who: str, remote_traceback: str, error_type: str = "", message: str = ""
    ) -> None:
        self.who = who
        self.remote_traceback = remote_traceback
        self.error_type = error_type
        self.message = message
        super().__init__(f"{who} failed:\n{remote_traceback}")

    def __reduce__(self) -> tuple[Any, ...]:
        # Picklable with its fields (a worker's error reaches a pool's parent whole).
        return (type(self), (self.who, self.remote_traceback, self.error_type, self.message))


class StartTimeoutError(RcsError):
    """A child process did not report ready before its start deadline."""
