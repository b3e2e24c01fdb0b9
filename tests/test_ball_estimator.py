"""The ball state estimator of the ``estimate`` catch strategy: the fit recovers a
known roll, a deflection restarts it, the prediction meets the edge and the rails, and
the strategy's goal is the predicted crossing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jtservo.primitive.ball_estimator import BallEstimator
from jtservo.primitive.catch import (
    GRAVITY,
    ROLLING_FACTOR,
    U_WALL,
    BallObservation,
    CatchController,
    CatchPlan,
    flight_time,
)
from jtservo.primitive.exceptions import PlanningFileError
from jtservo.sensory.board_pose import BoardPose

A = ROLLING_FACTOR * GRAVITY * math.sin(math.radians(11.6))
PERIOD = 0.0667


def roll(u0: float, v0: float, du: float, dv: float, t: float) -> tuple[float, float]:
    """A ball on the open board from (u0, v0) at (du, dv), t s later (board m)."""
    return u0 + du * t, v0 + dv * t - 0.5 * A * t * t


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-0.2, 0.2),
    st.floats(0.25, 0.5),
    st.floats(-0.4, 0.4),
    st.floats(-1.0, -0.05),
    st.integers(2, 6),
)
def test_the_fit_recovers_a_straight_roll_and_meets_the_edge_when_it_does(
    u0: float, v0: float, du: float, dv: float, n: int
) -> None:
    assume(roll(u0, v0, du, dv, (n - 1) * PERIOD)[1] > 0.01)  # still on the board
    est = BallEstimator(A, 0.008, 6, 10.0)  # rails far away
    for k in range(n):
        est.add(k * PERIOD, *roll(u0, v0, du, dv, k * PERIOD))
    fit = est.fit()
    assert fit is not None and fit.samples == n and est.deflections == 0
    t_n = (n - 1) * PERIOD
    u_n, v_n = roll(u0, v0, du, dv, t_n)
    assert fit.u == pytest.approx(u_n, abs=1e-9) and fit.v == pytest.approx(v_n, abs=1e-9)
    assert fit.du == pytest.approx(du, abs=1e-8)
    assert fit.dv == pytest.approx(dv - A * t_n, abs=1e-8)
    edge = est.predict_edge()
    assert edge is not None
    # The edge's time solves v = 0 of the same roll; the speed there follows.
    assert roll(u0, v0, du, dv, edge.t)[1] == pytest.approx(0.0, abs=1e-9)
    assert edge.u == pytest.approx(roll(u0, v0, du, dv, edge.t)[0], abs=1e-8)
    assert edge.speed == pytest.approx(-(dv - A * edge.t), abs=1e-8)
    # A horizon carries the motion across only that long past the newest sample.
    short = est.predict_edge(0.02)
    assert short is not None
    assert short.u == pytest.approx(u_n + du * min(0.02, edge.t - t_n), abs=1e-8)


def test_noise_falls_with_the_samples_of_a_straight_stretch() -> None:
    rng = np.random.default_rng(1)
    errs = {2: [], 6: []}
    for _ in range(300):
        for window in errs:
            est = BallEstimator(A, 1.0, window, 10.0)
            noise = rng.normal(0.0, 0.002, (6, 2))
            for k in range(6):
                u, v = roll(0.0, 0.5, 0.2, -0.3, k * PERIOD)
                est.add(k * PERIOD, u + noise[k, 0], v + noise[k, 1])
            fit = est.fit()
            assert fit is not None
            errs[window].append(fit.du - 0.2)
    assert np.std(errs[6]) < 0.5 * np.std(errs[2])


@settings(max_examples=40, deadline=None)
@given(st.floats(0.3, 0.9), st.floats(0.5, 3.0), st.integers(4, 6))
def test_a_sliding_ball_is_fitted_at_its_newest_rate_across(
    du0: float, slow: float, n: int
) -> None:
    """A ball slowing across at a steady rate (sliding after a pin's knock): with
    ``slide_from`` the fit has its rate at the newest sample, exactly; a constant rate
    is the samples' mean, too fast by half the slowing over the stretch."""
    period = 0.0167  # the fast camera's
    samples = [
        (k * period, du0 * k * period - 0.5 * slow * (k * period) ** 2, 0.4 - 0.3 * k * period)
        for k in range(n)
    ]
    sliding = BallEstimator(A, 1.0, 6, 10.0, slide_from=4)
    straight = BallEstimator(A, 1.0, 6, 10.0)
    for est in (sliding, straight):
        for t, u, v in samples:
            est.add(t, u, v)
    t_n = (n - 1) * period
    fit, line = sliding.fit(), straight.fit()
    assert fit is not None and line is not None
    assert fit.du == pytest.approx(du0 - slow * t_n, abs=1e-9)
    assert fit.u == pytest.approx(samples[-1][1], abs=1e-12)
    assert line.du == pytest.approx(du0 - slow * t_n / 2, abs=1e-9)  # the mean rate
    # Below slide_from samples the fit across is a straight line.
    few = BallEstimator(A, 1.0, 6, 10.0, slide_from=n + 1)
    for t, u, v in samples:
        few.add(t, u, v)
    assert few.fit().du == pytest.approx(line.du, abs=1e-12)  # type: ignore[union-attr]


def test_a_deflection_restarts_the_fit_from_the_two_samples_around_it() -> None:
    est = BallEstimator(A, 0.008, 6, 10.0)
    for k in range(4):
        est.add(k * PERIOD, *roll(0.0, 0.5, 0.1, -0.3, k * PERIOD))
    # A pin sends it the other way across between the 4th and 5th samples.
    u3 = roll(0.0, 0.5, 0.1, -0.3, 3 * PERIOD)[0]
    u4 = u3 - 0.25 * PERIOD
    v4 = roll(0.0, 0.5, 0.1, -0.3, 4 * PERIOD)[1]
    est.add(4 * PERIOD, u4, v4)
    assert est.deflections == 1 and len(est.samples) == 2
    fit = est.fit()
    assert fit is not None and fit.du == pytest.approx(-0.25, abs=1e-9)
    # A repeated sample (the same update read again) changes nothing.
    assert not est.add(4 * PERIOD, u4, v4) and len(est.samples) == 2


@pytest.mark.parametrize("du", [0.9, -0.9])
def test_the_prediction_reflects_at_the_side_rails(du: float) -> None:
    est = BallEstimator(A, 0.008, 6, U_WALL)
    u0 = math.copysign(0.2, du)
    for k in range(2):
        est.add(k * 0.01, *roll(u0, 0.12, du, -0.2, k * 0.01))
    edge = est.predict_edge()
    assert edge is not None
    assert abs(edge.u) <= U_WALL + 1e-12 and math.copysign(1.0, edge.du) == -math.copysign(1.0, du)
    # Unfolded: the distance past the rail is the distance back from it.
    free = u0 + du * 0.01 + du * (edge.t - 0.01)
    assert U_WALL < abs(free) < 2 * U_WALL  # one reflection on the way
    assert abs(edge.u) == pytest.approx(2 * U_WALL - abs(free), abs=1e-9)


def test_the_estimate_strategy_aims_at_the_predicted_crossing() -> None:
    plan = CatchPlan.load()
    pose = BoardPose.load(BoardPose.default_path())
    ctl = CatchController(plan, "estimate", pose.origin, pose.R_world_board, 0.0, np.zeros(3))
    samples = [roll(0.05, 0.4, 0.15, -0.3, k * PERIOD) for k in range(3)]
    p_fb, R_fb = ctl.tool_goal(ctl.start_goal()), ctl.R_nom
    for k in range(1, 3):
        p = np.array([*samples[k], 0.02])
        prev = np.array([*samples[k - 1], 0.02])
        obs = BallObservation(k * PERIOD, p, prev, PERIOD, k + 1, True, PERIOD)
        cmd = ctl.step(k * PERIOD + 0.1, obs, p_fb, R_fb)
    edge = ctl.estimator.predict_edge(plan.horizon_periods * PERIOD)
    assert edge is not None
    tf = flight_time(edge.speed, ctl.tilt, plan.drop_m)
    want = ctl.mouth_at(edge.u + edge.du * tf, ctl.out_distance(edge.speed))
    np.testing.assert_allclose(cmd.mouth_goal, want, atol=1e-12)
    assert cmd.phase == "tracking"
    np.testing.assert_array_equal(cmd.v, np.zeros(6))  # no feedforward
    np.testing.assert_array_equal(cmd.Kp, np.diag(plan.estimate_Kp))


def test_the_estimate_gains_must_be_definite() -> None:
    with pytest.raises(PlanningFileError, match="estimate_Kp"):
        CatchPlan(estimate_Kp=(0.0, 1.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(PlanningFileError, match="slide_from"):
        CatchPlan(slide_from=2.0)
    with pytest.raises(PlanningFileError, match="slide_from"):
        CatchPlan(slide_from=4.5)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"accel_m_s2": 0.0}, "accel_m_s2"),
        ({"gate_m": math.nan}, "gate_m"),
        ({"u_wall_m": math.inf}, "u_wall_m"),
        ({"slide_from": 2}, "slide_from"),
        ({"slide_from": -1}, "slide_from"),
    ],
)
def test_an_estimator_that_cannot_predict_is_refused(kwargs: dict, field: str) -> None:
    from jtservo.exceptions import InvalidInputError

    args = {"accel_m_s2": A, "gate_m": 0.008, "window": 6, "u_wall_m": U_WALL, **kwargs}
    with pytest.raises(InvalidInputError, match=field):
        BallEstimator(**args)
