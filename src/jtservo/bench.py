"""Servo-cycle benchmark: seed eq. (7) in jtservo, per term, and against a Robotics Toolbox peer.

:func:`run_bench` measures (wall-clock, ``time.perf_counter_ns`` around each single call,
on inputs drawn from a pool of random q near ``k1607.spec().ready_q`` and small random q̇):

1. One full world-frame eq. (7) cycle, ``JacobianTransposeServo.cycle(q, qd, command)``
   on ``k1607.nominal(with_gripper=True)`` with the packaged ``ServoParams``: input
   checks, forward kinematics, Jacobian, gravity, null-space projector, friction, joint
   limits and the law. Median and 99th percentile, µs.
2. Each term alone, next to the seed's Table 1 process times (NIST, "Implementation of a
   Jacobian-Transpose Algorithm", §3), with the ratio seed time / measured time.
3. Only if ``roboticstoolbox`` imports (the optional extra ``bench``:
   ``pip install -e '.[bench]'``): the same cycle written with the Robotics Toolbox for
   Python, a ``DHRobot`` of ``RevoluteMDH`` links built from the same ``ArmSpec`` (a, α, d,
   masses, CGs, inertias, tool length, gripper lumped on link 7), ``fkine``/``jacob0``/
   ``gravload``, ``I − pinv(J) J`` and the friction, joint-limit and PD terms in numpy.
   Before timing, the peer is checked to be the same model: its bare-arm gravity load at
   q = 0 must match the spec's check value, and its torques must match jtservo's on every
   pool sample. speedup_vs_peer = peer median / jtservo median.
4. Whether the targets (cycle median under 25 µs; at least 20× faster than the peer) were
   met on this machine.

A breakdown of the cycle's pieces, each timed alone, is measured as well (it need not sum
to the cycle: every piece pays its own call and timer overhead). :func:`format_report`
renders the result as text; ``benchmarks/servo_cycle.py`` and ``jtservo bench`` print it.

:func:`run_stability` is the other benchmark, ``jtservo bench --stability`` and
``benchmarks/stability_map.py``: the stability map of
:mod:`jtservo.experiments.stability` (the largest stable gains against the measured
around-the-loop time, lag-lead off and on), written as a figure, a JSON document and a
Markdown table.
"""

from __future__ import annotations

import gc
import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from jtservo._validate import finite_pair
from jtservo.exceptions import InvalidInputError, JtservoError
from jtservo.robot import k1607
from jtservo.robot.model import ArmModel, gripper_inertia, nullspace_projector_of
from jtservo.robot.spec import ArmSpec, RigidBodyInertia
from jtservo.servo import FREE_SPACE, JacobianTransposeServo, ServoCommand, ServoParams
from jtservo.servo.cartesian_error import world_error
from jtservo.servo.gains import Gains
from jtservo.servo.law import ServoOutput, WorldModel, world_model
from jtservo.servo.terms import nullspace_torque
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_mul
from jtservo.system import SystemConfig

if TYPE_CHECKING:
    from jtservo.experiments.stability import Grid

Array = NDArray[np.float64]

#: Called as ``progress(stages_done, stages_total)`` (the commands' progress convention).
Progress = Callable[[float, float], None]

#: How to install the peer comparison's dependency (the optional extra ``bench``).
INSTALL_HINT = "pip install -e '.[bench]'"

#: The spec's bare-arm gravity check value at q = 0, N·m (../shared/spec/k1607.md).
GRAVITY_CHECK_NM = np.array([0.0, -111.7655, 0.0, 25.1085, 0.0, 2.8293, 0.0])
GRAVITY_CHECK_TOL_NM = 1e-3

TARGET_CYCLE_MEDIAN_US = 25.0
TARGET_SPEEDUP = 20.0

Q_NOISE_RAD = 0.05  # σ of the noise added to ready_q
QD_SIGMA_RAD_S = 0.05  # σ of the joint velocities (the friction deadband is ±0.02 rad/s)

#: Defaults of :func:`run_bench`.
DEFAULT_SAMPLES = 20000
DEFAULT_BLOCKS = 10
DEFAULT_POOL = 512


#: This benchmark's term names for the seed's processes where they differ.
_PROCESS_OF_TERM = {"job_assignment_planning": "job_assigner"}


def seed_table1_ms(terms: Sequence[str]) -> dict[str, float]:
    """Seed Table 1, "Servo Process Execution Times", ms per cycle, for those of ``terms``
    that are seed processes.

    Read from the seed preset's modelled execution times (``system/data/
    seed.toml``, one source for the numbers), keyed by this benchmark's term names
    (``job_assignment_planning`` for the Job Assigner). Of :func:`term_benchmarks`' terms,
    the seven of Table 1 have a time.
    """
    seed = SystemConfig.load("seed").rcs.processes
    out: dict[str, float] = {}
    for key in terms:
        name = _PROCESS_OF_TERM.get(key, key)
        if name in seed:
            out[key] = round(seed[name].exec_s * 1e3, 3)
    return out


