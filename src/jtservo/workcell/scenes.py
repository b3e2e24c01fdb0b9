"""The work cell's named layouts: what is around the arm in a run (:class:`SceneName`).

The simulator builds each (:mod:`jtservo.experiments.scenes`); the names live here, in a
leaf, so that a command line or a remote process can name a scene without loading it.
"""

from __future__ import annotations

from enum import StrEnum


class SceneName(StrEnum):
    """What is around the arm: ``none`` (the arm alone), ``table`` (the contact
    experiment's table and force/torque sensor) or ``board`` (the catching board with
    its camera, pins and ball, and the cup on the gripper; a system in it runs the
    vision)."""

    NONE = "none"
    TABLE = "table"
    BOARD = "board"
