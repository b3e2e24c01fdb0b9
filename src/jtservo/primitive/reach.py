"""Can the arm get there? Workspace and joint-solution checks made before a motion starts.

The Jacobian-transpose servo needs no inverse kinematics to move, but a goal it cannot
reach makes it push against a joint limit or a singularity. So the Primitive Level
checks every motion first: the goal must lie in the workspace (above the floor, within
the arm's reach, clear of the base column) and a joint solution within the joint limits
must reach it, along the whole straight line from the current pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jtservo.primitive.exceptions import UnreachableGoalError
from jtservo.robot.model import ArmModel
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Workspace:
    """The region a tool goal must lie in, and the joint-solution tolerance.

    Attributes:
        floor_z: lowest tool height, m (the base plate is at z = 0).
        min_radius: closest a goal may come to the base's vertical axis, m.
        reach_margin: how far inside the arm's full stretch a goal must be, m.
        limit_margin_rad: joint solutions must keep this far from the joint limits.
        tolerance_m, tolerance_rad: how close a joint solution must come to the goal.
        max_speed_m_s, max_rate_rad_s: the fastest a Cartesian motion may move the tool
            (peak of its profile); joint motions are held to the joints' speed limits.
    """

    floor_z: float = 0.05
    min_radius: float = 0.2
    reach_margin: float = 0.05
    limit_margin_rad: float = np.deg2rad(2.0)
    tolerance_m: float = 1e-3
    tolerance_rad: float = np.deg2rad(0.5)
    max_speed_m_s: float = 1.0
    max_rate_rad_s: float = 2.0


def _pose_error(model: ArmModel, q: Array, p: Array, R: Array) -> tuple[Array, Array]:
    p_q, R_q, J = model.cartesian(q)
    e = np.empty(6)
    e[:3] = p - p_q
    e[3:] = quat_to_rotvec(quat_from_matrix(R @ R_q.T))
    return e, J


def solve(
    model: ArmModel,
    p: Array,
    R: Array,
    q_start: Array,
    lower: Array,
    upper: Array,
    iterations: int = 200,
) -> tuple[Array, Array]:
    """Damped least-squares joint solution within [lower, upper]; returns (q, error (6,))."""
    q = np.clip(q_start.astype(float), lower, upper)
    lam2 = 1e-4
    e, J = _pose_error(model, q, p, R)
    best_q, best_e = q, e
    for _ in range(iterations):
        if np.linalg.norm(e[:3]) < 1e-5 and np.linalg.norm(e[3:]) < 1e-5:
            break
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
        step = float(np.abs(dq).max())
        if step > _MAX_STEP_RAD:  # near a singularity the step is huge: stay local
            dq *= _MAX_STEP_RAD / step
        q = np.clip(q + dq, lower, upper)
        e, J = _pose_error(model, q, p, R)
        if _size(e) < _size(best_e):
            best_q, best_e = q, e
    return best_q, best_e


_MAX_STEP_RAD = 0.2


def _size(e: Array) -> float:
    # Position and orientation errors on one scale: 1 rad counts as 1 m at the tool.
    return float(np.linalg.norm(e[:3]) + np.linalg.norm(e[3:]))


_ROUND_OFF_M = 1e-9


class ReachCheck:
    """Checks goals and straight-line paths against a workspace for one arm model.

    Args:
        model: the controller's world model.
        lower, upper: (7,) joint limits, rad.
        workspace: the region and tolerances.
    """

    def __init__(
        self,
        model: ArmModel,
        lower: Array,
        upper: Array,
        workspace: Workspace | None = None,
        joint_speed: Array | None = None,
    ) -> None:
        self.model = model
        self.joint_speed = joint_speed
        self.ws = workspace or Workspace()
        self.lower = lower + self.ws.limit_margin_rad
        self.upper = upper - self.ws.limit_margin_rad
        # The shoulder (joint 2), and an upper bound on the reach from it: the sum of the
        # distances between successive joint origins out to the tool point. A coarse
        # filter; the joint solution is the real test.
        zero = np.zeros(7)
        s, e, w = model.elbow_points(zero)
        p_tool, _ = model.pose(zero)
        self.shoulder = s
        self.max_reach = float(
            np.linalg.norm(e - s) + np.linalg.norm(w - e) + np.linalg.norm(p_tool - w)
        )

    def region(self, p: Array) -> None:
        """Raises UnreachableGoalError if the point is outside the workspace."""
        ws = self.ws
        # (a goal typed at a bound is within it: 1 nm for the float round-off of a pose)
        if p[2] < ws.floor_z - _ROUND_OFF_M:
            raise UnreachableGoalError(
                "position", f"z = {p[2]:.6g} m is below the floor", f"z ≥ {ws.floor_z} m"
            )
        r = float(np.hypot(p[0], p[1]))
        if r < ws.min_radius - _ROUND_OFF_M:
            raise UnreachableGoalError(
                "position", f"{r:.3f} m from the base axis", f"≥ {ws.min_radius} m"
            )
        d = float(np.linalg.norm(p - self.shoulder))
        if d > self.max_reach - ws.reach_margin + _ROUND_OFF_M:
            raise UnreachableGoalError(
                "position",
                f"{d:.3f} m from the shoulder",
                f"≤ {self.max_reach - ws.reach_margin:.3f} m (the arm's reach less a margin)",
            )

    def pose(self, p: Array, R: Array, q_start: Array) -> Array:
        """A joint solution for the pose within the limits; raises if there is none."""
        self.region(p)
        q, e = solve(self.model, p, R, q_start, self.lower, self.upper)
        ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        if ep > self.ws.tolerance_m or er > self.ws.tolerance_rad:
            raise UnreachableGoalError(
                "goal",
                f"no joint solution within the limits (closest: {1e3 * ep:.1f} mm, "
                f"{np.rad2deg(er):.1f}°)",
                "a pose the arm can reach",
            )
        return q

    def path(
        self, p0: Array, R0: Array, p1: Array, R1: Array, q_start: Array, samples: int = 10
    ) -> Array:
        """Checks points along the straight line p0 → p1 (orientation about one axis);
        returns the joint solution at the goal."""
        self.region(p1)  # a goal out of the workspace is said so, not as a path failure
        rv = quat_to_rotvec(quat_from_matrix(R0.T @ R1))
        q = q_start
        for k in range(1, samples + 1):
            s = k / samples
            angle = float(np.linalg.norm(rv))
            Rs = R0 @ quat_to_matrix(quat_from_rotvec(rv * s)) if angle > 1e-12 else R0
            q = self.pose(p0 + s * (p1 - p0), Rs, q)
        return q

    def speed(
        self, distance_m: float, angle_rad: float, dq: Array | None, peak_rate: float
    ) -> None:
        """Raises UnreachableGoalError if a motion's peak speed is above the limits.

        Args:
            distance_m, angle_rad: how far the tool moves and turns (Cartesian motions).
            dq: (7,) joint travel, rad (joint motions), else None.
            peak_rate: the profile's peak ṡ, 1/s.
        """
        ws = self.ws
        if dq is None:
            v, w = distance_m * peak_rate, angle_rad * peak_rate
            if v > ws.max_speed_m_s:
                raise UnreachableGoalError(
                    "duration_s",
                    f"too short: the tool would move at {v:.2f} m/s",
                    f"≤ {ws.max_speed_m_s} m/s (a longer duration)",
                )
            if w > ws.max_rate_rad_s:
                raise UnreachableGoalError(
                    "duration_s",
                    f"too short: the tool would turn at {w:.2f} rad/s",
                    f"≤ {ws.max_rate_rad_s} rad/s (a longer duration)",
                )
            return
        if self.joint_speed is not None:
            rates = np.abs(dq) * peak_rate
            i = int(np.argmax(rates / self.joint_speed))
            if rates[i] > self.joint_speed[i]:
                raise UnreachableGoalError(
                    "duration_s",
                    f"too short: joint {i + 1} would turn at {rates[i]:.2f} rad/s",
                    f"≤ {self.joint_speed[i]:.2f} rad/s, its limit (a longer duration)",
                )

    def joints(self, q: Array) -> Array:
        """Checks a joint goal against the limits (less the margin) and the workspace."""
        bad = np.flatnonzero((q < self.lower) | (q > self.upper))
        if len(bad):
            i = int(bad[0])
            raise UnreachableGoalError(
                f"q_goal[{i}]",
                f"{np.rad2deg(q[i]):.1f}°",
                f"{np.rad2deg(self.lower[i]):.1f}° to {np.rad2deg(self.upper[i]):.1f}° "
                "(the joint limits less a margin)",
            )
        p, _ = self.model.pose(q)
        try:
            self.region(p)
        except UnreachableGoalError as exc:  # the joints' fault, not a position typed
            raise UnreachableGoalError(
                "q_goal", f"puts the tool {exc.problem}", exc.allowed
            ) from None
        return q
