"""The joint-space torque terms of seed eqs. (4)-(7), the gains, and the lag-lead filter."""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.robot import k1607
from jtservo.servo import (
    FREE_SPACE,
    TABLE,
    Gains,
    InvalidCommandError,
    InvalidGainsError,
    LeadLag,
    joint_gains_from_cartesian,
)
from jtservo.servo.terms import (
    FrictionDeadband,
    JointCentering,
    JointLimitSprings,
    nullspace_torque,
)

# -- friction deadband, eq. (4) -------------------------------------------------------------

C1 = np.array([3.0, 3.0, 2.0, 2.0, 0.8, 0.8, 0.4])
C2 = -np.array([2.5, 3.5, 1.5, 2.0, 0.7, 0.9, 0.3])
V1 = np.array([0.01, 0.02, 0.005, 0.01, 0.03, 0.0, 0.015])
V2 = -np.array([0.02, 0.01, 0.005, 0.0, 0.03, 0.0, 0.001])


@pytest.fixture
def friction() -> FrictionDeadband:
    return FrictionDeadband(C1, C2, V1, V2)


def test_friction_at_and_across_breakpoints(friction: FrictionDeadband) -> None:
    np.testing.assert_array_equal(friction(V1), 0.0)
    np.testing.assert_array_equal(friction(V2), 0.0)
    np.testing.assert_array_equal(friction(np.nextafter(V1, np.inf)), C1)
    np.testing.assert_array_equal(friction(np.nextafter(V2, -np.inf)), C2)
    np.testing.assert_array_equal(friction(V1 + 1.0), C1)
    np.testing.assert_array_equal(friction(V2 - 1.0), C2)
    np.testing.assert_array_equal(friction(0.5 * (V1 + V2)), 0.0)


def test_friction_is_per_joint(friction: FrictionDeadband) -> None:
    qd = np.array([0.011, -0.011, 0.0, 0.0101, -0.031, 0.0, -0.0011])
    expected = np.array([C1[0], C2[1], 0.0, C1[3], C2[4], 0.0, C2[6]])
    np.testing.assert_array_equal(friction(qd), expected)


def test_friction_validates() -> None:
    with pytest.raises(InvalidCommandError, match=r"friction\.v2"):
        FrictionDeadband(C1, C2, V1, V1 + 1e-3)
    with pytest.raises(InvalidInputError, match=r"friction\.c1"):
        FrictionDeadband(C1[:6], C2, V1, V2)
    with pytest.raises(InvalidInputError, match=r"friction\.v1"):
        FrictionDeadband(C1, C2, np.full(7, np.nan), V2)


# -- joint-limit springs, eq. (5) ----------------------------------------------------------

L1 = np.array([2.5, 1.8, 2.5, 1.8, 2.5, 1.8, 2.5])
L2 = -np.array([2.4, 1.7, 2.6, 1.9, 2.5, 1.6, 2.0])
K = np.array([100.0, 200.0, 50.0, 50.0, 10.0, 20.0, 5.0])


@pytest.fixture
def springs() -> JointLimitSprings:
    return JointLimitSprings(L1, L2, K)


def test_springs_zero_at_onsets_and_inside(springs: JointLimitSprings) -> None:
    np.testing.assert_array_equal(springs(L1), 0.0)
    np.testing.assert_array_equal(springs(L2), 0.0)
    np.testing.assert_array_equal(springs(0.5 * (L1 + L2)), 0.0)
    np.testing.assert_array_equal(springs(np.zeros(7)), 0.0)


