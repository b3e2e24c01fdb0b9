"""Errors of the robot model family."""

from jtservo.exceptions import InvalidInputError


class ArmDataError(InvalidInputError):
    """The arm data file (or the interface data file) is missing, malformed, or
    inconsistent; ``field`` names the file and the key (``k1607.toml: kinematics.d_in``).

    A :class:`~jtservo.exceptions.JtservoError` and a ``ValueError``, built as
    ``ArmDataError(field, problem, allowed)`` like every loader's error.
    """
