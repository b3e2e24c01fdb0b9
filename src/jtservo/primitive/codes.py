"""The Primitive Level's codes: each is a string enum, and its code in a common-memory
record is the member's position in the enum (``tuple(Enum)`` is the code table, and its
members compare equal to their strings).

The records, the planning files, the command line and the run record's ``codes``
metadata all use these, so a name is defined once.
"""

from __future__ import annotations

from enum import StrEnum


class MotionKind(StrEnum):
    """What a Primitive motion is."""

    CARTESIAN = "cartesian"
    JOINT = "joint"
    CATCH = "catch"


class Trajectory(StrEnum):
    """The time profile of a motion (seed §4.1)."""

    TRAPEZOID = "trapezoid"
    QUINTIC = "quintic"


class MotionState(StrEnum):
    """Where Primitive Execution is with the current motion."""

    IDLE = "idle"
    RUNNING = "running"
    DONE = "done"
    REJECTED = "rejected"


class Reason(StrEnum):
    """Why Planning or Execution rejected a motion."""

    NONE = "none"
    MALFORMED = "malformed command"
    UNKNOWN_OBJECT = "unknown contact object"
    OUTSIDE_WORKSPACE = "outside the workspace"
    TOO_FAST = "too fast"
    NO_FEEDBACK = "no joint feedback"
    NO_VISION = "no vision"


class Strategy(StrEnum):
    """How a catch turns the ball estimate into a Servo command (see :mod:`.catch`)."""

    GAIN_SCHEDULE = "gain-schedule"  # the seed's method
    ACCEL_LIMIT = "accel-limit"  # the seed's first attempt
    REPLAN = "replan"  # the seed's future work
    ESTIMATE = "estimate"  # beyond the seed: a ball state estimator, the crossing as goal
