"""Ball catching (seed §4.2): the prediction, the gain schedule, the plan file, catch
detection, the vision's timing through the runtime, determinism, and bad input."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jtservo.exceptions import InvalidInputError
from jtservo.experiments.catch import CatchSettings, run_trial
from jtservo.experiments.catch_judge import CatchJudge, wilson
from jtservo.primitive.catch import (
    CatchController,
    CatchPlan,
    flight_time,
    gain_fraction,
    quintic_coeffs,
    quintic_eval,
    scheduled_gains,
)
from jtservo.primitive.exceptions import PlanningFileError
from jtservo.primitive.processes import catch_reach, reach_check
from jtservo.rcs.config import NS
from jtservo.rcs.trace import WRITE
from jtservo.robot import k1607
from jtservo.sensory.board_pose import BoardPose
from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.settings import VisionSettings
from jtservo.sensory.world_model import BallSample, BallTracker, CutBlobCentre, predict
from jtservo.sim.board import BALL, BALL_RADIUS, CUP, BoardScene, PinLayout
from jtservo.sim.catching import CatchScene
from jtservo.sim.exceptions import SimulationError
from jtservo.sim.plant import Plant

finite = st.floats(-2.0, 2.0, allow_nan=False)


# ----------------------------------------------------------------- the prediction


@given(
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
    st.floats(0.0, 3.0),
)
def test_prediction_is_the_seeds_linear_extrapolation(pn, pp, w) -> None:
    """P_est = P_n + w (P_n − P_{n−1}); w = 0 is the last sample, w = 1 one more step."""
    p_n, p_prev = np.array(pn), np.array(pp)
    est = predict(p_n, p_prev, w)
    np.testing.assert_allclose(est, p_n + w * (p_n - p_prev), atol=1e-12)
    np.testing.assert_allclose(predict(p_n, p_prev, 0.0), p_n)
    np.testing.assert_allclose(predict(p_n, p_prev, 1.0), 2 * p_n - p_prev, atol=1e-12)


@pytest.mark.parametrize("w", [-0.1, math.nan, math.inf])
def test_prediction_rejects_a_bad_factor(w: float) -> None:
    with pytest.raises(InvalidVisionError, match="w"):
        predict(np.zeros(3), np.zeros(3), w)


def test_prediction_rejects_non_finite_samples() -> None:
    with pytest.raises(InvalidInputError, match="p_prev"):
        predict(np.zeros(3), np.array([0.0, np.nan, 0.0]))


# ----------------------------------------------------------------- the schedule


def test_gain_schedule_rises_monotonically_from_min_to_max() -> None:
    plan = CatchPlan.load()
    fractions = np.linspace(0.0, 1.0, 51)
    kp = np.array([np.diag(scheduled_gains(plan, f)[0]) for f in fractions])
    kv = np.array([np.diag(scheduled_gains(plan, f)[1]) for f in fractions])
    assert (np.diff(kp, axis=0) >= 0).all() and (np.diff(kv, axis=0) >= 0).all()
    assert (np.diff(kp[:, 0]) > 0).all()  # strictly, where min < max
    np.testing.assert_allclose(kp[0], plan.Kp_min)
    np.testing.assert_allclose(kp[-1], plan.Kp_max)
    np.testing.assert_allclose(kv[0], plan.Kv_min)
    np.testing.assert_allclose(kv[-1], plan.Kv_max)
    # Out of range fractions clamp; travel down the board raises the fraction.
    np.testing.assert_allclose(scheduled_gains(plan, 2.0)[0], np.diag(plan.Kp_max))
    vs = np.linspace(0.7, -0.1, 30)
    assert (np.diff([gain_fraction(v) for v in vs]) >= 0).all()
    assert gain_fraction(0.0) == 1.0 and gain_fraction(0.6) == 0.0


@given(st.lists(finite, min_size=6, max_size=6), st.floats(0.05, 2.0))
@settings(max_examples=50)
def test_replanned_quintic_meets_its_boundary_states(x, T) -> None:
    p0, v0, a0 = np.array(x[:2] + [0.1]), np.array(x[2:4] + [0.0]), np.array(x[4:] + [0.3])
    p1 = np.array([0.3, -0.2, 0.5])
    c = quintic_coeffs(p0, v0, a0, p1, np.zeros(3), np.zeros(3), T)
    for t, want in ((0.0, (p0, v0, a0)), (T, (p1, np.zeros(3), np.zeros(3)))):
        got = quintic_eval(c, t)
        for g, w_ in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w_, atol=1e-7 * max(1.0, 1.0 / T**2))


def test_flight_time_is_ballistic() -> None:
    """The centre falls ``drop`` in the returned time from a slope speed s."""
    th = math.radians(11.6)
    for s in (0.0, 0.5, 1.2):
        t = flight_time(s, th, 0.06)
        assert s * math.sin(th) * t + 0.5 * 9.80665 * t * t == pytest.approx(0.06, rel=1e-9)


# ----------------------------------------------------------------- the plan file


def test_the_plan_names_the_cup_as_the_scene_holds_it() -> None:
    np.testing.assert_allclose(
        CatchPlan.load().mouth_in_tool, CatchScene().mouth_in_tool, atol=1e-4
    )


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[gains]\nKp_min = [1, 1, 1, 1, 1]\n", "gains.Kp_min"),
        ("[gains]\nKp_min = [9e4, 1, 1, 1, 1, 1]\n", "gains.Kp_min"),
        ("[line]\ndrop_m = nan\n", "line.drop_m"),
        ("[line]\nspeed = 1\n", "line.speed"),
        ("[nonsense]\nx = 1\n", "nonsense"),
        ("[prediction]\nw = -1\n", "prediction.w"),
        ("[prediction]\npullback = 1\n", "prediction.pullback"),
        ("not toml", "(file)"),
    ],
)
def test_bad_plan_files_name_the_key(tmp_path: Path, text: str, key: str) -> None:
    f = tmp_path / "catch.toml"
    f.write_text(text)
    with pytest.raises(PlanningFileError) as err:
        CatchPlan.load(f)
    assert key in str(err.value)


def test_the_plan_survives_common_memory() -> None:
    plan = CatchPlan.load()
    rec = {k: v for k, v in plan.record().items()}
    assert CatchPlan.from_record(rec) == plan


# ----------------------------------------------------------------- vision settings


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"latency_s": 0.04}, "latency_s"),  # less than the two images need
        ({"latency_s": 0.3}, "latency_s"),  # the image processor would fall behind
        ({"update_period_s": 0.02}, "frame_interval_s"),
        ({"camera": "sonar"}, "camera"),
        ({"threshold": 0}, "threshold"),
        ({"width": 8}, "width"),
    ],
)
def test_vision_settings_are_checked(kwargs: dict, field: str) -> None:
    with pytest.raises(InvalidVisionError) as err:
        VisionSettings.load(None, **kwargs)
    assert err.value.field == field


def test_image_processing_gets_what_the_latency_leaves() -> None:
    v = VisionSettings.load()
    assert v.update_period_s == pytest.approx(0.0667) and v.latency_s == pytest.approx(0.103)
    assert v.frame_interval_s + v.readout_s + v.image_exec_s + v.world_model_s == pytest.approx(
        v.latency_s
    )
    assert v.image_exec_s <= v.update_period_s


# ----------------------------------------------------------------- the world model


def test_tracker_drops_impossible_jumps_and_restarts_after_a_gap() -> None:
    tr = BallTracker(max_speed_m_s=4.0, max_gap_s=0.5)
    assert tr.update(BallSample(0.0, (0.0, 0.5), 0))
    assert tr.update(BallSample(0.0667, (0.01, 0.45), 1))
    assert not tr.update(BallSample(0.1333, (0.5, 0.40), 2))  # 7 m/s across: an outlier
    assert not tr.update(BallSample(0.2, (0.01, 0.55), 3))  # 15 cm back up the slope
    assert tr.update(BallSample(0.2, (0.02, 0.35), 3))
    assert tr.count == 3 and tr.rejected == 2
    assert tr.prev is not None and tr.prev.index == 1
    assert tr.update(BallSample(2.0, (0.0, 0.58), 9))  # the ball came back: a new track
    assert tr.count == 1 and tr.prev is None


def test_a_cut_blob_is_its_far_end_less_the_recent_uncut_distance() -> None:
    cut = CutBlobCentre(keep=3, max_age_s=0.5)
    assert cut.centre_v(0.0, 0.25, 0.30, True) == 0.25  # nothing known yet: the centroid
    for k, d in enumerate((0.030, 0.031, 0.029, 0.032)):  # uncut: as measured
        assert cut.centre_v(0.1 + 0.0167 * k, 0.20 - 0.02 * k, 0.20 - 0.02 * k + d, False) == (
            0.20 - 0.02 * k
        )
    # the median of the last three distances (0.031, 0.029, 0.032)
    assert cut.centre_v(0.2, 0.05, 0.07, True) == pytest.approx(0.07 - 0.031)
    assert cut.centre_v(0.9, 0.05, 0.07, True) == 0.05  # too old for this roll
    last = CutBlobCentre(keep=1)
    for k, d in enumerate((0.030, 0.034)):
        last.centre_v(0.1 * k, 0.2, 0.2 + d, False)
    assert last.centre_v(0.15, 0.05, 0.07, True) == pytest.approx(0.07 - 0.034)
    assert len(last._seen) == 1  # keeps only what it uses
    with pytest.raises(InvalidVisionError, match="keep"):
        CutBlobCentre(keep=0)
    with pytest.raises(InvalidVisionError, match="max_age_s"):
        CutBlobCentre(max_age_s=float("nan"))


# ----------------------------------------------------------------- catch detection


def _plant_with_ball_in(at: str) -> tuple[Plant, BoardScene]:
    board = BoardScene(pins=PinLayout.empty())
    plant = Plant(k1607.spec(), 0.0005, scene=CatchScene(board))
    m, d = plant.model, plant.data
    site = m.site(f"{CUP}_bore").id
    mujoco.mj_forward(m, d)
    R = d.site_xmat[site].reshape(3, 3)
    half = float(m.site_size[site][1])
    base = d.site_xpos[site] - half * R[:, 2]
    j = m.joint(BALL)
    qa = int(j.qposadr[0])
    if at == "inside":
        p = base + (BALL_RADIUS + 0.001) * R[:, 2]
    else:  # beside the cup, falling past it
        p = base + 0.12 * R[:, 0] + 0.02 * R[:, 2]
    d.qpos[qa : qa + 3] = p
    d.qvel[int(j.dofadr[0]) : int(j.dofadr[0]) + 6] = 0.0
    mujoco.mj_forward(m, d)
    return plant, board


@pytest.mark.parametrize(("at", "caught"), [("inside", True), ("outside", False)])
def test_catch_detection(at: str, caught: bool) -> None:
    """A ball resting on the cup's base is settled in it; one beside the cup is not."""
    plant, board = _plant_with_ball_in(at)
    mon = CatchJudge(plant, board, record=False)
    mon.released, mon.t_exit = True, 0.0  # the ball has left the board
    tau = np.asarray(plant.arm.limits.torque) * 0.0
    for _ in range(400):  # 0.2 s, the arm on its brakes
        plant.set_torque(tau)
        plant.step()
        mon(plant.time, plant)
    assert (mon.settled_for(plant.time) > 0.15) is caught
    assert mon.entered is caught


