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
from jtservo.primitive.catch import STRATEGIES, BallObservation, CatchController
from jtservo.primitive.catch_plan import CatchPlan
from jtservo.primitive.motion import duration
from jtservo.primitive.planning import GainsTable, PlanningSettings, gains_for_motion
from jtservo.primitive.profile import QuinticProfile, TrapezoidProfile
from jtservo.primitive.reach import ReachCheck
from jtservo.primitive.settings import PrimitiveSettings
from jtservo.primitive.trajectory import CartesianTrajectory, JointTrajectory
from jtservo.rcs.process import CyclicProcess, Io
from jtservo.rcs.store import Record
from jtservo.robot import k1607
from jtservo.robot.model import ArmModel
from jtservo.sensory.board_pose import BoardPose
from jtservo.servo import buffers as bufs
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.gains import Gains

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
    writes = ("primitive_plan", "catch_plan")

    def __init__(self, settings: PrimitiveSettings) -> None:
        self.settings = settings
        self.rejected = 0

    def setup(self) -> None:
        self.gains = GainsTable.load(self.settings.gains_file)
        self.planning = PlanningSettings.load(self.settings.planning_file)
        self.reach = reach_check(self.settings.model())
        self.catch_plan = CatchPlan.load(self.settings.catch_file)
        # Catches plan with the taught board pose, in a system that sees the ball.
        self.board = BoardPose.load(self.settings.board_path()) if self.settings.catches else None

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
        if kind == "catch":
            return self._plan_catch(rec)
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

    def _plan_catch(self, rec: Record) -> tuple[Gains | None, int]:
        """A catch: the plan's maximum gains; the whole goal line must be reachable."""
        if self.board is None:
            return None, pb.REASONS.index("no vision")
        if not 0 <= int(rec["strategy"]) < len(STRATEGIES):
            return None, pb.REASONS.index("malformed command")
        try:
            catch_reach(self.reach, self.catch_plan, self.board.origin, self.board.R_world_board)
        except InvalidInputError:
            return None, pb.REASONS.index("outside the workspace")
        return Gains(np.diag(self.catch_plan.Kp_max), np.diag(self.catch_plan.Kv_max)), 0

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
        if gains is not None and pb.KINDS[int(rec["kind"])] == "catch":
            assert self.board is not None
            io.write(
                "catch_plan",
                **self.catch_plan.record(),
                motion_id=int(rec["motion_id"]),
                strategy=int(rec["strategy"]),
                duration_s=float(rec["duration_s"]),
                board_origin=np.asarray(self.board.origin, dtype=np.float64),
                board_R=np.asarray(self.board.R_world_board, dtype=np.float64),
            )
        io.write(
            "primitive_plan",
            **values,
            accel_fraction=self.planning.accel_fraction,
            n=n,
            Kp=Kp,
            Kv=Kv,
            reason=reason,
        )


def catch_reach(reach: ReachCheck, plan: CatchPlan, origin: Array, R_world_board: Array) -> None:
    """Checks that the cup can reach the whole goal line: both ends and the middle, at
    the nominal orientation, the nearest and the farthest out.

    Raises:
        InvalidInputError: a point is outside the arm's reach (``field`` says which).
    """
    v_up = float(np.asarray(R_world_board)[2, 1])  # the slope's rise: v · z
    tilt = float(np.degrees(np.arcsin(np.clip(v_up, -1.0, 1.0))))
    if not 2.0 <= tilt <= 60.0:
        raise InvalidInputError(
            "board", f"its slope is {tilt:.1f}°", "a board rising 2° to 60° away from its edge"
        )
    ctl = CatchController(plan, "gain-schedule", origin, R_world_board, 0.0, np.zeros(3))
    q = k1607.spec().ready_q
    far = ctl.out_distance(2.0)
    for u in (0.0, -plan.u_limit_m, plan.u_limit_m):
        for out in (min(plan.back_m, 0.03), max(plan.back_m, far)):
            p = ctl.tool_goal(ctl.mouth_at(u, out))
            try:
                reach.region(p)
                q = reach.pose(p, ctl.R_nom, q)
            except InvalidInputError as exc:
                raise InvalidInputError(
                    "board",
                    f"the catch line's point u = {u:+.2f} m, {out:.2f} m out, tool at "
                    f"{np.round(p, 3).tolist()} m is out of reach ({exc.problem})",
                    "a board whose bottom edge the cup can reach along its whole length",
                ) from None


