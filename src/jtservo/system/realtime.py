"""The real-time system: each processor an OS process, the plant in its own.

The processes are the same objects as in lockstep (built by :mod:`jtservo.system.
registry`); only the executor differs. The plant process runs the emulated K-1607 on the
wall clock: every tick it takes the newest command packet, latches and sends feedback,
and advances the MuJoCo arm by one tick of physics; with the vision, the board camera's
frame grabber writes its image pairs to common memory from there, as a camera on its
own host would. The plant's OS process is hardened as the config's ``[plant]`` table
asks, as the processors are (:mod:`jtservo.rcs.hardening`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from jtservo.rcs.config import NS, to_ns
from jtservo.rcs.exceptions import ConfigError, ProcessFailedError, RcsError
from jtservo.rcs.hardening import Applied, CycleGc, Hardening, Refusal, harden, refusal_line, relax
from jtservo.rcs.process import CyclicProcess, Period
from jtservo.rcs.realtime import RealtimeExecutor, await_start, child_session
from jtservo.rcs.store import Store
from jtservo.rcs.supervisor import ChildControl
from jtservo.rcs.trace import APPLY, WRITE, Trace
from jtservo.rcs.transport import Transport
from jtservo.record.system import store_recording
from jtservo.robot import k1607
from jtservo.robot.spec import ArmSpec
from jtservo.sensory.settings import VisionSettings
from jtservo.sensory.timing import vision_timing
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.servo.settings import ServoSettings
from jtservo.sim.board import BallReleaser, BallRolls, BoardScene
from jtservo.sim.camera import board_camera
from jtservo.sim.catching import board_of
from jtservo.sim.controller import K1607Controller
from jtservo.sim.framegrabber import FrameGrabber
from jtservo.sim.link import SerialLink
from jtservo.sim.plant import Plant, Scene
from jtservo.sim.plant_log import PlantLog
from jtservo.sim.scenes import FT_FORCE, FT_TORQUE
from jtservo.sim.viewer import ArmViewer
from jtservo.system import registry
from jtservo.system.config import SystemConfig
from jtservo.system.registry import LevelSettings


@dataclass(frozen=True)
class SystemFactory:
    """Builds a board's processes and the link endpoint inside its child process."""

    levels: LevelSettings
    record_dir: str | None = None

    def recording(self, store: Store, who: str) -> AbstractContextManager[None]:
        """Records the child's writes to ``record_dir/who.mcap`` (nothing without one)."""
        return _recording(self.record_dir, store, who)

    def processes(self, names: tuple[str, ...]) -> dict[str, CyclicProcess]:
        return registry.build(names, self.levels)

    def activation(self, store: Store) -> Callable[[str], bool]:
        return registry.activation(store)

    def endpoints(
        self, store: Store, on_write: Callable[[str, int, float, float], None]
    ) -> Mapping[str, Any]:
        i = self.levels.servo.interface()
        link = SerialLink(store, i.command_transfer_s, i.feedback_transfer_s, on_write)
        return {"serial_link": link}


def _recording(record_dir: str | None, store: Store, who: str) -> AbstractContextManager[None]:
    """Records ``store``'s writes in this OS process to ``record_dir/who.mcap``."""
    if record_dir is None:
        return nullcontext()
    return store_recording(store, Path(record_dir) / f"{who}.mcap")


class Referee(Protocol):
    """Evaluation that watches the plant's truth every tick in the plant's OS process
    (the catch judge of a real-time trial), picklable; never part of the control.
    It may read common memory (to see when to let the ball go), never write it."""

    def tick(self, t_s: float, plant: Plant, store: Store) -> None:
        """Called every controller tick, before the physics step (as lockstep's
        recorders are), with the tick's time on the run's clock."""
        ...

    def result(self) -> Any:
        """What it found (sent to the parent with the plant's results)."""
        ...


