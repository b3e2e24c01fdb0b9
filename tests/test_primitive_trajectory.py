"""Straight-line trajectories of seed §4.1: goals, rates, one-axis rotation, seed equations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jtservo.primitive import (
    DOF_NAMES,
    CartesianTrajectory,
    InvalidMotionError,
    JointTrajectory,
    Profile,
    QuinticProfile,
    TrapezoidProfile,
)
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec

SETTINGS = settings(max_examples=40, deadline=None)
_coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


def _rodrigues(n: np.ndarray, angle: float) -> np.ndarray:
    """R(n, angle), written out independently of jtservo.spatial."""
    K = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


@st.composite
def rotvecs(draw: st.DrawFn, max_angle: float = math.pi - 1e-2) -> np.ndarray:
    v = np.array([draw(_coord) for _ in range(3)])
    n = float(np.linalg.norm(v))
    assume(n > 1e-2)
    return v / n * draw(st.floats(0.0, max_angle))


@st.composite
def rotations(draw: st.DrawFn) -> np.ndarray:
    return quat_to_matrix(quat_from_rotvec(draw(rotvecs(math.pi))))


@st.composite
def positions(draw: st.DrawFn) -> np.ndarray:
    return np.array([draw(st.floats(-2.0, 2.0)) for _ in range(3)])


@st.composite
def profiles(draw: st.DrawFn) -> Profile:
    T = draw(st.floats(0.2, 10.0))
    if draw(st.booleans()):
        return QuinticProfile(T)
    return TrapezoidProfile(T, draw(st.floats(0.02, 0.5)))


@st.composite
def motions(draw: st.DrawFn) -> tuple[CartesianTrajectory, np.ndarray]:
    """A trajectory and its relative rotation vector (angle < π, so the axis is unique)."""
    R0 = draw(rotations())
    r = draw(rotvecs())
    R1 = R0 @ quat_to_matrix(quat_from_rotvec(r))
    return CartesianTrajectory(draw(positions()), R0, draw(positions()), R1, draw(profiles())), r


def _skew_to_vec(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2.0


# -- goals ---------------------------------------------------------------------------------


@SETTINGS
@given(positions(), rotations(), positions(), rotations(), profiles())
def test_starts_and_reaches_the_goal_at_rest(
    p0: np.ndarray, R0: np.ndarray, p1: np.ndarray, R1: np.ndarray, prof: Profile
) -> None:
    traj = CartesianTrajectory(p0, R0, p1, R1, prof)
    start, end = traj.at(0.0), traj.at(traj.duration_s)
    np.testing.assert_allclose(start.p_world, p0, atol=1e-12)
    np.testing.assert_allclose(start.R_world, R0, atol=1e-9)
    np.testing.assert_allclose(end.p_world, p1, atol=1e-12)
    np.testing.assert_allclose(end.R_world, R1, atol=1e-9)
    for x in (start, end, traj.at(traj.duration_s + 1.0)):
        np.testing.assert_allclose(x.twist, np.zeros(6), atol=1e-12)
    assert 0.0 <= traj.angle_rad <= math.pi + 1e-12


@SETTINGS
@given(motions(), st.floats(0.0, 1.0))
def test_quaternions_stay_unit_and_the_axis_is_fixed(
    m: tuple[CartesianTrajectory, np.ndarray], u: float
) -> None:
    traj, r = m
    x = traj.at(u * traj.duration_s)
    assert np.linalg.norm(x.quaternion) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(x.R_world @ x.R_world.T, np.eye(3), atol=1e-12)
    # R0ᵀR(t) = R(n, φ s(t)): one fixed axis n, angle growing with s.
    s = traj.profile(u * traj.duration_s)[0]
    rel = quat_to_rotvec(quat_from_matrix(traj.R0.T @ x.R_world))
    np.testing.assert_allclose(rel, r * s, atol=1e-8)
    assert traj.angle_rad == pytest.approx(float(np.linalg.norm(r)), abs=1e-9)
    if np.linalg.norm(r) > 1e-6:
        np.testing.assert_allclose(traj.axis_start, r / np.linalg.norm(r), atol=1e-8)


@SETTINGS
@given(motions(), st.floats(0.02, 0.98))
def test_velocities_are_the_derivatives_of_the_pose(
    m: tuple[CartesianTrajectory, np.ndarray], u: float
) -> None:
    traj, _ = m
    t, h = u * traj.duration_s, 1e-6
    x, xm, xp = traj.at(t), traj.at(t - h), traj.at(t + h)
    # A central difference straddling a profile's corner is off by about |Δa| h / 4.
    np.testing.assert_allclose(x.v_world, (xp.p_world - xm.p_world) / (2 * h), rtol=1e-5, atol=1e-5)
    # Ṙ Rᵀ = [ω]×, in world axes
    Rdot = (xp.R_world - xm.R_world) / (2 * h)
    np.testing.assert_allclose(x.w_world, _skew_to_vec(Rdot @ x.R_world.T), atol=1e-5)
    np.testing.assert_allclose(x.twist, np.concatenate((x.v_world, x.w_world)))


def test_straight_line_position() -> None:
    p0, p1 = np.array([0.1, -0.2, 0.5]), np.array([0.4, 0.2, 0.3])
    traj = CartesianTrajectory(p0, np.eye(3), p1, np.eye(3), TrapezoidProfile(2.0))
    for t in np.linspace(0.0, 2.0, 11):
        s = traj.profile(t)[0]
        np.testing.assert_allclose(traj.at(t).p_world, p0 + (p1 - p0) * s, atol=1e-15)
        np.testing.assert_allclose(traj.at(t).w_world, np.zeros(3))
    assert traj.angle_rad == 0.0


# -- the seed's quintic equations ----------------------------------------------------------


@pytest.mark.parametrize("t", [0.0, 0.3, 0.9, 1.5, 2.2, 3.0])
def test_quintic_is_the_seeds_literal_formula(t: float) -> None:
    T = 3.0
    p0, p1 = np.array([0.5, 0.1, 0.6]), np.array([0.3, -0.4, 0.2])
    n = np.array([1.0, 2.0, -2.0]) / 3.0
    phi = 1.9
    R0 = _rodrigues(np.array([0.0, 0.6, 0.8]), 0.7)
    R1 = R0 @ _rodrigues(n, phi)
    traj = CartesianTrajectory(p0, R0, p1, R1, QuinticProfile(T))
    h = (T - t) / T
    poly = 10 * h**3 - 15 * h**4 + 6 * h**5
    x = traj.at(t)
    np.testing.assert_allclose(x.p_world, p1 - (p1 - p0) * poly, atol=1e-14)
    np.testing.assert_allclose(x.R_world, R1 @ _rodrigues(n, -phi * poly), atol=1e-12)


# -- per-DOF planning ----------------------------------------------------------------------


def test_dof_plan_of_a_known_trapezoid() -> None:
    # 0.237 m down in 4 s at 5 %: v = 0.237 / (4 × 0.95), a = v / (0.05 × 4).
    p0 = np.array([0.5, 0.0, 0.4])
    p1 = p0 + [0.0, 0.0, -0.237]
    R1 = _rodrigues(np.array([0.0, 0.0, 1.0]), 0.5)
    plan = CartesianTrajectory(p0, np.eye(3), p1, R1, TrapezoidProfile(4.0, 0.05)).dof_plan()
    assert DOF_NAMES == ("x", "y", "z", "angle")
    assert plan.velocity[2] == pytest.approx(-0.0624, abs=5e-5)
    assert plan.velocity[2] == pytest.approx(-0.237 / 3.8, rel=1e-12)
    assert plan.accel[2] == pytest.approx(0.312, abs=5e-4)
    assert plan.accel[2] == pytest.approx(0.237 / 3.8 / 0.2, rel=1e-12)
    np.testing.assert_array_equal(plan.velocity[:2], [0.0, 0.0])
    assert plan.velocity[3] == pytest.approx(0.5 / 3.8)
    assert plan.accel[3] == pytest.approx(0.5 / 3.8 / 0.2)
    assert plan.accel_time_s == pytest.approx(0.2)
    assert plan.duration_s == 4.0


def test_dof_plan_matches_the_sampled_trapezoid() -> None:
    R1 = _rodrigues(np.array([1.0, 0.0, 0.0]), 1.0)
    p1 = np.array([0.3, -0.1, 0.2])
    traj = CartesianTrajectory(np.zeros(3), np.eye(3), p1, R1, TrapezoidProfile(2.0, 0.1))
    plan = traj.dof_plan()
    mid = traj.at(1.0)
    np.testing.assert_allclose(plan.velocity[:3], mid.v_world, rtol=1e-12)
    assert plan.velocity[3] == pytest.approx(float(np.linalg.norm(mid.w_world)))
    # Acceleration phase: v grows by accel × t.
    np.testing.assert_allclose(np.abs(traj.at(0.1).v_world), plan.accel[:3] * 0.1, rtol=1e-12)


def test_dof_plan_of_a_quintic_gives_peaks() -> None:
    T = 2.0
    p1 = np.array([1.0, 0.0, 0.0])
    traj = CartesianTrajectory(np.zeros(3), np.eye(3), p1, np.eye(3), QuinticProfile(T))
    plan = traj.dof_plan()
    assert plan.accel_time_s is None
    assert plan.velocity[0] == pytest.approx(15 / 8 / T)
    assert plan.accel[0] == pytest.approx(10 * math.sqrt(3) / 3 / T**2)
    assert plan.velocity[0] == pytest.approx(traj.at(T / 2).v_world[0])


# -- joint trajectories --------------------------------------------------------------------


@pytest.mark.parametrize("prof", [QuinticProfile(1.5), TrapezoidProfile(1.5, 0.2)])
def test_joint_trajectory(prof: Profile) -> None:
    q0 = np.linspace(-1.0, 1.0, 7)
    q1 = np.array([0.3, -0.2, 0.1, 1.2, -0.5, 0.4, 0.0])
    traj = JointTrajectory(q0, q1, prof)
    assert traj.duration_s == 1.5
    q, qd = traj.at(0.0)
    np.testing.assert_allclose(q, q0)
    np.testing.assert_allclose(qd, 0.0, atol=1e-15)
    q, qd = traj.at(2.0)
    np.testing.assert_allclose(q, q1, atol=1e-15)
    np.testing.assert_allclose(qd, 0.0, atol=1e-15)
    h, t = 1e-6, 0.6
    np.testing.assert_allclose(
        traj.at(t)[1], (traj.at(t + h)[0] - traj.at(t - h)[0]) / (2 * h), atol=1e-6
    )


# -- validation ----------------------------------------------------------------------------


I3 = np.eye(3)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"p0": [0.0, 0.0]}, "p0"),
        ({"p1": [0.0, math.nan, 0.0]}, "p1"),
        ({"R0": np.diag([1.0, 1.0, -1.0])}, "R0"),  # reflection
        ({"R1": 1.01 * I3}, "R1"),  # not orthonormal
        ({"R1": np.eye(4)}, "R1"),
        ({"R0": [[1, 0, 0], [0, 1, 0], [0, 0, math.inf]]}, "R0"),
        ({"profile": 2.0}, "profile"),
    ],
)
def test_bad_cartesian_inputs_refused(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"p0": np.zeros(3), "R0": I3, "p1": np.ones(3), "R1": I3}
    args["profile"] = QuinticProfile(1.0)
    args.update(kwargs)
    with pytest.raises(InvalidMotionError) as info:
        CartesianTrajectory(**args)  # type: ignore[arg-type]
    assert info.value.field == field


@pytest.mark.parametrize(
    "q0,q1,prof,field",
    [
        (np.zeros(6), np.zeros(7), QuinticProfile(1.0), "q0"),
        (np.zeros(7), np.full(7, math.nan), QuinticProfile(1.0), "q1"),
        (np.zeros(7), np.zeros(7), "quintic", "profile"),
    ],
)
def test_bad_joint_inputs_refused(q0: object, q1: object, prof: object, field: str) -> None:
    with pytest.raises(InvalidMotionError) as info:
        JointTrajectory(q0, q1, prof)  # type: ignore[arg-type]
    assert info.value.field == field


def test_inputs_are_copied_and_read_only() -> None:
    p0 = np.zeros(3)
    traj = CartesianTrajectory(p0, I3, np.ones(3), I3, QuinticProfile(1.0))
    p0[0] = 5.0
    assert traj.p0[0] == 0.0
    with pytest.raises(ValueError):
        traj.p0[0] = 1.0
