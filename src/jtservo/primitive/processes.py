"""Primitive Planning and Primitive Execution as processes on the same runtime (seed §4.1).

Planning takes an operator's motion, looks up the gains of the object to be contacted,
and sends the plan down. Execution starts the motion on its next cycle, reading the
initial pose from the Cartesian feedback, and every cycle (5 ms) sends the Servo
command: x_d, ẋ_d, Kp, Kv and the mode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from jtservo._validate import rotation_matrix
from jtservo.exceptions import InvalidInputError
from jtservo.primitive import buffers as pb
from jtservo.primitive.planning import GainsTable, PlanningSettings
from jtservo.primitive.profile import QuinticProfile, TrapezoidProfile
from jtservo.primitive.trajectory import CartesianTrajectory, JointTrajectory
from jtservo.rcs.process import CyclicProcess, Io
from jtservo.rcs.store import Record
from jtservo.servo import buffers as bufs
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.gains import Gains
from jtservo.servo.processes import ServoSettings

Array = NDArray[np.float64]


def _check_plan_input(rec: Record) -> None:
    """Common memory may hold anything: the values must be finite and R a rotation."""
    for key in ("duration_s", "p_goal", "q_goal"):
        v = np.asarray(rec[key])
        if not np.isfinite(v).all():
            raise InvalidInputError(key, "not finite", "finite values")
    rotation_matrix("R_goal", rec["R_goal"])


class PrimitivePlanning(CyclicProcess):
    """Turns an operator's motion into a plan: gains by contact object, trajectory data."""

    name = "primitive_planning"
    reads = ("primitive_command",)
    writes = ("primitive_plan",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings
        self.rejected = 0

    def setup(self) -> None:
        self.gains = GainsTable.load(self.settings.gains_file)
        self.planning = PlanningSettings.load(self.settings.planning_file)

    def run(self, io: Io) -> None:
        rec = io.read("primitive_command")
        if rec.empty:
            return
        values = {f: rec[f] for f in pb.PRIMITIVE_COMMAND.field_names()}
        Kp, Kv, n = np.zeros((7, 7)), np.zeros((7, 7)), 0
        try:
            _check_plan_input(rec)
            kind = pb.KINDS[int(rec["kind"])]
            if not 0 <= int(rec["trajectory"]) < len(pb.TRAJECTORIES):
                raise InvalidInputError("trajectory", str(int(rec["trajectory"])), "a known code")
            if not 0.0 < float(rec["duration_s"]) <= 600.0:
                raise InvalidInputError("duration_s", str(float(rec["duration_s"])), "(0, 600] s")
            name = pb.decode_name(rec["contact"]) or "free_space"
            gains = self.gains.lookup(name)
            need = 6 if kind == "cartesian" else 7
            if gains.n != need:
                raise InvalidInputError(
                    "contact",
                    f"'{name}' has {gains.n}×{gains.n} gains",
                    f"{need}×{need} for a {kind} motion",
                )
            n = gains.n
            Kp[:n, :n], Kv[:n, :n] = gains.Kp, gains.Kv
        except (InvalidInputError, IndexError):
            self.rejected += 1
            n = 0  # a rejected motion: Execution reports it and keeps the last goal
        io.write(
            "primitive_plan",
            **values,
            accel_fraction=self.planning.accel_fraction,
            n=n,
            Kp=Kp,
            Kv=Kv,
        )


class PrimitiveExecution(CyclicProcess):
    """Evaluates the planned trajectory every cycle and sends the Servo command."""

    name = "primitive_execution"
    reads = ("primitive_plan", "cartesian_feedback", "joint_feedback")
    writes = ("servo_command", "primitive_status")

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings
        self._id = 0
        self._state = "idle"
        self._kind = "cartesian"
        self._t0 = 0.0
        self._T = 0.0
        self._gains: Gains | None = None
        self._cart: CartesianTrajectory | None = None
        self._joint: JointTrajectory | None = None
        self._rejected = 0

    def setup(self) -> None:
        self.model = self.settings.model()

    def _start_pose(self, io: Io) -> tuple[Array, Array, Array] | None:
        """(p, R, q) now: the Cartesian feedback if fresh (seed §4.1), else from q."""
        jf = io.read("joint_feedback")
        if jf.empty:
            return None
        q = jf["q"].copy()
        fk = io.read("cartesian_feedback")
        if not fk.empty and fk.sample_age(io.now) <= self.settings.max_kinematics_age_s:
            return fk["p"].copy(), fk["R"].copy(), q
        p, R = self.model.pose(q)
        return p, R, q

    def _begin(self, io: Io, rec: Record) -> None:
        n = int(rec["n"])
        self._id = int(rec["motion_id"])
        if n == 0:
            self._state = "rejected"
            self._rejected += 1
            return
        start = self._start_pose(io)
        if start is None:
            self._state = "rejected"
            self._rejected += 1
            return
        p0, R0, q0 = start
        # A motion that follows another starts from where the last one's goal was, not
        # from the feedback: x_d does not jump, so neither does the torque, and a motion
        # that starts in contact (a slide) keeps its preload. The first motion starts
        # from the Cartesian feedback, as in the seed.
        if self._cart is not None and self._kind == "cartesian":
            last = self._cart.at(self._T)
            p0, R0 = last.p_world, last.R_world
        if self._joint is not None and self._kind == "joint":
            q0 = self._joint.at(self._T)[0]
        T = float(rec["duration_s"])
        kind = pb.KINDS[int(rec["kind"])]
        traj = pb.TRAJECTORIES[int(rec["trajectory"])]
        frac = float(rec["accel_fraction"])
        profile = TrapezoidProfile(T, frac) if traj == "trapezoid" else QuinticProfile(T)
        Kp, Kv = rec["Kp"][:n, :n], rec["Kv"][:n, :n]
        self._gains = Gains(Kp, Kv)
        self._kind, self._T, self._t0 = kind, T, io.now
        if kind == "cartesian":
            self._cart = CartesianTrajectory(
                p0,
                R0,
                rec["p_goal"].copy(),
                rec["R_goal"].copy(),
                profile,
            )
        else:
            self._joint = JointTrajectory(q0, rec["q_goal"].copy(), profile)
        self._state = "running"

    def run(self, io: Io) -> None:
        plan = io.read("primitive_plan")
        if not plan.empty and int(plan["motion_id"]) != self._id:
            self._begin(io, plan)
        if self._gains is None:  # nothing to execute yet
            if self._state == "rejected":
                self._status(io, np.zeros(3), np.eye(3), np.zeros(6), np.zeros(7))
            return
        t = min(io.now - self._t0, self._T)
        if self._state == "running" and io.now - self._t0 >= self._T:
            self._state = "done"
        if self._kind == "cartesian":
            assert self._cart is not None
            x = self._cart.at(t)
            v = x.twist if self.settings.command_velocity else np.zeros(6)
            cmd = ServoCommand(Mode.WORLD, self._gains, x.p_world, x.R_world, v)
            self._status(io, x.p_world, x.R_world, v, np.zeros(7))
        else:
            assert self._joint is not None
            q, qd = self._joint.at(t)
            qd = qd if self.settings.command_velocity else np.zeros(7)
            cmd = ServoCommand(Mode.JOINT, self._gains, q_desired=q, qd_desired=qd)
            self._status(io, np.zeros(3), np.eye(3), np.zeros(6), q)
        io.write("servo_command", **bufs.encode(cmd))

    def _status(self, io: Io, p: Array, R: Array, v: Array, q: Array) -> None:
        io.write(
            "primitive_status",
            motion_id=self._id,
            state=pb.STATES.index(self._state),
            elapsed_s=max(0.0, io.now - self._t0),
            p_desired=p,
            R_desired=R,
            v_desired=v,
            q_desired=q,
            rejected=self._rejected,
        )


FACTORIES: dict[str, type[CyclicProcess]] = {
    PrimitivePlanning.name: PrimitivePlanning,
    PrimitiveExecution.name: PrimitiveExecution,
}
