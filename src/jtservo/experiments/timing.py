"""The Servo Level's timing (seed §3, Table 1, Figure 3): the ready pose held through
every process, in lockstep or in real time.

Each holds the K-1607's ready pose in world mode with the seed's free-space gains, on a
"real" arm whose masses differ from the controller's model, and reports what the trace
and the plant measured.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from jtservo.experiments.results import Result
from jtservo.experiments.runner import Episode, Progress, Setup, run_episode
from jtservo.experiments.scenes import SceneName, config_for, rolls_for, scene_named
from jtservo.record.system import RunRecord
from jtservo.robot import k1607
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.sim.plant import real_arm
from jtservo.spatial import quat_from_matrix
from jtservo.system import LockstepSystem, RealtimeSystem, System, SystemConfig
from jtservo.system.deployed import DeployedSystem
from jtservo.system.deployment import Deployment

#: A deployment's part of the real-time report.
_NETWORK = (
    "transport",
    "deployment",
    "nodes",
    "links",
    "lost_nodes",
    "restored_nodes",
    "alive_at_stop",
    "failures",
    "ros2_goals",
    "remote_commands",
)

Array = NDArray[np.float64]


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


@dataclass(frozen=True)
class LockstepTiming(Result):
    """A lockstep hold's timing (seed Table 1, Figure 3) and hold error.

    Attributes:
        around_the_loop_ms: median feedback-sample-to-torque-applied time, ms (None:
            no torque reached the arm); its p50, p99 and max beside it.
        processes: each process's median execution time in the trace, ms.
        host_processes: each process's median time on this host, ms.
        overruns: each process's overruns.
        config: the config's allocation and timing (``SystemConfig.describe``).
        hold_error_max_mm, hold_error_final_mm, hold_error_max_from_start_mm: the tool
            point's distance from the held pose: after settling, at the end, overall.
        duration_s: simulated s; executor: "lockstep".
        vision: on the board, the vision's timing (:func:`vision_timing`) and the
            number of balls released; None (left out) elsewhere.
    """

    optional: ClassVar[frozenset[str]] = frozenset(
        {
            "around_the_loop_p50_ms",
            "around_the_loop_p99_ms",
            "around_the_loop_max_ms",
            "vision",
        }
    )
    around_the_loop_ms: float | None
    around_the_loop_p50_ms: float | None
    around_the_loop_p99_ms: float | None
    around_the_loop_max_ms: float | None
    processes: Mapping[str, float]
    host_processes: Mapping[str, float]
    overruns: Mapping[str, int]
    config: Mapping[str, Any]
    hold_error_max_mm: float
    hold_error_final_mm: float
    hold_error_max_from_start_mm: float
    duration_s: float
    executor: str = "lockstep"
    vision: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class RealtimeTiming(Result):
    """A real-time hold's timing: loads, overruns, jitter, the around-the-loop time, the
    controller's state, the hold error (and, on the board, the vision's timing).

    Attributes are those of the ``jtservo run --realtime`` JSON; times in ms.
    """

    optional: ClassVar[frozenset[str]] = frozenset(
        {
            "vision",
            "network",
            "around_the_loop_max_ms",
            "realtime",
            "interface",
            "starved",
            "abandoned_switches",
        }
    )
    vision: Mapping[str, Any] | None
    cpu_load: Mapping[str, float]
    overruns: Mapping[str, int]
    jitter: Mapping[str, Mapping[str, float | None]]
    around_the_loop_p50_ms: float | None
    around_the_loop_p99_ms: float | None
    around_the_loop_ms: float | None
    processes: Mapping[str, float]
    controller: Mapping[str, Any]
    execution_fault: str
    rejected_commands: int
    applied_torques: int
    hold_error_max_mm: float
    hold_error_final_mm: float
    hold_error_max_from_start_mm: float
    duration_s: float
    settle_s: float
    executor: str
    braked_at_end: bool
    config: Mapping[str, Any]
    #: On a deployment: the transport, the nodes (name, pid, boards), per-link latency,
    #: clock offsets, and the nodes lost.
    network: Mapping[str, Any] | None = None
    around_the_loop_max_ms: float | None = None
    #: On one host: what each OS process got of its hardening (SCHED_FIFO priority,
    #: CPU, locked memory, the collector), and the line saying what the OS refused.
    realtime: Mapping[str, Any] | None = None
    #: The torque interface's deadlines: late ticks, their lateness, exchanges that
    #: slipped a tick, the watchdog.
    interface: Mapping[str, Any] | None = None
    #: Periodic processes that missed at least as many releases as they ran, with the
    #: counts ("126 runs, 1326 releases missed"): the host lacks CPU for the config.
    starved: Mapping[str, str] | None = None
    #: Mode switches the Job Assigner gave up (a needed process gave no output within
    #: max_switch_s); the mode before stays, so a first command abandoned never moves.
    abandoned_switches: int = 0


class HoldEpisode(Episode):
    """The ready pose held in world mode, for ``duration_s``: the timing experiment.

    Args:
        config: the process config.
        duration_s: how long, s (simulated, or on the wall clock in real time).
        realtime: run as OS processes (settle_s is for it).
        settle_s: a real-time hold's figures are taken after this, s.
        window_s: the width of Figure 3's window, kept in the record, s.
        scene: "none", "table" or "board" (on the board the vision runs and a ball
            rolls down it every 3 s, from 0.5 s).
        start_method: how the real-time OS processes start (for the report).
    """

    kind = "timing"

    def __init__(
        self,
        config: SystemConfig,
        duration_s: float,
        realtime: bool = False,
        settle_s: float = 2.0,
        window_s: float = 0.03,
        scene: str = "none",
        start_method: str = "spawn",
    ) -> None:
        self.realtime, self.duration_s, self.scene = realtime, duration_s, scene
        self.start_method = start_method
        self.config = config_for(config, scene)
        self.goal, self.cmd = ready_hold()
        # A lockstep hold settles in its first 0.2 s (the arm starts on its brakes).
        self.settle_s = settle_s if realtime else min(0.2, duration_s / 2)
        self.window_s = window_s
        self.name = f"{'realtime' if realtime else 'timing'}_{self.config.name}"
        self.done = 0.0

    def setup(self) -> Setup:
        return Setup(self.config, real_arm(), scene_named(self.scene), rolls=rolls_for(self.scene))

    def info(self) -> dict[str, Any]:
        info = {
            "config": self.config.describe(),
            "settle_s": self.settle_s,
            "window_s": self.window_s,
        }
        if self.realtime:
            return {**info, "scene": self.scene}
        info |= {"duration_s": self.duration_s, "goal_m": self.goal.tolist()}
        return info if self.scene == SceneName.NONE else {**info, "scene": self.scene}

    def initialize(self, system: System) -> None:
        system.command(self.cmd)

    def step(self, system: System) -> None:
        # Lockstep in 0.25 s stretches, real time in 0.5 s ones (checking the children).
        dt = min(0.5 if self.realtime else 0.25, self.duration_s - self.done)
        system.run(dt)
        self.done += dt

    def should_end(self, system: System) -> bool:
        return self.done >= self.duration_s - 1e-9

    def progress(self) -> tuple[float, float]:
        return self.done, self.duration_s

    def result(self, system: System) -> LockstepTiming | RealtimeTiming:
        if isinstance(system, RealtimeSystem | DeployedSystem):
            return self._realtime(system)
        assert isinstance(system, LockstepSystem)
        out = system.summary(since_s=self.settle_s)
        assert system.log is not None  # a hold's setup logs the plant
        log = system.log.arrays()
        errors = hold_errors(log["t"], log["tool"], self.goal, self.settle_s)
        return LockstepTiming(
            around_the_loop_ms=out["around_the_loop_ms"],
            around_the_loop_p50_ms=out.get("around_the_loop_p50_ms"),
            around_the_loop_p99_ms=out.get("around_the_loop_p99_ms"),
            around_the_loop_max_ms=out.get("around_the_loop_max_ms"),
            processes=out["processes"],
            host_processes=out["host_processes"],
            overruns=out["overruns"],
            config=out["config"],
            hold_error_max_mm=errors["hold_error_max_mm"],
            hold_error_final_mm=errors["hold_error_final_mm"],
            hold_error_max_from_start_mm=errors["hold_error_max_from_start_mm"],
            duration_s=self.duration_s,
            vision=out.get("vision"),
        )

    def _realtime(self, system: RealtimeSystem | DeployedSystem) -> RealtimeTiming:
        log = system.plant_log()
        out = system.report(since_s=self.settle_s)
        t_end = float(log["t"][-1])
        errors = hold_errors(log["t"], log["tool"], self.goal, min(self.settle_s, t_end / 2))
        return RealtimeTiming(
            vision=out.get("vision"),
            cpu_load=out["cpu_load"],
            overruns=out["overruns"],
            jitter=out["jitter"],
            around_the_loop_p50_ms=out["around_the_loop_p50_ms"],
            around_the_loop_p99_ms=out["around_the_loop_p99_ms"],
            around_the_loop_ms=out["around_the_loop_ms"],
            processes=out["processes"],
            controller=out["controller"],
            execution_fault=out["execution_fault"],
            rejected_commands=out["rejected_commands"],
            applied_torques=out["applied_torques"],
            hold_error_max_mm=errors["hold_error_max_mm"],
            hold_error_final_mm=errors["hold_error_final_mm"],
            hold_error_max_from_start_mm=errors["hold_error_max_from_start_mm"],
            duration_s=t_end if self.interrupted else self.duration_s,
            settle_s=self.settle_s,
            executor=f"realtime ({self.start_method})",
            braked_at_end=bool(log["braked"][-1]),
            config=self.config.describe(),
            network={k: out[k] for k in _NETWORK if k in out} or None,
            around_the_loop_max_ms=out.get("around_the_loop_max_ms"),
            realtime=out.get("realtime"),
            interface=out.get("interface"),
            starved=out.get("starved") or None,
            abandoned_switches=int(out.get("abandoned_switches", 0)),
        )


def lockstep_timing(
    config: SystemConfig,
    duration_s: float = 1.0,
    window_s: float = 0.03,
    progress: Progress | None = None,
    record: RunRecord | None = None,
    scene: str = "none",
) -> LockstepTiming:
    """Runs the hold in lockstep and reports the seed's Table 1 and around-the-loop time.

    The figures come from the trace: execution times are finish − start of each run,
    and the around-the-loop time is from the feedback sample to the application at the
    plant of the torque computed from it. With ``record``, the run is a ``timing``
    segment of it (Figure 3 is drawn from the record, ``window_s`` wide). With
    ``scene="board"`` the vision runs and balls roll as in :func:`realtime_hold`, and
    the report has the vision's timing.
    """
    episode = HoldEpisode(config, duration_s, window_s=window_s, scene=scene)
    return run_episode(episode, record, progress)


def realtime_hold(
    config: SystemConfig,
    duration_s: float = 10.0,
    start_method: str = "spawn",
    settle_s: float = 2.0,
    progress: Progress | None = None,
    record: RunRecord | None = None,
    scene: str = "none",
    deployment: Deployment | None = None,
    listen: tuple[str, ...] = (),
) -> RealtimeTiming:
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

    With ``deployment`` the boards run on its nodes, Zenoh between them, and the report
    also has the transport, the nodes and each link's latency.
    """
    episode = HoldEpisode(
        config, duration_s, True, settle_s, scene=scene, start_method=start_method
    )
    return run_episode(
        episode,
        record,
        progress,
        realtime=True,
        start_method=start_method,
        deployment=deployment,
        listen=listen,
    )
