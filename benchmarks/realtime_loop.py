"""The hardened real-time loop (issue 18, part 2): around-the-loop time, overruns and
the torque interface's deadlines, on an idle machine and under a load made in the
same run.

Each run holds the ready pose in world mode (as ``jtservo run --realtime``), every
processor and the plant an OS process, for ``--duration`` s, and reports after
``--settle`` s: the around-the-loop time (feedback sample to the torque computed from
it reaching the arm) p50/p99/max and the share of torques at the interface's floor
(the fewest ticks a feedback packet, a computation and a command packet take), the
overruns of each process, the torque interface's missed deadlines (controller ticks a
tick or more late, exchanges that slipped a tick, the watchdog), each child's CPU load
and the hardening each got (SCHED_FIFO priority, CPU, locked memory, the garbage
collector).

The load, in the same run: ``burn`` (default) starts one CPU burner per CPU, under the
default scheduler (numpy products over 8 MiB, to take the caches too, and Python
loops); ``catch`` runs lockstep catches (``jtservo catch``) in another process. The
load starts 1 s before the system and stops after it.

    python benchmarks/realtime_loop.py [--duration 60] [--settle 2]
        [--configs realtime-1khz,fast,seed] [--conditions idle,loaded]
        [--load burn|catch] [--unhardened] [--json]

``seed`` is the ``realtime`` preset (the seed's allocation as OS processes). The
targets (issue 18) are checked for ``realtime-1khz`` on the idle machine: p50 ≤ 1.0 ms,
p99 ≤ 2.0 ms, no overrun of RRC Communications, Joint Feedback or Execution. Prints
measured figures only. ``--unhardened`` adds each run again with
``JTSERVO_REALTIME_HARDENING=off`` (the same config under the default scheduler,
unpinned, nothing locked), for comparison; the catch load takes a few seconds to start
its trials.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from jtservo.experiments.timing import ready_hold
from jtservo.rcs.config import NS
from jtservo.rcs.hardening import ENV
from jtservo.sim.plant import real_arm
from jtservo.system import RealtimeSystem, SystemConfig

#: The benchmark's names of the presets it compares.
PRESET = {"realtime-1khz": "realtime-1khz", "fast": "fast", "seed": "realtime"}
#: The processes the issue asks never to overrun on an idle machine.
CRITICAL = ("rrc_communications", "joint_feedback", "execution")
TARGET_P50_MS, TARGET_P99_MS = 1.0, 2.0


def _burn(stop: Any) -> None:
    """A CPU burner: cache-sized numpy products and Python loops until ``stop``."""
    rng = np.random.default_rng(os.getpid())
    a = rng.standard_normal((1024, 1024))  # 8 MiB: more than this host's caches
    while not stop.value:
        b = a @ a[:, :64]
        sum(i * i for i in range(20_000))
        a[0, :64] = b[0] / (1.0 + abs(b[0]).max())


@contextmanager
def load(kind: str | None) -> Iterator[str]:
    """Runs the load (None: none) while the block runs; yields its description."""
    if kind is None:
        yield "idle"
        return
    if kind == "burn":
        ctx = mp.get_context("spawn")
        stop = ctx.RawValue("i", 0)
        n = os.cpu_count() or 1
        procs = [ctx.Process(target=_burn, args=(stop,), daemon=True) for _ in range(n)]
        for p in procs:
            p.start()
        time.sleep(1.0)
        try:
            yield f"{n} CPU burner(s), default scheduler"
        finally:
            stop.value = 1
            for p in procs:
                p.join(timeout=5)
                if p.is_alive():
                    p.kill()
                    p.join(timeout=5)
        return
    with tempfile.TemporaryDirectory(prefix="jtservo-load-") as out:
        cmd = [sys.executable, "-m", "jtservo", "catch", "--trials", "10000", "--workers", "1"]
        cmd += ["--out", out, "--json"]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(1.0)
        try:
            yield "a lockstep catch (jtservo catch, 1 worker) in another process"
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def floor_ticks(config: SystemConfig) -> int:
    """The fewest interface ticks around the loop: a feedback packet, some computing
    and a command packet, rounded up to the tick at which the torque is applied."""
    i = config.servo.interface()
    return math.floor((i.command_transfer_s + i.feedback_transfer_s) / i.tick_s + 1e-9) + 1


@contextmanager
def unhardened(off: bool) -> Iterator[None]:
    """With ``off``, the children are not hardened (the environment they inherit)."""
    if not off:
        yield
        return
    before = os.environ.get(ENV)
    os.environ[ENV] = "off"
    try:
        yield
    finally:
        if before is None:
            del os.environ[ENV]
        else:
            os.environ[ENV] = before


def hold(config: SystemConfig, duration_s: float, settle_s: float) -> dict[str, Any]:
    """One real-time hold of the ready pose; its figures."""
    _, cmd = ready_hold()
    system = RealtimeSystem(config, real_arm())
    t0 = time.monotonic()
    system.start()
    start_s = time.monotonic() - t0
    try:
        system.command(cmd)
        system.run(duration_s)
    finally:
        system.stop()
    rep = system.report(since_s=settle_s)
    atl = system.trace.around_the_loop_ns(round(settle_s * NS)) / 1e6
    i = config.servo.interface()
    floor_ms = floor_ticks(config) * i.tick_s * 1e3
    on_floor = float(np.mean(atl <= floor_ms + i.tick_s * 1e3 / 4)) if len(atl) else None
    overruns = rep["overruns"]
    log = system.plant_log()
    return {
        "config": config.name,
        "start_s": round(start_s, 1),
        "duration_s": duration_s,
        "settle_s": settle_s,
        "servo_period_ms": config.period_s * 1e3,
        "tick_ms": i.tick_s * 1e3,
        "around_the_loop_p50_ms": rep["around_the_loop_p50_ms"],
        "around_the_loop_p99_ms": rep["around_the_loop_p99_ms"],
        "around_the_loop_max_ms": rep["around_the_loop_max_ms"],
        "around_the_loop_floor_ms": floor_ms,
        "at_floor": on_floor,
        "applied_torques": rep["applied_torques"],
        "overruns": overruns,
        "interface": rep["interface"],
        "controller": rep["controller"],
        "execution_fault": rep["execution_fault"],
        "braked_at_end": bool(log["braked"][-1]),
        "cpu_load": {k: float(v) for k, v in rep["cpu_load"].items()},
        "hardening": rep["realtime"]["hardening"],
        "refused": rep["realtime"]["refused"],
    }


def targets(r: dict[str, Any]) -> dict[str, bool]:
    """The issue's targets, met or not (for the idle machine)."""
    p50, p99 = r["around_the_loop_p50_ms"], r["around_the_loop_p99_ms"]
    return {
        f"p50 <= {TARGET_P50_MS} ms": p50 is not None and p50 <= TARGET_P50_MS,
        f"p99 <= {TARGET_P99_MS} ms": p99 is not None and p99 <= TARGET_P99_MS,
        "no overrun of " + ", ".join(CRITICAL): all(r["overruns"].get(p, 0) == 0 for p in CRITICAL),
    }


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _hardening(h: dict[str, Any]) -> str:
    parts = []
    for who, a in h.items():
        if a.get("off"):
            parts.append(f"{who} off")
            continue
        fifo = f"FIFO {a['fifo']}" if a.get("fifo") is not None else "OTHER"
        cpu = f"cpu {a['cpu']}" if a.get("cpu") is not None else "any cpu"
        mlock = "mlock" if a.get("mlock") else "no mlock"
        parts.append(f"{who} {fifo}/{cpu}/{mlock}/gc {a.get('gc')}")
    return "; ".join(parts)


