"""The exceptions every jtservo subpackage derives from."""

from __future__ import annotations


class JtservoError(Exception):
    """Base class of every error jtservo raises on purpose."""


class InvalidInputError(JtservoError, ValueError):
    """An input is malformed: wrong shape, non-finite, or out of its allowed range.

    Attributes:
        field: the name of the offending input.
        allowed: a short statement of what is allowed.
    """

    def __init__(self, field: str, problem: str, allowed: str) -> None:
        self.field = field
        self.problem = problem
        self.allowed = allowed
        super().__init__(f"{field}: {problem} (allowed: {allowed})")


class ShapeError(InvalidInputError):
    """An array input has the wrong shape."""


class NonFiniteError(InvalidInputError):
    """An input contains NaN or Inf."""


class RunFailedError(JtservoError):
    """A run ended without doing what it was for: the arm never left its brakes, or sat
    on them most of the time; the message says why (the record is kept)."""
