"""Every row of the compiled Execution kernel's torque table against the numpy terms.

``_kernels.execute`` computes seed eq. (7) in one compiled loop and fills a (6, 7) table,
rows τ, τ_task, τ_fric, τ_jl, τ_ns, τ_raw. ``servo/terms.py`` has the same terms as plain
numpy (eqs. (4)–(6)). The law tests check the composed torque at a few poses, where a
missing or mis-branched term can hide; here each row of ``ServoOutput.terms`` is compared
with its own reference, at states drawn so that every example takes every branch:

- q: one joint each below the lower soft limit (far, and by one ulp), on it, between the
  limits, on the upper one, and above it (by one ulp, and far), eq. (5);
- q̇: seven of nine places around the deadband (far above v1, one ulp above, on, one ulp
  below v1; inside; one ulp above, on, one ulp below v2; far below), eq. (4);
- at least three joints saturated and three not;
- the self-motion vector on or off, and the lag-lead filter on (with a past) or off.

Each mode that reaches the kernel gets its own tests, since each hands it a different
Jacobian, error and gains (law.py, ``JacobianTransposeServo._task``); float mode does not
reach the kernel and is checked on its own. A row that only selects or copies (τ_fric, and
τ against clip(τ_raw)) must match exactly; one that sums must match to 1e-9 of the sum of
its summands' magnitudes, per joint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from jtservo import _kernels
from jtservo.robot import k1607
from jtservo.servo import (
    Gains,
    JacobianTransposeServo,
    LeadLag,
    ServoCommand,
    ServoOutput,
    ServoParams,
    WorldModel,
    world_model,
)
from jtservo.servo.cartesian_error import (
    differential_change,
    to_object_frame,
    tool_error,
    world_error,
)
from jtservo.servo.terms import (
    FrictionDeadband,
    JointCentering,
    JointLimitSprings,
    nullspace_torque,
)
from jtservo.spatial import quat_conj, quat_from_matrix, quat_from_rotvec, quat_mul, quat_to_matrix

Array = NDArray[np.float64]

SPEC = k1607.spec()
MODEL = k1607.nominal(with_gripper=True)
BASE = ServoParams.load(SPEC)

# Kernel and reference do the same arithmetic in a different order (loops against BLAS),
# so they agree to a few ulps of the largest summand; 1e-9 of that bound is far above the
# rounding and far below any missing or mis-signed term.
TOL = 1e-9
# Example count per test: 6 rows × 6 modes of tests share the time budget.
EXAMPLES = 30

MODES = ("world", "tool", "object", "elbow", "joint_cartesian_gains", "joint_joint_gains")
Q_PLACES = ("below", "ulp_below", "at_lower", "between", "at_upper", "ulp_above", "above")
QD_PLACES = (
    "far_above",
    "ulp_above_v1",
    "at_v1",
    "ulp_below_v1",
    "inside",
    "ulp_above_v2",
    "at_v2",
    "ulp_below_v2",
    "far_below",
)
# Gain scales (diagonal of the SPD matrices drawn), in the range the seed used (§4.1).
CART_KP = [4000.0] * 3 + [700.0] * 3
CART_KV = [200.0] * 3 + [30.0] * 3
ELBOW_KP, ELBOW_KV = 100.0, 20.0
JOINT_KP = [600.0, 600.0, 300.0, 300.0, 100.0, 100.0, 50.0]
JOINT_KV = [60.0, 60.0, 30.0, 30.0, 10.0, 10.0, 5.0]

KERNEL_SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,  # the first example of a new array signature compiles the kernel
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _vec(lo: float, hi: float, n: int = 7) -> st.SearchStrategy[Array]:
    # A tuple of floats costs hypothesis a third of what hypothesis.extra.numpy.arrays does.
    return st.tuples(*[st.floats(lo, hi)] * n).map(lambda x: np.array(x, dtype=np.float64))


@dataclass(frozen=True)
class Case:
    """One drawn state: the servo's parameters, the measured state and the command's parts."""

    mode: str
    q: Array
    qd: Array
    qd_prev: Array  # q̇ of one earlier cycle, so that a lag-lead filter has a past
    friction: FrictionDeadband
    springs: JointLimitSprings
    centering: JointCentering
    leadlag: tuple[float, float] | None
    gains: Gains
    saturate: NDArray[np.bool_]  # joints whose limit is set below |τ_raw|
    limit_factor: Array  # torque limit = factor × |τ_raw| of the reference
    dp: Array  # goal position offset from the tool, m
    rotvec: Array  # goal rotation from the tool's, rad
    v_d: Array  # reference twist (6,)
    p_o: Array  # object frame position
    rotvec_o: Array  # object frame rotation
    dpsi: float  # elbow-angle error, rad, |dpsi| < π so the wrap is unambiguous
    psi_rate: float
    dq: Array  # joint-mode goal offset
    qd_d: Array  # joint-mode reference rate


def _spd(rng: np.random.Generator, scale: list[float]) -> Array:
    """A symmetric PSD matrix with coupling, S^½ (diag(d) + B Bᵀ) S^½."""
    n = len(scale)
    B = rng.uniform(-0.5, 0.5, (n, 2))
    s = np.sqrt(np.asarray(scale))
    M = s[:, None] * (np.diag(rng.uniform(0.0, 1.0, n)) + B @ B.T) * s[None, :]
    return 0.5 * (M + M.T)  # exactly symmetric, as Gains requires


def _gains(rng: np.random.Generator, mode: str) -> Gains:
    if mode == "elbow":
        return Gains(_spd(rng, [*CART_KP, ELBOW_KP]), _spd(rng, [*CART_KV, ELBOW_KV]))
    if mode == "joint_joint_gains":
        return Gains(_spd(rng, JOINT_KP), _spd(rng, JOINT_KV))
    return Gains(_spd(rng, CART_KP), _spd(rng, CART_KV))


def _place_q(place: str, l2: float, l1: float, d: float, u: float) -> float:
    return {
        "below": l2 - d,
        "ulp_below": np.nextafter(l2, -np.inf),
        "at_lower": l2,
        "between": l2 + u * (l1 - l2),
        "at_upper": l1,
        "ulp_above": np.nextafter(l1, np.inf),
        "above": l1 + d,
    }[place]


def _place_qd(place: str, v2: float, v1: float, d: float, u: float) -> float:
    return {
        "far_above": v1 + d,
        "ulp_above_v1": np.nextafter(v1, np.inf),
        "at_v1": v1,
        "ulp_below_v1": np.nextafter(v1, -np.inf),
        "inside": v2 + u * (v1 - v2),
        "ulp_above_v2": np.nextafter(v2, np.inf),
        "at_v2": v2,
        "ulp_below_v2": np.nextafter(v2, -np.inf),
        "far_below": v2 - d,
    }[place]


# Strategies built once: building them anew in every draw costs as much as drawing.
LIMIT_INSET = _vec(0.0, 0.5)
SPRING_K = _vec(1.0, 5000.0)
C1_ = _vec(0.05, 3.0)
C2_ = _vec(-3.0, -0.05)
V1_ = _vec(0.0, 0.05)
V2_ = _vec(-0.05, 0.0)
OFF = st.just(0.0)
CENTERING = st.builds(
    JointCentering, OFF | st.floats(1.0, 200.0), st.floats(-1.0, 1.0),
    OFF | st.floats(1.0, 100.0), st.integers(0, 6),
)  # fmt: skip
LEADLAG = st.none() | st.tuples(st.floats(0.0, 0.02), st.floats(0.0, 0.02))
SEED = st.integers(0, 2**63 - 1)


@st.composite
def cases(draw: st.DrawFn, mode: str) -> Case:
    # Hypothesis draws everything that picks a branch or sits on one's edge: the
    # parameters of eqs. (4)–(6), where each joint is, self-motion and filter on or off,
    # which joints saturate. The rest only scales the terms (gains, goal, distances from
    # the edges); a seeded generator draws it at a fraction of hypothesis' cost per float.
    # Soft limits moved in from the packaged ones by different amounts, so l1 ≠ −l2.
    l1 = BASE.joint_limits.l1 - draw(LIMIT_INSET)
    l2 = BASE.joint_limits.l2 + draw(LIMIT_INSET)
    springs = JointLimitSprings(l1, l2, draw(SPRING_K))
    # c1 ≠ −c2 and v1 ≠ −v2, so that swapping the two sides changes the torque.
    friction = FrictionDeadband(draw(C1_), draw(C2_), draw(V1_), draw(V2_))
    # A permutation puts every place of q in every example, and 7 of the 9 places of q̇.
    q_places = draw(st.permutations(Q_PLACES))
    qd_places = draw(st.permutations(QD_PLACES))[:7]
    centering = draw(CENTERING)
    leadlag = draw(LEADLAG)
    saturate = np.array(draw(st.permutations([True] * 3 + [False] * 3 + [draw(st.booleans())])))
    rng = np.random.default_rng(draw(SEED))
    u = rng.uniform
    q_off, q_frac, qd_off, qd_frac = u(1e-3, 0.4, 7), u(0, 1, 7), u(1e-3, 1.0, 7), u(0, 1, 7)
    v1, v2 = friction.v1, friction.v2
    q = np.array([_place_q(q_places[j], l2[j], l1[j], q_off[j], q_frac[j]) for j in range(7)])
    qd = np.array([_place_qd(qd_places[j], v2[j], v1[j], qd_off[j], qd_frac[j]) for j in range(7)])
    return Case(
        mode=mode,
        q=q,
        qd=qd,
        qd_prev=u(-1.0, 1.0, 7),
        friction=friction,
        springs=springs,
        centering=centering,
        leadlag=leadlag,
        gains=_gains(rng, mode),
        saturate=saturate,
        limit_factor=np.where(saturate, u(0.1, 0.9, 7), u(1.1, 10.0, 7)),
        dp=u(-0.2, 0.2, 3),
        rotvec=u(-0.8, 0.8, 3),
        v_d=u(-0.3, 0.3, 6),
        p_o=u(-1.0, 1.0, 3),
        rotvec_o=u(-1.8, 1.8, 3),
        dpsi=u(-3.0, 3.0),
        psi_rate=u(-0.5, 0.5),
        dq=u(-0.3, 0.3, 7),
        qd_d=u(-0.3, 0.3, 7),
    )


def _command(case: Case, wm: WorldModel) -> ServoCommand:
    """The command for the case's mode, its goal placed relative to the current pose."""
    p_d = wm.p_world_tool + case.dp
    quat_d = quat_mul(quat_from_rotvec(case.rotvec), quat_from_matrix(wm.R_world_tool))
    g = case.gains
    if case.mode in ("world", "tool"):
        return ServoCommand.cartesian(p_d, quat_d, g, velocity=case.v_d, frame=case.mode)
    if case.mode == "object":
        quat_o = quat_from_rotvec(case.rotvec_o)
        R_o = quat_to_matrix(quat_o)
        return ServoCommand.cartesian(
            R_o.T @ (p_d - case.p_o),
            quat_mul(quat_conj(quat_o), quat_d),
            g,
            velocity=case.v_d,
            frame="object",
            object_pose=(case.p_o, quat_o),
        )
    if case.mode == "elbow":
        psi_d = math.remainder(wm.elbow + case.dpsi, 2.0 * math.pi)
        return ServoCommand.elbow(
            p_d, quat_d, psi_d, g, velocity=case.v_d, elbow_rate=case.psi_rate
        )
    return ServoCommand.joint(case.q + case.dq, g, qd_desired=case.qd_d)


