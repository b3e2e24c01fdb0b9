"""The Servo Level's timing (seed §3, Table 1, Figure 3): the ready pose held through
every process, in lockstep or in real time.

Each holds the K-1607's ready pose in world mode with the seed's free-space gains, on a
"real" arm whose masses differ from the controller's model, and reports what the trace
and the plant measured.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.experiments.scenes import scene_named
from jtservo.record.system import (
    RunRecord,
    merge_parts,
    parts_folder,
    recording,
    write_plant_log,
    write_trace,
)
from jtservo.robot import k1607
from jtservo.sensory.settings import VisionSettings
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.sim.board import BallRolls
from jtservo.sim.plant import Plant, real_arm
from jtservo.spatial import quat_from_matrix
from jtservo.system import LockstepSystem, RealtimeSystem, SystemConfig, held_on_interrupt

Array = NDArray[np.float64]
Progress = Callable[[float, float], None]  # (done s, total s)


def ready_hold() -> tuple[Array, ServoCommand]:
    """The ready pose's tool position (3,) m and a world-mode command to hold it."""
    model = k1607.nominal(with_gripper=True)
    p, R = model.pose(k1607.spec().ready_q)
    return p, ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE)


def hold_errors(t: Array, tool: Array, goal: Array, settle_s: float) -> dict[str, float]:
    """Tool position error, mm: max after ``settle_s``, final, and max over the whole run
    (which includes the sag on the brakes before the first torque)."""
    err = np.linalg.norm(tool - goal, axis=1) * 1e3
    return {
        "hold_error_max_mm": float(err[t >= settle_s].max()),
        "hold_error_final_mm": float(err[-1]),
        "hold_error_max_from_start_mm": float(err.max()),
    }


def lockstep_timing(
    config: SystemConfig,
    duration_s: float = 1.0,
    window_s: float = 0.03,
    progress: Progress | None = None,
    record: RunRecord | None = None,
) -> dict[str, Any]:
    """Runs the hold in lockstep and reports the seed's Table 1 and around-the-loop time.

    The figures come from the trace: execution times are finish − start of each run,
    and the around-the-loop time is from the feedback sample to the application at the
    plant of the torque computed from it. With ``record``, the run is a ``timing``
    segment of it (Figure 3 is drawn from the record, ``window_s`` wide).
    """
    system = LockstepSystem(config, Plant(real_arm(), config.rcs.step_s))
    goal, cmd = ready_hold()
    settle = min(0.2, duration_s / 2)
    info = {
        "config": config.describe(),
        "settle_s": settle,
        "window_s": window_s,
        "duration_s": duration_s,
        "goal_m": goal.tolist(),
    }
    with (
        recording(record, system, f"timing_{config.name}", "timing", info) as rec,
        held_on_interrupt(system),
    ):
        system.command(cmd)
        step = 0.25
        done = 0.0
        while done < duration_s - 1e-9:
            dt = min(step, duration_s - done)
            system.run(dt)
            done += dt
            if progress is not None:
                progress(done, duration_s)
        out = system.summary(since_s=settle)
        log = system.log.arrays() if system.log is not None else {}
        out.update(hold_errors(log["t"], log["tool"], goal, settle))
        out["duration_s"] = duration_s
        out["executor"] = "lockstep"
        if rec is not None:
            rec.result.update(out)
    return out


def realtime_hold(
    config: SystemConfig,
    duration_s: float = 10.0,
    start_method: str = "spawn",
    settle_s: float = 2.0,
    progress: Progress | None = None,
    record: RunRecord | None = None,
    scene: str = "none",
) -> dict[str, Any]:
    """Runs the hold with every processor and the plant as OS processes, in real time.

    Reports the hold error after ``settle_s`` (the arm starts on its brakes, which let it
    sag about 2 mm), overruns per process, release and cycle jitter, and the
    around-the-loop latency measured from the trace. With ``record``, the run is a
    ``timing`` segment of it, written after the stop: the merged trace, the plant's log
    and every OS process's common-memory writes (each recorded its own).

    With ``scene="board"`` the board, its camera and the cup are there and the system
    runs the vision (the frame grabber in the plant's process, Image Processing and the
    Ball World Model on their own processors): a ball is released from the top every
    3 s, and the report has the vision's update period and latency as measured.
    """
    goal, cmd = ready_hold()
    sc = scene_named(scene)
    rolls = None
    if scene == "board":
        if config.vision is None:
            config = config.with_vision(VisionSettings.load())
        rolls = BallRolls()
    parts = None if record is None else parts_folder(record)
    system = RealtimeSystem(
        config, real_arm(), start_method=start_method, record_dir=parts, scene=sc, rolls=rolls
    )
    interrupted = False
    info = {
        "config": config.describe(),
        "settle_s": settle_s,
        "window_s": 0.03,
        "scene": scene,
    }
    out: dict[str, Any] = {}
    try:
        try:
            system.start()
            system.command(cmd)
            done = 0.0
            while done < duration_s - 1e-9:
                dt = min(0.5, duration_s - done)
                system.run(dt)
                done += dt
                if progress is not None:
                    progress(done, duration_s)
        except KeyboardInterrupt:
            # The stop below holds the arm (the controller's watchdog sets its brakes);
            # the record is still written.
            interrupted = True
        finally:
            system.stop()
        log = system.plant_log()
        if interrupted and len(log["t"]) < 2:
            raise KeyboardInterrupt  # before the arm's first tick: nothing to report
        out = system.report(since_s=settle_s)
        t_end = float(log["t"][-1])
        out.update(hold_errors(log["t"], log["tool"], goal, min(settle_s, t_end / 2)))
        out["duration_s"] = t_end if interrupted else duration_s
        out["settle_s"] = settle_s
        out["executor"] = f"realtime ({start_method})"
        out["braked_at_end"] = bool(log["braked"][-1])
        out["config"] = config.describe()
    finally:
        if record is not None and parts is not None:
            record_realtime(record, system, f"realtime_{config.name}", "timing", info, parts, out)
    if interrupted:
        raise KeyboardInterrupt
    return out


def record_realtime(
    record: RunRecord,
    system: Any,
    name: str,
    kind: str,
    info: dict[str, Any],
    parts: Path,
    result: dict[str, Any],
) -> None:
    """A real-time run, after its stop (whatever ended it), as a segment of ``record``:
    the merged trace, the plant's log and every OS process's common-memory writes. A run
    that never started leaves none; a process killed before it closed its file is named
    in the segment's end (``lost_processes``)."""
    results = getattr(system, "results", {}) or {}
    if "plant" not in results:
        shutil.rmtree(parts, ignore_errors=True)
        return
    trace = system.trace
    seg = record.begin(name, kind, {**info, "realtime": True})
    write_trace(record.writer, seg, trace)
    write_plant_log(record.writer, seg, system.plant_log())
    lost = merge_parts(record, seg, parts)
    record.end(seg, {**result, "processors": dict(trace.processor), "lost_processes": lost})
