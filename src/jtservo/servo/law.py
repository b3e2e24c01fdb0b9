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

from jtservo._validate import finite_vector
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
from jtservo.servo.terms import nullspace_torque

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
    """

    q: Array
    p_world_tool: Array
    R_world_tool: Array
    J_world: Array
    gravity: Array
    P: Array
    elbow: float = 0.0
    J_elbow: Array | None = None


def world_model(model: ArmModel, q: Array, elbow: bool = False) -> WorldModel:
    """Computes fk, J, τ_gravity, the projector and (optionally) the elbow angle at q."""
    p, R, J = model.cartesian(q)
    psi, row = model.elbow_after_cartesian() if elbow else (0.0, None)
    g = model.gravity_unchecked(q)
    return WorldModel(q, p, R, J, g, nullspace_projector_of(J), psi, row)


@dataclass(slots=True)
class ServoOutput:
    """One cycle's result. Torques are (7,) N·m.

    Attributes:
        tau: the command sent, saturated at the torque limits.
        tau_task: Jᵀ{Kp e + Kv(ẋ_d − ẋ)} (or the joint PD term).
        tau_gravity, tau_fric, tau_jl, tau_ns: the other terms of eq. (7).
        error: the task error, (6,) or (7,) or joint (7,).
        saturated: True where a joint hit its torque limit.
    """

    tau: Array
    tau_task: Array
    tau_gravity: Array
    tau_fric: Array
    tau_jl: Array
    tau_ns: Array
    error: Array
    saturated: NDArray[np.bool_]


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
        self._zero = np.zeros(7)
        self._zero.flags.writeable = False  # shared by every output that has a zero term
        self._lim = params.torque_limit
        self._neg_lim = -self._lim
        self._self_motion = params.centering.k > 0.0 or params.centering.damping > 0.0

    def reset(self) -> None:
        """Clears the compensator state (call at a mode switch)."""
        if self._filter is not None:
            self._filter.reset()

    def _velocity_feedback(self, xdot: Array) -> Array:
        return xdot if self._filter is None else self._filter(xdot)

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
        qa = finite_vector("q", q, 7)
        qda = finite_vector("qd", qd, 7)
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
        prm = self.params
        zero = self._zero
        g = wm.gravity
        if mode is Mode.FLOAT:
            tau_task, fric, jl, ns, err = zero, zero, zero, zero, np.zeros(0)
        else:
            fric = prm.friction(qd)  # seed eq. (4)
            jl = prm.joint_limits(q)  # seed eq. (5)
            ns = zero
            gains = command.gains
            assert gains is not None  # checked when the command was built
            if mode is Mode.JOINT:
                if gains.n == 6:  # K1 = JᵀKpJ, K2 = JᵀKvJ (seed §2)
                    J = wm.J_world
                    K1, K2 = to_joint_space(J, gains.Kp), to_joint_space(J, gains.Kv)
                    ns = nullspace_torque(wm.P, prm.centering(q, qd))
                else:
                    K1, K2 = gains.Kp, gains.Kv
                err = command.q_desired - q
                tau_task = K1 @ err + K2 @ (command.qd_desired - self._velocity_feedback(qd))
            else:
                J, err, v_d = self._task(wm, command)
                xdot = self._velocity_feedback(J @ qd)  # seed eq. (2)
                f = gains.Kp @ err + gains.Kv @ (v_d - xdot)  # seed eq. (3)
                tau_task = J.T @ f
                if mode is not Mode.ELBOW and self._self_motion:
                    ns = nullspace_torque(wm.P, prm.centering(q, qd))  # seed eqs. (6), (7)
        raw = tau_task + g + fric + jl + ns
        # Checked before saturation, which would turn an Inf into a limit torque.
        if not math.isfinite(raw.sum()):  # NaN and Inf propagate into the sum
            raise NonFiniteTorqueError(f"non-finite torque {raw} in mode '{mode}'; not sent")
        tau = np.minimum(np.maximum(raw, self._neg_lim), self._lim)
        return ServoOutput(tau, tau_task, g, fric, jl, ns, err, tau != raw)

    def _task(self, wm: WorldModel, cmd: ServoCommand) -> tuple[Array, Array, Array]:
        """Task Jacobian, error and reference velocity for the Cartesian modes."""
        p, R, J = wm.p_world_tool, wm.R_world_tool, wm.J_world
        mode = cmd.mode
        if mode is Mode.WORLD:
            return J, world_error(cmd.p_desired, cmd.R_desired, p, R), cmd.v_desired
        if mode is Mode.TOOL:
            D = differential_change(R.T)  # world axes → tool axes
            return D @ J, tool_error(cmd.p_desired, cmd.R_desired, p, R), D @ cmd.v_desired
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