def reach_check(model: ArmModel) -> ReachCheck:
    """The workspace check with the K-1607's joint and speed limits."""
    lim = k1607.spec().limits
    return ReachCheck(model, lim.lower, lim.upper, joint_speed=lim.velocity)


class PrimitiveExecution(CyclicProcess):
    """Evaluates the planned trajectory every cycle and sends the Servo command."""

    name = "primitive_execution"
    reads = ("primitive_plan", "cartesian_feedback", "joint_feedback", "catch_plan", "ball_state")
    writes = ("servo_command", "primitive_status")

    def __init__(self, settings: PrimitiveSettings) -> None:
        self.settings = settings
        self._id = 0
        self._state = "idle"
        self._kind = "cartesian"
        self._t0 = 0.0
        self._T = 0.0
        self._gains: Gains | None = None
        self._cart: CartesianTrajectory | None = None
        self._joint: JointTrajectory | None = None
        self._catch: CatchController | None = None
        # The catch's last gains, kept while its Kp and Kv are the same (read-only)
        # arrays: constant gains are checked once, not every cycle.
        self._catch_gains: Gains | None = None
        self.catch_log: list[tuple[float, str, Array]] = []  # (t, phase, mouth goal)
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
        if not fk.empty and fk.sample_age(io.now, io.clock) <= self.settings.max_kinematics_age_s:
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
        if kind == "catch":
            return self._begin_catch(io, rec, gains, p0)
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

    def _begin_catch(self, io: Io, rec: Record, gains: Gains, p0: Array) -> None:
        cp = io.read("catch_plan")
        if cp.empty or int(cp["motion_id"]) != int(rec["motion_id"]):
            return self._reject("malformed command")
        try:
            plan = CatchPlan.from_record(cp)
        except InvalidInputError:
            return self._reject("malformed command")
        strategy = STRATEGIES[int(cp["strategy"])]
        self._catch = CatchController(plan, strategy, cp["board_origin"], cp["board_R"], io.now, p0)
        self._gains, self._kind, self._T, self._t0 = (
            gains,
            "catch",
            float(rec["duration_s"]),
            io.now,
        )
        self._state = "running"

    def _catch_command(self, io: Io) -> ServoCommand | None:
        ctl = self._catch
        assert ctl is not None
        fk = io.read("cartesian_feedback")
        if fk.empty:
            return None
        ball = None
        bs = io.read("ball_state")
        if not bs.empty and int(bs["count"]) >= 1:
            ball = BallObservation(
                bs.t_sample,
                bs["p_board"].copy(),
                bs["p_prev_board"].copy(),
                float(bs["dt_s"]),
                int(bs["count"]),
                bool(bs["valid"]),
                float(bs["period_s"]),
            )
        c = ctl.step(io.now, ball, fk["p"].copy(), fk["R"].copy(), fk.t_sample)
        if not self.settings.command_velocity:
            c.v = np.zeros(6)  # position only, as the seed sent
        self.catch_log.append((io.now, c.phase, c.mouth_goal))
        if self._state == "running" and (
            (ctl.passed_t is not None and io.now - ctl.passed_t >= ctl.plan.done_after_s)
            or io.now - self._t0 >= self._T
        ):
            self._state = "done"
        self._status(io, c.p, c.R, c.v, np.zeros(7))
        gains = self._catch_gains
        if gains is None or gains.Kp is not c.Kp or gains.Kv is not c.Kv:
            gains = self._catch_gains = Gains(c.Kp, c.Kv)
        return ServoCommand(Mode.WORLD, gains, c.p, c.R, c.v)

    def run(self, io: Io) -> None:
        plan = io.read("primitive_plan")
        if not plan.empty and int(plan["motion_id"]) != self._id:
            self._begin(io, plan)
        if self._gains is None:  # nothing to execute yet
            if self._state == "rejected":
                self._status(io, np.zeros(3), np.eye(3), np.zeros(6), np.zeros(7))
            return
        if self._kind == "catch":
            cmd = self._catch_command(io)
            if cmd is not None:
                io.write("servo_command", **bufs.encode(cmd))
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
