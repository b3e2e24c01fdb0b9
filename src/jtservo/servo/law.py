"""The Servo Level control law, seed eqs. (1) to (8), composed from its terms each cycle.

The law is split the way the seed splits it into processes (§3): :func:`world_model`
computes what the Forward Kinematics, Jacobian, Gravity and Nullspace processes would
(possibly at slower rates), and :meth:`JacobianTransposeServo.execute` is the Execution
process, which combines those with the command. :meth:`JacobianTransposeServo.cycle`
does both, fresh, for a single-rate loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo import _kernels
from jtservo._validate import finite_pair
from jtservo.robot.model import ArmModel, nullspace_projector_of
from jtservo.servo.cartesian_error import (
    differential_change,
    to_object_frame,
    tool_error,
    world_error,
)
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.exceptions import NonFiniteTorqueError, ServoError
from jtservo.servo.gains import to_joint_space
from jtservo.servo.leadlag import LeadLag
from jtservo.servo.params import ServoParams

Array = NDArray[np.float64]


# WorldModel and ServoOutput are made every cycle; plain slotted dataclasses cost a
# quarter of frozen ones to build. Treat them as read-only values all the same.
@dataclass(slots=True)
class WorldModel:
    """What the world-modelling processes give Execution for one configuration q.

    Attributes:
        q: (7,) the joint angles these values were computed at, rad.
        p_world_tool: (3,) tool position, m (eq. 2).
        R_world_tool: (3, 3) tool orientation.
        J_world: (6, 7) world Jacobian.
        gravity: (7,) τ_gravity, N·m.
        P: (7, 7) null-space projector I − J⁺J (eq. 6).
        elbow: elbow angle ψ, rad.
        J_elbow: (7,) dψ/dq.
        J_tool: (6, 7) the end-effector Jacobian, when a process computed it (tool mode
            then uses it in place of D·J_world).
    """

    q: Array
    p_world_tool: Array
    R_world_tool: Array
    J_world: Array
    gravity: Array
    P: Array
    elbow: float = 0.0
    J_elbow: Array | None = None
    J_tool: Array | None = None


def world_model(model: ArmModel, q: Array, elbow: bool = False) -> WorldModel:
    """Computes fk, J, τ_gravity, the projector and (optionally) the elbow angle at q."""
    p, R, J = model.cartesian(q)
    psi, row = model.elbow_after_cartesian() if elbow else (0.0, None)
    g = model.gravity_unchecked(q)
    return WorldModel(q, p, R, J, g, nullspace_projector_of(J), psi, row)


@dataclass(slots=True)
class ServoOutput:
    """One cycle's result. Torques are (7,) N·m, read through the properties.

    Attributes:
        terms: (6, 7) the kernel's table, rows τ, τ_task, τ_fric, τ_jl, τ_ns, τ_raw.
        tau_gravity: (7,) τ_gravity.
        error: the task error, (6,) or (7,) or joint (7,).
    """

    terms: Array
    tau_gravity: Array
    error: Array

    @property
    def tau(self) -> Array:
        """The command sent, saturated at the torque limits."""
        return self.terms[_kernels.TAU]

    @property
    def tau_task(self) -> Array:
        """Jᵀ{Kp e + Kv(ẋ_d − ẋ)}, or the joint PD term."""
        return self.terms[_kernels.TASK]

    @property
    def tau_fric(self) -> Array:
        """Friction compensation, eq. (4)."""
        return self.terms[_kernels.FRIC]

    @property
    def tau_jl(self) -> Array:
        """Joint-limit springs, eq. (5)."""
        return self.terms[_kernels.JL]

    @property
    def tau_ns(self) -> Array:
        """Null-space torque, eq. (6)."""
        return self.terms[_kernels.NS]

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """True where a joint hit its torque limit."""
        return self.terms[_kernels.TAU] != self.terms[_kernels.RAW]


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


class JacobianTransposeServo:
    """The Servo Level law on a controller world model.

    Args:
        model: the controller's world model (never the plant's truth).
        params: friction, joint-limit, null-space and saturation settings.
    """

    def __init__(self, model: ArmModel, params: ServoParams) -> None:
        self.model = model
        self.params = params
        self._filter: LeadLag | None = None
        if params.leadlag is not None:
            self._filter = LeadLag(params.period, *params.leadlag)
        self._last_key: tuple[Mode, bytes | None] | None = None
        self._eye = np.eye(7)  # the task Jacobian of joint mode
        self._self_motion = params.centering.k > 0.0 or params.centering.damping > 0.0
        # The terms' parameters as the compiled kernel's tables (derived once, read-only).
        fr, jl, ns = params.friction, params.joint_limits, params.centering
        self._table = np.array(
            [fr.c1, fr.c2, fr.v1, fr.v2, jl.l1, jl.l2, jl.k, params.torque_limit]
        )
        self._ns_table = np.array([ns.k, ns.centre, ns.damping, float(ns.joint)])

    def reset(self) -> None:
        """Clears the compensator state (call at a mode switch)."""
        if self._filter is not None:
            self._filter.reset()

    def cycle(self, q: ArrayLike, qd: ArrayLike, command: ServoCommand) -> ServoOutput:
        """One full cycle: world model at q, then Execution. Checks q and q̇.

        Args:
            q: (7,) measured joint angles, rad.
            qd: (7,) measured joint velocities, rad/s.
            command: the servo command.

        Raises:
            InvalidInputError: q or q̇ is misshapen or non-finite.
            NonFiniteTorqueError: the result would not be finite (never sent).
        """
        qa, qda = finite_pair(("q", "qd"), q, qd, 7)
        wm = world_model(self.model, qa, elbow=command.mode is Mode.ELBOW)
        return self.execute(qa, qda, wm, command)

    def execute(self, q: Array, qd: Array, wm: WorldModel, command: ServoCommand) -> ServoOutput:
        """The Execution process: seed eq. (7) and its variants, from a world model.

        ``q`` and ``qd`` must be finite (7,) arrays; ``wm`` may be older than q, as when
        the Jacobian and gravity processes run slower than Execution.
        """
        mode = command.mode
        # The compensator's state is in the task's axes: a new mode or object frame resets it.
        key = (mode, command.R_world_object.tobytes() if mode is Mode.OBJECT else None)
        if key != self._last_key:
            self.reset()
            self._last_key = key
        g = wm.gravity
        if mode is Mode.FLOAT:  # τ = τ_gravity only, saturated; every other row is zero
            if not math.isfinite(g.sum()):
                raise NonFiniteTorqueError(f"non-finite gravity torque {g}; not sent")
            terms = np.zeros((6, 7))
            lim = self._table[_kernels.LIMIT]
            terms[_kernels.RAW] = g
            terms[_kernels.TAU] = np.minimum(np.maximum(g, -lim), lim)
            return ServoOutput(terms, g, np.zeros(0))
        gains = command.gains
        assert gains is not None  # checked when the command was built
        Kp, Kv = gains.Kp, gains.Kv
        if mode is Mode.JOINT:
            # Joint PD is the same law with J = I: τ = K1 (θ_d − θ) + K2 (θ̇_d − θ̇).
            use_ns = gains.n == 6
            if use_ns:  # K1 = JᵀKpJ, K2 = JᵀKvJ (seed §2); self-motion is left to eq. (6)
                Kp, Kv = to_joint_space(wm.J_world, Kp), to_joint_space(wm.J_world, Kv)
            J, err, v_d = self._eye, command.q_desired - q, command.qd_desired
        else:
            J, err, v_d = self._task(wm, command)
            use_ns = mode is not Mode.ELBOW and self._self_motion  # seed eqs. (6), (7)
        filtered = self._filter is not None
        xdot = self._filter(J @ qd) if self._filter is not None else v_d  # seed eq. (2)
        out = np.empty((6, 7))
        # seed eqs. (3)–(7): Jᵀ{Kp e + Kv(ẋ_d − ẋ)} + τ_gravity + τ_fric + τ_jl + τ_ns
        finite = _kernels.execute(
            J, err, v_d, xdot, filtered, Kp, Kv, q, qd, g, wm.P,
            self._table, self._ns_table, use_ns, out,
        )  # fmt: skip
        if not finite:  # checked before saturation, which would turn an Inf into a limit
            raise NonFiniteTorqueError(f"non-finite torque {out[5]} in mode '{mode}'; not sent")
        return ServoOutput(out, g, err)

    def _task(self, wm: WorldModel, cmd: ServoCommand) -> tuple[Array, Array, Array]:
        """Task Jacobian, error and reference velocity for the Cartesian modes."""
        p, R, J = wm.p_world_tool, wm.R_world_tool, wm.J_world
        mode = cmd.mode
        if mode is Mode.WORLD:  # the hot path: the compiled form of world_error
            err = np.empty(6)
            _kernels.world_error(cmd.p_desired, cmd.R_desired, p, R, err)
            return J, err, cmd.v_desired
        if mode is Mode.TOOL:
            D = differential_change(R.T)  # world axes → tool axes
            J_tool = D @ J if wm.J_tool is None else wm.J_tool
            return J_tool, tool_error(cmd.p_desired, cmd.R_desired, p, R), D @ cmd.v_desired
        if mode is Mode.OBJECT:
            p_o, R_o = to_object_frame(cmd.R_world_object, cmd.p_world_object, p, R)
            D = differential_change(cmd.R_world_object.T)
            return D @ J, world_error(cmd.p_desired, cmd.R_desired, p_o, R_o), cmd.v_desired
        # Mode.ELBOW, seed eq. (8): z = [x; ψ], J_a = [J; dψ/dq].
        row = wm.J_elbow
        if row is None:
            raise ServoError("elbow mode needs a world model computed with elbow=True")
        err = np.empty(7)
        err[:6] = world_error(cmd.p_desired, cmd.R_desired, p, R)
        err[6] = _wrap(cmd.elbow_desired - wm.elbow)
        v_d = np.append(cmd.v_desired, cmd.elbow_rate_desired)
        return np.vstack((J, row)), err, v_d
