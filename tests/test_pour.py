"""The after-catch pour's plan (jtservo.primitive.pour): the geometry of every waypoint,
checked by the arm's forward kinematics; the closed loop is test_cli_catch's --dump."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from jtservo.experiments.catch import CatchSettings, check_settings, pour_plan, start_pose
from jtservo.primitive.exceptions import InvalidMotionError, UnreachableGoalError
from jtservo.primitive.pour import ChuteGeometry, PourSettings, plan_pour
from jtservo.primitive.processes import reach_check
from jtservo.robot import k1607
from jtservo.workcell import workcell

CELL = workcell()
RADIUS = 0.5 * CELL.cup.inner_diameter_m + CELL.cup.wall_m


@pytest.fixture(scope="module")
def taught():
    _, plan, pose = check_settings(CatchSettings())
    chute = ChuteGeometry.on_board(
        CELL.chute.inlet_m,
        CELL.chute.outlet_m,
        CELL.chute.width_m,
        CELL.chute.wall_height_m,
        CELL.chute.wall_m,
        pose.origin,
        pose.R_world_board,
    )
    reach = reach_check(k1607.nominal(with_gripper=True))
    _, _, q_start = start_pose(plan, pose)
    return plan, pose, chute, reach, q_start


def _cup(reach, plan, q):
    """The mouth's centre and the cup's axis (bottom → mouth), world."""
    p, R = reach.model.pose(q)
    return p + R @ np.asarray(plan.mouth_in_tool), -R[:, 2]


def _cup_outline(mouth, axis, n: int = 24):
    """Points round the cup's rim and base, on its outer wall, world (2n, 3)."""
    a = axis / np.linalg.norm(axis)
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = RADIUS * (np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2))
    base = mouth - (CELL.cup.depth_m + CELL.cup.wall_m) * a
    return np.vstack((mouth + ring, base + ring))


def _tilt_deg(axis) -> float:
    return math.degrees(math.acos(float(np.clip(axis[2], -1.0, 1.0))))


def test_the_pour_turns_about_the_lip_over_the_outer_wall(taught) -> None:
    plan, pose, chute, reach, q_start = taught
    s = PourSettings()
    pour = pour_plan(plan, pose)
    along, across, up = chute.frame()
    # The lip: above the outer wall's outer edge, lip_above_m over its top.
    rel = pour.lip_w - chute.inlet_w
    lateral = float(rel @ across)
    assert abs(abs(lateral) - (0.5 * chute.width_m + chute.wall_m)) < 1e-9
    assert lateral * float((chute.inlet_w - _cup(reach, plan, q_start)[0]) @ across) > 0
    # lip_above_m straight up from the wall's top, which is along_m down the chute.
    top = rel - np.array([0.0, 0.0, s.lip_above_m])
    assert float(top @ along) == pytest.approx(s.along_m, abs=1e-9)
    assert float(top @ up) == pytest.approx(chute.wall_height_m, abs=1e-9)
    # Every turn keeps the lip where it is (the solver's tolerance: 1 mm): the cup
    # turns about it, so the mouth's distance to it is the cup's radius throughout.
    for q in (pour.carry[-1], *pour.tip):
        mouth, _ = _cup(reach, plan, q)
        assert float(np.linalg.norm(mouth - pour.lip_w)) == pytest.approx(RADIUS, abs=2e-3)
    _, axis = _cup(reach, plan, pour.tip[-1])
    assert _tilt_deg(axis) == pytest.approx(s.tip_deg, abs=1.0)
    # Tipped, the mouth faces the channel: the axis points across toward it, and down.
    assert float(axis @ across) * lateral < 0 and axis[2] < 0