@dataclass(frozen=True)
class PlantSpec:
    """What the plant's OS process simulates (picklable).

    Attributes:
        arm: the "real" arm.
        step_s: the physics step, s.
        scene: what is around the arm (a table, the board with the cup), or None.
        start_q: the arm's joint angles at the start, rad (None: the ready pose).
        vision: the vision's settings, when the system runs it: the plant process then
            runs the board camera and its frame grabber, which writes image pairs to
            common memory (the scene must have the board).
        rolls: when to release the ball from the top of the board, or None.
        referee: evaluation run in the plant's process every tick, or None.
        viewer: show the arm in MuJoCo's viewer from the plant's process (``--viewer``;
            it needs a display there).
    """

    arm: ArmSpec
    step_s: float
    scene: Scene | None = None
    start_q: tuple[float, ...] | None = None
    vision: VisionSettings | None = None
    rolls: BallRolls | None = None
    referee: Referee | None = None
    viewer: bool = False

    def board(self) -> BoardScene | None:
        """The board of the scene, if it has one."""
        return board_of(self.scene)

    @classmethod
    def of(
        cls,
        config: SystemConfig,
        arm: ArmSpec | None,
        scene: Scene | None,
        start_q: tuple[float, ...] | None,
        rolls: BallRolls | None,
        referee: Referee | None = None,
        viewer: bool = False,
    ) -> PlantSpec:
        """The plant a system config runs (the nominal K-1607 if ``arm`` is None).

        Raises:
            ConfigError: the config runs the vision but the scene has no board.
        """
        arm = arm if arm is not None else k1607.spec()
        plant = cls(arm, config.rcs.step_s, scene, start_q, config.vision, rolls, referee, viewer)
        if config.vision is not None and plant.board() is None:
            raise ConfigError("scene", "the config runs the vision", "a scene with the board")
        return plant


def plant_main(
    control: ChildControl,
    transport: Transport,
    start_timeout_s: float,
    spec: PlantSpec,
    settings: ServoSettings,
    record_dir: str | None = None,
    hardening: Hardening | None = None,
) -> None:
    """The plant's OS process: the emulated controller and the arm on the wall clock,
    the board camera's frame grabber when the system runs the vision, and the ball's
    rolls; with ``record_dir``, the writes made here (the link's, the camera's) are
    recorded there (``plant.mcap``). With ``hardening``, it asks the OS for it before
    its first tick (:func:`~jtservo.rcs.hardening.harden`)."""
    with child_session(control, transport) as store:
        iface = settings.interface()
        plant = Plant(spec.arm, spec.step_s, spec.scene)
        if spec.start_q is not None:
            plant.reset(spec.start_q)
        trace = Trace()
        link = SerialLink(
            store, iface.command_transfer_s, iface.feedback_transfer_s, trace.recorder()
        )

        def applied(t_apply: float, t_sample: float) -> None:
            trace.add(to_ns(t_apply), APPLY, "k1607", 0, t_sample)

        controller = K1607Controller(plant, link, iface, on_apply=applied)
        log = PlantLog()
        tick = to_ns(iface.tick_s)
        t_tick = 0
        grabber = None
        if spec.vision is not None:
            camera = board_camera(spec.vision, plant.model, plant.data)

            def grab() -> tuple[Any, float]:
                # The image shows the plant at this tick, on the run's clock.
                return camera.capture(plant.model, plant.data), t_tick / NS

            def grabbed(name: str, seq: int, t_ns: int, t_sample: float) -> None:
                trace.add(t_ns, WRITE, name, seq, t_sample)

            grabber = FrameGrabber(store, spec.vision, grab, grabbed)
        # The force/torque sensor's interface, where the scene has the sensor: a reading
        # (the mean over the tick's physics steps) every tick.
        ft = plant.has_sensor(FT_FORCE)
        board = spec.board()
        releaser = (
            BallReleaser(board, spec.rolls)
            if board is not None and spec.rolls is not None
            else None
        )
        # The live view, unpaced: the wall clock paces the plant already. It opens before
        # the start, so a missing display fails the run before the arm moves.
        view = ArmViewer(plant.model, plant.data, paced=False) if spec.viewer else None
        granted = harden(hardening or Hardening())
        clock = await_start(control, store, "plant", start_timeout_s, granted)
        lateness: list[int] = []
        k = 0
        cpu0 = time.process_time()
        # The collector stays off from tick to tick: the plant has no idle time long
        # enough for a collection between two ticks of a fast interface.
        cycle_gc = CycleGc(granted.gc_off)
        with _recording(record_dir, store, "plant"), cycle_gc:
            while not control.stopping():
                t_tick = clock.start_ns + k * tick
                clock.sleep_until(t_tick)  # late ticks run back to back: physics keeps pace
                now = clock.ns()
                lateness.append(now - t_tick)
                if releaser is not None:
                    releaser.at(t_tick, plant.model, plant.data)
                if grabber is not None:  # an exposure sees the plant before this tick's step
                    grabber.advance(t_tick)
                controller.tick(now / NS)
                log.record(t_tick / NS, plant, now / NS)
                if spec.referee is not None:
                    spec.referee.tick(t_tick / NS, plant, store)
                plant.step(controller.substeps)
                k += 1
                if view is not None:
                    view(t_tick / NS, plant)
                if ft:
                    store.write(
                        "ft_sensor",
                        {
                            "force": plant.sensor_mean(FT_FORCE),
                            "torque": plant.sensor_mean(FT_TORQUE),
                        },
                        clock.now(),
                        (t_tick + tick) / NS,
                    )
        relax(granted)
        if view is not None:
            view.close()
        ctl = {
            "state": controller.state.name,
            "hold_reason": controller.hold_reason,
            "hold_time_s": controller.hold_time,
        }
        control.done(
            {
                "trace": trace,
                "log": log.arrays(),
                "lateness_ns": lateness,
                "cpu_s": time.process_time() - cpu0,
                "controller": ctl,
                "camera_pairs": 0 if grabber is None else grabber.pairs,
                "ball_releases": 0 if releaser is None else releaser.released,
                "referee": None if spec.referee is None else spec.referee.result(),
                "hardening": {**granted.describe(), **cycle_gc.describe()},
            }
        )


