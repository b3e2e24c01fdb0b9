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
from jtservo.primitive.motion import duration
from jtservo.primitive.planning import GainsTable, PlanningSettings, gains_for_motion
from jtservo.primitive.profile import QuinticProfile, TrapezoidProfile
from jtservo.primitive.reach import ReachCheck
from jtservo.primitive.trajectory import CartesianTrajectory, JointTrajectory
from jtservo.rcs.process import CyclicProcess, Io
from jtservo.rcs.store import Record
from jtservo.robot import k1607
from jtservo.robot.model import ArmModel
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
    """Turns an operator's motion into a plan: gains by contact object, trajectory data.

    Whatever is in common memory is checked again here (the operator checked it too):
    the codes, finite values, the duration, the contact object, and the goal against
    the workspace and the joint limits.
    """

    name = "primitive_planning"
    reads = ("primitive_command",)
    writes = ("primitive_plan",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings
        self.rejected = 0

    def setup(self) -> None:
        self.gains = GainsTable.load(self.settings.gains_file)
        self.planning = PlanningSettings.load(self.settings.planning_file)
        self.reach = reach_check(self.settings.model())

    def _plan(self, rec: Record) -> tuple[Gains | None, int]:
        """The gains, or None and a REASONS index."""
        try:
            _check_plan_input(rec)
            code, traj = int(rec["kind"]), int(rec["trajectory"])
            if not (0 <= code < len(pb.KINDS) and 0 <= traj < len(pb.TRAJECTORIES)):
                return None, pb.REASONS.index("malformed command")
            duration(float(rec["duration_s"]))
        except InvalidInputError:
            return None, pb.REASONS.index("malformed command")
        kind = pb.KINDS[code]
        try:
            gains = gains_for_motion(
                self.gains, pb.decode_name(rec["contact"]) or "free_space", kind
            )
        except InvalidInputError:
            return None, pb.REASONS.index("unknown contact object")
        try:
            if kind == "cartesian":
                self.reach.region(rec["p_goal"])
            else:
                self.reach.joints(rec["q_goal"])
        except InvalidInputError:
            return None, pb.REASONS.index("outside the workspace")
        return gains, 0

    def run(self, io: Io) -> None:
        rec = io.read("primitive_command")
        if rec.empty:
            return
        values = {f: rec[f] for f in pb.PRIMITIVE_COMMAND.field_names()}
        Kp, Kv = np.zeros((7, 7)), np.zeros((7, 7))
        gains, reason = self._plan(rec)
        n = 0  # a rejected motion: Execution reports it and keeps the last goal
        if gains is None:
            self.rejected += 1
        else:
            n = gains.n
            Kp[:n, :n], Kv[:n, :n] = gains.Kp, gains.Kv
        io.write(
            "primitive_plan",
            **values,
            accel_fraction=self.planning.accel_fraction,
            n=n,
            Kp=Kp,
            Kv=Kv,
            reason=reason,
        )


def reach_check(model: ArmModel) -> ReachCheck:
    """The workspace check with the K-1607's joint and speed limits."""
    lim = k1607.spec().limits
    return ReachCheck(model, lim.lower, lim.upper, joint_speed=lim.velocity)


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
        self._reason = 0

    def setup(self) -> None:
        self.model = self.settings.model()
        self.reach = reach_check(self.model)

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

    def _reject(self, reason: str) -> None:
        self._state = "rejected"
        self._rejected += 1
        self._reason = pb.REASONS.index(reason)

    def _begin(self, io: Io, rec: Record) -> None:
        n = int(rec["n"])
        self._id = int(rec["motion_id"])
        if n == 0:
            self._state, self._rejected = "rejected", self._rejected + 1
            self._reason = int(rec["reason"])
            return
        start = self._start_pose(io)
        if start is None:
            return self._reject("no joint feedback")
        p0, R0, q0 = start
        kind = pb.KINDS[int(rec["kind"])]
        Kp, Kv = rec["Kp"][:n, :n], rec["Kv"][:n, :n]
        gains = Gains(Kp, Kv)
        # A motion that follows another with the same gains starts from the x_d being
        # sent now, not from the feedback: x_d does not jump (even when it preempts a
        # running motion), and a motion that starts in contact (a slide) keeps its
        # preload. With new gains, the old goal's error would meet the new stiffness,
        # so it starts from the feedback, as the seed's first motion does.
        same_gains = (
            self._gains is not None
            and self._gains.n == n
            and np.array_equal(self._gains.Kp, gains.Kp)
            and np.array_equal(self._gains.Kv, gains.Kv)
        )
        t_now = min(io.now - self._t0, self._T)
        if same_gains and kind == self._kind == "cartesian" and self._cart is not None:
            x = self._cart.at(t_now)
            p0, R0 = x.p_world, x.R_world
        if same_gains and kind == self._kind == "joint" and self._joint is not None:
            q0 = self._joint.at(t_now)[0]
        T = float(rec["duration_s"])
        traj = pb.TRAJECTORIES[int(rec["trajectory"])]
        frac = float(rec["accel_fraction"])
        profile = TrapezoidProfile(T, frac) if traj == "trapezoid" else QuinticProfile(T)
        if kind == "cartesian":
            cart = CartesianTrajectory(p0, R0, rec["p_goal"].copy(), rec["R_goal"].copy(), profile)
            dist = float(np.linalg.norm(cart.p1 - cart.p0))
            check: tuple[float, float, Array | None] = (dist, cart.angle_rad, None)
        else:
            joint = JointTrajectory(q0, rec["q_goal"].copy(), profile)
            check = (0.0, 0.0, joint.q1 - joint.q0)
        try:
            self.reach.speed(*check, profile.peak_rate)
        except InvalidInputError:
            return self._reject("too fast")  # the running motion goes on
        if kind == "cartesian":
            self._cart = cart
        else:
            self._joint = joint
        self._gains, self._kind, self._T, self._t0 = gains, kind, T, io.now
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
            reason=self._reason,
        )


FACTORIES: dict[str, type[CyclicProcess]] = {
    PrimitivePlanning.name: PrimitivePlanning,
    PrimitiveExecution.name: PrimitiveExecution,
}
