"""The real-time system: each processor an OS process, the plant in its own.

The processes are the same objects as in lockstep (built by :mod:`jtservo.system.
registry`); only the executor differs. The plant process runs the emulated K-1607 on the wall
clock: every tick it takes the newest command packet, latches and sends feedback, and
advances the MuJoCo arm by one tick of physics.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from jtservo.rcs.config import NS, to_ns
from jtservo.rcs.exceptions import RcsError
from jtservo.rcs.process import CyclicProcess, Period
from jtservo.rcs.realtime import ParentWatch, RealtimeExecutor, await_start, child_session
from jtservo.rcs.store import SharedLayout, Store
from jtservo.rcs.trace import APPLY, WRITE, Trace
from jtservo.record.system import store_recording
from jtservo.robot import k1607
from jtservo.robot.spec import ArmSpec
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.servo.settings import ServoSettings
from jtservo.sim.controller import K1607Controller
from jtservo.sim.link import SerialLink
from jtservo.sim.plant import Plant
from jtservo.sim.plant_log import PlantLog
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


def plant_main(
    conn: Connection,
    layout: SharedLayout,
    stop: Any,
    start_timeout_s: float,
    arm: ArmSpec,
    settings: ServoSettings,
    step_s: float,
    record_dir: str | None = None,
) -> None:
    """The plant's OS process: the emulated controller and the arm on the wall clock;
    with ``record_dir``, the link's writes are recorded there (``plant.mcap``)."""
    with child_session(conn, layout) as store:
        iface = settings.interface()
        plant = Plant(arm, step_s)
        trace = Trace()
        link = SerialLink(
            store, iface.command_transfer_s, iface.feedback_transfer_s, trace.recorder()
        )

        def applied(t_apply: float, t_sample: float) -> None:
            trace.add(to_ns(t_apply), APPLY, "k1607", 0, t_sample)

        controller = K1607Controller(plant, link, iface, on_apply=applied)
        log = PlantLog()
        clock = await_start(conn, "plant", start_timeout_s, stop)
        parent = ParentWatch()
        tick = to_ns(iface.tick_s)
        lateness: list[int] = []
        k = 0
        cpu0 = time.process_time()
        with _recording(record_dir, store, "plant"):
            while not stop.is_set() and not parent.gone():
                t_tick = k * tick
                clock.sleep_until(t_tick)  # late ticks run back to back: physics keeps pace
                now = clock.ns()
                lateness.append(now - t_tick)
                controller.tick(now / NS)
                log.record(t_tick / NS, plant)
                plant.step(controller.substeps)
                k += 1
        ctl = {
            "state": controller.state.name,
            "hold_reason": controller.hold_reason,
            "hold_time_s": controller.hold_time,
        }
        conn.send(
            (
                "done",
                {
                    "trace": trace,
                    "log": log.arrays(),
                    "lateness_ns": lateness,
                    "cpu_s": time.process_time() - cpu0,
                    "controller": ctl,
                },
            )
        )


def _pct(values: list[int] | np.ndarray, q: float) -> float | None:
    return float(np.percentile(np.asarray(values) / 1e6, q)) if len(values) else None