def brake_wait_s(config: SystemConfig) -> float:
    """How long after the processors stop the plant runs on, so that the controller sees
    the torques stop and sets the brakes: its watchdog and two ticks, s."""
    iface = config.servo.interface()
    return iface.watchdog_s + 2 * iface.tick_s


def _pct(values: list[int] | np.ndarray, q: float) -> float | None:
    return float(np.percentile(np.asarray(values) / 1e6, q)) if len(values) else None


def _ticks_since(t: np.ndarray | list[float], since_s: float) -> int:
    """The index of the first plant tick at or after ``since_s`` (the plant logs one
    row per tick, as it records one lateness)."""
    return int(np.searchsorted(np.asarray(t, dtype=float), since_s - 1e-12))


def _refused(hardening: Mapping[str, Mapping[str, Any]]) -> str | None:
    """The refusal line (:func:`~jtservo.rcs.hardening.refusal_line`) from the children's
    described hardening."""
    applied = {
        n: Applied(refused=tuple(Refusal(k, v) for k, v in h.get("refused", {}).items()))
        for n, h in hardening.items()
    }
    return refusal_line(applied)


class RealtimeSystem:
    """Every processor as an OS process on shared memory, with the plant in real time.

    Use as a context manager, or call :meth:`start` and :meth:`stop`.

    Args:
        config: the system config (its exec_s are not used).
        arm: the "real" arm (default: the nominal K-1607).
        start_method: "spawn" or "fork".
        record_dir: where every OS process (and this one) records its common-memory
            writes, a file each (``board1.mcap`` ... ``plant.mcap``, ``operator.mcap``).
        scene: what is around the arm; a config that runs the vision needs the board.
        start_q: the arm's joint angles at the start, rad (None: the ready pose).
        rolls: when the ball is released from the top of the board (with the board).
        referee: evaluation in the plant's process every tick (a real-time catch trial's
            judge), or None.
        viewer: show the arm in MuJoCo's viewer, from the plant's process.

    Raises:
        ConfigError: the config runs the vision but the scene has no board.
    """

    def __init__(
        self,
        config: SystemConfig,
        arm: ArmSpec | None = None,
        start_method: str = "spawn",
        record_dir: str | Path | None = None,
        scene: Scene | None = None,
        start_q: tuple[float, ...] | None = None,
        rolls: BallRolls | None = None,
        referee: Referee | None = None,
        viewer: bool = False,
    ):
        self.config = config
        self.record_dir = None if record_dir is None else str(record_dir)
        plant = PlantSpec.of(config, arm, scene, start_q, rolls, referee, viewer)
        plant_args = (plant, config.servo, self.record_dir, config.hardening("plant"))
        extra = {"plant": (plant_main, plant_args)}
        self.executor = RealtimeExecutor.on_shared_memory(
            config.rcs,
            config.schemas(),
            SystemFactory(config.levels, self.record_dir),
            extra,
            start_method,
        )
        self._recording: AbstractContextManager[None] | None = None
        self.results: dict[str, Any] = {}
        self.final: dict[str, Any] = {}
        #: The child whose failure ended the run, if one did.
        self.failure: ProcessFailedError | None = None
        self._stopped = False
        self._trace = Trace()  # the parent's own writes (servo commands)

    def __enter__(self) -> RealtimeSystem:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._stopped and self.executor.state.value in ("running", "failed"):
            self.stop(brake=exc[0] is not None)

    def start(self) -> None:
        """Starts the children and waits until all are ready (raises on timeout/failure)."""
        self.executor.start()
        if self.record_dir is not None and self.executor.store is not None:
            self._recording = _recording(self.record_dir, self.executor.store, "operator")
            self._recording.__enter__()

    @property
    def now(self) -> float:
        """Seconds since the common epoch."""
        return self.executor.now()

    def command(self, cmd: ServoCommand) -> None:
        """Sends a Servo command to the Job Assigner through shared memory."""
        self.write("servo_command", bufs.encode(cmd))

    def write(self, name: str, values: dict[str, Any]) -> None:
        """Writes a buffer from the parent (the operator), traced."""
        if self.executor.store is None:
            raise RcsError("the system is not running")
        now = self.now
        seq = self.executor.store.write(name, values, now)
        self._trace.add(to_ns(now), WRITE, name, seq)

    def read(self, name: str) -> Any:
        """The latest record of a buffer (while running)."""
        if self.executor.store is None:
            raise RcsError("the system is not running")
        return self.executor.store.read(name)

    def run(self, duration: float) -> None:
        """Lets the system run. A child that fails stops the run safely: the others
        stop, the controller sets the brakes (:meth:`stop` with ``brake``), and then
        its :class:`ProcessFailedError` is raised (the results are kept)."""
        try:
            self.executor.sleep(duration)
        except ProcessFailedError as exc:
            self.failure = exc
            try:
                self.stop(brake=True)
            except ProcessFailedError:
                pass  # a second failure while stopping: the first one is the news
            raise

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """Stops every process, the plant last: the controller's watchdog sets the
        brakes before it stops, and the arm stays where it is (``settle_s`` is not
        used: nothing runs on)."""
        if not self._stopped:
            self.stop(brake=True)

    def kill_processor(self, name: str) -> None:
        """SIGKILLs a processor's OS process."""
        self.executor.kill(name)

    @property
    def brake_wait_s(self) -> float:
        """How long after the processors stop the plant runs on (:func:`brake_wait_s`)."""
        return brake_wait_s(self.config)

    def stop(self, brake: bool = False) -> dict[str, Any]:
        """Stops everything and gathers traces, plant log and statistics (once: a
        second call returns them). With ``brake`` the plant stops
        :attr:`brake_wait_s` after the processors, with the arm on its brakes.

        Raises:
            ProcessFailedError: a child failed at the stop (what the others sent is
                kept in :attr:`results`).
        """
        if self._stopped:
            return self.results
        store = self.executor.store
        if store is not None:  # the last word of the servo, before the memory goes
            self.final = servo_last_word(store)
        if self._recording is not None:
            self._recording.__exit__(None, None, None)
            self._recording = None
        self._stopped = True
        try:
            self.results = self.executor.stop(hold_s=self.brake_wait_s if brake else 0.0)
        finally:
            self.results = self.executor.results
        return self.results

    @property
    def trace(self) -> Trace:
        """Every child's trace events, merged in time order (after the stop)."""
        out = Trace()
        out.merge(self._trace)
        for r in self.results.values():
            out.merge(r["trace"])
        return out

    def plant_log(self) -> dict[str, np.ndarray]:
        """The plant's truth at every tick: t, q, tool, tau, braked."""
        return self.results["plant"]["log"]

    def report(self, since_s: float = 0.0) -> dict[str, Any]:
        """Overruns per process, jitter p50/p99 and around-the-loop p50/p99, in ms
        (:func:`realtime_report`)."""
        return realtime_report(self.config, self.results, self.trace, self.final, since_s)


