"""Running a task file (a sequence of Primitive motions and dwells) on the simulated arm."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from jtservo.experiments.scenes import SceneName, scene_named
from jtservo.primitive.motion import Dwell, JointMotion, Motion
from jtservo.primitive.runner import Operator
from jtservo.primitive.task import Task
from jtservo.record.system import RunRecord, parts_folder, recording
from jtservo.robot import k1607
from jtservo.sensory.settings import VisionSettings
from jtservo.sim.plant import Plant
from jtservo.system import LockstepSystem, RealtimeSystem, SystemConfig, held_on_interrupt

Progress = Callable[[float, float], None]


def run_task(
    path: str | Path | Task,
    config: str = "seed",
    scene: str = "none",
    realtime: bool = False,
    start_method: str = "spawn",
    progress: Progress | None = None,
    record: RunRecord | None = None,
    kind: str = "task",
) -> dict[str, Any]:
    """Loads, checks (before anything moves) and runs a task file (or a :class:`Task`);
    returns a summary. With ``record`` (lockstep only), the run is a ``kind`` segment of
    it. Ctrl-C brings the arm to a safe hold.

    Raises:
        TaskFileError, UnreachableGoalError, UnknownObjectError: before any motion.
    """
    task = path if isinstance(path, Task) else Task.load(path)
    cfg = SystemConfig.load(config or ("realtime" if realtime else "seed"))
    spec = k1607.spec()
    arm = spec.perturbed(0, 0.02, 0.002)
    sc = scene_named(scene)
    if scene == SceneName.BOARD and cfg.vision is None:
        cfg = cfg.with_vision(VisionSettings.load())  # the board is watched by its camera
    system: Any
    if realtime:
        parts = None if record is None else parts_folder(record)
        system = RealtimeSystem(cfg, arm, start_method=start_method, record_dir=parts, scene=sc)
        system.start()
    else:
        system = LockstepSystem(cfg, Plant(arm, cfg.rcs.step_s, sc))
    info = {"task": task.name, "source": task.source, "steps": list(task.steps), "scene": scene}
    try:
        with (
            recording(None if realtime else record, system, kind, kind, info) as rec,
            held_on_interrupt(system) if not realtime else nullcontext(),
        ):
            op = Operator(system)
            system.run(0.05)
            waited = 0.05
            while realtime and system.read("joint_feedback").empty and waited < 5.0:
                system.run(0.05)  # OS processes: the first feedback may take a moment
                waited += 0.05
            p0, R0, _ = op.pose_now()
            steps = task.resolve(p0, R0, op.model.pose, op.planning.default_trajectory)
            op.check(steps)
            total = sum(s.duration_s for s in steps)
            done = 0.0
            results = []
            for st in steps:
                r = op.execute(st)
                done += st.duration_s
                if progress is not None:
                    progress(done, total)
                entry: dict[str, Any] = {
                    "type": "dwell"
                    if isinstance(st, Dwell)
                    else "joint"
                    if isinstance(st, JointMotion)
                    else "move",
                    "motion_id": r.motion_id,
                    "t_start_s": r.t_start,
                    "t_end_s": r.t_end,
                }
                p, _, q = op.pose_now()
                if isinstance(st, Motion):
                    entry["goal_m"] = st.p_world_goal.tolist()
                    entry["error_at_end_mm"] = float(np.linalg.norm(p - st.p_world_goal) * 1e3)
                elif isinstance(st, JointMotion):
                    entry["error_at_end_deg"] = float(np.rad2deg(np.abs(q - st.q_goal).max()))
                results.append(entry)
            if rec is not None:
                rec.result.update({"steps": results})
    finally:
        if realtime:
            try:
                system.stop()
            finally:
                if record is not None and parts is not None:
                    from jtservo.experiments.timing import record_realtime

                    rt = {**info, "config": cfg.describe(), "settle_s": 1.0, "window_s": 0.03}
                    name = f"realtime_{cfg.name}"
                    record_realtime(record, system, name, "task", rt, parts, {})
    return {
        "task": task.name,
        "source": task.source,
        "config": cfg.name,
        "scene": scene,
        "executor": "realtime" if realtime else "lockstep",
        "steps": results,
    }
