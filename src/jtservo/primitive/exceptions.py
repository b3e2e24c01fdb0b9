"""Errors of the primitive (trajectory planning and execution) family."""

from __future__ import annotations

from jtservo.exceptions import InvalidInputError, JtservoError


class PrimitiveError(JtservoError):
    """Base class of primitive-level errors."""


class InvalidMotionError(InvalidInputError, PrimitiveError):
    """A motion or profile setting is malformed: bad duration, fraction, pose or shape."""


class UnknownObjectError(InvalidInputError, PrimitiveError):
    """A contact-object name has no gains entry; ``allowed`` lists the known names."""


class PlanningFileError(InvalidInputError, PrimitiveError):
    """A planning or gains file is missing or malformed; ``field`` names the file and key.

    Attributes:
        file: the file, as given (or the packaged file's name).
        key: the dotted TOML key at fault, or ``"(file)"`` for the file as a whole.
    """

    def __init__(
        self,
        field: str,
        problem: str,
        allowed: str,
        *,
        file: str | None = None,
        key: str | None = None,
    ) -> None:
        if file is None and key is None and ": " in field:  # "<file>: <key>"
            file, key = field.split(": ", 1)
        self.file = file
        self.key = key
        super().__init__(field, problem, allowed)

    @classmethod
    def at(cls, file: str, key: str, problem: str, allowed: str) -> PlanningFileError:
        """The error for ``key`` of ``file``, with field ``"<file>: <key>"``."""
        return cls(f"{file}: {key}", problem, allowed, file=file, key=key)


class UnreachableGoalError(InvalidInputError, PrimitiveError):
    """A goal, or the straight line to it, is outside the workspace or has no joint
    solution within the limits; raised before anything moves."""


class TaskFileError(InvalidInputError, PrimitiveError):
    """A task file is missing or malformed; ``field`` names the step and key."""