def test_the_carry_keeps_the_ball_in_and_the_cup_off_the_channel(taught) -> None:
    plan, pose, chute, reach, q_start = taught
    s = PourSettings()
    pour = pour_plan(plan, pose)
    along, across, up = chute.frame()
    for q in pour.carry:
        assert np.all(q >= reach.lower - 1e-9) and np.all(q <= reach.upper + 1e-9)
        mouth, axis = _cup(reach, plan, q)
        assert _tilt_deg(axis) <= s.pre_tilt_deg + 1.0
        # No point of the cup's rim or base inside the chute's walls.
        for p in _cup_outline(mouth, axis):
            rel = p - chute.inlet_w
            beside = abs(float(rel @ across)) >= 0.5 * chute.width_m + chute.wall_m
            above = float(rel @ up) >= chute.wall_height_m
            upstream = float(rel @ along) <= -chute.wall_m
            assert beside or above or upstream
    # The first carry waypoint and the way back cross the chute's line upstream of it.
    for q in (pour.carry[0], pour.back[-2]):
        mouth, _ = _cup(reach, plan, q)
        assert float((mouth - chute.inlet_w) @ along) <= -(chute.wall_m + RADIUS)
    np.testing.assert_array_equal(pour.back[-1], q_start)  # ends at the start


def test_a_chute_out_of_reach_or_too_short_is_refused_before_anything_moves(taught) -> None:
    plan, _, chute, reach, q_start = taught
    far = ChuteGeometry(
        chute.inlet_w + np.array([1.2, 0.0, 0.4]),
        chute.outlet_w + np.array([1.2, 0.0, 0.4]),
        chute.width_m,
        chute.wall_height_m,
        chute.wall_m,
    )
    with pytest.raises(UnreachableGoalError):
        plan_pour(reach, far, RADIUS, plan.mouth_in_tool, q_start)
    with pytest.raises(InvalidMotionError, match="along_m"):
        plan_pour(reach, chute, RADIUS, plan.mouth_in_tool, q_start, PourSettings(along_m=0.9))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("pre_tilt_deg", 60.0),
        ("tip_deg", 80.0),
        ("lip_above_m", -0.01),
        ("along_m", math.nan),
        ("tip_steps", 0),
        ("upstream_m", 0.01),
    ],
)
def test_bad_pour_settings_are_named(field, value) -> None:
    with pytest.raises(InvalidMotionError) as err:
        PourSettings(**{field: value})
    assert err.value.field == field


def _clearance_m(reach, plan, chute, q) -> float:
    """The cup's distance from the chute's solid box (floor, walls and stop, with the
    channel between them), m; negative inside it. The cup: its rim and base circles."""
    along, across, up = chute.frame()
    length = float(np.linalg.norm(chute.outlet_w - chute.inlet_w))
    half = 0.5 * chute.width_m + chute.wall_m
    lo = np.array([-chute.wall_m, -half, -chute.wall_m])
    hi = np.array([length, half, chute.wall_height_m])
    mouth, axis = _cup(reach, plan, q)
    rel = _cup_outline(mouth, axis) - chute.inlet_w
    local = np.column_stack((rel @ along, rel @ across, rel @ up))
    outside = np.linalg.norm(np.maximum(np.maximum(lo - local, local - hi), 0.0), axis=1)
    inside = np.all((local > lo) & (local < hi), axis=1)
    depth = np.min(np.minimum(local - lo, hi - local), axis=1)
    return float(np.min(np.where(inside, -depth, outside)))


def test_every_leg_keeps_the_cup_a_centimetre_off_the_chute(taught) -> None:
    # Each leg is a joint quintic: the straight line between its waypoints in joint
    # space, swept here in 40 steps (the carry's first leg from the catch start).
    plan, pose, chute, reach, q_start = taught
    pour = pour_plan(plan, pose)
    path = [q_start, *pour.carry, *pour.tip, *pour.back]
    worst = min(
        _clearance_m(reach, plan, chute, a + s * (b - a))
        for a, b in itertools.pairwise(path)
        for s in np.linspace(0.0, 1.0, 41)
    )
    assert worst >= 0.01, f"{1e3 * worst:.1f} mm"