# -- timing ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Timing:
    """Distribution of one call's wall time.

    Attributes:
        median_us: median wall time of one call, µs.
        p99_us: 99th percentile, µs.
        iterations: number of timed calls.
    """

    median_us: float
    p99_us: float
    iterations: int

    @staticmethod
    def of(ns: NDArray[np.int64]) -> Timing:
        """The timing of wall times ``ns`` (one per call), ns."""
        return Timing(float(np.median(ns)) / 1e3, float(np.percentile(ns, 99)) / 1e3, ns.size)


def _samples(
    fn: Callable[..., object], pool: Sequence[tuple[Any, ...]], iterations: int, warmup: int
) -> NDArray[np.int64]:
    """Wall times, ns, of ``fn(*pool[i % len(pool)])`` call by call (lookup outside)."""
    n = len(pool)
    for i in range(warmup):
        fn(*pool[i % n])
    clock = time.perf_counter_ns
    ns = np.empty(iterations, dtype=np.int64)
    for i in range(iterations):
        args = pool[i % n]
        t0 = clock()
        fn(*args)
        ns[i] = clock() - t0
    return ns


def time_call(
    fn: Callable[..., object], pool: Sequence[tuple[Any, ...]], iterations: int, warmup: int
) -> Timing:
    """Median and p99 of ``fn`` over ``iterations`` calls after ``warmup`` untimed ones."""
    return Timing.of(_samples(fn, pool, iterations, warmup))


@dataclass(frozen=True)
class Interleaved:
    """One case timed in blocks alternating with other cases: all samples, and per block."""

    timing: Timing
    block_medians_us: list[float]