def print_run(r: dict[str, Any]) -> None:
    """One run's figures, as text."""
    print(f"\n{r['config']}, {r['condition']} ({r['load']}), {r['duration_s']:.0f} s")
    print(
        f"  around the loop     p50 {_fmt(r['around_the_loop_p50_ms'])} ms, "
        f"p99 {_fmt(r['around_the_loop_p99_ms'])} ms, max {_fmt(r['around_the_loop_max_ms'])} ms"
        f" ({r['applied_torques']} torques; floor {r['around_the_loop_floor_ms']:.1f} ms, "
        f"{_fmt(100 * r['at_floor'] if r['at_floor'] is not None else None, 1)} % at it)"
    )
    over = {k: v for k, v in r["overruns"].items() if v}
    crit = ", ".join(f"{p} {r['overruns'].get(p, 0)}" for p in CRITICAL)
    print(f"  overruns            {over if over else 'none'}")
    print(f"  critical overruns   {crit}")
    i = r["interface"]
    print(
        f"  torque interface    {i['late_ticks']} tick(s) a tick late "
        f"(lateness p99 {_fmt(i['tick_lateness_p99_ms'])} ms, max "
        f"{_fmt(i['tick_lateness_max_ms'])} ms), {i['late_exchanges']} exchange(s) slipped "
        f"a tick, watchdog {'tripped' if i['watchdog'] else 'never'}"
    )
    c = r["controller"]
    why = f" ({c['hold_reason']})" if c["hold_reason"] else ""
    if c.get("hold_time_s") is not None:
        why += f" at {c['hold_time_s']:.3f} s"
    print(f"  controller          {c['state']}{why}, execution fault {r['execution_fault']}")
    load = ", ".join(f"{k} {float(v):.2f}" for k, v in r["cpu_load"].items())
    print(f"  cpu load            {load} (of one CPU)")
    print(f"  hardening           {_hardening(r['hardening'])}")
    if r["refused"]:
        print(f"  refused             {r['refused']}")
    if "targets" in r:
        met = ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in r["targets"].items())
        print(f"  targets (idle)      {met}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="s of each run")
    ap.add_argument("--settle", type=float, default=2.0, help="s before the figures count")
    ap.add_argument(
        "--configs",
        default="realtime-1khz",
        help="comma-separated: realtime-1khz, fast, seed (the realtime preset)",
    )
    ap.add_argument("--conditions", default="idle,loaded", help="idle, loaded, or both")
    ap.add_argument("--load", choices=("burn", "catch"), default="burn")
    ap.add_argument(
        "--unhardened", action="store_true", help=f"each run again with {ENV}=off, to compare"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not (math.isfinite(args.duration) and 1.0 <= args.duration <= 600.0):
        ap.error("--duration: 1 to 600 s")
    if not (0.0 <= args.settle < args.duration):
        ap.error("--settle: 0 s to less than --duration")
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    bad = [c for c in names if c not in PRESET]
    if bad:
        ap.error(f"--configs: unknown {bad} (allowed: {', '.join(PRESET)})")
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    if not conditions or any(c not in ("idle", "loaded") for c in conditions):
        ap.error("--conditions: idle, loaded, or idle,loaded")
    runs = []
    for name in names:
        config = SystemConfig.load(PRESET[name])
        for cond in conditions:
            for off in (False, True) if args.unhardened else (False,):
                with load(args.load if cond == "loaded" else None) as what, unhardened(off):
                    r = hold(config, args.duration, args.settle)
                label = f"{name} ({ENV}=off)" if off else name
                r = {**r, "config": label, "condition": cond, "load": what}
                if name == "realtime-1khz" and cond == "idle" and not off:
                    r["targets"] = targets(r)
                runs.append(r)
                if not args.json:
                    print_run(r)
    if args.json:
        print(json.dumps({"runs": runs}, indent=2))


if __name__ == "__main__":
    main()
