"""The operator's end of the Primitive Level: send motions, wait for them, check them first.

Works with either executor's system (:class:`jtservo.system.LockstepSystem` or
:class:`jtservo.system.RealtimeSystem`): it only writes the ``primitive_command``
buffer, reads ``primitive_status`` and lets time pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.primitive import buffers as pb
from jtservo.primitive.catch import STRATEGIES
from jtservo.primitive.catch_plan import CatchPlan
from jtservo.primitive.exceptions import PrimitiveError
from jtservo.primitive.motion import CatchMotion, Dwell, JointMotion, Motion, Step
from jtservo.primitive.planning import GainsTable, PlanningSettings, gains_for_motion
from jtservo.primitive.processes import catch_reach
from jtservo.primitive.reach import ReachCheck
from jtservo.primitive.settings import PrimitiveSettings
from jtservo.primitive.trajectory import CartesianTrajectory
from jtservo.robot import k1607
from jtservo.robot.model import ArmModel
from jtservo.sensory.board_pose import BoardPose
from jtservo.servo.buffers import FAULTS

Array = NDArray[np.float64]


class System(Protocol):
    """What the operator needs of a running system."""

    @property
    def now(self) -> float: ...

    def write(self, name: str, values: dict[str, Any]) -> None: ...

    def read(self, name: str) -> Any: ...

    def run(self, duration: float) -> None: ...


@dataclass(frozen=True)
class StepResult:
    """How a step went.

    Attributes:
        step: the step.
        motion_id: its id (0 for a dwell).
        t_start, t_end: when it was sent and when it was done, s.
    """

    step: Step
    motion_id: int
    t_start: float
    t_end: float


class Operator:
    """Sends Primitive commands to a system and waits for them.

    Args:
        system: the running system.
        model: the controller's world model (for the reach check and the start pose).
        reach: the workspace check (default: the K-1607's limits).
        gains: the gains table Primitive Planning uses (to refuse unknown objects early).
        poll_s: how often to look at the status while waiting, s.
        settings: the Primitive Level's settings the system runs with (its files, whether
            it can catch); default: the system's ``config.primitive``.
        first_motion_id: the lowest id its motions take (they also come after any id
            the system has shown it).
    """

    def __init__(
        self,
        system: System,
        model: ArmModel | None = None,
        reach: ReachCheck | None = None,
        gains: GainsTable | None = None,
        poll_s: float = 0.005,
        settings: PrimitiveSettings | None = None,
        first_motion_id: int = 1,
    ) -> None:
        self.system = system
        # No motion of this operator has an id below this (a remote operator starts
        # high: a system's last motion id is not sent again to one that joins late).
        self._next_id = first_motion_id
        self.model = model or k1607.nominal(with_gripper=True)
        lim = k1607.spec().limits
        self.reach = reach or ReachCheck(self.model, lim.lower, lim.upper, joint_speed=lim.velocity)
        # The files Primitive Planning will use: the system's configured ones.
        if settings is None:
            settings = getattr(getattr(system, "config", None), "primitive", None)
        self.settings = settings if settings is not None else PrimitiveSettings()
        self.gains = gains or GainsTable.load(self.settings.gains_file)
        self.planning = PlanningSettings.load(self.settings.planning_file)
        self.poll_s = poll_s

    def pose_now(self) -> tuple[Array, Array, Array]:
        """(p_world_tool, R_world_tool, q) from the latest joint feedback."""
        jf = self.system.read("joint_feedback")
        if jf.empty:
            raise PrimitiveError("no joint feedback yet: is the system running?")
        q = jf["q"].copy()
        p, R = self.model.pose(q)
        return p, R, q

    def check(self, steps: list[Step]) -> None:
        """Checks every step, chained from the current pose, before anything moves.

        Raises:
            UnknownObjectError: a contact object (or joint gains entry) is not in the table.
            UnreachableGoalError: a goal or the path to it is out of reach.
        """
        p, R, q = self.pose_now()
        for i, step in enumerate(steps):
            try:
                p, R, q = self._check_step(step, p, R, q)
            except InvalidInputError as exc:
                raise type(exc)(f"step[{i}].{exc.field}", exc.problem, exc.allowed) from None

    def _check_step(self, step: Step, p: Array, R: Array, q: Array) -> tuple[Array, Array, Array]:
        """One step from the pose (p, R, q) it starts at; returns the pose it ends at."""
        if isinstance(step, Dwell):
            return p, R, q
        if isinstance(step, CatchMotion):
            self._check_catch()
            return p, R, q
        kind = "cartesian" if isinstance(step, Motion) else "joint"
        gains_for_motion(self.gains, step.gains_name, kind)  # an unknown object raises
        profile = self.planning.make_profile(step.duration_s, step.trajectory)
        if isinstance(step, Motion):
            q = self.reach.path(p, R, step.p_world_goal, step.R_world_goal, q)
            traj = CartesianTrajectory(p, R, step.p_world_goal, step.R_world_goal, profile)
            dist = float(np.linalg.norm(step.p_world_goal - p))
            self.reach.speed(dist, traj.angle_rad, None, profile.peak_rate)
            return step.p_world_goal, step.R_world_goal, q
        # The limits first: a goal past a joint's limit is that, not a speed problem.
        q_goal = self.reach.joints(step.q_goal)
        self.reach.speed(0.0, 0.0, q_goal - q, profile.peak_rate)
        q = q_goal
        p, R = self.model.pose(q)
        return p, R, q

    def _check_catch(self) -> None:
        """The system must run the vision, and the cup must reach the whole goal line."""
        if not self.settings.catches:
            raise PrimitiveError("a catch needs the vision: this system does not run it")
        pose = BoardPose.load(self.settings.board_path())
        plan = CatchPlan.load(self.settings.catch_file)
        catch_reach(self.reach, plan, pose.origin, pose.R_world_board)

    def send(self, step: Motion | JointMotion | CatchMotion) -> int:
        """Writes the motion to common memory; returns its id (after any id the system
        has seen, so a second operator on the same system never reuses one)."""
        last = 0
        for name in ("primitive_command", "primitive_status"):
            rec = self.system.read(name)
            if not rec.empty:
                last = max(last, int(rec["motion_id"]))
        mid = max(last + 1, self._next_id)
        self._next_id = mid + 1
        trajectory = 0
        if isinstance(step, CatchMotion):
            values = {
                "kind": pb.KINDS.index("catch"),
                "p_goal": np.zeros(3),
                "R_goal": np.eye(3),
                "q_goal": np.zeros(7),
                "contact": pb.encode_name(None),
                "strategy": STRATEGIES.index(step.strategy),
            }
        elif isinstance(step, Motion):
            trajectory = pb.TRAJECTORIES.index(step.trajectory)
            values = {
                "kind": pb.KINDS.index("cartesian"),
                "p_goal": step.p_world_goal,
                "R_goal": step.R_world_goal,
                "q_goal": np.zeros(7),
                "contact": pb.encode_name(step.contact),
            }
        else:
            trajectory = pb.TRAJECTORIES.index(step.trajectory)
            values = {
                "kind": pb.KINDS.index("joint"),
                "p_goal": np.zeros(3),
                "R_goal": np.eye(3),
                "q_goal": step.q_goal,
                "contact": pb.encode_name(step.gains),
            }
        values |= {
            "motion_id": mid,
            "trajectory": trajectory,
            "duration_s": step.duration_s,
        }
        self.system.write("primitive_command", values)
        return mid

    def execute(self, step: Step, timeout_s: float | None = None) -> StepResult:
        """Runs one step to its end (a motion: until Primitive Execution says done)."""
        t0 = self.system.now
        if isinstance(step, Dwell):
            self.system.run(step.duration_s)
            return StepResult(step, 0, t0, self.system.now)
        mid = self.send(step)
        limit = t0 + step.duration_s + (timeout_s if timeout_s is not None else 2.0)
        while True:
            self.system.run(self.poll_s)
            st = self.system.read("primitive_status")
            if not st.empty and int(st["motion_id"]) == mid:
                state = pb.STATES[int(st["state"])]
                if state == "done":
                    return StepResult(step, mid, t0, self.system.now)
                if state == "rejected":
                    why = pb.REASONS[int(st["reason"])]
                    raise PrimitiveError(f"motion {mid} was rejected: {why}")
            if self.system.now > limit:
                raise PrimitiveError(f"motion {mid} did not finish by t = {limit:.2f} s")

    def reset(self, timeout_s: float = 1.0) -> float:
        """Clears a fault latch: asks Execution to go on (the ``reset`` record, numbered
        after the last request it saw) and waits until it says. Execution tries the
        request only if it holds; once its checks pass (fresh feedback, live processes,
        a valid command) it resumes from the float-mode torque (gravity alone), fading
        into the law's as a mode switch does, and the controller, seeing the request in
        the next packet, lets go of its own hold and releases the brakes.

        Returns:
            when Execution took the reset, s (the system's clock).

        Raises:
            PrimitiveError: it did not: the fault's cause is still there (named), or no
                answer within ``timeout_s``.
        """
        # A remote operator hears the torque record only after it joined: wait for it.
        limit = self.system.now + timeout_s
        tq = self.system.read("torque")
        while tq.empty and self.system.now < limit:
            self.system.run(self.poll_s)
            tq = self.system.read("torque")
        if tq.empty:
            raise PrimitiveError(f"no torque record within {timeout_s} s: nothing to reset")
        request = int(tq["reset"]) + 1
        self.system.write("reset", {"request": request})
        limit = self.system.now + timeout_s
        while self.system.now < limit:
            self.system.run(self.poll_s)
            tq = self.system.read("torque")
            if int(tq["reset"]) >= request:
                if int(tq["hold"]) == 0:
                    return float(self.system.now)
                fault = FAULTS[int(tq["fault"])]
                raise PrimitiveError(f"reset refused: Execution still holds ({fault})")
        raise PrimitiveError(f"reset: no answer from Execution within {timeout_s} s")

    def run(self, steps: list[Step]) -> list[StepResult]:
        """Checks every step, then runs them in order."""
        self.check(steps)
        return [self.execute(s) for s in steps]
