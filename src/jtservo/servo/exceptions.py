"""Errors of the servo family."""

from jtservo.exceptions import InvalidInputError, JtservoError


class ServoError(JtservoError):
    """Base class of servo errors."""


class InvalidGainsError(InvalidInputError, ServoError):
    """A gain matrix is not symmetric positive semi-definite, not finite, or misshapen."""


class InvalidCommandError(InvalidInputError, ServoError):
    """A servo command is inconsistent (e.g. a mode without the goal it needs)."""


class NonFiniteTorqueError(ServoError):
    """The law produced a non-finite torque; it is never sent."""