@dataclass(frozen=True)
class Reference:
    """The numpy terms, and per joint a bound on the size of what each row sums."""

    error: Array
    task: Array
    fric: Array
    jl: Array
    ns: Array
    raw: Array
    task_scale: Array
    jl_scale: Array
    ns_scale: Array
    raw_scale: Array
    use_ns: bool


def _reference(case: Case, wm: WorldModel, cmd: ServoCommand) -> Reference:
    """Seed eq. (7) in numpy from the terms, with J, e and ẋ_d as law.py forms them per mode.

    τ_task = Jᵀ{Kp e + Kv(ẋ_d − ẋ)}, ẋ = J q̇ (eq. 2) or its lag-lead filtered value;
    τ_raw = τ_task + τ_gravity + τ_fric (eq. 4) + τ_jl (eq. 5) + τ_ns (eq. 6).
    """
    p, R, Jw = wm.p_world_tool, wm.R_world_tool, wm.J_world
    Kp, Kv = case.gains.Kp, case.gains.Kv
    # World, tool and object modes add eq. (6) whenever the self-motion vector can be non-zero.
    use_ns = case.centering.k > 0.0 or case.centering.damping > 0.0
    if case.mode == "world":
        J, err, v_d = Jw, world_error(cmd.p_desired, cmd.R_desired, p, R), cmd.v_desired
    elif case.mode == "tool":
        D = differential_change(R.T)
        J, err, v_d = D @ Jw, tool_error(cmd.p_desired, cmd.R_desired, p, R), D @ cmd.v_desired
    elif case.mode == "object":
        p_o, R_o = to_object_frame(cmd.R_world_object, cmd.p_world_object, p, R)
        J = differential_change(cmd.R_world_object.T) @ Jw
        err, v_d = world_error(cmd.p_desired, cmd.R_desired, p_o, R_o), cmd.v_desired
    elif case.mode == "elbow":  # eq. (8) has no τ_ns
        assert wm.J_elbow is not None
        J = np.vstack((Jw, wm.J_elbow))
        err = np.append(world_error(cmd.p_desired, cmd.R_desired, p, R), case.dpsi)
        v_d = np.append(cmd.v_desired, cmd.elbow_rate_desired)
        use_ns = False
    else:  # joint PD: J = I; 6×6 gains become K1 = JᵀKpJ, K2 = JᵀKvJ, with eq. (6) on
        J, err, v_d = np.eye(7), cmd.q_desired - case.q, cmd.qd_desired
        use_ns = case.mode == "joint_cartesian_gains"
        if use_ns:
            Kp, Kv = Jw.T @ Kp @ Jw, Jw.T @ Kv @ Jw
    xdot = J @ case.qd
    if case.leadlag is not None:  # the same filter, fed the same two cycles as the servo
        lag = LeadLag(BASE.period, *case.leadlag)
        lag(J @ case.qd_prev)
        xdot = lag(J @ case.qd)
    task = J.T @ (Kp @ err + Kv @ (v_d - xdot))
    fric = case.friction(case.qd)
    jl = case.springs(case.q)
    tau0 = case.centering(case.q, case.qd) if use_ns else np.zeros(7)
    ns = nullspace_torque(wm.P, tau0)
    raw = task + wm.gravity + fric + jl + ns
    # Per joint, the sum of the magnitudes of what each row adds up: rounding scales with it.
    a = np.abs
    task_scale = a(J).T @ (a(Kp) @ a(err) + a(Kv) @ (a(v_d) + a(xdot)))
    jl_scale = case.springs.k * (a(case.q) + a(case.springs.l1) + a(case.springs.l2))
    ns_scale = a(wm.P) @ a(tau0)
    raw_scale = task_scale + a(wm.gravity) + a(fric) + jl_scale + ns_scale
    return Reference(
        err, task, fric, jl, ns, raw, task_scale, jl_scale, ns_scale, raw_scale, use_ns
    )


