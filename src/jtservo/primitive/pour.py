"""The after-catch pour (seed §4.2): the caught ball tipped into the chute.

The seed dumps the ball "in the chute" with joint quintics and high-gain joint PD, then
makes "a high-speed motion back to the start position before the ball reaches the end of
the chute" (its chute is not shown). This module plans those joint waypoints for the
gripper-held cup; :mod:`jtservo.experiments.catch` runs them.

Why a side pour. The chute (:mod:`jtservo.workcell`) is an open channel that falls from
an inlet in front of the board, at about the board's top height, to an outlet over its
upper part. Over the channel the upright cup cannot go: its base would be under the
walls' top, and a K-1607 holding a cup upright at that height has its wrist pitch
(joint 6) at the limit. So the cup stands beside the channel on its outer side, with its
rim a little above the wall, and turns about its rim's near point (the lip) so the mouth
comes over the channel and the ball rolls out over the lip into it. Turned that way the
mouth faces back toward the arm's base, which unbends the wrist (about 50° of joint 6
from the upright pose to the tipped one). The cup is carried tilted toward the channel
by ``pre_tilt_deg`` (the ball stays in: the bore is deeper than the ball) because the
upright cup there would also pin joint 6.

The path keeps the cup and gripper off the chute: from the catch the cup goes upstream
of the chute's stop (the inlet's end wall), across the chute's line there, out to the
outer side, then along the wall to the pour point; back, it rises a little, goes to a
waypoint upstream of the stop and ``return_drop_m`` below the pour, and makes one
quintic to the start (passing under the chute's inlet end; along the straight joint path
of every leg the cup stays more than a centimetre from the chute: ``tests/test_pour.py``
sweeps them).

Frames and units: world, m, rad (angles in the settings, deg). Waypoints are joint
positions (7,) rad; each pair is one rest-to-rest joint quintic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo.primitive.exceptions import InvalidMotionError
from jtservo.primitive.reach import ReachCheck
from jtservo.spatial import quat_from_rotvec, quat_to_matrix

Array = NDArray[np.float64]

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PourSettings:
    """How the cup pours the ball into the chute.

    Attributes:
        along_m: the lip's distance down the chute from the inlet's stop, m.
        lip_above_m: the lip's height above the wall's top, m.
        pre_tilt_deg: the cup's tilt toward the channel while carried, deg (the ball
            stays in below about 45°).
        tip_deg: the cup's final turn about the lip, deg from upright (past 90° the
            mouth faces down and the ball rolls out).
        tip_steps: joint waypoints from the carried tilt to ``tip_deg``.
        lift_m: the tipped cup first rises this far on the way back (its gripper, over
            the wall when tipped, leaves it upward), m.
        upstream_m: how far upstream of the stop's outer face the cup's axis passes
            (more than the cup's radius), m.
        return_upstream_m, return_inward_m, return_drop_m: the return waypoint, from the
            carry's point upstream of the stop: further upstream, toward the start's
            side, and lower, m (the cup leaves the channel clear of the stop).

    Raises:
        InvalidMotionError: a value out of its range (the field and the range named).
    """

    along_m: float = 0.10
    lip_above_m: float = 0.025
    pre_tilt_deg: float = 25.0
    tip_deg: float = 110.0
    tip_steps: int = 2
    lift_m: float = 0.03
    upstream_m: float = 0.105
    return_upstream_m: float = 0.05
    return_inward_m: float = 0.03
    return_drop_m: float = 0.08

    def __post_init__(self) -> None:
        ranges = {
            "along_m": (0.02, 1.0, "m"),
            "lip_above_m": (0.0, 0.15, "m"),
            "pre_tilt_deg": (0.0, 45.0, "deg"),
            "tip_deg": (95.0, 160.0, "deg"),
            "lift_m": (0.0, 0.15, "m"),
            "upstream_m": (0.05, 0.4, "m"),
            "return_upstream_m": (0.0, 0.3, "m"),
            "return_inward_m": (0.0, 0.3, "m"),
            "return_drop_m": (0.0, 0.3, "m"),
        }
        for name, (lo, hi, unit) in ranges.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise InvalidMotionError(name, repr(value), f"{lo:g}–{hi:g} {unit}")
        if not (isinstance(self.tip_steps, int) and 1 <= self.tip_steps <= 12):
            raise InvalidMotionError("tip_steps", repr(self.tip_steps), "an integer 1–12")


@dataclass(frozen=True)
class ChuteGeometry:
    """The chute in the world frame: a straight channel, level across, with a stop (an
    end wall) at its inlet.

    Attributes:
        inlet_w, outlet_w: (3,) the floor's centreline at the upper and lower end, m.
        width_m: the channel's inner width, m.
        wall_height_m: the walls' height above the floor, m.
        wall_m: the walls' thickness, m.
    """

    inlet_w: Array
    outlet_w: Array
    width_m: float
    wall_height_m: float
    wall_m: float

    @classmethod
    def on_board(
        cls,
        inlet_uvn: ArrayLike,
        outlet_uvn: ArrayLike,
        width_m: float,
        wall_height_m: float,
        wall_m: float,
        origin_w: ArrayLike,
        R_world_board: ArrayLike,
    ) -> ChuteGeometry:
        """The chute of the work cell's file (ends in the board frame (u, v, n), m) on a
        board at ``origin_w`` (3,) with ``R_world_board`` (3, 3)."""
        R, o = np.asarray(R_world_board, float), np.asarray(origin_w, float)
        return cls(
            R @ np.asarray(inlet_uvn, float) + o,
            R @ np.asarray(outlet_uvn, float) + o,
            float(width_m),
            float(wall_height_m),
            float(wall_m),
        )

    def frame(self) -> tuple[Array, Array, Array]:
        """The channel's axes, world: along (inlet → outlet), across (up × along,
        horizontal) and up (the floor's normal: level across the channel)."""
        along = _unit(self.outlet_w - self.inlet_w)
        up = _unit(_UP - (_UP @ along) * along)
        return along, np.cross(up, along), up


@dataclass(frozen=True)
class PourPlan:
    """The pour's joint waypoints, (7,) rad each; one rest-to-rest quintic per waypoint.

    Attributes:
        carry: to the cup beside the channel, tilted by the carry tilt (planned from
            the catch start; the first quintic starts where the catch ended).
        tip: the turns about the lip, the last at ``tip_deg``.
        back: the way back; the last is the start.
        lip_w: (3,) the lip the cup turns about, world m.
    """

    carry: tuple[Array, ...]
    tip: tuple[Array, ...]
    back: tuple[Array, ...]
    lip_w: Array


def plan_pour(
    reach: ReachCheck,
    chute: ChuteGeometry,
    cup_outer_radius_m: float,
    mouth_in_tool: ArrayLike,
    q_start: ArrayLike,
    settings: PourSettings | None = None,
) -> PourPlan:
    """Plans the pour from the catch start ``q_start`` (7,) rad; the cup's mouth is at
    ``mouth_in_tool`` (3,) m in the tool frame, with the cup's axis along the tool's −z
    and the cup on the tool's −x side (the gripper holds it from there).

    Raises:
        UnreachableGoalError: a waypoint has no joint solution within the limits
            (found by following each segment in small steps from the start).
        InvalidMotionError: ``along_m`` is not within the chute's length.
    """
    s = settings or PourSettings()
    along, across, up = chute.frame()
    length = float(np.linalg.norm(chute.outlet_w - chute.inlet_w))
    if s.along_m > length - cup_outer_radius_m:
        raise InvalidMotionError(
            "along_m", f"{s.along_m:g} m", f"< {length - cup_outer_radius_m:.3f} m (the chute)"
        )
    mouth = np.asarray(mouth_in_tool, float)
    q0 = np.asarray(q_start, float)
    # The outer side: away from the board's middle line, which the start pose faces.
    p_start, R_start = reach.model.pose(q0)
    start = p_start + R_start @ mouth
    side = 1.0 if across @ (chute.inlet_w - start) >= 0.0 else -1.0
    out = side * across
    h_along = _unit(along - (along @ _UP) * _UP)  # horizontal, down the chute
    top = (
        chute.inlet_w
        + s.along_m * along
        + chute.wall_height_m * up
        + (0.5 * chute.width_m + chute.wall_m) * out
    )
    lip = top + s.lip_above_m * _UP
    mouth_up = lip + cup_outer_radius_m * out  # the upright cup's rim centre
    x = -h_along  # the gripper on the cup's upstream side, off the channel
    R_up = np.column_stack((x, np.cross(-_UP, x), -_UP))
    # Turning the mouth toward the channel: about the horizontal line through the lip.
    axis = np.cross(out, _UP)

    def turned(deg: float) -> tuple[Array, Array]:
        Rk = quat_to_matrix(quat_from_rotvec(axis * math.radians(deg)))
        return lip + Rk @ (mouth_up - lip), Rk @ R_up

    def follow(p1: Array, R1: Array, q: Array, p0: Array, R0: Array, n: int) -> Array:
        # The joint solution followed in n steps from q along the tool's straight line
        # (the solver is local); p0, p1 are the mouth's ends, R0, R1 the cup's turns.
        return reach.path(p0 - R0 @ mouth, R0, p1 - R1 @ mouth, R1, q, samples=n)

    m_pre, R_pre = turned(s.pre_tilt_deg)
    stop_outer = chute.inlet_w - chute.wall_m * h_along
    x_up = stop_outer - s.upstream_m * h_along  # a point upstream of the stop
    # 1: upstream of the stop, level with the pour, across from the start; 2: out on
    # the outer side; 3: along the wall to the pour point.
    c2 = m_pre + ((x_up - m_pre) @ h_along) * h_along
    c1 = c2 + ((start - c2) @ out) * out
    q1 = follow(c1, R_pre, q0, start, R_start, 8)
    q2 = follow(c2, R_pre, q1, c1, R_pre, 6)
    q3 = follow(m_pre, R_pre, q2, c2, R_pre, 6)
    tip, q = [], q3
    for k in range(1, s.tip_steps + 1):
        p, R = turned(s.pre_tilt_deg + (s.tip_deg - s.pre_tilt_deg) * k / s.tip_steps)
        q = reach.pose(p - R @ mouth, R, q)
        tip.append(q)
    back = [follow(p + s.lift_m * _UP, R, q, p, R, 2)] if s.lift_m > 0.0 else []
    # Back: upstream of the stop, a little nearer the start and lower, then the start.
    c_back = c2 - s.return_upstream_m * h_along - s.return_inward_m * out
    c_back = c_back - s.return_drop_m * _UP
    q_back = follow(c_back, R_pre, q2, c2, R_pre, 4)
    return PourPlan((q1, q2, q3), tuple(tip), (*back, q_back, q0.copy()), lip)


def _unit(v: Sequence[float] | Array) -> Array:
    a = np.asarray(v, float)
    return a / float(np.linalg.norm(a))
