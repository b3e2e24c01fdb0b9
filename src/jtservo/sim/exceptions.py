"""Errors of the simulation family."""

from jtservo.exceptions import JtservoError


class SimulationError(JtservoError):
    """The plant could not be built or stepped (e.g. the simulation diverged)."""