def _run(case: Case) -> tuple[ServoOutput, Reference, Array]:
    """The servo's table for the case, through the public API, with the reference and limits."""
    wm = world_model(MODEL, case.q, elbow=case.mode == "elbow")
    cmd = _command(case, wm)
    ref = _reference(case, wm, cmd)
    # Limits from the reference's τ_raw put the drawn joints in and out of saturation.
    limit = case.limit_factor * np.maximum(np.abs(ref.raw), 1e-3)
    params = ServoParams(
        period=BASE.period,
        friction=case.friction,
        joint_limits=case.springs,
        centering=case.centering,
        torque_limit=limit,
        leadlag=case.leadlag,
    )
    servo = JacobianTransposeServo(MODEL, params)
    if case.leadlag is not None:
        servo.execute(case.q, case.qd_prev, wm, cmd)  # same mode: the filter keeps this past
    out = servo.execute(case.q, case.qd, wm, cmd)
    event(f"self-motion {'on' if ref.use_ns else 'off'}")
    event(f"lag-lead {'on' if case.leadlag is not None else 'off'}")
    return out, ref, limit


def _assert_row(name: str, got: Array, want: Array, allowed: Array | float) -> None:
    """|got − want| <= allowed at every joint (NaN fails; allowed 0 asks for equality)."""
    allowed = np.broadcast_to(allowed, got.shape)
    ok = np.abs(got - want) <= allowed
    if not ok.all():
        bad = np.flatnonzero(~ok)
        # One line, so that the failure summary says which row and joints and by how much.
        raise AssertionError(
            f"{name} differs at joints {bad.tolist()}: kernel {got[bad]}, "
            f"reference {want[bad]}, allowed ±{allowed[bad]}"
        )