class RealtimeSystem:
    """Every processor as an OS process on shared memory, with the plant in real time.

    Use as a context manager, or call :meth:`start` and :meth:`stop`.

    Args:
        config: the system config (its exec_s are not used).
        arm: the "real" arm (default: the nominal K-1607).
        start_method: "spawn" or "fork".
    """

    def __init__(
        self,
        config: SystemConfig,
        arm: ArmSpec | None = None,
        start_method: str = "spawn",
        record_dir: str | Path | None = None,
    ):
        self.config = config
        arm = arm if arm is not None else k1607.spec()
        #: Where every OS process (and this one) records its common-memory writes, a
        #: file each (``board1.mcap`` ... ``plant.mcap``, ``operator.mcap``), or None.
        self.record_dir = None if record_dir is None else str(record_dir)
        extra = {"plant": (plant_main, (arm, config.servo, config.rcs.step_s, self.record_dir))}
        self.executor = RealtimeExecutor(
            config.rcs,
            config.schemas(),
            SystemFactory(config.levels, self.record_dir),
            extra,
            start_method,
        )
        self._recording: AbstractContextManager[None] | None = None
        self.results: dict[str, Any] = {}
        self.final: dict[str, Any] = {}
        self._trace = Trace()  # the parent's own writes (servo commands)

    def __enter__(self) -> RealtimeSystem:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.executor.state.value == "running":
            self.stop()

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
        """Lets the system run, raising if a child fails."""
        self.executor.sleep(duration)

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """Stops every process; the controller's watchdog then sets the brakes within its
        time, and the arm stays where it is (``settle_s`` is not used: nothing runs on)."""
        if self.executor.state.value == "running":
            self.stop()

    def kill_processor(self, name: str) -> None:
        """SIGKILLs a processor's OS process."""
        self.executor.kill(name)

    def stop(self) -> dict[str, Any]:
        """Stops everything and gathers traces, plant log and statistics."""
        store = self.executor.store
        if store is not None:  # the last word of the servo, before the memory goes
            tq, ja = store.read("torque"), store.read("ja_status")
            self.final = {
                "execution_fault": bufs.FAULTS[int(tq["fault"])] if not tq.empty else "none",
                "rejected_commands": int(ja["rejected"]) if not ja.empty else 0,
            }
        if self._recording is not None:
            self._recording.__exit__(None, None, None)
            self._recording = None
        self.results = self.executor.stop()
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
        """Overruns per process, jitter p50/p99 and around-the-loop p50/p99, in ms.

        Jitter is the release lateness (start − release) of periodic processes, the
        plant tick's lateness, and for RRC Communications and Execution the deviation of
        each cycle (start to start) from the servo period.
        """
        since = to_ns(since_s)
        overruns: dict[str, int] = {}
        jitter: dict[str, dict[str, float | None]] = {}
        for r in self.results.values():
            for proc, st in r.get("stats", {}).items():
                overruns[proc] = st["overruns"]
                trig = self.config.rcs.processes[proc].trigger
                if isinstance(trig, Period) and st["jitter_ns"]:
                    jitter[proc] = {
                        "p50_ms": _pct(st["jitter_ns"], 50),
                        "p99_ms": _pct(st["jitter_ns"], 99),
                    }
        late = self.results["plant"]["lateness_ns"]
        jitter["plant_tick"] = {"p50_ms": _pct(late, 50), "p99_ms": _pct(late, 99)}
        tick = self.config.servo.interface().tick_s
        plant_overruns = int(sum(1 for x in late if x > tick * NS))
        tr = self.trace
        period = self.config.period_s * 1e3
        for proc in ("rrc_communications", "execution"):
            starts = tr.spans(proc)[:, 0]
            starts = starts[starts >= since]
            if len(starts) > 2:
                dev = np.abs(np.diff(starts) / 1e6 - period)
                jitter[f"{proc}_cycle"] = {
                    "p50_ms": float(np.percentile(dev, 50)),
                    "p99_ms": float(np.percentile(dev, 99)),
                }
        atl = tr.around_the_loop_ns(since)
        wall = (
            self.results["plant"]["log"]["t"][-1] if len(self.results["plant"]["log"]["t"]) else 0
        )
        cpu = {
            n: round(r["cpu_s"] / wall, 3) for n, r in self.results.items() if wall and "cpu_s" in r
        }
        return {
            "cpu_load": cpu,
            "overruns": {**overruns, "plant": plant_overruns},
            "jitter": jitter,
            "around_the_loop_p50_ms": _pct(atl, 50),
            "around_the_loop_p99_ms": _pct(atl, 99),
            "around_the_loop_ms": _pct(atl, 50),
            "processes": tr.exec_ms(),
            "controller": self.results["plant"]["controller"],
            **self.final,
            "applied_torques": len(atl),
        }
