"""Straight-line Cartesian and joint trajectories of the seed's §4.1, on a time profile.

Position moves along the line x(t) = x0 + (x1 − x0)s(t); orientation turns about the one
axis n (fixed in the start tool frame) that takes R0 into R1. With the quintic profile
these are the seed's §4.1 equations for x(t) and R(t); with the trapezoid they are its
trapezoidal-velocity motions. Quaternions are (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import finite_array, rotation_matrix
from jtservo.exceptions import InvalidInputError
from jtservo.primitive.exceptions import InvalidMotionError
from jtservo.primitive.profile import Profile, TrapezoidProfile
from jtservo.spatial import (
    quat_conj,
    quat_from_matrix,
    quat_from_rotvec,
    quat_mul,
    quat_to_matrix,
    quat_to_rotvec,
)

Array = NDArray[np.float64]

#: The Cartesian degrees of freedom of a :class:`DofPlan`, in order.
DOF_NAMES = ("x", "y", "z", "angle")


def _vector(name: str, value: ArrayLike, n: int) -> Array:
    try:
        v = finite_array(name, value, (n,))
    except InvalidInputError as exc:
        raise InvalidMotionError(name, exc.problem, exc.allowed) from None
    v = v.copy()
    v.flags.writeable = False
    return v


def _rotation(name: str, value: ArrayLike) -> tuple[Array, Array]:
    """(R, q): ``value`` checked as a rotation and re-orthonormalised, with its quaternion."""
    R = rotation_matrix(name, value, error=InvalidMotionError)
    q = quat_from_matrix(R)
    R = quat_to_matrix(q)
    R.flags.writeable = False
    q.flags.writeable = False
    return R, q


def _profile(value: object) -> Profile:
    if not isinstance(value, Profile):
        raise InvalidMotionError(
            "profile", f"{type(value).__name__}", "TrapezoidProfile or QuinticProfile"
        )
    return value


@dataclass(frozen=True, eq=False)
class CartesianSample:
    """The desired tool state at one time, as the Execution process sends it to Servo.

    Attributes:
        p_world: (3,) tool position in world, m.
        R_world: (3, 3) tool orientation R_world_tool.
        v_world: (3,) tool linear velocity in world axes, m/s.
        w_world: (3,) tool angular velocity in world axes, rad/s.
    """

    p_world: Array
    R_world: Array
    v_world: Array
    w_world: Array

    @property
    def twist(self) -> Array:
        """(6,) desired twist [v; ω] in world axes, m/s and rad/s."""
        return np.concatenate((self.v_world, self.w_world))

    @property
    def quaternion(self) -> Array:
        """(4,) orientation (w, x, y, z), w >= 0."""
        return quat_from_matrix(self.R_world)


@dataclass(frozen=True, eq=False)
class DofPlan:
    """Per-DOF planned rates, as the seed's Planning process derives them (§4.1).

    Degrees of freedom are x, y, z (world axes, m) and the rotation angle about the
    trajectory's axis (rad), in :data:`DOF_NAMES` order.

    Attributes:
        velocity: (4,) constant-phase velocity (trapezoid) or peak velocity (quintic),
            signed along each DOF: m/s, m/s, m/s, rad/s.
        accel: (4,) acceleration magnitude (trapezoid) or peak |acceleration| (quintic):
            m/s², m/s², m/s², rad/s².
        accel_time_s: time spent accelerating (trapezoid), s; None for the quintic.
        duration_s: motion time, s.
    """

    velocity: Array
    accel: Array
    accel_time_s: float | None
    duration_s: float


@dataclass(frozen=True, eq=False)
class CartesianTrajectory:
    """A straight-line tool motion from (p0, R0) to (p1, R1), timed by ``profile``.

    Position: x(t) = x0 + (x1 − x0)s(t). Orientation: R1 = R0·R(n, φ) with n the unit axis
    in the start tool frame and φ in [0, π] the angle; R(t) = R0·R(n, φ s(t)).

    Attributes:
        p0: (3,) start position in world, m.
        R0: (3, 3) start orientation R_world_tool (re-orthonormalised).
        p1: (3,) goal position in world, m.
        R1: (3, 3) goal orientation R_world_tool (re-orthonormalised).
        profile: the time scaling s(t).
        axis_start: (3,) unit rotation axis n in the start tool frame (x axis when φ = 0).
        angle_rad: rotation angle φ, rad, in [0, π].

    Raises:
        InvalidMotionError: a position is not (3,) finite, an orientation is not a
            rotation, or the profile is not a profile.
    """

    p0: Array
    R0: Array
    p1: Array
    R1: Array
    profile: Profile
    axis_start: Array = field(init=False, repr=False)
    angle_rad: float = field(init=False)
    _q0: Array = field(init=False, repr=False)
    _delta_p: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p0, p1 = _vector("p0", self.p0, 3), _vector("p1", self.p1, 3)
        R0, q0 = _rotation("R0", self.R0)
        R1, q1 = _rotation("R1", self.R1)
        profile = _profile(self.profile)
        # R0ᵀR1 = R(n, φ): the rotation vector of q0* ⊗ q1 is n φ, φ in [0, π].
        rotvec = quat_to_rotvec(quat_mul(quat_conj(q0), q1))
        angle = float(np.linalg.norm(rotvec))
        axis = rotvec / angle if angle > 1e-12 else np.array([1.0, 0.0, 0.0])
        if angle <= 1e-12:
            angle = 0.0
        axis.flags.writeable = False
        delta = p1 - p0
        delta.flags.writeable = False
        for name, value in (
            ("p0", p0),
            ("p1", p1),
            ("R0", R0),
            ("R1", R1),
            ("profile", profile),
            ("axis_start", axis),
            ("angle_rad", angle),
            ("_q0", q0),
            ("_delta_p", delta),
        ):
            object.__setattr__(self, name, value)

    @property
    def duration_s(self) -> float:
        """Motion time T, s."""
        return self.profile.duration_s

    def at(self, t: float) -> CartesianSample:
        """The desired tool state at time t, s, since the start (clamped to [0, T]).

        For the quintic profile, with p(h) = 10h³ − 15h⁴ + 6h⁵ and s = 1 − p(h),
        R0·R(n, φ s) = R0·R(n, φ)·R(n, −φ p(h)) = R1·R(n, −φ p(h)), because rotations
        about one axis add their angles: this is the seed's §4.1 R(t), and
        x0 + (x1 − x0)(1 − p(h)) = x1 − (x1 − x0)p(h) is its x(t).
        """
        s, sd, _ = self.profile(t)
        p = self.p0 + self._delta_p * s
        q_start_now = quat_from_rotvec(self.axis_start * (self.angle_rad * s))  # R(n, φ s)
        R = quat_to_matrix(quat_mul(self._q0, q_start_now))
        # ω_world = R(t)·n·φ·ṡ; n is fixed by R(n, ·), so this is also R0·n·φ·ṡ.
        w = R @ self.axis_start * (self.angle_rad * sd)
        return CartesianSample(p, R, self._delta_p * sd, w)

    def dof_plan(self) -> DofPlan:
        """Per-DOF velocity and acceleration of this motion (seed §4.1).

        "The Primitive Planning process determines the acceleration/deceleration and
        constant velocity for each Cartesian degree-of-freedom": for the trapezoid these
        are the constant-phase velocity and the acceleration magnitude; for the quintic,
        the peak velocity and peak |acceleration|.
        """
        delta = np.append(self._delta_p, self.angle_rad)
        prof = self.profile
        ta = prof.accel_time_s if isinstance(prof, TrapezoidProfile) else None
        velocity = delta * prof.peak_rate
        accel = np.abs(delta) * prof.peak_accel
        velocity.flags.writeable = False
        accel.flags.writeable = False
        return DofPlan(velocity, accel, ta, prof.duration_s)


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A joint-space motion q(t) = q0 + (q1 − q0)s(t), e.g. the quintic used after a catch.

    Attributes:
        q0: (7,) start joint angles, rad.
        q1: (7,) goal joint angles, rad.
        profile: the time scaling s(t).

    Raises:
        InvalidMotionError: a joint vector is not (7,) finite, or the profile is not one.
    """

    q0: Array
    q1: Array
    profile: Profile
    _delta_q: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q0, q1 = _vector("q0", self.q0, 7), _vector("q1", self.q1, 7)
        delta = q1 - q0
        delta.flags.writeable = False
        object.__setattr__(self, "q0", q0)
        object.__setattr__(self, "q1", q1)
        object.__setattr__(self, "profile", _profile(self.profile))
        object.__setattr__(self, "_delta_q", delta)

    @property
    def duration_s(self) -> float:
        """Motion time T, s."""
        return self.profile.duration_s

    def at(self, t: float) -> tuple[Array, Array]:
        """(q (7,) rad, q̇ (7,) rad/s) at time t, s, since the start (clamped to [0, T])."""
        s, sd, _ = self.profile(t)
        return self.q0 + self._delta_q * s, self._delta_q * sd