mode_param = pytest.mark.parametrize("mode", MODES)


@mode_param
@KERNEL_SETTINGS
@given(data=st.data())
def test_fric_row_is_the_eq4_deadband(mode: str, data: st.DataObject) -> None:
    """FRIC is FrictionDeadband(q̇): c1 above v1, zero on [v2, v1], c2 below v2, per joint."""
    out, ref, _ = _run(data.draw(cases(mode)))
    # The row selects a parameter, no arithmetic: it must be bit-identical.
    _assert_row("FRIC row", out.terms[_kernels.FRIC], ref.fric, 0.0)


@mode_param
@KERNEL_SETTINGS
@given(data=st.data())
def test_jl_row_is_the_eq5_springs(mode: str, data: st.DataObject) -> None:
    """JL is JointLimitSprings(q): k(l1 − q) above l1, zero on [l2, l1], k(l2 − q) below l2."""
    out, ref, _ = _run(data.draw(cases(mode)))
    _assert_row("JL row", out.terms[_kernels.JL], ref.jl, TOL * ref.jl_scale)


@mode_param
@KERNEL_SETTINGS
@given(data=st.data())
def test_ns_row_is_the_eq6_projected_self_motion(mode: str, data: st.DataObject) -> None:
    """NS is nullspace_torque(P, JointCentering(q, q̇)) where the mode uses eq. (6), else 0."""
    out, ref, _ = _run(data.draw(cases(mode)))
    # Where eq. (6) is off the reference τ₀ and its scale are zero: the row must be exactly 0.
    _assert_row("NS row", out.terms[_kernels.NS], ref.ns, TOL * ref.ns_scale)


