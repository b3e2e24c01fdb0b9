"""The workspace and joint-solution checks made before a motion starts
(jtservo.primitive.reach)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jtservo.exceptions import InvalidInputError
from jtservo.primitive.exceptions import UnreachableGoalError
from jtservo.primitive.reach import ReachCheck, Workspace, solve
from jtservo.robot import k1607
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec

SPEC = k1607.spec()
MODEL = k1607.nominal(True)
LIM = SPEC.limits
REACH = ReachCheck(MODEL, LIM.lower, LIM.upper)
READY_P, READY_R = MODEL.pose(SPEC.ready_q)
INSIDE = np.deg2rad(10.0)  # configurations drawn this far inside the checked limits
SEARCH = settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.filter_too_much]
)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.linalg.norm(quat_to_rotvec(quat_from_matrix(Ra.T @ Rb))))


def _assert_reproduces(q: np.ndarray, p: np.ndarray, R: np.ndarray) -> None:
    p_q, R_q = MODEL.pose(q)
    assert np.linalg.norm(p_q - p) < 1e-4
    assert _angle(R_q, R) < 1e-3
    assert (q >= REACH.lower).all() and (q <= REACH.upper).all()


def _unit(draw: st.DrawFn, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([draw(st.floats(float(a), float(b))) for a, b in zip(lo, hi, strict=True)])


@st.composite
def configurations(draw: st.DrawFn) -> np.ndarray:
    """A joint configuration within the limits, clear of them and of singularities."""
    q = _unit(draw, REACH.lower + INSIDE, REACH.upper - INSIDE)
    sigma_min = np.linalg.svd(MODEL.cartesian(q)[2], compute_uv=False).min()
    assume(sigma_min > 0.05)
    return q


# -- solve ----------------------------------------------------------------------------------


@SEARCH
@given(q=configurations(), data=st.data())
def test_solve_converges_from_a_nearby_start(q: np.ndarray, data: st.DataObject) -> None:
    p, R = MODEL.pose(q)
    q_start = q + _unit(data.draw, -0.1 * np.ones(7), 0.1 * np.ones(7))
    q_sol, e = solve(MODEL, p, R, q_start, REACH.lower, REACH.upper)
    assert np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3
    _assert_reproduces(q_sol, p, R)


@SEARCH
@given(dq_deg=st.lists(st.floats(-20.0, 20.0), min_size=7, max_size=7))
def test_solve_converges_from_the_ready_pose(dq_deg: list[float]) -> None:
    q = np.clip(SPEC.ready_q + np.deg2rad(dq_deg), REACH.lower, REACH.upper)
    p, R = MODEL.pose(q)
    q_sol, e = solve(MODEL, p, R, SPEC.ready_q, REACH.lower, REACH.upper)
    assert np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < 1e-3
    _assert_reproduces(q_sol, p, R)


def test_solve_keeps_within_the_limits_it_is_given() -> None:
    # A start beyond the limits is clipped, and a goal that needs joint 1 past its limit
    # is left short of it rather than reached by breaking the limit.
    start = SPEC.ready_q.copy()
    start[0] = np.deg2rad(200.0)
    q_sol, _ = solve(MODEL, READY_P, READY_R, start, REACH.lower, REACH.upper)
    assert (q_sol >= REACH.lower).all() and (q_sol <= REACH.upper).all()
    tight_upper = REACH.upper.copy()
    tight_upper[0] = -0.2  # joint 1 may not reach 0, where the ready pose has it
    q_sol, _ = solve(MODEL, READY_P, READY_R, SPEC.ready_q, REACH.lower, tight_upper)
    assert q_sol[0] <= -0.2
    assert (q_sol <= tight_upper).all() and (q_sol >= REACH.lower).all()


# -- region ---------------------------------------------------------------------------------


def test_region_accepts_the_ready_point_and_its_edges() -> None:
    ws = REACH.ws
    REACH.region(READY_P)
    REACH.region(np.array([0.6, 0.0, ws.floor_z]))  # on the floor limit
    REACH.region(np.array([ws.min_radius, 0.0, 0.5]))  # on the column's edge
    d = REACH.max_reach - ws.reach_margin - 1e-6
    REACH.region(REACH.shoulder + d * np.array([0.6, 0.0, 0.8]))  # just inside the reach


@pytest.mark.parametrize(
    "p,problem",
    [
        ([0.722, 0.0, 0.049], "below the floor"),
        ([0.722, 0.0, -0.3], "below the floor"),
        ([0.1, 0.1, 0.5], "from the base axis"),
        ([0.0, 0.0, 1.0], "from the base axis"),
        ([2.0, 0.0, 0.5], "from the shoulder"),
        ([1.0, 1.0, 1.0], "from the shoulder"),
    ],
)
def test_region_rejects(p: list[float], problem: str) -> None:
    with pytest.raises(UnreachableGoalError) as info:
        REACH.region(np.array(p))
    assert info.value.field == "position"
    assert problem in info.value.problem
    assert isinstance(info.value, InvalidInputError)


def test_region_follows_the_workspace() -> None:
    strict = ReachCheck(MODEL, LIM.lower, LIM.upper, Workspace(floor_z=0.6))
    with pytest.raises(UnreachableGoalError, match="below the floor"):
        strict.region(READY_P)  # 0.515 m up
    roomy = ReachCheck(MODEL, LIM.lower, LIM.upper, Workspace(min_radius=0.0))
    roomy.region(np.array([0.05, 0.0, 0.8]))
    assert roomy.lower == pytest.approx(LIM.lower + Workspace().limit_margin_rad)


# -- pose -----------------------------------------------------------------------------------

Q_FAR = np.deg2rad([0.0, -60.0, 0.0, -20.0, 0.0, -10.0, 0.0])  # the tool 1.55 m out
FLIP = np.diag([-1.0, 1.0, -1.0])  # half a turn about the tool's y axis


def test_pose_returns_a_joint_solution() -> None:
    p, R = MODEL.pose(Q_FAR)
    q = REACH.pose(p, R, SPEC.ready_q)
    _assert_reproduces(q, p, R)
    goal = READY_P + [0.1, -0.1, 0.1]
    R_goal = quat_to_matrix(quat_from_rotvec([0.0, 0.0, 0.3])) @ READY_R
    _assert_reproduces(REACH.pose(goal, R_goal, SPEC.ready_q), goal, R_goal)


def _closest(message: str) -> tuple[float, float]:
    m = re.search(r"closest: (\d+\.\d) mm, (\d+\.\d)°", message)
    assert m, message
    return float(m[1]), float(m[2])


@pytest.mark.parametrize(
    "what,goal",
    [
        # The position is reached facing out; facing back toward the base it is not.
        ("orientation", lambda: (MODEL.pose(Q_FAR)[0], MODEL.pose(Q_FAR)[1] @ FLIP, Q_FAR)),
        # Inside the reach sphere, but too far out to reach with the tool pointing down.
        ("position", lambda: (np.array([1.5, 0.0, 0.3]), READY_R, SPEC.ready_q)),
    ],
)
def test_pose_rejects_with_the_closest_error(what: str, goal: object) -> None:
    p, R, q_start = goal()  # type: ignore[operator]
    REACH.region(p)  # it is not the region that refuses it
    with pytest.raises(UnreachableGoalError) as info:
        REACH.pose(p, R, q_start)
    assert info.value.field == "goal"
    assert "no joint solution within the limits" in info.value.problem
    mm, deg = _closest(str(info.value))
    _, e = solve(MODEL, p, R, q_start, REACH.lower, REACH.upper)
    assert mm == pytest.approx(1e3 * np.linalg.norm(e[:3]), abs=0.051)
    assert deg == pytest.approx(np.rad2deg(np.linalg.norm(e[3:])), abs=0.051)
    assert mm > 1e3 * REACH.ws.tolerance_m or deg > np.rad2deg(REACH.ws.tolerance_rad)


def test_pose_checks_the_region_first() -> None:
    with pytest.raises(UnreachableGoalError) as info:
        REACH.pose(np.array([0.722, 0.0, 0.0]), READY_R, SPEC.ready_q)
    assert info.value.field == "position"


# -- joints ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "joint,deg",
    [(0, 175.0), (3, -125.0), (5, 119.0), (6, -169.0)],  # 119°, 169°: within the margin
)
def test_joints_rejects_a_goal_beyond_a_limit_naming_the_joint(joint: int, deg: float) -> None:
    q = SPEC.ready_q.copy()
    q[joint] = np.deg2rad(deg)
    with pytest.raises(UnreachableGoalError) as info:
        REACH.joints(q)
    assert info.value.field == f"q_goal[{joint}]"
    assert f"{deg:.1f}°" in info.value.problem
    lo, hi = np.rad2deg(REACH.lower[joint]), np.rad2deg(REACH.upper[joint])
    assert f"{lo:.1f}° to {hi:.1f}°" in info.value.allowed


def test_joints_names_the_first_joint_at_fault() -> None:
    q = SPEC.ready_q.copy()
    q[[2, 5]] = np.deg2rad([171.0, -130.0])
    with pytest.raises(UnreachableGoalError) as info:
        REACH.joints(q)
    assert info.value.field == "q_goal[2]"


def test_joints_accepts_goals_within_the_limits_and_checks_the_region() -> None:
    q = SPEC.ready_q.copy()
    q[0] = np.deg2rad(167.0)
    np.testing.assert_array_equal(REACH.joints(q), q)
    q[1] = np.deg2rad(-90.0)  # the tool under the base plate
    with pytest.raises(UnreachableGoalError) as info:
        REACH.joints(q)
    # the joints' fault (they were given), said with where they put the tool
    assert info.value.field == "q_goal" and "puts the tool" in info.value.problem
    assert "below the floor" in info.value.problem


# -- path -----------------------------------------------------------------------------------


def test_path_accepts_a_straight_line_between_reachable_poses() -> None:
    p1 = READY_P + [0.15, 0.1, -0.2]
    R1 = quat_to_matrix(quat_from_rotvec(np.deg2rad(20.0) * np.array([1.0, 0.0, 0.0]))) @ READY_R
    q = REACH.path(READY_P, READY_R, p1, R1, SPEC.ready_q)
    _assert_reproduces(q, p1, R1)
    # ...and back, from where it left off.
    _assert_reproduces(REACH.path(p1, R1, READY_P, READY_R, q), READY_P, READY_R)
    # Not moving at all is a path too.
    _assert_reproduces(
        REACH.path(READY_P, READY_R, READY_P, READY_R, SPEC.ready_q), READY_P, READY_R
    )


def test_path_rejects_a_line_through_the_base_column() -> None:
    turn = quat_to_matrix(quat_from_rotvec(np.deg2rad(150.0) * np.array([0.0, 0.0, 1.0])))
    p1, R1 = turn @ READY_P, turn @ READY_R
    q_turned = SPEC.ready_q.copy()
    q_turned[0] = np.deg2rad(150.0)
    _assert_reproduces(REACH.pose(p1, R1, q_turned), p1, R1)  # the goal is reachable
    with pytest.raises(UnreachableGoalError, match="from the base axis"):
        REACH.path(READY_P, READY_R, p1, R1, SPEC.ready_q)


def test_path_rejects_a_line_that_runs_into_a_joint_limit() -> None:
    # 0.38 m straight out from the ready pose, pointing down: the wrist (joint 6) reaches
    # its limit on the way. The goal has a solution, but in another configuration
    # (joint 1 turned ~137°) that the straight line cannot get to.
    p1 = np.array([1.1, 0.0, 0.5])
    q_other = np.deg2rad([136.8, 31.5, 85.7, 59.4, -35.8, 111.5, -154.1])
    _assert_reproduces(REACH.pose(p1, READY_R, q_other), p1, READY_R)
    with pytest.raises(UnreachableGoalError, match="no joint solution"):
        REACH.path(READY_P, READY_R, p1, READY_R, SPEC.ready_q)
