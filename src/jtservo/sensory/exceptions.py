"""Errors of the sensory processing (cameras, images, calibration)."""

from __future__ import annotations

from jtservo.exceptions import InvalidInputError, JtservoError


class SensoryError(JtservoError):
    """Base class of the sensory processing's errors."""


class InvalidVisionError(InvalidInputError, SensoryError):
    """A camera, image, calibration or vision setting is malformed; ``field`` names it."""
