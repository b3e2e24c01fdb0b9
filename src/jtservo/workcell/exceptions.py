"""Errors of the work cell's data."""

from __future__ import annotations

from jtservo.exceptions import InvalidInputError


class WorkcellError(InvalidInputError):
    """The work-cell data file is missing or malformed; ``field`` names the file and key."""