def time_interleaved(
    cases: Sequence[tuple[Callable[..., object], Sequence[tuple[Any, ...]], int, int]],
    blocks: int,
) -> list[Interleaved]:
    """Times each (fn, pool, iterations, warmup) case in ``blocks`` alternating blocks.

    On a shared machine the load drifts over seconds; alternating the cases block by block
    makes them see the same drift, so that their ratio is fair. The headline timing is over
    all samples of a case; the per-block medians show the drift.
    """
    parts: list[list[NDArray[np.int64]]] = [[] for _ in cases]
    for b in range(blocks):
        for k, (fn, pool, iterations, warmup) in enumerate(cases):
            n = iterations // blocks + (1 if b < iterations % blocks else 0)
            parts[k].append(_samples(fn, pool, max(n, 1), warmup if b == 0 else warmup // 10))
    return [
        Interleaved(Timing.of(np.concatenate(p)), [float(np.median(x)) / 1e3 for x in p])
        for p in parts
    ]


def _noop(*args: object) -> None:
    return None


# -- the Robotics Toolbox peer --------------------------------------------------------------


def _peer_modules() -> dict[str, ModuleType]:
    """The peer's imports: ``rtb``, ``spatialmath`` and ``smb`` (spatialmath.base).

    Raises:
        ImportError: roboticstoolbox (or spatialmath) is not installed.
    """
    import roboticstoolbox as rtb
    import spatialmath
    import spatialmath.base as smb

    return {"rtb": rtb, "spatialmath": spatialmath, "smb": smb}


def peer_available() -> bool:
    """Whether the Robotics Toolbox for Python imports (the optional extra ``bench``)."""
    try:
        _peer_modules()
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class PeerOutput:
    """The peer's eq. (7) terms, (7,) N·m each; ``tau`` is saturated, ``raw`` is not."""

    tau: Array
    raw: Array
    tau_task: Array
    tau_gravity: Array
    tau_fric: Array
    tau_jl: Array
    tau_ns: Array


def rtb_robot(spec: ArmSpec, with_gripper: bool) -> Any:
    """The arm as an rtb ``DHRobot`` of Craig-convention (modified DH) revolute links.

    Raises:
        ImportError: roboticstoolbox is not installed.
    """
    m = _peer_modules()
    rtb = m["rtb"]
    links = []
    for i in range(7):
        body = spec.links[i]
        if with_gripper and i == 6:
            body = RigidBodyInertia.combine([body, gripper_inertia(spec)])
        links.append(
            rtb.RevoluteMDH(
                a=float(spec.a[i]),
                alpha=float(spec.alpha[i]),
                d=float(spec.d[i]),
                m=body.mass,
                r=body.com,
                I=body.inertia,
                Jm=0.0,
                G=1.0,
                B=0.0,
                Tc=[0.0, 0.0],
            )
        )
    # rtb's ``gravity`` is the gravitational acceleration in the world frame (down is −Z);
    # gravload then returns the torque that holds the arm, as Pinocchio's does. The bare-arm
    # check in check_peer_gravity verifies the sign.
    return rtb.DHRobot(
        links,
        name=f"{spec.name}-rtb",
        tool=m["spatialmath"].SE3.Tz(spec.tool_length),
        gravity=[0.0, 0.0, -spec.gravity],
    )


class RtbPeer:
    """Seed eq. (7), world frame, on the Robotics Toolbox's standard API plus numpy."""

    def __init__(self, spec: ArmSpec, params: ServoParams, gains: Gains, command: ServoCommand):
        self.robot = rtb_robot(spec, with_gripper=True)
        self._trlog = _peer_modules()["smb"].trlog
        self.Kp = np.array(gains.Kp)
        self.Kv = np.array(gains.Kv)
        self.p_d = np.array(command.p_desired)
        self.R_d = np.array(command.R_desired)
        self.v_d = np.array(command.v_desired)
        f, jl, c = params.friction, params.joint_limits, params.centering
        self.c1, self.c2, self.v1, self.v2 = (np.array(x) for x in (f.c1, f.c2, f.v1, f.v2))
        self.l1, self.l2, self.k_jl = np.array(jl.l1), np.array(jl.l2), np.array(jl.k)
        self.k_ns, self.centre, self.ns_joint = c.k, c.centre, c.joint
        self.d_ns = float(getattr(c, "damping", 0.0))
        self.lim = np.array(params.torque_limit)
        self.eye = np.eye(7)

    def projector(self, J: Array) -> Array:
        """I − J⁺J with J⁺ = pinv(J) (SVD); J (6, 7), the result (7, 7)."""
        return np.asarray(self.eye - np.linalg.pinv(J) @ J)

    def rotation_error(self, R: Array) -> Array:
        """(3,) rotation vector of R_d·Rᵀ (world), rad, by spatialmath's ``trlog``."""
        return np.asarray(self._trlog(self.R_d @ R.T, twist=True))

    def cycle(self, q: Array, qd: Array) -> PeerOutput:
        """One eq. (7) cycle at q (7,) rad, q̇ (7,) rad/s."""
        robot = self.robot
        T = robot.fkine(q).A
        p, R = T[:3, 3], T[:3, :3]
        J = robot.jacob0(q)
        g = robot.gravload(q)
        P = self.projector(J)
        e = np.concatenate((self.p_d - p, self._trlog(self.R_d @ R.T, twist=True)))
        tau_task = J.T @ (self.Kp @ e + self.Kv @ (self.v_d - J @ qd))
        fric = np.where(qd > self.v1, self.c1, 0.0) + np.where(qd < self.v2, self.c2, 0.0)
        jl = np.where(q > self.l1, self.k_jl * (self.l1 - q), 0.0) + np.where(
            q < self.l2, self.k_jl * (self.l2 - q), 0.0
        )
        tau0 = -self.d_ns * qd
        tau0[self.ns_joint] -= self.k_ns * (q[self.ns_joint] - self.centre)
        ns = P @ tau0
        raw = tau_task + g + fric + jl + ns
        return PeerOutput(np.clip(raw, -self.lim, self.lim), raw, tau_task, g, fric, jl, ns)


# -- the benchmark --------------------------------------------------------------------------


@dataclass
class Setup:
    """The benchmark's servo, command and input pool.

    Attributes:
        spec: the K-1607's nominal data.
        model: the controller's world model, gripper lumped on link 7.
        params: the packaged servo parameters.
        servo: the servo under test.
        command: a world-mode free-space command near the ready pose.
        goal: the command's (p (3,) m, quaternion (4,) w, x, y, z).
        qs: the pool's joint angles, (7,) rad each.
        qds: the pool's joint velocities, (7,) rad/s each.
        wms: the world model at each of ``qs``.
    """

    spec: ArmSpec
    model: ArmModel
    params: ServoParams
    servo: JacobianTransposeServo
    command: ServoCommand
    goal: tuple[Array, Array]
    qs: list[Array]
    qds: list[Array]
    wms: list[WorldModel]


def make_setup(pool_size: int, seed: int) -> Setup:
    """The servo, a command near the ready pose and ``pool_size`` random (q, q̇) samples."""
    spec = k1607.spec()
    model = k1607.nominal(with_gripper=True)
    params = ServoParams.load(spec)
    servo = JacobianTransposeServo(model, params)
    p0, R0 = model.pose(spec.ready_q)
    # A goal a few cm and a few degrees from the ready pose, as during a free-space move.
    p_d = p0 + np.array([0.03, -0.02, 0.015])
    quat_d = quat_mul(quat_from_rotvec(np.array([0.03, -0.05, 0.04])), quat_from_matrix(R0))
    command = ServoCommand.cartesian(p_d, quat_d, FREE_SPACE)
    rng = np.random.default_rng(seed)
    qs = [spec.ready_q + rng.normal(0.0, Q_NOISE_RAD, 7) for _ in range(pool_size)]
    qds = [rng.normal(0.0, QD_SIGMA_RAD_S, 7) for _ in range(pool_size)]
    wms = [world_model(model, q) for q in qs]
    return Setup(spec, model, params, servo, command, (p_d, quat_d), qs, qds, wms)


def check_peer_gravity(spec: ArmSpec) -> dict[str, Any]:
    """rtb's bare-arm gravity load at q = 0 against the spec's value and jtservo's."""
    g_rtb = np.asarray(rtb_robot(spec, with_gripper=False).gravload(np.zeros(7)), dtype=float)
    g_jt = k1607.nominal().gravity(np.zeros(7))
    d_spec = float(np.abs(g_rtb - GRAVITY_CHECK_NM).max())
    d_jt = float(np.abs(g_rtb - g_jt).max())
    return {
        "rtb_gravload_q0_Nm": g_rtb.tolist(),
        "jtservo_gravity_q0_Nm": g_jt.tolist(),
        "max_abs_vs_spec_Nm": d_spec,
        "max_abs_vs_jtservo_Nm": d_jt,
        "ok": d_spec < GRAVITY_CHECK_TOL_NM and d_jt < GRAVITY_CHECK_TOL_NM,
    }


def check_peer_agreement(s: Setup, peer: RtbPeer) -> dict[str, Any]:
    """Max |peer − jtservo| over the pool: model quantities and every eq. (7) term."""
    diff: dict[str, float] = {
        k: 0.0
        for k in (
            "position_m",
            "rotation",
            "jacobian",
            "projector",
            "tau_task_Nm",
            "tau_gravity_Nm",
            "tau_fric_Nm",
            "tau_jl_Nm",
            "tau_ns_Nm",
            "task_plus_gravity_Nm",
            "raw_Nm",
            "tau_Nm",
        )
    }
    tau_scale = 0.0

    def upd(key: str, a: Array, b: Array) -> None:
        diff[key] = max(diff[key], float(np.abs(np.asarray(a) - np.asarray(b)).max()))

    for q, qd, wm in zip(s.qs, s.qds, s.wms, strict=True):
        out: ServoOutput = s.servo.cycle(q, qd, s.command)
        po = peer.cycle(q, qd)
        T = peer.robot.fkine(q).A
        J = np.asarray(peer.robot.jacob0(q))
        upd("position_m", T[:3, 3], wm.p_world_tool)
        upd("rotation", T[:3, :3], wm.R_world_tool)
        upd("jacobian", J, wm.J_world)
        upd("projector", peer.projector(J), wm.P)
        upd("tau_task_Nm", po.tau_task, out.tau_task)
        upd("tau_gravity_Nm", po.tau_gravity, out.tau_gravity)
        upd("tau_fric_Nm", po.tau_fric, out.tau_fric)
        upd("tau_jl_Nm", po.tau_jl, out.tau_jl)
        upd("tau_ns_Nm", po.tau_ns, out.tau_ns)
        upd("task_plus_gravity_Nm", po.tau_task + po.tau_gravity, out.tau_task + out.tau_gravity)
        jt_raw = out.tau_task + out.tau_gravity + out.tau_fric + out.tau_jl + out.tau_ns
        upd("raw_Nm", po.raw, jt_raw)
        upd("tau_Nm", po.tau, out.tau)
        tau_scale = max(tau_scale, float(np.abs(jt_raw).max()))
    return {"samples": len(s.qs), "max_abs": diff, "max_abs_tau_Nm": tau_scale}


def term_benchmarks(s: Setup, iters: int, warmup: int) -> dict[str, tuple[str, Timing]]:
    """Each term of the cycle alone: key → (label, timing)."""
    model, prm, servo, cmd = s.model, s.params, s.servo, s.command
    qpool = [(q,) for q in s.qs]
    p_d, quat_d = s.goal

    def intake(q: Array, qd: Array) -> None:
        finite_pair(("q", "qd"), q, qd, 7)

    cases: list[tuple[str, str, Callable[..., object], list[tuple[Any, ...]]]] = [
        (
            "job_assignment_planning",
            "command build: ServoCommand.cartesian (≈ Job Assignment/Planning)",
            ServoCommand.cartesian,
            [(p_d, quat_d, FREE_SPACE)],
        ),
        (
            "joint_feedback",
            "q, qd intake checks in cycle (≈ Joint Feedback)",
            intake,
            list(zip(s.qs, s.qds, strict=True)),
        ),
        (
            "execution",
            "Execution: servo.execute(q, qd, wm, cmd)",
            servo.execute,
            [(q, qd, wm, cmd) for q, qd, wm in zip(s.qs, s.qds, s.wms, strict=True)],
        ),
        ("gravity", "Gravity: model.gravity(q)", model.gravity, qpool),
        (
            "nullspace",
            "Nullspace: nullspace_projector_of(J)",
            nullspace_projector_of,
            [(wm.J_world,) for wm in s.wms],
        ),
        ("jacobian", "Jacobian: model.jacobian(q)", model.jacobian, qpool),
        ("forward_kinematics", "Forward Kinematics: model.pose(q)", model.pose, qpool),
        ("kinematics_pass", "fk + J in one pass: model.cartesian(q)", model.cartesian, qpool),
        (
            "world_model",
            "world_model(model, q): fk, J, gravity, projector",
            lambda q: world_model(model, q),
            qpool,
        ),
        ("friction", "friction: params.friction(qd)", prm.friction, [(qd,) for qd in s.qds]),
        ("joint_limits", "joint limits: params.joint_limits(q)", prm.joint_limits, qpool),
    ]
    return {key: (label, time_call(fn, pool, iters, warmup)) for key, label, fn, pool in cases}


def cycle_breakdown(s: Setup, iters: int, warmup: int) -> dict[str, float]:
    """Median µs of each piece inside cycle() and execute(), and of the raw library calls."""
    model, prm, cmd = s.model, s.params, s.command
    pm, pd, fid = model.model, model.data, model._tool_frame
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    gains = cmd.gains
    assert gains is not None
    Kp, Kv, v_d = gains.Kp, gains.Kv, cmd.v_desired
    lim = prm.torque_limit
    qpool = [(q,) for q in s.qs]
    both = list(zip(s.qs, s.qds, strict=True))
    wq = [(wm, q, qd) for wm, q, qd in zip(s.wms, s.qs, s.qds, strict=True)]
    e0 = world_error(cmd.p_desired, cmd.R_desired, s.wms[0].p_world_tool, s.wms[0].R_world_tool)
    t7 = np.ones(7)
    table = np.ones((6, 7))

    def intake(q: Array, qd: Array) -> None:
        finite_pair(("q", "qd"), q, qd, 7)

    def law(wm: WorldModel, q: Array, qd: Array) -> Array:
        return np.asarray(wm.J_world.T @ (Kp @ e0 + Kv @ (v_d - wm.J_world @ qd)))

    def ns(wm: WorldModel, q: Array, qd: Array) -> Array:
        return nullspace_torque(wm.P, prm.centering(q, qd))

    def tail(wm: WorldModel, q: Array, qd: Array) -> None:
        raw = t7 + wm.gravity + t7 + t7 + t7
        tau = np.clip(raw, -lim, lim)
        np.isfinite(tau).all()
        np.abs(raw) > lim  # noqa: B015 - timed for its cost

    def output(wm: WorldModel, q: Array, qd: Array) -> ServoOutput:
        return ServoOutput(table, t7, e0)

    def kin_raw(q: Array) -> None:
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacement(pm, pd, fid)
        pin.getFrameJacobian(pm, pd, fid, lwa)

    pieces: list[tuple[str, Callable[..., object], list[tuple[Any, ...]]]] = [
        ("cycle: intake checks (finite_pair)", intake, both),
        ("cycle: model.cartesian(q)", model.cartesian, qpool),
        ("cycle: model.gravity(q)", model.gravity, qpool),
        ("cycle: nullspace_projector_of(J)", nullspace_projector_of, [(w.J_world,) for w in s.wms]),
        (
            "cycle: WorldModel(...) construction",
            lambda w: WorldModel(w.q, w.p_world_tool, w.R_world_tool, w.J_world, w.gravity, w.P),
            [(w,) for w in s.wms],
        ),
        ("execute: params.friction(qd)", prm.friction, [(qd,) for qd in s.qds]),
        ("execute: params.joint_limits(q)", prm.joint_limits, qpool),
        (
            "execute: world_error (incl. pin.log3)",
            lambda w: world_error(cmd.p_desired, cmd.R_desired, w.p_world_tool, w.R_world_tool),
            [(w,) for w in s.wms],
        ),
        ("execute: Jᵀ(Kp e + Kv(v_d − J qd))", law, wq),
        ("execute: centering + P @ τ", ns, wq),
        ("execute: sum, clip, isfinite, |raw| > lim", tail, wq),
        ("execute: ServoOutput(...) construction", output, wq),
        ("raw: computeJointJacobians+updateFramePlacement+getFrameJacobian", kin_raw, qpool),
        (
            "raw: pin.computeGeneralizedGravity",
            lambda q: pin.computeGeneralizedGravity(pm, pd, q),
            qpool,
        ),
        (
            "raw: np.linalg.eigh(JᵀJ)",
            lambda J: np.linalg.eigh(J.T @ J),
            [(w.J_world,) for w in s.wms],
        ),
    ]
    return {name: time_call(fn, pool, iters, warmup).median_us for name, fn, pool in pieces}


def peer_terms(peer: RtbPeer, s: Setup, iters: int, warmup: int) -> dict[str, Timing]:
    """The peer's pieces alone: fkine, jacob0, gravload, the projector, trlog."""
    robot = peer.robot
    qpool = [(q,) for q in s.qs]
    jpool = [(np.asarray(robot.jacob0(q)),) for q in s.qs]
    return {
        "fkine": time_call(robot.fkine, qpool, iters, warmup),
        "jacob0": time_call(robot.jacob0, qpool, iters, warmup),
        "gravload": time_call(robot.gravload, qpool, iters, warmup),
        "I - pinv(J) J": time_call(peer.projector, jpool, iters, warmup),
        "trlog(R_d Rᵀ, twist=True)": time_call(
            peer.rotation_error, [(w.R_world_tool,) for w in s.wms], iters, warmup
        ),
    }


def versions(with_peer: bool) -> dict[str, str]:
    """The host and the library versions (rtb and spatialmath only ``with_peer``)."""
    out = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
    }
    if with_peer:
        m = _peer_modules()
        out["roboticstoolbox"] = m["rtb"].__version__
        out["spatialmath"] = m["spatialmath"].__version__
    out |= {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": str(os.cpu_count()),
    }
    return out


def _positive(name: str, value: int, least: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
        raise InvalidInputError(name, f"got {value!r}", f"an integer >= {least}")
    return int(value)


def _use_peer(peer: bool | None) -> bool:
    """Resolves ``peer`` (None: whether rtb imports); raises if asked for but missing."""
    if peer is False:
        return False
    try:
        _peer_modules()
    except ImportError as exc:
        if peer is None:
            return False
        raise JtservoError(
            f"the peer comparison needs the Robotics Toolbox for Python, which did not "
            f"import ({exc}); install it with {INSTALL_HINT}"
        ) from None
    return True


def run_bench(
    samples: int = DEFAULT_SAMPLES,
    peer: bool | None = None,
    progress: Progress | None = None,
    *,
    peer_samples: int | None = None,
    warmup: int | None = None,
    blocks: int = DEFAULT_BLOCKS,
    pool: int = DEFAULT_POOL,
    seed: int = 0,
) -> dict[str, Any]:
    """Times the servo cycle and each term beside seed Table 1, and optionally the rtb peer.

    Args:
        samples: timed calls per jtservo case (the full cycle and each term; the cycle
            breakdown uses a quarter, at least 1000).
        peer: compare with the Robotics Toolbox for Python: True requires it, False skips
            it, None (default) runs it if ``roboticstoolbox`` imports.
        progress: called as ``progress(done, total)`` with the stages done so far (set-up,
            the peer check, the full cycle, the terms, the breakdown, the peer's pieces;
            4 stages without the peer, 6 with it), first with done = 0.
        peer_samples: timed calls per peer case (default ``samples // 10``, at least 1).
        warmup: untimed calls before each case (default ``samples // 10``).
        blocks: alternating blocks in which the full cycle (and the peer's) is timed.
        pool: number of random (q, q̇) samples the calls cycle through.
        seed: random seed of the pool.

    Returns:
        A JSON-ready dict. Always: ``cycle_median_us``, ``cycle_p99_us``,
        ``cycle_iterations``, ``cycle_block_medians_us``, ``terms`` (key → ``label``,
        ``median_us``, ``p99_us``, ``seed_ms`` (Table 1, or None), ``seed_over_measured``
        (seed time / measured median, or None)), ``cycle_breakdown_median_us``,
        ``timer_overhead_median_us``, ``targets``, ``config``, ``versions`` (host and
        library versions), ``peer`` (whether the peer ran) and ``peer_skipped`` (why not,
        or None). With the peer: ``peer_cycle_median_us``, ``peer_cycle_p99_us``,
        ``peer_cycle_iterations``, ``peer_cycle_block_medians_us``, ``speedup_vs_peer``,
        ``speedup_vs_peer_best_blocks``, ``peer_terms``, ``peer_agreement_max_abs_Nm``,
        ``peer_agreement_relative``, ``peer_agreement``, ``peer_gravity_check``. Times are
        µs of wall time per call.

    Raises:
        InvalidInputError: a count is not a positive integer (``warmup`` may be 0).
        JtservoError: ``peer=True`` and roboticstoolbox does not import, or the peer is
            not the same model (its bare-arm gravity load differs from the spec's).
    """
    it = _positive("samples", samples)
    pit = max(it // 10, 1) if peer_samples is None else _positive("peer_samples", peer_samples)
    wu = it // 10 if warmup is None else _positive("warmup", warmup, least=0)
    blocks = _positive("blocks", blocks)
    pool = _positive("pool", pool)
    with_peer = _use_peer(peer)
    total = 6 if with_peer else 4
    done = [0]

    def step() -> None:
        if progress is not None:
            progress(done[0], total)
        done[0] += 1

    load_start = os.getloadavg()[0]
    step()  # set-up: the servo and the pool
    s = make_setup(pool, seed)
    both = list(zip(s.qs, s.qds, strict=True))
    overhead = time_call(_noop, both, it, wu)
    cycle_case = (lambda q, qd: s.servo.cycle(q, qd, s.command), both, it, wu)

    peer_result: dict[str, Any] = {}
    if with_peer:
        step()  # the peer is the same model
        grav = check_peer_gravity(s.spec)
        if not grav["ok"]:
            raise JtservoError(
                "rtb peer is not the same model: bare-arm gravload(0) = "
                f"{np.round(grav['rtb_gravload_q0_Nm'], 4)}, expected {GRAVITY_CHECK_NM}"
            )
        gains = s.command.gains
        assert gains is not None
        rtb_peer = RtbPeer(s.spec, s.params, gains, s.command)
        agree = check_peer_agreement(s, rtb_peer)
        pwu = min(wu, max(pit // 10, 10))
        step()  # the two full cycles, alternating
        jt_cycle, peer_cycle = time_interleaved(
            [cycle_case, (rtb_peer.cycle, both, pit, pwu)], blocks
        )
    else:
        step()  # the full cycle
        (jt_cycle,) = time_interleaved([cycle_case], blocks)
    cyc = jt_cycle.timing

    step()  # each term alone
    terms = term_benchmarks(s, it, wu)
    step()  # the pieces of the cycle
    breakdown = cycle_breakdown(s, max(it // 4, 1000), wu)
    table1 = seed_table1_ms(list(terms))

    if with_peer:
        step()  # the peer's pieces
        pterms = peer_terms(rtb_peer, s, pit, pwu)
        pcyc = peer_cycle.timing
        max_abs = agree["max_abs"]["raw_Nm"]
        peer_result = {
            "peer_cycle_median_us": pcyc.median_us,
            "peer_cycle_p99_us": pcyc.p99_us,
            "peer_cycle_iterations": pcyc.iterations,
            "speedup_vs_peer": pcyc.median_us / cyc.median_us,
            "peer_cycle_block_medians_us": peer_cycle.block_medians_us,
            "speedup_vs_peer_best_blocks": min(peer_cycle.block_medians_us)
            / min(jt_cycle.block_medians_us),
            "peer_terms": {
                k: {"median_us": t.median_us, "p99_us": t.p99_us} for k, t in pterms.items()
            },
            "peer_agreement_max_abs_Nm": max_abs,
            "peer_agreement_relative": max_abs / agree["max_abs_tau_Nm"],
            "peer_agreement": agree,
            "peer_gravity_check": grav,
        }
    step()  # done
    speedup = peer_result.get("speedup_vs_peer")
    return {
        "cycle_median_us": cyc.median_us,
        "cycle_p99_us": cyc.p99_us,
        "cycle_iterations": cyc.iterations,
        "cycle_block_medians_us": jt_cycle.block_medians_us,
        "peer": with_peer,
        "peer_skipped": None
        if with_peer
        else (
            "not requested (peer=False)"
            if peer is False
            else f"roboticstoolbox is not installed ({INSTALL_HINT})"
        ),
        **peer_result,
        "terms": {
            key: {
                "label": label,
                "median_us": t.median_us,
                "p99_us": t.p99_us,
                "seed_ms": table1.get(key),
                "seed_over_measured": (table1[key] * 1e3 / t.median_us if key in table1 else None),
            }
            for key, (label, t) in terms.items()
        },
        "cycle_breakdown_median_us": breakdown,
        "timer_overhead_median_us": overhead.median_us,
        "targets": {
            "cycle_median_us_below": TARGET_CYCLE_MEDIAN_US,
            "cycle_median_met": cyc.median_us < TARGET_CYCLE_MEDIAN_US,
            "speedup_at_least": TARGET_SPEEDUP,
            "speedup_met": None if speedup is None else speedup >= TARGET_SPEEDUP,
        },
        "config": {
            "iterations": it,
            "peer_iterations": pit if with_peer else None,
            "warmup": wu,
            "blocks": blocks,
            "pool": pool,
            "seed": seed,
            "q_noise_rad": Q_NOISE_RAD,
            "qd_sigma_rad_s": QD_SIGMA_RAD_S,
            "gc_enabled": gc.isenabled(),
            "load_average_1min_start": load_start,
            "load_average_1min_end": os.getloadavg()[0],
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
        },
        "versions": versions(with_peer),
    }


# -- the report -----------------------------------------------------------------------------


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def _span(xs: Sequence[float]) -> str:
    return f"{min(xs):.1f}–{max(xs):.1f}"


def format_report(r: dict[str, Any]) -> str:
    """The result of :func:`run_bench` as the text ``benchmarks/servo_cycle.py`` prints."""
    lines: list[str] = []
    out = lines.append
    v = r["versions"]
    with_peer = bool(r.get("peer"))
    rtb_v = f", rtb {v['roboticstoolbox']}" if with_peer else ""
    out(
        f"jtservo servo cycle, seed eq. (7), world mode — Python {v['python']}, numpy "
        f"{v['numpy']}, pinocchio {v['pinocchio']}{rtb_v}, "
        f"{v['cpu_count']} CPUs ({v['processor']})"
    )
    c = r["config"]
    peer_it = f" (peer {c['peer_iterations']})" if with_peer else ""
    out(
        f"{c['iterations']} iterations{peer_it}, warm-up {c['warmup']}, "
        f"pool of {c['pool']} (q = ready_q + N(0, {c['q_noise_rad']}), "
        f"qd ~ N(0, {c['qd_sigma_rad_s']})); timer overhead {r['timer_overhead_median_us']:.3f} µs"
    )
    out(
        f"1-min load average {c['load_average_1min_start']:.2f} at start, "
        f"{c['load_average_1min_end']:.2f} at end (other processes share these CPUs)"
    )
    out("")
    out(f"{'':46}{'median µs':>11}{'p99 µs':>10}")
    rows = [("full cycle: servo.cycle(q, qd, cmd)", "cycle")]
    if with_peer:
        rows.append(("rtb peer cycle", "peer_cycle"))
    for name, key in rows:
        out(f"{name:46}{r[key + '_median_us']:11.2f}{r[key + '_p99_us']:10.2f}")
    if with_peer:
        out(f"speedup vs peer: {r['speedup_vs_peer']:.1f}×")
        out(
            f"the two cycles alternate in {c['blocks']} blocks; block medians, µs: jtservo "
            f"{_span(r['cycle_block_medians_us'])}, peer "
            f"{_span(r['peer_cycle_block_medians_us'])}"
            f" (best-block speedup {r['speedup_vs_peer_best_blocks']:.1f}×)"
        )
    else:
        out(
            f"timed in {c['blocks']} blocks; block medians, µs: "
            f"{_span(r['cycle_block_medians_us'])}"
        )
        out(f"peer comparison skipped: {r.get('peer_skipped')}")
    out("")
    out("Terms alone, against seed Table 1:")
    out(f"{'term':68}{'median µs':>10}{'p99 µs':>9}{'seed ms':>9}{'seed/meas':>11}")
    for t in r["terms"].values():
        out(
            f"{t['label']:68}{t['median_us']:10.2f}{t['p99_us']:9.2f}"
            f"{_fmt(t['seed_ms'], '.1f'):>9}{_fmt(t['seed_over_measured'], ',.0f'):>11}"
        )
    out("")
    out("Cycle breakdown (each piece timed alone, median µs):")
    for name, us in r["cycle_breakdown_median_us"].items():
        out(f"  {name:70}{us:8.2f}")
    if with_peer:
        out("")
        out("rtb peer pieces (median µs):")
        for name, tp in r["peer_terms"].items():
            out(f"  {name:70}{tp['median_us']:8.2f}")
        out("")
        g = r["peer_gravity_check"]
        g_rtb = np.array2string(np.array(g["rtb_gravload_q0_Nm"]), precision=4, suppress_small=True)
        out(
            f"peer gravity check, bare arm at q = 0: rtb gravload = {g_rtb}"
            f" N·m; |Δ| vs spec {g['max_abs_vs_spec_Nm']:.1e}, vs jtservo "
            f"{g['max_abs_vs_jtservo_Nm']:.1e} -> {'OK' if g['ok'] else 'FAIL'}"
        )
        a = r["peer_agreement"]
        out(f"peer agreement over {a['samples']} samples, max |peer − jtservo|:")
        for k, d in a["max_abs"].items():
            out(f"  {k:24}{d:.2e}")
        out(
            f"  eq. (7) torque: {r['peer_agreement_max_abs_Nm']:.2e} N·m "
            f"({r['peer_agreement_relative']:.1e} of max |τ| = {a['max_abs_tau_Nm']:.1f} N·m)"
        )
    out("")
    t = r["targets"]
    out(
        f"target: cycle median < {t['cycle_median_us_below']:.0f} µs: "
        f"{'MET' if t['cycle_median_met'] else 'NOT MET'} ({r['cycle_median_us']:.2f} µs)"
    )
    if with_peer:
        out(
            f"target: speedup vs peer >= {t['speedup_at_least']:.0f}×: "
            f"{'MET' if t['speedup_met'] else 'NOT MET'} ({r['speedup_vs_peer']:.1f}×)"
        )
    else:
        out(f"target: speedup vs peer >= {t['speedup_at_least']:.0f}×: not measured")
    return "\n".join(lines)


# -- the stability map ----------------------------------------------------------------------

#: The files :func:`run_stability` writes in its folder.
STABILITY_FILES = ("stability_map.png", "stability_map.json", "stability_map.md")


def run_stability(
    out: str | Path,
    quick: bool = False,
    progress: Progress | None = None,
    *,
    grid: Grid | None = None,
) -> dict[str, Any]:
    """The stability map (:func:`jtservo.experiments.stability.stability_map`), saved.

    Args:
        out: folder for ``stability_map.png`` (the figure), ``stability_map.json`` (the
            whole document, every run's verdict included) and ``stability_map.md`` (the
            table); created if missing.
        quick: the quick grid (:data:`~jtservo.experiments.stability.QUICK_GRID`: two
            loop times, the rotational Kv only, 2 s after the step) instead of the full
            one; ignored when ``grid`` is given.
        progress: called as ``progress(runs_done, runs_at_most)``.
        grid: a :class:`~jtservo.experiments.stability.Grid` (default: the full grid).

    Returns:
        The map's JSON-ready document with ``files`` added (the three paths) and
        ``table`` (the Markdown table).
    """
    # Imported here: the map needs the simulator, the servo-cycle benchmark does not.
    from jtservo.experiments.stability import QUICK_GRID, Grid, markdown_table, stability_map
    from jtservo.figures.stability import stability_map_figure

    if grid is None:
        grid = QUICK_GRID if quick else Grid()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    doc = stability_map(grid, progress)
    png, js, md = (folder / f for f in STABILITY_FILES)
    stability_map_figure(doc, png)
    table = markdown_table(doc)
    md.write_text(table + "\n", encoding="utf-8")
    doc["files"] = [str(png), str(js), str(md)]
    doc["table"] = table
    js.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return doc
