"""Errors of the robot model family."""

from jtservo.exceptions import JtservoError


class ArmDataError(JtservoError, ValueError):
    """The arm data file is missing, malformed, or inconsistent."""
