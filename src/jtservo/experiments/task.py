"""Running a task file (a sequence of Primitive motions and dwells) on the simulated arm,
in lockstep or in real time."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from jtservo.experiments.results import Result
from jtservo.experiments.runner import Episode, Progress, Setup, run_episode
from jtservo.experiments.scenes import config_for, rolls_for, scene_named
from jtservo.primitive.motion import Dwell, JointMotion, Motion, Step
from jtservo.primitive.runner import Operator
from jtservo.primitive.task import Task
from jtservo.record.system import RunRecord
from jtservo.sim.plant import real_arm
from jtservo.system import System, SystemConfig
from jtservo.system.deployment import Deployment


@dataclass(frozen=True)
class StepReport(Result):
    """How one step of a task went: its kind ("move", "joint", "dwell"), motion id, start
    and end (s), and the error at its end (a move: mm from its goal; a joint motion: the
    largest joint error, deg)."""

    optional: ClassVar[frozenset[str]] = frozenset(
        {"goal_m", "error_at_end_mm", "error_at_end_deg"}
    )
    type: str
    motion_id: int
    t_start_s: float
    t_end_s: float
    goal_m: list[float] | None = None
    error_at_end_mm: float | None = None
    error_at_end_deg: float | None = None


@dataclass(frozen=True)
class TaskResult(Result):
    """A task's run: which task, config, scene and executor, and each step's report."""

    task: str
    source: str
    config: str
    scene: str
    executor: str
    steps: tuple[StepReport, ...]


class TaskEpisode(Episode):
    """A task file's steps, checked whole from the pose the arm is at (before anything
    moves), then run one Primitive step at a time."""

    def __init__(
        self,
        task: Task,
        config: SystemConfig,
        scene: str = "none",
        realtime: bool = False,
        kind: str = "task",
    ) -> None:
        self.task, self.scene, self.realtime = task, scene, realtime
        self.first_motion_id = 1
        self.config = config = config_for(config, scene)
        self.name = f"realtime_{config.name}" if realtime else kind
        self.kind = "task" if realtime else kind
        self.steps: list[Step] = []
        self.reports: list[StepReport] = []
        self.total = self.done = 0.0

    def setup(self) -> Setup:
        return Setup(self.config, real_arm(), scene_named(self.scene), rolls=rolls_for(self.scene))

    def info(self) -> dict[str, Any]:
        task = self.task
        info: dict[str, Any] = {"task": task.name, "source": task.source, "steps": list(task.steps)}
        info["scene"] = self.scene
        if self.realtime:
            info |= {"config": self.config.describe(), "settle_s": 1.0, "window_s": 0.03}
        return info

    def initialize(self, system: System) -> None:
        self.operator = op = Operator(system, first_motion_id=self.first_motion_id)
        system.run(0.05)
        waited = 0.05
        while self.realtime and system.read("joint_feedback").empty and waited < 5.0:
            system.run(0.05)  # OS processes: the first feedback may take a moment
            waited += 0.05
        p0, R0, _ = op.pose_now()
        self.steps = self.task.resolve(p0, R0, op.model.pose, op.planning.default_trajectory)
        op.check(self.steps)
        self.total = sum(s.duration_s for s in self.steps)

    def step(self, system: System) -> None:
        op = self.operator
        st = self.steps[len(self.reports)]
        r = op.execute(st)
        self.done += st.duration_s
        p, _, q = op.pose_now()
        kind = (
            "dwell" if isinstance(st, Dwell) else "joint" if isinstance(st, JointMotion) else "move"
        )
        report = StepReport(kind, r.motion_id, r.t_start, r.t_end)
        if isinstance(st, Motion):
            err_mm = float(np.linalg.norm(p - st.p_world_goal) * 1e3)
            report = StepReport(
                kind, r.motion_id, r.t_start, r.t_end, st.p_world_goal.tolist(), err_mm
            )
        elif isinstance(st, JointMotion):
            err_deg = float(np.rad2deg(np.abs(q - st.q_goal).max()))
            report = StepReport(kind, r.motion_id, r.t_start, r.t_end, error_at_end_deg=err_deg)
        self.reports.append(report)

    def should_end(self, system: System) -> bool:
        return len(self.reports) == len(self.steps)

    def progress(self) -> tuple[float, float]:
        return self.done, self.total

    def result(self, system: System) -> TaskResult:
        return TaskResult(
            self.task.name,
            self.task.source,
            self.config.name,
            self.scene,
            "realtime" if self.realtime else "lockstep",
            tuple(self.reports),
        )


def run_remote_task(
    task: Task,
    system: System,
    progress: Progress | None = None,
    kind: str = "move",
) -> TaskResult:
    """Runs a task on a system already running elsewhere (a remote operator's
    :class:`~jtservo.system.remote.RemoteOperator`, started): the same checks from the
    pose the arm is at, the same steps and report as :func:`run_task`; the running
    system records it."""
    episode = TaskEpisode(task, system.config, "none", True, kind)
    # Above any id the running system may have used (it does not resend its last one).
    episode.first_motion_id = time.time_ns() // 1_000_000
    episode.initialize(system)
    while not episode.should_end(system):
        episode.step(system)
        done = episode.progress()
        if progress is not None:
            progress(*done)
    return episode.result(system)


def run_task(
    path: str | Path | Task,
    config: str = "seed",
    scene: str = "none",
    realtime: bool = False,
    start_method: str = "spawn",
    progress: Progress | None = None,
    record: RunRecord | None = None,
    kind: str = "task",
    deployment: Deployment | None = None,
    listen: tuple[str, ...] = (),
) -> TaskResult:
    """Loads, checks (before anything moves) and runs a task file (or a :class:`Task`);
    returns a summary. With ``record``, the run is a ``kind`` segment of it (in real
    time, made from every OS process's writes after the stop). Ctrl-C brings the arm to
    a safe hold. With ``deployment`` (real time), the boards run on its nodes.

    Raises:
        TaskFileError, UnreachableGoalError, UnknownObjectError: before any motion.
    """
    task = path if isinstance(path, Task) else Task.load(path)
    cfg = SystemConfig.load(config or ("realtime" if realtime else "seed"))
    episode = TaskEpisode(task, cfg, scene, realtime, kind)
    return run_episode(
        episode,
        record,
        progress,
        realtime=realtime,
        start_method=start_method,
        deployment=deployment,
        listen=listen,
    )