# ----------------------------------------------------------------- reach and bad input


def test_a_board_out_of_reach_is_rejected_before_anything_moves() -> None:
    plan = CatchPlan.load()
    pose = BoardPose.load(BoardPose.default_path())
    reach = reach_check(k1607.nominal(with_gripper=True))
    catch_reach(reach, plan, pose.origin, pose.R_world_board)  # the taught board is fine
    with pytest.raises(InvalidInputError) as err:
        catch_reach(reach, plan, pose.origin + np.array([0.8, 0.0, 0.0]), pose.R_world_board)
    assert err.value.field == "board" and "out of reach" in str(err.value)


def test_a_bad_layout_file_is_rejected(tmp_path: Path) -> None:
    f = tmp_path / "pins.toml"
    f.write_text("[[pins]]\nu = 'left'\n")
    with pytest.raises(InvalidInputError):
        run_trial(CatchSettings(layout_file=str(f)), 0, 0)


def test_a_bad_strategy_is_rejected() -> None:
    with pytest.raises(InvalidInputError, match="strategy"):
        CatchSettings(strategy="luck")


def test_wilson_interval() -> None:
    lo, hi = wilson(80, 100)
    assert lo == pytest.approx(0.7112, abs=1e-3) and hi == pytest.approx(0.8666, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0


def test_controller_waits_in_the_middle_of_the_line_facing_the_board() -> None:
    plan = CatchPlan.load()
    pose = BoardPose.load(BoardPose.default_path())
    ctl = CatchController(plan, "gain-schedule", pose.origin, pose.R_world_board, 0.0, np.zeros(3))
    g = ctl.start_goal()
    assert abs(float((g - pose.origin) @ pose.R_world_board[:, 0])) < 1e-4  # u = 0
    assert g[2] < pose.origin[2]  # below the edge
    mouth_dir = -ctl.R_nom[:, 2]
    assert math.degrees(math.acos(mouth_dir[2])) == pytest.approx(plan.cup_tilt_deg, abs=1e-9)
    assert float(mouth_dir @ ctl.e_h) <= 0.0  # tilted toward the board, not away


# ----------------------------------------------------------------- the runtime


@pytest.mark.slow
def test_a_trial_is_deterministic_and_the_vision_keeps_the_seeds_timing() -> None:
    """The same seed gives the same trial; the ball's position reaches common memory
    every 66.7 ms, 103 ms after its first image's exposure (from the trace)."""
    import jtservo.system.lockstep as system_module

    systems = []
    orig = system_module.LockstepSystem.__init__

    def keep(self, *a, **k):  # type: ignore[no-untyped-def]
        orig(self, *a, **k)
        systems.append(self)

    s = CatchSettings()
    system_module.LockstepSystem.__init__ = keep  # type: ignore[method-assign]
    try:
        a = run_trial(s, 3, 1)
        b = run_trial(s, 3, 1)
    finally:
        system_module.LockstepSystem.__init__ = orig  # type: ignore[method-assign]
    assert a.outcome == b.outcome and a.detail == b.detail
    assert a.exit_u == b.exit_u and a.miss_m == b.miss_m and a.sim_s == b.sim_s
    ev = [e for e in systems[0].trace.events if e[1] == WRITE and e[2] == "ball_image"]
    t_write = np.array([e[0] for e in ev]) / NS
    t_mid = np.array([e[4] for e in ev]) / NS
    v = VisionSettings.load()
    latency = t_write + v.world_model_s - (t_mid - 0.5 * v.frame_interval_s)
    # Exposures see the plant at its last tick (2.5 ms), stamped with the plant's time.
    assert np.all(np.abs(latency - v.latency_s) < 0.003)
    np.testing.assert_allclose(np.diff(t_write), v.update_period_s, atol=1e-6)
    assert len(ev) > 20


def test_the_scene_needs_a_plant_step_the_vision_can_live_with() -> None:
    with pytest.raises(SimulationError):
        Plant(k1607.spec(), 0.5, scene=CatchScene())


def test_a_pair_must_be_read_out_within_its_period() -> None:
    with pytest.raises(InvalidVisionError) as err:
        VisionSettings.load(None, update_period_s=0.04, latency_s=0.09)
    assert err.value.field == "readout_s"


def test_the_calibration_must_match_the_image_size() -> None:
    from jtservo.sensory.processes import load_calibration

    load_calibration(VisionSettings.load())
    with pytest.raises(InvalidVisionError) as err:
        load_calibration(VisionSettings.load(None, width=320))
    assert err.value.field == "calibration_file"


def test_a_flat_board_is_refused() -> None:
    plan = CatchPlan.load()
    reach = reach_check(k1607.nominal(with_gripper=True))
    B = np.column_stack(((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)))  # level
    with pytest.raises(InvalidInputError) as err:
        catch_reach(reach, plan, np.array([0.95, 0.0, 0.55]), B)
    assert err.value.field == "board" and "slope" in str(err.value)


def test_prediction_reaches_one_update_period_after_a_missed_update() -> None:
    """w = 1 extrapolates one period; with P_{n−1} two periods old it reaches half the
    two-sample difference, the same distance at the same speed."""
    from jtservo.primitive.catch import BallObservation

    plan = CatchPlan.load()
    pose = BoardPose.load(BoardPose.default_path())
    ctl = CatchController(plan, "gain-schedule", pose.origin, pose.R_world_board, 0.0, np.zeros(3))
    p_n, p_prev = np.array([0.0, 0.30, BALL_RADIUS]), np.array([0.02, 0.38, BALL_RADIUS])
    one = BallObservation(1.0, p_n, p_prev, 0.0667, 5, True, 0.0667)
    two = BallObservation(1.0, p_n, p_prev, 0.1334, 5, True, 0.0667)
    np.testing.assert_allclose(ctl._estimate(one)[0], p_n + (p_n - p_prev))
    np.testing.assert_allclose(ctl._estimate(two)[0], p_n + 0.5 * (p_n - p_prev))
