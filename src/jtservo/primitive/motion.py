"""Operator commands to the Primitive Level: Cartesian motions, joint motions and dwells.

A motion is checked when it is built (finite, unit quaternion, a known trajectory, a
sane time); whether the arm can reach it is checked against the workspace before it is
sent (:mod:`jtservo.primitive.reach`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import finite_array
from jtservo.primitive.buffers import TRAJECTORIES
from jtservo.primitive.codes import Strategy
from jtservo.primitive.exceptions import InvalidMotionError
from jtservo.spatial import quat_to_matrix, unit_quaternion

Array = NDArray[np.float64]
MAX_DURATION_S = 600.0
#: Shorter motions are refused: a few 5 ms Primitive cycles at least, so that a motion
#: is a trajectory, not a step of the goal.
MIN_DURATION_S = 0.05


def duration(value: float) -> float:
    """A motion's duration checked: a number in [MIN_DURATION_S, MAX_DURATION_S], s."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise InvalidMotionError("duration_s", repr(value), "a number of seconds")
    if not (math.isfinite(value) and MIN_DURATION_S <= value <= MAX_DURATION_S):
        raise InvalidMotionError(
            "duration_s", f"{value}", f"{MIN_DURATION_S} ≤ T ≤ {MAX_DURATION_S} s"
        )
    return float(value)


def _trajectory(name: str) -> str:
    if name not in TRAJECTORIES:
        raise InvalidMotionError("trajectory", f"'{name}'", " or ".join(TRAJECTORIES))
    return name


@dataclass(frozen=True)
class Motion:
    """A Cartesian straight-line motion (seed §4.1).

    Attributes:
        p_world_goal: (3,) goal tool position, world, m.
        quat_world_goal: (4,) goal orientation (w, x, y, z).
        duration_s: execution time, s.
        contact: name of the object the motion will touch (its gains are used), or None
            for free space.
        trajectory: "trapezoid" or "quintic".
    """

    p_world_goal: Array
    quat_world_goal: Array
    duration_s: float
    contact: str | None = None
    trajectory: str = "trapezoid"
    R_world_goal: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_world_goal", finite_array("position", self.p_world_goal, (3,)))
        q = unit_quaternion("quaternion", self.quat_world_goal)
        object.__setattr__(self, "quat_world_goal", q)
        object.__setattr__(self, "R_world_goal", quat_to_matrix(q))
        object.__setattr__(self, "duration_s", duration(self.duration_s))
        object.__setattr__(self, "trajectory", _trajectory(self.trajectory))
        if self.contact is not None and (not isinstance(self.contact, str) or not self.contact):
            raise InvalidMotionError("contact", repr(self.contact), "an object name, or None")

    @property
    def gains_name(self) -> str:
        """The gains-file entry used: the contact object, or free space."""
        return self.contact or "free_space"


@dataclass(frozen=True)
class JointMotion:
    """A joint-space motion with the high-gain joint PD servo (seed §4.2).

    Attributes:
        q_goal: (7,) joint goal, rad.
        duration_s: execution time, s.
        gains: gains-file entry with 7×7 joint gains.
        trajectory: "quintic" or "trapezoid".
    """

    q_goal: Array
    duration_s: float
    gains: str = "joint_high"
    trajectory: str = "quintic"

    @property
    def gains_name(self) -> str:
        """The gains-file entry used."""
        return self.gains

    def __post_init__(self) -> None:
        object.__setattr__(self, "q_goal", finite_array("q_goal", self.q_goal, (7,)))
        if not isinstance(self.gains, str) or not self.gains:
            raise InvalidMotionError("gains", repr(self.gains)[:40], "a gains-file entry name")
        object.__setattr__(self, "duration_s", duration(self.duration_s))
        object.__setattr__(self, "trajectory", _trajectory(self.trajectory))


@dataclass(frozen=True)
class CatchMotion:
    """Catch the rolling ball (seed §4.2) with one of the catch strategies.

    Attributes:
        strategy: "estimate" (the default, beyond the seed), "gain-schedule" (the
            seed's), "accel-limit" or "replan".
        duration_s: the longest the catch may run, s (it ends earlier, after the ball
            has left the board).
    """

    strategy: str = "estimate"
    duration_s: float = 6.0

    def __post_init__(self) -> None:
        if self.strategy not in tuple(Strategy):
            raise InvalidMotionError("strategy", repr(self.strategy), ", ".join(Strategy))
        object.__setattr__(self, "duration_s", duration(self.duration_s))


@dataclass(frozen=True)
class Dwell:
    """Keep the last goal for ``duration_s``."""

    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration_s", duration(self.duration_s))


Step = Motion | JointMotion | CatchMotion | Dwell


def motion(
    position: ArrayLike,
    quaternion: ArrayLike,
    duration_s: float,
    contact: str | None = None,
    trajectory: str = "trapezoid",
) -> Motion:
    """A :class:`Motion` from plain values."""
    return Motion(
        np.asarray(position, float), np.asarray(quaternion, float), duration_s, contact, trajectory
    )