@mode_param
@KERNEL_SETTINGS
@given(data=st.data())
def test_task_row_is_jacobian_transpose_pd(mode: str, data: st.DataObject) -> None:
    """TASK is Jᵀ{Kp e + Kv(ẋ_d − ẋ)} with the mode's J, e, ẋ_d, gains and ẋ (eqs. 2, 3, 8)."""
    out, ref, _ = _run(data.draw(cases(mode)))
    # The error is the kernel's input; checking it first tells an error fault from a TASK one.
    _assert_row("task error", out.error, ref.error, 1e-12)
    _assert_row("TASK row", out.terms[_kernels.TASK], ref.task, TOL * ref.task_scale)


@mode_param
@KERNEL_SETTINGS
@given(data=st.data())
def test_raw_row_is_the_eq7_sum(mode: str, data: st.DataObject) -> None:
    """RAW is τ_task + τ_gravity + τ_fric + τ_jl + τ_ns, every term from its numpy reference."""
    out, ref, _ = _run(data.draw(cases(mode)))
    _assert_row("RAW row", out.terms[_kernels.RAW], ref.raw, TOL * ref.raw_scale)


@mode_param
@KERNEL_SETTINGS
@given(data=st.data())
def test_tau_row_is_raw_saturated_at_the_limits(mode: str, data: st.DataObject) -> None:
    """TAU is clip(τ_raw, −limit, limit): of the reference τ_raw, and exactly of the RAW row."""
    case = data.draw(cases(mode))
    out, ref, limit = _run(case)
    tau, raw = out.terms[_kernels.TAU], out.terms[_kernels.RAW]
    _assert_row("TAU row vs clip(RAW row)", tau, np.clip(raw, -limit, limit), 0.0)
    # clip is 1-Lipschitz, so the reference τ_raw's tolerance carries over.
    _assert_row("TAU row", tau, np.clip(ref.raw, -limit, limit), TOL * ref.raw_scale)
    # The case really saturates the joints it meant to (|τ_raw| >= 1e-3 N·m), and no others.
    big = np.abs(ref.raw) >= 1e-3
    _assert_row("saturated", out.saturated[big] * 1.0, case.saturate[big] * 1.0, 0.0)


@KERNEL_SETTINGS
@given(
    q=_vec(-2.5, 2.5),
    qd=_vec(-1.0, 1.0),
    saturate=st.permutations([True] * 3 + [False] * 4),
    sat_factor=_vec(0.1, 0.9),
    free_factor=_vec(1.1, 10.0),
)
def test_float_mode_table_is_saturated_gravity_only(
    q: Array, qd: Array, saturate: list[bool], sat_factor: Array, free_factor: Array
) -> None:
    """Float mode (law.py's numpy path, not the kernel): RAW = τ_gravity, TAU = clip(RAW), the
    other rows zero."""
    wm = world_model(MODEL, q)
    g = wm.gravity
    limit = np.where(saturate, sat_factor, free_factor) * np.maximum(np.abs(g), 1e-3)
    servo = JacobianTransposeServo(MODEL, ServoParams.load(SPEC, torque_limit=limit))
    out = servo.execute(q, qd, wm, ServoCommand.float_mode())
    _assert_row("RAW row", out.terms[_kernels.RAW], g, 0.0)
    _assert_row("TAU row", out.terms[_kernels.TAU], np.clip(g, -limit, limit), 0.0)
    for name in ("TASK", "FRIC", "JL", "NS"):
        _assert_row(f"{name} row", out.terms[getattr(_kernels, name)], np.zeros(7), 0.0)
