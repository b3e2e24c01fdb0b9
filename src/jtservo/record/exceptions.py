"""Errors of the run records (MCAP files)."""

from __future__ import annotations

from jtservo.exceptions import JtservoError


class RecordError(JtservoError):
    """A run record is missing, not an MCAP file, truncated or malformed, or a topic
    asked for is not in it; the message names the file and what is wrong."""