@pytest.mark.parametrize("delta", [1e-6, 0.01, 0.3])
def test_springs_push_back_linearly(springs: JointLimitSprings, delta: float) -> None:
    np.testing.assert_allclose(springs(L1 + delta), -K * delta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(springs(L2 - delta), K * delta, rtol=1e-9, atol=1e-12)


def test_springs_are_per_joint(springs: JointLimitSprings) -> None:
    q = np.zeros(7)
    q[1] = L1[1] + 0.1
    q[4] = L2[4] - 0.2
    expected = np.zeros(7)
    expected[1] = -K[1] * 0.1
    expected[4] = K[4] * 0.2
    np.testing.assert_allclose(springs(q), expected, rtol=1e-12, atol=1e-12)


def test_springs_validate() -> None:
    bad_l2 = L2.copy()
    bad_l2[3] = L1[3] + 0.1
    with pytest.raises(InvalidCommandError, match=r"joint_limits\.l2"):
        JointLimitSprings(L1, bad_l2, K)
    bad_k = K.copy()
    bad_k[6] = -1.0
    with pytest.raises(InvalidCommandError, match=r"joint_limits\.k"):
        JointLimitSprings(L1, L2, bad_k)
    with pytest.raises(InvalidInputError, match=r"joint_limits\.l1"):
        JointLimitSprings(np.append(L1, 0.0), L2, K)
    # l1 == l2 is allowed: a spring centred on one angle.
    JointLimitSprings(L1, L1, K)


# -- null-space torque, eqs. (6)-(7) -------------------------------------------------------


def _nonsingular_q(rng: np.random.Generator, model) -> np.ndarray:
    while True:
        q = rng.uniform(0.9 * model.lower, 0.9 * model.upper)
        if np.linalg.svd(model.jacobian(q), compute_uv=False).min() > 0.05:
            return q


def test_joint_centering_torque() -> None:
    q = np.array([1.0, 0.5, -0.3, 0.2, 0.1, -0.6, 0.9])
    qd = np.array([0.2, -0.1, 0.05, 0.0, 0.3, -0.4, 1.0])
    c = JointCentering(k=40.0, centre=0.25)
    expected = np.zeros(7)
    expected[0] = -40.0 * (1.0 - 0.25)
    # No damping by default (the seed's vector): joint velocities do not matter.
    np.testing.assert_allclose(c(q, qd), expected, atol=0.0)
    np.testing.assert_allclose(c(q, np.zeros(7)), expected, atol=0.0)
    c3 = JointCentering(k=10.0, centre=-0.1, joint=2)
    expected = np.zeros(7)
    expected[2] = -10.0 * (-0.3 + 0.1)
    np.testing.assert_allclose(c3(q, qd), expected, atol=1e-15)
    damped = JointCentering(k=10.0, centre=-0.1, damping=2.0, joint=2)
    qd_before = qd.copy()
    np.testing.assert_allclose(damped(q, qd), expected - 2.0 * qd, atol=1e-15)
    np.testing.assert_array_equal(qd, qd_before)  # the input is not modified
    with pytest.raises(InvalidCommandError, match=r"nullspace\.k"):
        JointCentering(k=-1.0)
    with pytest.raises(InvalidCommandError, match=r"nullspace\.k"):
        JointCentering(k=float("nan"))
    with pytest.raises(InvalidCommandError, match=r"nullspace\.damping"):
        JointCentering(k=1.0, damping=-0.1)
    with pytest.raises(InvalidCommandError, match=r"nullspace\.joint"):
        JointCentering(k=1.0, joint=7)


@pytest.mark.parametrize("seed", range(10))
def test_nullspace_torque_produces_no_tool_force(seed: int) -> None:
    model = k1607.nominal()
    rng = np.random.default_rng(seed)
    q = _nonsingular_q(rng, model)
    J = model.jacobian(q)
    P = model.nullspace_projector(q, J)
    centering = JointCentering(k=50.0, centre=0.0, damping=3.0)
    for tau in (centering(q, rng.normal(0.0, 0.5, 7)), rng.normal(0.0, 20.0, 7)):
        tau_ns = nullspace_torque(P, tau)
        # No Cartesian force at the tool: (J⁺)ᵀ τ_ns = (J Jᵀ)⁻¹ J τ_ns = 0, i.e. J τ_ns = 0.
        np.testing.assert_allclose(J @ tau_ns, 0.0, atol=1e-9 * max(1.0, np.abs(tau).max()))
        np.testing.assert_allclose(np.linalg.pinv(J).T @ tau_ns, 0.0, atol=1e-8)
        # ... and it is not trivially zero: the self-motion direction is kept.
        n = np.linalg.svd(J)[2][-1]
        np.testing.assert_allclose(tau_ns, n * (n @ tau), atol=1e-9 * np.abs(tau).max())


# -- gains ---------------------------------------------------------------------------------


def test_gains_diagonal() -> None:
    g = Gains.diagonal([1, 2, 3, 4, 5, 6], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert g.n == 6
    np.testing.assert_array_equal(g.Kp, np.diag([1.0, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(g.Kv, np.diag([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]))
    assert g.Kp.dtype == np.float64
    with pytest.raises(ValueError):
        g.Kp[0, 0] = 5.0  # frozen after validation
    g7 = Gains.diagonal(np.ones(7), np.zeros(7))  # PSD, zero damping allowed
    assert g7.n == 7
    np.testing.assert_array_equal(np.diag(FREE_SPACE.Kp), [4000, 4000, 4000, 700, 700, 700])
    np.testing.assert_array_equal(np.diag(TABLE.Kp), [2500, 2500, 300, 500, 500, 500])


def _bad(which: str, matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    good = np.eye(6)
    return (matrix, good) if which == "Kp" else (good, matrix)


NON_SYMMETRIC = np.eye(6) + np.triu(np.ones((6, 6)), 1) * 0.1
INDEFINITE = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -0.5])
WITH_NAN = np.where(np.eye(6) > 0, 1.0, np.nan)


@pytest.mark.parametrize("which", ["Kp", "Kv"])
@pytest.mark.parametrize(
    ("matrix", "problem"),
    [(NON_SYMMETRIC, "not symmetric"), (INDEFINITE, "indefinite"), (WITH_NAN, "NaN")],
    ids=["non_symmetric", "indefinite", "nan"],
)
def test_gains_reject_invalid(which: str, matrix: np.ndarray, problem: str) -> None:
    Kp, Kv = _bad(which, matrix)
    with pytest.raises(InvalidGainsError, match=problem) as info:
        Gains(Kp, Kv)
    assert info.value.field == which
    assert str(info.value).startswith(f"{which}:")
    assert isinstance(info.value, InvalidInputError)


def test_gains_reject_wrong_shapes() -> None:
    with pytest.raises(InvalidGainsError, match=r"^Kp:"):
        Gains(np.eye(5), np.eye(5))
    with pytest.raises(InvalidGainsError, match=r"^Kp:"):
        Gains(np.ones(6), np.eye(6))
    with pytest.raises(InvalidGainsError, match=r"^Kv:"):
        Gains(np.eye(6), np.eye(7))  # Kv must match Kp's size
    with pytest.raises(InvalidGainsError, match=r"^Kv:"):
        Gains.diagonal(np.ones(6), np.ones(5))


def test_tiny_asymmetry_within_tolerance_is_accepted() -> None:
    Kp = np.diag([4000.0] * 6)
    Kp[0, 1] = 1e-9  # far below rtol × scale = 4e-6
    Gains(Kp, np.eye(6))


@pytest.mark.parametrize("seed", range(5))
def test_joint_gains_from_cartesian(seed: int) -> None:
    model = k1607.nominal()
    q = _nonsingular_q(np.random.default_rng(100 + seed), model)
    J = model.jacobian(q)
    g = joint_gains_from_cartesian(J, FREE_SPACE)
    assert g.n == 7
    np.testing.assert_allclose(g.Kp, J.T @ FREE_SPACE.Kp @ J, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(g.Kv, J.T @ FREE_SPACE.Kv @ J, rtol=1e-12, atol=1e-9)
    for K in (g.Kp, g.Kv):
        np.testing.assert_array_equal(K, K.T)
        w = np.linalg.eigvalsh(K)
        assert w.min() >= -1e-9 * w.max()
        # Rank 6: the self-motion direction gets no stiffness.
        n = np.linalg.svd(J)[2][-1]
        assert n @ K @ n == pytest.approx(0.0, abs=1e-8 * w.max())
        assert w[1] > 1e-6 * w.max()


# -- lag-lead filter -----------------------------------------------------------------------


def test_leadlag_dc_gain_is_one() -> None:
    f = LeadLag(period=0.001, tau_zero=0.01, tau_pole=0.05)
    f(np.zeros(3))  # start at rest, then a step
    x = np.array([1.0, -2.0, 0.5])
    for _ in range(3000):
        y = f(x)
    np.testing.assert_allclose(y, x, atol=1e-9)


def test_leadlag_step_response_of_a_lag() -> None:
    # Tustin lag: first sample after the step is b0 = (aτz + 1)/(aτp + 1), a = 2/T, then
    # monotone towards 1 (no overshoot for a lag).
    T, tz, tp = 0.001, 0.01, 0.05
    f = LeadLag(period=T, tau_zero=tz, tau_pole=tp)
    f(np.zeros(1))
    a = 2.0 / T
    ys = np.array([f(np.ones(1))[0] for _ in range(500)])
    assert ys[0] == pytest.approx((a * tz + 1) / (a * tp + 1), rel=1e-12)
    assert np.all(np.diff(ys) > 0) and ys[-1] < 1.0


def test_leadlag_equal_time_constants_is_identity() -> None:
    f = LeadLag(period=0.002, tau_zero=0.03, tau_pole=0.03)
    rng = np.random.default_rng(5)
    for _ in range(200):
        x = rng.normal(size=7)
        np.testing.assert_allclose(f(x), x, rtol=1e-12, atol=1e-12)


def test_leadlag_lag_attenuates_nyquist() -> None:
    T, tz, tp = 0.001, 0.005, 0.05
    lag = LeadLag(period=T, tau_zero=tz, tau_pole=tp)
    ident = LeadLag(period=T, tau_zero=tp, tau_pole=tp)
    xs = [np.array([(-1.0) ** k]) for k in range(2000)]
    y_lag = np.array([lag(x)[0] for x in xs])
    y_id = np.array([ident(x)[0] for x in xs])
    amp_lag = np.abs(y_lag[-100:]).max()
    amp_id = np.abs(y_id[-100:]).max()
    assert amp_id == pytest.approx(1.0, abs=1e-12)
    assert amp_lag < 0.5 * amp_id
    # Tustin maps s = ∞ to z = −1: the Nyquist gain is C(∞) = τz / τp.
    assert amp_lag == pytest.approx(tz / tp, rel=1e-6)


def test_leadlag_reset_restarts_from_steady_state() -> None:
    f = LeadLag(period=0.001, tau_zero=0.0, tau_pole=0.05)
    f(np.zeros(2))
    f(np.ones(2))
    f.reset()
    x = np.array([3.0, -1.0])
    np.testing.assert_allclose(f(x), x, atol=1e-15)


@pytest.mark.parametrize(
    ("period", "tau_zero", "tau_pole", "field"),
    [
        (0.001, -0.01, 0.05, "leadlag.tau_zero"),
        (0.001, 0.01, -0.05, "leadlag.tau_pole"),
        (-0.001, 0.01, 0.05, "leadlag.period"),
        (0.0, 0.01, 0.05, "leadlag.period"),
        (0.001, float("nan"), 0.05, "leadlag.tau_zero"),
        (0.001, 0.01, float("inf"), "leadlag.tau_pole"),
    ],
)
def test_leadlag_rejects_bad_parameters(
    period: float, tau_zero: float, tau_pole: float, field: str
) -> None:
    with pytest.raises(InvalidCommandError) as info:
        LeadLag(period=period, tau_zero=tau_zero, tau_pole=tau_pole)
    assert info.value.field == field