def servo_last_word(store: Store) -> dict[str, Any]:
    """What Execution and the Job Assigner last wrote that a run's report gives: the
    latched fault, and the commands rejected, refused (a dead process) and the mode
    switches abandoned (read before the common memory goes)."""
    tq, ja = store.read("torque"), store.read("ja_status")
    return {
        "execution_fault": bufs.FAULTS[int(tq["fault"])] if not tq.empty else "none",
        "rejected_commands": int(ja["rejected"]) if not ja.empty else 0,
        "refused_commands": int(ja["refused"]) if not ja.empty else 0,
        "abandoned_switches": int(ja["abandoned"]) if not ja.empty else 0,
    }


def starved_processes(runs: Mapping[str, tuple[int, int]]) -> dict[str, str]:
    """The periodic processes that missed at least as many releases as they ran
    (``runs``: (runs, releases skipped) per periodic process), each with its counts: a
    board that had no CPU for them (a host too slow for the config's CPU plan, or
    another real-time load above them). A process that is off (not needed by the mode)
    neither runs nor misses; a dead board is a failure of its own.
    """
    return {
        proc: f"{n} runs, {missed} releases missed"
        for proc, (n, missed) in sorted(runs.items())
        if n + missed >= 10 and missed >= n
    }


def realtime_report(
    config: SystemConfig,
    results: Mapping[str, Any],
    tr: Trace,
    final: Mapping[str, Any],
    since_s: float = 0.0,
) -> dict[str, Any]:
    """A real-time run's report from its children's results: overruns per process,
    jitter p50/p99 and around-the-loop p50/p99/max, in ms, the torque interface's
    deadlines, and the hardening each child got.

    Jitter is the release lateness (start − release) of periodic processes, the
    plant tick's lateness, and for RRC Communications and Execution the deviation of
    each cycle (start to start) from the servo period.

    ``interface`` counts the torque interface's missed deadlines after ``since_s``:
    ``late_ticks``, controller ticks that started a tick or more late;
    ``late_exchanges``, RRC Communications cycles (start to start) longer than the
    servo period by half a tick or more (an exchange that slipped a tick: its torque
    reached the arm a tick late); ``watchdog``, whether the controller's watchdog held
    the arm. ``starved`` names the periodic processes that missed at least as many
    releases as they ran (:func:`starved_processes`): the host did not give their
    board the CPU. ``realtime.hardening`` is what each child got of its hardening
    (:meth:`~jtservo.rcs.hardening.Applied.describe`), ``realtime.refused`` the line
    that said what the OS refused (None: nothing).
    """
    since = to_ns(since_s)
    overruns: dict[str, int] = {}
    runs: dict[str, tuple[int, int]] = {}
    jitter: dict[str, dict[str, float | None]] = {}
    for r in results.values():
        for proc, st in r.get("stats", {}).items():
            overruns[proc] = st["overruns"]
            trig = config.rcs.processes[proc].trigger
            if isinstance(trig, Period):
                runs[proc] = (st["runs"], st["skipped"])
            if isinstance(trig, Period) and st["jitter_ns"]:
                jitter[proc] = {
                    "p50_ms": _pct(st["jitter_ns"], 50),
                    "p99_ms": _pct(st["jitter_ns"], 99),
                }
    late = results["plant"]["lateness_ns"]
    jitter["plant_tick"] = {"p50_ms": _pct(late, 50), "p99_ms": _pct(late, 99)}
    tick = config.servo.interface().tick_s
    plant_overruns = int(sum(1 for x in late if x > tick * NS))
    period = config.period_s * 1e3
    late_exchanges = 0
    for proc in ("rrc_communications", "execution"):
        starts = tr.spans(proc)[:, 0]
        starts = starts[starts >= since]
        if len(starts) > 2:
            cycles = np.diff(starts) / 1e6
            dev = np.abs(cycles - period)
            jitter[f"{proc}_cycle"] = {
                "p50_ms": float(np.percentile(dev, 50)),
                "p99_ms": float(np.percentile(dev, 99)),
            }
            if proc == "rrc_communications":
                late_exchanges = int(np.sum(cycles >= period + tick * 1e3 / 2))
    tick_from = _ticks_since(results["plant"]["log"]["t"], since_s)
    late_after = np.asarray(late[tick_from:], dtype=np.int64)
    ctl = results["plant"]["controller"]
    interface = {
        "late_ticks": int(np.sum(late_after >= tick * NS)),
        "tick_lateness_p99_ms": _pct(late_after, 99),
        "tick_lateness_max_ms": float(late_after.max() / 1e6) if len(late_after) else None,
        "late_exchanges": late_exchanges,
        "watchdog": str(ctl.get("hold_reason", "")).startswith("watchdog"),
    }
    hardening = {n: r["hardening"] for n, r in results.items() if "hardening" in r}
    atl = tr.around_the_loop_ns(since)
    wall = results["plant"]["log"]["t"][-1] if len(results["plant"]["log"]["t"]) else 0
    cpu = {n: round(r["cpu_s"] / wall, 3) for n, r in results.items() if wall and "cpu_s" in r}
    out: dict[str, Any] = {}
    if config.vision is not None:
        plant = results["plant"]
        out["vision"] = {  # over the whole run: the ball rolls from the start
            **vision_timing(tr, config.vision),
            "ball_releases": plant.get("ball_releases", 0),
        }
    return {
        **out,
        "cpu_load": cpu,
        "overruns": {**overruns, "plant": plant_overruns},
        "starved": starved_processes(runs),
        "jitter": jitter,
        "around_the_loop_p50_ms": _pct(atl, 50),
        "around_the_loop_p99_ms": _pct(atl, 99),
        "around_the_loop_max_ms": float(atl.max() / 1e6) if len(atl) else None,
        "around_the_loop_ms": _pct(atl, 50),
        "interface": interface,
        "realtime": {"hardening": hardening, "refused": _refused(hardening)},
        "processes": tr.exec_ms(),
        "controller": results["plant"]["controller"],
        **final,
        "applied_torques": len(atl),
    }
