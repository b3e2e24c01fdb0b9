"""Teaching the board pose (seed §4.2): float the arm, guide the gripper by hand, record.

"Teaching is performed by controlling the manipulator with gravity compensation torques
only, allowing it to 'float'. The gripper is then manually moved to the desired
position, and the manipulator joint or Cartesian position is recorded by reading the
common memory buffers." :func:`teach_board` does that through the whole process system
(:class:`LockstepSystem`, the emulated K-1607 and the MuJoCo arm with a
:class:`BoardScene`): it holds the ready pose, switches to float mode
(:meth:`ServoCommand.float_mode`), and for each mark on the board a simulated hand
guides the gripper there, sets it down on the surface and lets go of the push; once the
arm is still, the joint angles are read from the ``joint_feedback`` buffer (the seed's
"joint ... position"; in float mode the Forward Kinematics process does not run, so the
``cartesian_feedback`` buffer is stale) and the controller's world model gives the tool
pose. The three points are then fitted (:meth:`BoardPose.from_points`, with the tool
axes for the gripper's round tip) and compared with the scene's true pose.

The hand (:class:`HandSettings`) is an external wrench on the gripper body
(``xfrc_applied``), applied at every controller tick from the plant's true state (the
operator's own senses, not the controller's). It holds the gripper by its tip: the point
it steers is the centre of the tip's hemisphere, which sits one tip radius above the
surface wherever the tip touches it, so "the tip on the mark" does not depend on how the
gripper is turned. It is a six-axis spring (a firm grasp: 1500 N/m, 50 N·m/rad) with the
damping that makes it critically damped in every mode of the arm's inertia at the tip,
Λ = (J M⁻¹ Jᵀ)⁻¹ (18 to 110 kg along, 0.4 to 10 kg·m² about the axes at these poses):
a passive spring-damper, stable whatever the pose. An integral term, the operator's eye
correcting what the spring alone leaves, brings the tip onto the mark and stops within
0.4 × ``place_tol_m`` of it, as an eye stops correcting once it sees no error. What it
corrects is the joints' friction and float mode's own slow sag: the "real" arm's masses
differ from the model's by 2 %, which for seed 0 is more than the joints' stiction
holds at some poses (MuJoCo's friction also lets a loaded joint creep), so the arm let
go creeps at up to 3 mm/s; with seeds 1 to 3, under 0.3 mm/s. The target moves on
minimum-jerk paths (a hand moves smoothly): up along n clear of the board, across to a
point over the mark, down to a hover just above it; then the push: along n the spring
gives way to a gentle force (5 N) that rests the tip on the board, while across it
keeps the tip on the mark. The gripper is held leaned 30° up the slope from the ready
pose's orientation (``tool_pitch_deg``): with the tool vertical the arm reaches only
about 70 mm up the board. Once the tip rests on its mark and the arm is still, the point
is recorded; the hand lifts the gripper and lets go of it in the air for ``release_s``:
float mode alone must then hold it (``release_drift_mm``).

The ball of the scene rolls off the board in the first second and lies on the floor; it
weighs 2.7 g and plays no part.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.experiments.results import Result
from jtservo.experiments.runner import Episode, Progress, Setup, run_episode
from jtservo.experiments.timing import ready_hold
from jtservo.primitive.exceptions import PrimitiveError, UnreachableGoalError
from jtservo.primitive.reach import ReachCheck
from jtservo.record.system import RunRecord
from jtservo.robot import k1607
from jtservo.robot.spec import NJ
from jtservo.sensory.board_pose import GRIPPER_TIP_RADIUS, BoardPose
from jtservo.servo.command import ServoCommand
from jtservo.settings import Real, SettingsBase, settings
from jtservo.sim.board import BOARD_BODY, BOARD_SIZE, BoardScene
from jtservo.sim.plant import Plant, real_arm
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec
from jtservo.system import System, SystemConfig

Array = NDArray[np.float64]
#: Called with (points done, points in all) after each taught point.

#: Three marks, board (u, v) m: as far apart as the arm reaches with the gripper held
#: leaned 30° (about 200 mm up the board at the centre, 150 mm at the sides, by
#: position-and-orientation inverse kinematics within the joint limits), and clear of
#: the fig7 pins (:func:`check_marks`). Not isosceles (sides 420, 316 and 156 mm), so a
#: swapped pair shows in the spacings. (0, 0.15) would put the tip on the pin at
#: (0.02, 0.118); (0, 0.20) is reachable but close to joint 6's limit.
DEFAULT_MARKS: tuple[tuple[float, float], ...] = ((-0.22, 0.05), (0.20, 0.05), (0.08, 0.15))
#: How far the gripper's axis must keep from a pin's axis beyond the two radii, m.
PIN_MARGIN = 0.015
GRIPPER_BODY = "gripper"
TOOL_SITE = "tool"


class TeachError(PrimitiveError):
    """Teaching failed: a phase did not finish in time, or the arm lost its hold."""


class InvalidTeachError(InvalidInputError, PrimitiveError):
    """A teaching input (a mark, a setting) is out of range; ``field`` names it."""


@settings
class HandSettings(SettingsBase):
    """The simulated operator's hand and patience.

    Attributes:
        stiffness_n_m: the grasp's stiffness at the tool point, N/m (a firm hand).
        rot_stiffness_nm_rad: its stiffness in rotation, N·m/rad.
        integral_s: time constant of the integral (eye-hand) correction of the tip's
            position, s. The loop is stable for integral_s > ½ √(m / k), m the arm's
            inertia at the tool point (18 to 110 kg over these poses): 0.14 s.
        max_force_n: most force the hand applies, N.
        max_torque_nm: most torque the hand applies, N·m.
        push_n: the push along −n that rests the gripper on the board, N.
        approach_m: height above the surface (along n) of the approach point, m.
        hover_m: height of the hover, from which the hand sets the gripper down, m.
        speed_m_s: average speed of the hand's minimum-jerk moves, m/s.
        place_tol_m: how close (tangentially) the tip must hover over its mark, m.
        pass_tol_m: how close the tip must come to a point it passes through, m.
        still_speed_m_s: below this tool speed (from the ``joint_feedback`` buffer) the
            arm is still, m/s.
        still_s: how long it must stay still before a point is recorded, s.
        timeout_s: the longest any wait may take, s.
        release_s: how long the hand lets go of the gripper in the air after a point, s.
        max_drift_m: the most the tool may move while let go before teaching stops
            (float mode failed to hold the arm), m.
        ready_hold_s: how long the ready pose is held before float mode, s.
        check_s: how often the operator looks (reads the buffers), s.
        tool_pitch_deg: how far the hand leans the gripper's tip up the slope from the
            ready pose's orientation, deg (about the board's u axis). With the tool
            vertical the arm reaches only about 70 mm up the board; at 30° about 200 mm.
    """

    error = InvalidTeachError
    stiffness_n_m: Annotated[float, Real(10.0, 10000.0, "N/m")] = 1500.0
    rot_stiffness_nm_rad: Annotated[float, Real(0.5, 500.0, "N·m/rad")] = 50.0
    integral_s: Annotated[float, Real(0.2, 10.0, "s")] = 0.25
    max_force_n: Annotated[float, Real(1.0, 200.0, "N")] = 60.0
    max_torque_nm: Annotated[float, Real(0.1, 50.0, "N·m")] = 10.0
    push_n: Annotated[float, Real(0.5, 50.0, "N")] = 5.0
    approach_m: Annotated[float, Real(0.01, 0.2, "m")] = 0.04
    hover_m: Annotated[float, Real(0.001, 0.05, "m")] = 0.003
    speed_m_s: Annotated[float, Real(0.01, 1.0, "m/s")] = 0.3
    place_tol_m: Annotated[float, Real(1e-5, 0.01, "m")] = 0.0005
    pass_tol_m: Annotated[float, Real(1e-4, 0.05, "m")] = 0.005
    still_speed_m_s: Annotated[float, Real(1e-5, 0.1, "m/s")] = 0.002
    still_s: Annotated[float, Real(0.0, 5.0, "s")] = 0.25
    timeout_s: Annotated[float, Real(0.5, 60.0, "s")] = 10.0
    release_s: Annotated[float, Real(0.0, 10.0, "s")] = 0.5
    max_drift_m: Annotated[float, Real(1e-4, 1.0, "m")] = 0.02
    ready_hold_s: Annotated[float, Real(0.05, 10.0, "s")] = 0.5
    check_s: Annotated[float, Real(0.001, 0.1, "s")] = 0.01
    tool_pitch_deg: Annotated[float, Real(-60.0, 60.0, "deg")] = 30.0

    def __post_init__(self) -> None:
        if self.hover_m >= self.approach_m:
            raise InvalidTeachError("hover_m", f"{self.hover_m} m", "below approach_m")


@dataclass(frozen=True)
class TaughtPoint:
    """One taught point: what was recorded, and the truth behind it.

    Attributes:
        mark_uv: the mark, board (u, v) m.
        q: the joint angles read from the ``joint_feedback`` buffer, (7,) rad.
        tool_p: the tool point at q (the controller's world model), world (3,) m.
        tool_R: R_world_tool at q (3, 3).
        true_tool_p: the plant's tool point at that instant, world (3,) m.
        true_contact_uv: where the gripper actually touched, true board (u, v) m (NaN
            if it touched nothing).
        contact_force_n: the board's normal force on the gripper then, N.
        t_record: when it was recorded, simulated s.
        settle_s: from the start of the push to the record, s.
        release_drift_mm: how far the tool moved while the hand let go, after this
            point, mm (float mode holds: small).
    """

    mark_uv: tuple[float, float]
    q: Array
    tool_p: Array
    tool_R: Array
    true_tool_p: Array
    true_contact_uv: tuple[float, float]
    contact_force_n: float
    t_record: float
    settle_s: float
    release_drift_mm: float

    @property
    def placement_error_mm(self) -> float:
        """How far the touch was from its mark, mm (the hand's error)."""
        return 1e3 * math.dist(self.mark_uv, self.true_contact_uv)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "mark_uv_m": list(self.mark_uv),
            "q_rad": self.q.tolist(),
            "tool_p_m": self.tool_p.tolist(),
            "tool_axis": self.tool_R[:, 2].tolist(),
            "feedback_error_mm": 1e3 * float(np.linalg.norm(self.tool_p - self.true_tool_p)),
            "true_contact_uv_m": list(self.true_contact_uv),
            "placement_error_mm": self.placement_error_mm,
            "contact_force_n": self.contact_force_n,
            "t_record_s": self.t_record,
            "settle_s": self.settle_s,
            "release_drift_mm": self.release_drift_mm,
        }


@dataclass(frozen=True)
class TeachResult(Result):
    """The taught pose, its errors against the scene's truth, and how the teach went.

    Attributes:
        pose: the fitted pose (``source`` says how it was made).
        true_origin: the scene's board origin, world (3,) m.
        true_R_world_board: the scene's R_world_board (3, 3).
        origin_error_mm: |taught − true origin|, mm.
        angle_error_deg: angle of the rotation between taught and true frames, deg.
        normal_error_deg: angle between taught and true normals, deg.
        points: the taught points, in the marks' order.
        tool_z_min_m: the lowest the true tool point went during the whole teach, m.
        tool_sag_max_mm: the most the tool point fell below where the hand let go of
            it, over every stretch the hand was off (float mode alone), mm.
        sim_s: simulated time, s.
        wall_s: wall-clock time, s.
        settings: the hand's settings.
    """

    pose: BoardPose
    true_origin: Array
    true_R_world_board: Array
    origin_error_mm: float
    angle_error_deg: float
    normal_error_deg: float
    points: tuple[TaughtPoint, ...]
    tool_z_min_m: float
    tool_sag_max_mm: float
    sim_s: float
    wall_s: float
    settings: HandSettings = field(default_factory=lambda: HandSettings())

    def header(self) -> str:
        """The data file's header comment: how it was made and how good it is."""
        p = self.pose
        drift = max(pt.release_drift_mm for pt in self.points)
        return "\n".join(
            [
                "# The board pose, taught (seed §4.2): three points on the board surface.",
                "#",
                "# Made by jtservo.experiments.teach.teach_board (regenerate with",
                "# `python -m jtservo.experiments.teach`): the arm floated on gravity",
                "# compensation (ServoCommand.float_mode) through the whole Servo system, a",
                "# simulated hand set the gripper down on each mark, the joint angles were",
                "# read from the joint_feedback buffer and turned into the tool pose by the",
                "# controller's world model, and BoardPose.from_points fitted the marks to",
                "# the tool points corrected for the gripper's 40 mm round tip.",
                f"# Source: {p.source}",
                "#",
                "# Against the scene's true pose: origin error "
                f"{self.origin_error_mm:.3f} mm, angle error {self.angle_error_deg:.4f}°",
                f"# (normal {self.normal_error_deg:.4f}°); fit residual "
                f"{1e3 * p.residual:.3f} mm RMS; hand placement error at most "
                f"{max(pt.placement_error_mm for pt in self.points):.2f} mm.",
                "# Let go in the air after each point, the floating arm moved at most "
                f"{drift:.2f} mm in {self.settings.release_s} s.",
                f"# {self.sim_s:.1f} s simulated.",
                "",
                "",
            ]
        )

    def write(self, path: str | Path) -> Path:
        """Writes the pose file (header and :meth:`BoardPose.to_toml`) to ``path``."""
        return self.pose.write(path, self.header())

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures."""
        return {
            "origin_error_mm": self.origin_error_mm,
            "angle_error_deg": self.angle_error_deg,
            "normal_error_deg": self.normal_error_deg,
            "residual_mm": 1e3 * self.pose.residual,
            "origin_m": self.pose.origin.tolist(),
            "true_origin_m": self.true_origin.tolist(),
            "tilt_deg": self.pose.tilt_deg,
            "tool_z_min_m": self.tool_z_min_m,
            "tool_sag_max_mm": self.tool_sag_max_mm,
            "sim_s": self.sim_s,
            "wall_s": self.wall_s,
            "points": [p.to_dict() for p in self.points],
        }


# --------------------------------------------------------------------------- the hand


def _min_jerk(s: float) -> tuple[float, float]:
    """The minimum-jerk profile at s ∈ [0, 1]: position fraction and its ds-derivative."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s), 30.0 * s * s * (1.0 - s) ** 2


def _critical_damping(J: Array, M: Array, K: Array) -> Array:
    """The damping D (6, 6) that makes the spring K (6,) on the tool critically damped
    in every mode of the arm's inertia there, Λ = (J M⁻¹ Jᵀ)⁻¹:
    D = 2 Λ^½ (Λ^-½ K Λ^-½)^½ Λ^½ (symmetric, positive definite, so the hand stays a
    passive spring-damper whatever the pose)."""
    A = J @ np.linalg.solve(M, J.T)  # Λ⁻¹, well conditioned away from singularities
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    w = np.maximum(w, 1e-9 * w.max())
    L_half = (V / np.sqrt(w)) @ V.T  # Λ^½
    L_mhalf = (V * np.sqrt(w)) @ V.T  # Λ^-½
    B = L_mhalf @ np.diag(K) @ L_mhalf
    b, U = np.linalg.eigh(0.5 * (B + B.T))
    root = (U * np.sqrt(np.maximum(b, 0.0))) @ U.T
    return 2.0 * L_half @ root @ L_half


class _Hand:
    """The operator's hand on the gripper: a recorder callback writing ``xfrc_applied``.

    It holds the gripper by its tip: the point it steers is the centre of the tip's
    hemisphere, c = p − r d (r the tip radius, d the tool axis), which stays r above
    the surface wherever the tip touches it, so "put the tip on the mark" is "put c
    r above the mark" whatever the gripper's orientation. Its target (c and the
    orientation) moves on a minimum-jerk path from where it was to where it goes
    (:meth:`move`); the wrench follows the module docstring.
    """

    def __init__(self, plant: Plant, scene: BoardScene, s: HandSettings) -> None:
        m = plant.model
        self.plant = plant
        self.s = s
        self.body = m.body(GRIPPER_BODY).id
        self.site = m.site(TOOL_SITE).id
        self.r = GRIPPER_TIP_RADIUS
        self.n = scene.rotation[:, 2].copy()  # the hand feels which way the board faces
        k, kr = s.stiffness_n_m, s.rot_stiffness_nm_rad
        self.K = np.array([k, k, k, kr, kr, kr])
        self.on = False
        self.push = False
        self.p0 = self.p1 = np.zeros(3)
        self.R0 = self.R1 = np.eye(3)
        self.rv = np.zeros(3)
        self.t0, self.duration = 0.0, 1e-9
        self.integral = np.zeros(6)  # translation only (the rest stays zero)
        self.t_last: float | None = None
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._M = np.zeros((m.nv, m.nv))
        self._D = np.zeros((6, 6))
        self._D_age = 0

    @property
    def tip(self) -> tuple[Array, Array]:
        """The true tip centre c (3,) m and R_world_tool (3, 3) (from the plant)."""
        d = self.plant.data
        R = d.site_xmat[self.site].reshape(3, 3).copy()
        return d.site_xpos[self.site] - self.r * R[:, 2], R

    def grab(self, t: float, R: Array | None = None) -> None:
        """Takes hold of the gripper where it is (holding orientation ``R``, default
        the gripper's own)."""
        c, R_now = self.tip
        self.p0 = self.p1 = c
        self.R0 = self.R1 = R_now if R is None else np.array(R, dtype=np.float64)
        self.rv = np.zeros(3)
        self.t0, self.duration = t, 1e-9
        self.integral[:] = 0.0
        self.on, self.push = True, False
        self.t_last = None

    def move(self, t: float, goal: Array, R_goal: Array | None = None) -> float:
        """Moves the target from where it is now to ``goal`` (and ``R_goal``) on a
        minimum-jerk path; returns the move's duration, s."""
        here, R_here, _, _ = self.target(t)
        R1 = R_here if R_goal is None else np.array(R_goal, dtype=np.float64)
        self.rv = quat_to_rotvec(quat_from_matrix(R1 @ R_here.T))
        dist = float(np.linalg.norm(goal - here))
        self.p0, self.p1 = here, np.array(goal, dtype=np.float64)
        self.R0, self.R1 = R_here, R1
        # The average speed of a minimum-jerk move is 8/15 of its peak: 1.5 × distance /
        # speed keeps the peak near 1.25 × speed_m_s; turns go at most 0.5 rad/s.
        angle = float(np.linalg.norm(self.rv))
        self.t0 = t
        self.duration = max(0.3, 1.5 * dist / self.s.speed_m_s, 1.5 * angle / 0.5)
        return self.duration

    def let_go(self) -> None:
        """Releases the gripper: no force, no torque."""
        self.on = self.push = False
        self.plant.data.xfrc_applied[self.body] = 0.0

    def target(self, t: float) -> tuple[Array, Array, Array, Array]:
        """The target at time t: tip centre (3,) m, R (3, 3), velocity (3,) m/s and
        angular velocity (3,) rad/s, world."""
        f, df = _min_jerk((t - self.t0) / self.duration)
        rate = df / self.duration
        R = quat_to_matrix(quat_from_rotvec(f * self.rv)) @ self.R0
        return self.p0 + f * (self.p1 - self.p0), R, rate * (self.p1 - self.p0), rate * self.rv

    def tip_error(self) -> Array:
        """The true tip centre's offset from the end of the target's path, (3,) m."""
        return self.p1 - self.tip[0]

    def __call__(self, t: float, plant: Plant) -> None:
        if not self.on:
            return
        m, d = plant.model, plant.data
        dt = 0.0 if self.t_last is None else t - self.t_last
        self.t_last = t
        R = d.site_xmat[self.site].reshape(3, 3)
        x = d.site_xpos[self.site] - self.r * R[:, 2]  # the tip centre, held
        mujoco.mj_jac(m, d, self._jacp, self._jacr, x, self.body)
        J = np.vstack((self._jacp[:, :NJ], self._jacr[:, :NJ]))
        twist = J @ d.qvel[:NJ]
        x_t, R_t, v_t, w_t = self.target(t)
        e = np.concatenate((x_t - x, quat_to_rotvec(quat_from_matrix(R_t @ R.T))))
        de = np.concatenate((v_t - twist[:3], w_t - twist[3:]))
        n = self.n
        if self.push:
            # Along n the hand no longer holds a height: it pushes; only damping stays.
            e[:3] -= (e[:3] @ n) * n
            self.integral[:3] -= (self.integral[:3] @ n) * n
        if math.sqrt(float(e[:3] @ e[:3])) > 0.4 * self.s.place_tol_m:
            # The eye corrects where the tip is (not how the gripper is turned), until
            # it is as close as the eye can tell: no hunting in the joints' stiction.
            self.integral[:3] += e[:3] * (dt / self.s.integral_s)
        if self._D_age <= 0:
            # The inertia changes slowly with the pose: a new damping every few ticks.
            mujoco.mj_fullM(m, d, self._M)
            self._D = _critical_damping(J, self._M[:NJ, :NJ], self.K)
            self._D_age = 8
        self._D_age -= 1
        wrench = self.K * (e + self.integral) + self._D @ de
        F, tau = wrench[:3], wrench[3:]
        if self.push:
            F = F - self.s.push_n * n
        f_norm, t_norm = math.sqrt(float(F @ F)), math.sqrt(float(tau @ tau))
        if f_norm > self.s.max_force_n:
            F = F * (self.s.max_force_n / f_norm)
        if t_norm > self.s.max_torque_nm:
            tau = tau * (self.s.max_torque_nm / t_norm)
        # xfrc_applied acts at the body's centre of mass: the force at the tip centre is
        # that force there and its moment about the centre of mass.
        a = x - d.xipos[self.body]
        d.xfrc_applied[self.body, :3] = F
        d.xfrc_applied[self.body, 3:] = tau + (
            a[1] * F[2] - a[2] * F[1],
            a[2] * F[0] - a[0] * F[2],
            a[0] * F[1] - a[1] * F[0],
        )


# --------------------------------------------------------------------------- teaching


def grip_rotation(scene: BoardScene, pitch_deg: float) -> Array:
    """The orientation the hand holds the gripper in, R_world_tool (3, 3): the ready
    pose's, turned ``pitch_deg`` about the board's u axis so the tip leans up the slope
    (the arm reaches farther up the board that way than with the tool vertical)."""
    _, R_ready = k1607.nominal(with_gripper=True).pose(k1607.spec().ready_q)
    u = scene.rotation[:, 0]
    return quat_to_matrix(quat_from_rotvec(math.radians(pitch_deg) * u)) @ R_ready


def check_marks(
    scene: BoardScene,
    marks: Sequence[Sequence[float]],
    R_grip: Array,
    approach_m: float = 0.04,
) -> Array:
    """The marks as an (N, 2) array, each checked: the tip of a gripper held at
    ``R_grip`` (R_world_tool) fits on the board there, its capsule keeps clear of every
    pin, and the arm reaches the touch and the point ``approach_m`` above it in that
    orientation (joint solution within the limits, :class:`ReachCheck`).

    Raises:
        InvalidTeachError: ``field`` names the mark (``marks[1]``) and why.
    """
    d = R_grip[:, 2]
    try:
        uv = np.array(marks, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidTeachError("marks", repr(marks), "three or more (u, v) pairs, m") from None
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) < 3 or not np.isfinite(uv).all():
        raise InvalidTeachError("marks", f"{marks!r}", "three or more finite (u, v) pairs, m")
    r = GRIPPER_TIP_RADIUS
    half = 0.5 * BOARD_SIZE
    pins, rp, hp = scene.pins.positions, scene.pins.radius, scene.pin_height
    d_b = scene.rotation.T @ d  # the tool axis in board axes
    if d_b[2] >= 0.0:
        raise InvalidTeachError("tool_pitch_deg", "the tip does not face the board", "less")
    # The capsule's axis from the tip's centre up to where the capsule clears the pins'
    # tops; wherever it is below that height it must keep r + rp + margin from a pin.
    t = np.linspace(0.0, hp / -d_b[2], 16)
    for i, (u, v) in enumerate(uv):
        if not (abs(u) <= half - r and r <= v <= BOARD_SIZE - r):
            raise InvalidTeachError(
                f"marks[{i}]",
                f"({u}, {v}) m: the tip would not fit on the board",
                f"|u| ≤ {half - r:.4f} m, {r} ≤ v ≤ {BOARD_SIZE - r:.4f} m",
            )
        axis_uv = np.array([u, v]) - np.outer(t, d_b[:2])
        for j, pin in enumerate(pins):
            gap = float(np.linalg.norm(axis_uv - pin, axis=1).min())
            need = r + rp + PIN_MARGIN
            if gap < need:
                raise InvalidTeachError(
                    f"marks[{i}]",
                    f"({u}, {v}) m: the gripper would come within {1e3 * gap:.0f} mm of "
                    f"pin {j} at ({pin[0]}, {pin[1]})",
                    f"marks whose gripper keeps {1e3 * need:.0f} mm from every pin's axis",
                )
    spec = k1607.spec()
    reach = ReachCheck(k1607.nominal(with_gripper=True), spec.limits.lower, spec.limits.upper)
    for i, (u, v) in enumerate(uv):
        for h in (0.0, approach_m):
            p = scene.to_world((u, v, r + h)) + r * d  # the tool point, tip centre + r d
            try:
                reach.pose(p, R_grip, spec.ready_q)
            except UnreachableGoalError as exc:
                raise InvalidTeachError(
                    f"marks[{i}]",
                    f"({u}, {v}) m: the arm cannot reach it {1e3 * h:.0f} mm above the "
                    f"board with the gripper leaned as held ({exc.problem})",
                    "marks within reach (nearer the bottom edge, or a larger tool_pitch_deg)",
                ) from None
    return uv


def _contact(
    plant: Plant, board_geom: int, gripper_geom: int, scene: BoardScene
) -> tuple[tuple[float, float], float]:
    """The gripper–board contact now: its board (u, v) and the normal force, N."""
    d = plant.data
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if {int(c.geom1), int(c.geom2)} == {board_geom, gripper_geom} and c.efc_address >= 0:
            mujoco.mj_contactForce(plant.model, d, i, f6)
            uvn = scene.to_board(c.pos)
            return (float(uvn[0]), float(uvn[1])), float(f6[0])
    return (math.nan, math.nan), 0.0


class TeachEpisode(Episode):
    """Float mode and the hand, one mark a step: lift, approach, hover, set down, record
    the joint feedback once the arm is still, lift off, let go in the air."""

    name = kind = "teach"

    def __init__(
        self,
        scene: BoardScene,
        marks: Sequence[Sequence[float]],
        seed: int,
        config: str,
        settings: HandSettings,
    ) -> None:
        self.scene, self.seed, self.config_name, self.s = scene, seed, config, settings
        self.R_grip = grip_rotation(scene, settings.tool_pitch_deg)
        self.uv = check_marks(scene, marks, self.R_grip, settings.approach_m)
        self.config = SystemConfig.load(config)
        self.world_model = self.config.servo.model()
        self.n = scene.rotation[:, 2]
        self.z_min = math.inf
        # While the hand is off, how far the tool falls below where it was let go.
        self.sag_ref, self.sag_max = math.nan, 0.0
        self.forces: list[float] = []  # the board's normal force on the tip, each tick of a push
        self.points: list[TaughtPoint] = []

    def setup(self) -> Setup:
        self.wall0 = time.perf_counter()
        return Setup(self.config, real_arm(self.seed), self.scene, log_plant=False)

    def info(self) -> dict[str, Any]:
        return {
            "marks_uv": [list(m) for m in self.uv],
            "seed": self.seed,
            "config": self.config_name,
        }

    def initialize(self, system: System) -> None:
        self.system = system
        plant: Plant = system.plant  # type: ignore[attr-defined]
        self.plant = plant
        self.hand = _Hand(plant, self.scene, self.s)
        self.board_geom = plant.model.geom(BOARD_BODY).id
        self.gripper_geom = plant.model.geom("gripper").id
        # Off the brakes on the ready hold, as every experiment starts; then float.
        _, hold = ready_hold()
        system.command(hold)
        system.run(self.s.ready_hold_s)
        system.command(ServoCommand.float_mode())
        self.hand.grab(system.now)

    def after_tick(self, t: float, plant: Plant) -> None:
        hand = self.hand
        z = float(plant.data.site_xpos[hand.site][2])
        self.z_min = min(self.z_min, z)
        if not hand.on and math.isfinite(self.sag_ref):
            self.sag_max = max(self.sag_max, self.sag_ref - z)
        if hand.push:
            self.forces.append(_contact(plant, self.board_geom, self.gripper_geom, self.scene)[1])
        hand(t, plant)

    def on_interrupt(self) -> None:
        # The operator lets go first; the servo's safe hold then holds the arm.
        self.hand.let_go()

    def _feedback(self) -> tuple[Array, Array, Array]:
        """The tool pose (p, R) from the joint_feedback buffer's q, and q. In float mode
        Forward Kinematics does not run (the law needs gravity only), so the
        cartesian_feedback buffer is stale: the seed's "joint ... position" is what
        there is to read, and the controller's own world model turns it into a pose."""
        rec = self.system.read("joint_feedback")
        if rec.empty:
            raise TeachError("no joint_feedback yet")
        q = np.array(rec["q"], dtype=np.float64)
        p, R = self.world_model.pose(q)
        return p, R, q

    def _wait(self, what: str, done: Callable[[], bool], still: bool) -> float:
        """Runs until ``done()`` (and, if ``still``, the tool has been still for
        ``still_s``); returns the time it took, s."""
        system, s, hand, n = self.system, self.s, self.hand, self.n
        t0 = system.now
        p_prev, _, _ = self._feedback()
        still_since: float | None = None
        speed = math.nan
        while system.now - t0 < s.timeout_s:
            system.run(s.check_s)
            p, _, _ = self._feedback()
            speed = float(np.linalg.norm(p - p_prev)) / s.check_s
            p_prev = p
            if not still:
                if done():
                    return system.now - t0
                continue
            if speed < s.still_speed_m_s and done():
                still_since = system.now if still_since is None else still_since
                if system.now - still_since >= s.still_s - 1e-9:
                    return system.now - t0
            else:
                still_since = None
        e = hand.tip_error()
        raise TeachError(
            f"{what}: not done within {s.timeout_s} s (the tip is "
            f"{1e3 * float(np.linalg.norm(e - (e @ n) * n)):.2f} mm across and "
            f"{1e3 * float(e @ n):.2f} mm along n from the hand's target, moving at "
            f"{1e3 * speed:.2f} mm/s)"
        )

    def step(self, system: System) -> None:
        """One mark: touched, recorded, and let go of in the air."""
        s, hand, n, scene, plant = self.s, self.hand, self.n, self.scene, self.plant
        r = GRIPPER_TIP_RADIUS

        def near() -> bool:
            return float(np.linalg.norm(hand.tip_error())) < s.pass_tol_m

        def over_mark() -> bool:
            e = hand.tip_error()
            return float(np.linalg.norm(e - (e @ n) * n)) < s.place_tol_m

        def resting() -> bool:
            # The hand feels the board: the tip within 0.1 mm of the surface (the contact
            # itself flickers on and off at micrometres, so its force is no test).
            c, _ = hand.tip
            return float(scene.to_board(c)[2]) - r < 1e-4

        i = len(self.points)
        u, v = self.uv[i]
        label = f"mark {i} ({u}, {v})"
        # The tip touches the mark when its centre is r above it along n.
        touch = scene.to_world((u, v, r))
        above, hover = touch + s.approach_m * n, touch + s.hover_m * n
        # Up along n to the approach height first (clear of the board's edge), then
        # across to over the mark, turning the gripper to the grip.
        here, _, _, _ = hand.target(system.now)
        h = float((here - touch) @ n)
        if h < s.approach_m - 1e-3:
            hand.move(system.now, here + (s.approach_m - h) * n)
            self._wait(f"{label}: lift", near, False)
        hand.move(system.now, above, self.R_grip)
        self._wait(f"{label}: approach", near, False)
        hand.move(system.now, hover)
        self._wait(f"{label}: hover", over_mark, True)
        t_push = system.now
        hand.push = True
        hand.p0 = hand.p1 = touch.copy()  # across, the hand keeps the tip on the mark
        self._wait(f"{label}: set down", lambda: resting() and over_mark(), True)
        # What the seed records: the common-memory buffer, once the arm is still.
        p_fb, R_fb, q_fb = self._feedback()
        t_rec = system.now
        contact_uv, _ = _contact(plant, self.board_geom, self.gripper_geom, scene)
        if math.isnan(contact_uv[0]):  # between two flickers: where the tip is
            c_b = scene.to_board(hand.tip[0])
            contact_uv = (float(c_b[0]), float(c_b[1]))
        # The mean over the still wait (the contact flickers).
        tick_s = self.config.servo.interface().tick_s
        window = self.forces[-max(1, round(s.still_s / tick_s)) :]
        force = float(np.mean(window))
        self.forces.clear()
        true_p = plant.tool_position
        # Off the board: the target starts where the tip is, so the push stops softly.
        hand.push = False  # (the integral stays: it holds what float mode does not)
        hand.p0 = hand.p1 = hand.tip[0]
        hand.move(system.now, above)
        self._wait(f"{label}: lift off", near, True)
        # Let go in the air: float mode alone must hold the arm.
        p_go = plant.tool_position
        self.sag_ref = float(p_go[2])
        hand.let_go()
        system.run(s.release_s)
        drift = 1e3 * float(np.linalg.norm(plant.tool_position - p_go))
        self.sag_ref = math.nan
        if drift > 1e3 * s.max_drift_m:
            raise TeachError(
                f"{label}: float mode did not hold the arm: it moved {drift:.1f} mm in "
                f"{s.release_s} s once let go (allowed: {1e3 * s.max_drift_m:.0f} mm)"
            )
        hand.grab(system.now, self.R_grip)
        self.points.append(
            TaughtPoint(
                (float(u), float(v)),
                q_fb,
                p_fb,
                R_fb,
                true_p,
                contact_uv,
                force,
                t_rec,
                t_rec - t_push,
                drift,
            )
        )
        if len(self.points) == len(self.uv):
            hand.let_go()

    def should_end(self, system: System) -> bool:
        return len(self.points) == len(self.uv)

    def progress(self) -> tuple[float, float]:
        return len(self.points), len(self.uv)

    def result(self, system: System) -> TeachResult:
        scene, points = self.scene, self.points
        P = np.array([pt.tool_p for pt in points])
        D = np.array([pt.tool_R[:, 2] for pt in points])
        source = (
            f"teach_board(seed={self.seed}, config={self.config_name!r}) on BoardScene("
            f"tilt_deg={scene.tilt_deg}, edge_centre={scene.edge_centre}, "
            f"yaw_deg={scene.yaw_deg})"
        )
        pose = BoardPose.from_points(P, self.uv, tool_axes=D, source=source)
        err = pose.errors(scene.origin, scene.rotation)
        return TeachResult(
            pose,
            scene.origin,
            scene.rotation,
            err["origin_error_mm"],
            err["angle_error_deg"],
            err["normal_error_deg"],
            tuple(points),
            self.z_min,
            1e3 * self.sag_max,
            system.now,
            time.perf_counter() - self.wall0,
            self.s,
        )


def teach_board(
    scene: BoardScene | None = None,
    marks: Sequence[Sequence[float]] = DEFAULT_MARKS,
    seed: int = 0,
    config: str = "seed",
    progress: Progress | None = None,
    settings: HandSettings | None = None,
    record: RunRecord | None = None,
) -> TeachResult:
    """Teaches the board pose by floating the arm and guiding it to marks on the board.

    Args:
        scene: the board (default: ``BoardScene()``).
        marks: where to touch, board (u, v) m, three or more, in the order the fit
            takes them; see :func:`check_marks` (on the board, clear of the pins, within
            reach).
        seed: the "real" arm's mass and CG errors (:func:`real_arm`); the run is
            deterministic for a seed.
        config: the Servo system config (preset or file).
        progress: called with (points done, points in all).
        settings: the hand (default: :class:`HandSettings`).
        record: record the run as a ``teach`` segment of it. Ctrl-C brings the arm to
            a safe hold (the hand lets go first).

    Returns:
        The fitted pose and its errors against the scene's truth.

    Raises:
        InvalidTeachError: a mark off the board, on a pin or out of reach.
        TeachError: a phase timed out (``settings.timeout_s``), or the arm moved more
            than ``settings.max_drift_m`` while the hand let go of it.
        BoardPoseError: the recorded points do not fit the marks.
    """
    episode = TeachEpisode(
        scene if scene is not None else BoardScene(),
        marks,
        seed,
        config,
        settings if settings is not None else HandSettings(),
    )
    return run_episode(episode, record, progress)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m jtservo.experiments.teach [--out PATH] [--seed N]``: teaches the
    default board and writes the pose file (default: the packaged one)."""
    ap = argparse.ArgumentParser(
        prog="python -m jtservo.experiments.teach",
        description="Teach the board pose (seed §4.2) on the default BoardScene.",
    )
    ap.add_argument("--out", type=Path, default=None, help="the pose file to write")
    ap.add_argument("--seed", type=int, default=0, help="the simulated arm's seed")
    ap.add_argument("--config", default="seed", help="Servo system config (preset or file)")
    args = ap.parse_args(argv)
    out = args.out if args.out is not None else BoardPose.default_path()
    res = teach_board(
        BoardScene(),
        seed=args.seed,
        config=args.config,
        progress=lambda k, total: print(f"point {k}/{total}", file=sys.stderr),
    )
    res.write(out)
    print(json.dumps({"out": str(out), **res.summary()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
