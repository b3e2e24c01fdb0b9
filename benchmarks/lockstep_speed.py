"""Lockstep speed: catch trials in one process, their real-time factor, a profile, and a
digest of everything they computed.

The lockstep runs are deterministic, so a change that only makes them faster must leave
the digest unchanged: run this before and after, on the same seed, and compare. The
digest covers each trial's result (its outcome and measurements, not its wall time) and,
with ``--record`` (the default, as ``jtservo catch`` records), every message of its
record decoded: every common-memory write, the plant's truth at every tick, the timing
trace.

Run from the repository root::

    .venv/bin/python benchmarks/lockstep_speed.py [--trials 10] [--seed 0] [--profile 25]

It prints one line per trial (wall s, simulated s, real-time factor), the whole run's
real-time factor (simulated / wall of the trials, as ``jtservo catch`` reports it), the
digest, and with ``--profile N`` the N entries of a cProfile of the trials with the most
time of their own.

With ``--budget`` it prints where a simulated second's wall time goes, without a
profiler's overhead: each process's own code (the executor's meter of it, the trace's
``host_ns``), the devices (the controller with its plant's physics, the camera's frame
grabber), the episode's per-tick judge, common-memory writes, and what is left (the
executor's scheduling, the episode's steps). A real-time factor of 5 leaves 200 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import hashlib
import io
import json
import math
import pstats
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jtservo.experiments import runner
from jtservo.experiments.catch import CatchSettings, CatchTrial
from jtservo.experiments.runner import run_episode
from jtservo.record.exceptions import RecordError
from jtservo.record.reader import RunReader
from jtservo.servo.processes import Execution
from jtservo.servo.settings import ServoSettings


def _digest_record(h: hashlib._Hash, path: Path) -> None:
    """Every topic's decoded values into ``h`` (record channels as their arrays, so
    that the digest does not depend on how a record is encoded)."""
    with RunReader(path) as reader:
        for topic in sorted(reader.topics()):
            h.update(topic.encode())
            try:
                arrays = reader.record_arrays(topic)
            except RecordError:  # a ROS 2 or free JSON channel: its messages
                for t, msg in reader.messages(topic):
                    h.update(str(t).encode())
                    h.update(json.dumps(msg, default=repr, sort_keys=True).encode())
                continue
            for name in sorted(arrays):
                h.update(name.encode())
                h.update(np.ascontiguousarray(arrays[name]).tobytes())


def _result_fields(result: object) -> dict[str, object]:
    summary = result.summary() if hasattr(result, "summary") else dict(vars(result))  # type: ignore[attr-defined]
    return {k: v for k, v in summary.items() if k not in ("wall_s", "real_time_factor")}


class _Budget:
    """Wall time of each part of the lockstep systems built while it is on, by wrapping
    the parts of each system as it is built (instance attributes: nothing else changes).
    """

    _PHYSICS, _AFTER_TICK = "plant.step", "after_tick"

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}
        self.process_ns: dict[str, int] = {}
        self.writes_ns = [0, 0]  # common-memory writes: outside the devices, inside
        self.sim_s = 0.0
        self._in_device = 0
        self._systems: list[Any] = []
        self._build = runner.lockstep_system

    def _timed(
        self, label: str, fn: Callable[..., Any], device: bool = False
    ) -> Callable[..., Any]:
        ns = self.ns
        ns.setdefault(label, 0)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter_ns()
            self._in_device += device
            try:
                return fn(*args, **kwargs)
            finally:
                self._in_device -= device
                ns[label] += time.perf_counter_ns() - t0

        return timed

    def _timed_write(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter_ns()
            try:
                return fn(*args, **kwargs)
            finally:
                self.writes_ns[self._in_device > 0] += time.perf_counter_ns() - t0

        return timed

    def _wrap(self, setup: Any) -> Any:
        system = self._build(setup)
        for name, device in system.executor.devices_by_name.items():
            device.advance = self._timed(name, device.advance, device=True)
            if name == "controller" and device.after_tick is not None:
                device.after_tick = self._timed(self._AFTER_TICK, device.after_tick)
        system.plant.step = self._timed(self._PHYSICS, system.plant.step)
        system.store.write = self._timed_write(system.store.write)
        self._systems.append(system)
        return system

    def __enter__(self) -> _Budget:
        runner.lockstep_system = self._wrap
        return self

    def __exit__(self, *exc: object) -> None:
        runner.lockstep_system = self._build
        for system in self._systems:
            self.sim_s += system.now
            for name, times in system.trace.host_ns.items():
                self.process_ns[name] = self.process_ns.get(name, 0) + sum(times)
        self._systems.clear()

    def report(self, wall_s: float) -> str:
        """The table: ms of wall time per simulated second."""
        per = 1e-6 / self.sim_s

        def row(label: str, ns: float) -> str:
            return f"  {label:52s} {ns * per:7.1f}"

        lines = [f"budget: wall ms per simulated second ({self.sim_s:.2f} s simulated)"]
        procs = sum(self.process_ns.values())
        lines.append(row("processes' own code", procs))
        for name, ns in sorted(self.process_ns.items(), key=lambda kv: -kv[1]):
            lines.append(row(f"  {name}", ns))
        devices = 0
        for name, ns in self.ns.items():
            if name in (self._PHYSICS, self._AFTER_TICK):
                continue
            devices += ns
            lines.append(row(f"device: {name}", ns))
            if name == "controller":
                lines.append(
                    row("  of it: the plant's physics (Plant.step)", self.ns[self._PHYSICS])
                )
                lines.append(
                    row(
                        "  of it: after each tick (log, ball, judge)",
                        self.ns.get(self._AFTER_TICK, 0),
                    )
                )
        outside, inside = self.writes_ns
        lines.append(row("common-memory writes, the processes' (commits)", outside))
        lines.append(row("  (and the devices', counted in theirs)", inside))
        rest = wall_s * 1e9 - procs - devices - outside
        lines.append(row("the rest: the executor's scheduling, the episode", rest))
        lines.append(row("total", wall_s * 1e9))
        return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-record", action="store_true", help="run the trials unrecorded")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print a profile")
    ap.add_argument(
        "--budget", action="store_true", help="print where a simulated second's time goes"
    )
    ap.add_argument(
        "--background",
        action="store_true",
        help="records written by a recorder process beside the simulation, as `jtservo "
        "catch --workers 1` writes them (jtservo.record.background)",
    )
    args = ap.parse_args(argv)
    settings = CatchSettings()
    digest = hashlib.sha256()
    walls, sims, cpus = [], [], []
    prof = cProfile.Profile() if args.profile else None
    # The compiled kernels, once per process, before the trials, as `jtservo catch`
    # loads them (written as warm_up does, so that this runs on older trees too).
    Execution(ServoSettings()).setup()
    recorder = None
    if args.background and not args.no_record:
        from jtservo.record.background import RecorderProcess

        recorder = RecorderProcess()
    budget = _Budget() if args.budget else None
    with tempfile.TemporaryDirectory() as tmp, budget or contextlib.nullcontext():
        for i in range(args.trials):
            trial = CatchTrial(settings, args.seed, i)
            path = None if args.no_record else Path(tmp) / f"trial{i}.mcap"
            if prof is not None:
                prof.enable()
            t0, c0 = time.perf_counter(), time.process_time()
            extra = {} if recorder is None else {"recorder": recorder}
            result = run_episode(trial, record_file=path, **extra)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            cpus.append(cpu)
            if prof is not None:
                prof.disable()
            walls.append(result.wall_s)
            sims.append(result.sim_s)
            fields = _result_fields(result)
            digest.update(json.dumps(fields, default=repr, sort_keys=True).encode())
            if path is not None:
                if recorder is not None:
                    recorder.settle()  # the file whole
                _digest_record(digest, path)
            print(
                f"trial {i}: {fields.get('outcome')} wall {result.wall_s:.3f} s "
                f"(episode {wall:.3f} s, CPU {cpu:.3f} s) simulated {result.sim_s:.3f} s "
                f"rtf {result.sim_s / result.wall_s:.2f}",
                flush=True,
            )
    if recorder is not None:
        recorder.stop()
    rtf = sum(sims) / sum(walls) if sum(walls) > 0 else math.nan
    print(
        f"real_time_factor {rtf:.2f} (simulated {sum(sims):.2f} s, wall {sum(walls):.2f} s; "
        f"episodes' CPU time {sum(cpus):.2f} s: simulated / CPU {sum(sims) / sum(cpus):.2f})"
    )
    print(f"digest {digest.hexdigest()}")
    if budget is not None:
        print(budget.report(sum(walls)))
    if prof is not None:
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(args.profile)
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
