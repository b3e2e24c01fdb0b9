"""The world-model board remote over Zenoh against the same allocation all on one
host's shared memory, measured in one run.

Runs the ready-pose hold twice on the ``realtime`` config, one after the other: once as
``jtservo run --realtime`` does (every board an OS process on shared memory), once on a
deployment (``loopback`` by default: the servo with the plant, the world-model board,
the Primitive Level, three nodes over TCP on loopback). Prints for each: around-the-loop
p50/p99 (ms); the world model's age at Execution (how old the newest Gravity output was
at each Execution start, on the run's clock; remote, a Gravity write counts from when
its one-way latency p50 had passed); the controller's state; per-hop one-way latency
p50/p99/max (ms) of each record that crossed; the CPU of each node (its own process and
its boards), as a share of one core.

    python benchmarks/deployment.py [--duration 10] [--settle 2] [--deployment loopback] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from typing import Any

import numpy as np

from jtservo.experiments.timing import ready_hold
from jtservo.rcs.trace import START, WRITE, Trace
from jtservo.system import RealtimeSystem, SystemConfig
from jtservo.system.deployed import DeployedSystem
from jtservo.system.deployment import Deployment


def _model_age_ms(trace: Trace, since_ns: int, lag_ns: int) -> dict[str, float]:
    """Age of the newest Gravity output at each Execution start, ms (p50/p99/max)."""
    writes = np.array(
        sorted(e[0] + lag_ns for e in trace.events if e[1] == WRITE and e[2] == "gravity")
    )
    starts = np.array([e[0] for e in trace.events if e[1] == START and e[2] == "execution"])
    starts = starts[starts >= since_ns]
    i = np.searchsorted(writes, starts, side="right") - 1
    ok = i >= 0
    age = (starts[ok] - writes[i[ok]]) / 1e6
    return {
        "p50": float(np.percentile(age, 50)),
        "p99": float(np.percentile(age, 99)),
        "max": float(age.max()),
    }


def _hold(system: Any, duration_s: float) -> None:
    system.start()
    try:
        system.command(ready_hold()[1])
        system.run(duration_s)
    finally:
        system.stop()


def measure(duration_s: float, settle_s: float, deployment: str) -> dict[str, Any]:
    config = SystemConfig.load("realtime")
    since = round(settle_s * 1e9)
    out: dict[str, Any] = {
        "machine": f"{platform.processor() or platform.machine()}, {_cores()} cores",
        "duration_s": duration_s,
        "settle_s": settle_s,
    }
    shared = RealtimeSystem(config)
    _hold(shared, duration_s)
    rep = shared.report(settle_s)
    out["shared_memory"] = {
        "around_the_loop_p50_ms": rep["around_the_loop_p50_ms"],
        "around_the_loop_p99_ms": rep["around_the_loop_p99_ms"],
        "world_model_age_ms": _model_age_ms(shared.trace, since, 0),
        "controller": rep["controller"]["state"],
        "execution_fault": rep["execution_fault"],
        "cpu_cores": round(sum(rep["cpu_load"].values()), 3),
    }
    dep = DeployedSystem(config, Deployment.load(deployment))
    _hold(dep, duration_s)
    rep = dep.report(settle_s)
    hop = rep["links"]["gravity → servo"]["p50_ms"] or 0.0
    wall = float(dep.plant_log()["t"][-1])
    cpu = {}
    for node in rep["nodes"]:
        boards = sum(r["cpu_s"] for r in dep.results.values() if r.get("node") == node["name"])
        cpu[node["name"]] = round(((node["cpu_s"] or 0.0) + boards) / wall, 3)
    out["zenoh"] = {
        "deployment": deployment,
        "around_the_loop_p50_ms": rep["around_the_loop_p50_ms"],
        "around_the_loop_p99_ms": rep["around_the_loop_p99_ms"],
        "world_model_age_ms": _model_age_ms(dep.trace, since, round(hop * 1e6)),
        "controller": rep["controller"]["state"],
        "execution_fault": rep["execution_fault"],
        "links": {
            k: {m: v[m] for m in ("received", "p50_ms", "p99_ms", "max_ms")}
            for k, v in rep["links"].items()
            if v["received"]
        },
        "cpu_cores_per_node": cpu,
        "clock_offset_error_ms": {n["name"]: n["clock_offset_error_ms"] for n in rep["nodes"]},
    }
    return out


def _cores() -> int:
    return len(os.sched_getaffinity(0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--settle", type=float, default=2.0)
    ap.add_argument("--deployment", default="loopback")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = measure(a.duration, a.settle, a.deployment)
    if a.json:
        print(json.dumps(r, indent=2))
        return
    print(f"machine: {r['machine']}; hold {r['duration_s']} s, figures after {r['settle_s']} s")
    for key in ("shared_memory", "zenoh"):
        s = r[key]
        age = s["world_model_age_ms"]
        print(
            f"{key:14s} around the loop p50 {s['around_the_loop_p50_ms']:.2f} ms, "
            f"p99 {s['around_the_loop_p99_ms']:.2f} ms; world model age at Execution "
            f"p50 {age['p50']:.2f}, p99 {age['p99']:.2f}, max {age['max']:.2f} ms; "
            f"{s['controller']}, fault {s['execution_fault']}"
        )
    for link, v in r["zenoh"]["links"].items():
        print(
            f"  hop {link:32s} {v['received']:6d} samples, p50 {v['p50_ms']:.3f}, "
            f"p99 {v['p99_ms']:.3f}, max {v['max_ms']:.3f} ms"
        )
    print(f"  CPU per node (cores): {r['zenoh']['cpu_cores_per_node']}")
    print(f"  shared memory, all boards (cores): {r['shared_memory']['cpu_cores']}")


if __name__ == "__main__":
    main()
