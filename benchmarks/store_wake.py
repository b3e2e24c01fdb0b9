"""How soon a process waiting on common memory sees a write from another OS process.

A writer process writes a record every ``--interval-ms`` (with a random extra up to one
interval, so the reader cannot phase-lock to it); a reader process waits for each new
write with ``SharedStore.wait_new`` and takes ``now − the write's time``. The same is run
with the waiting done as the real-time executor did before ``wait_new`` (read the
sequence number, sleep ``POLL_S``, again). Prints the wake latency (p50, p99, max, µs)
and the reader's CPU share for both, measured in one run.

    python benchmarks/store_wake.py [--writes 2000] [--interval-ms 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from typing import Any

import numpy as np

from jtservo.rcs import store as store_module
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import POLL_S, SharedMemoryTransport, SharedStore

PING = RecordSchema("ping", (Field("t_ns", (), "i8", "writer's CLOCK_MONOTONIC, ns"),))


def _reader(transport: SharedMemoryTransport, n: int, poll: bool, ready: Any, out: Any) -> None:
    store = transport.connect()
    if poll:
        store_module._FUTEX = None  # the pre-wait_new way: sleep POLL_S between looks
    latencies: list[int] = []
    seq = store.seq("ping")
    ready.set()
    cpu0, wall0 = time.process_time(), time.monotonic()
    while seq < n:  # a wake may find two writes (the second one's latency is taken)
        new = store.wait_new("ping", seq, 1.0)
        if new > seq:
            latencies.append(time.monotonic_ns() - int(store.read("ping")["t_ns"]))
            seq = new
    cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    out.put((latencies, cpu))


def measure(writes: int, interval_s: float, poll: bool, seed: int = 0) -> dict[str, float]:
    """One reader, ``writes`` writes: the wake latency (µs) and the reader's CPU share."""
    ctx = mp.get_context("spawn")
    store = SharedStore.create([PING])
    ready, out = ctx.Event(), ctx.Queue()
    child = ctx.Process(target=_reader, args=(store.transport(), writes, poll, ready, out))
    child.start()
    try:
        if not ready.wait(30.0):
            raise RuntimeError("the reader did not start")
        rng = np.random.default_rng(seed)
        time.sleep(0.05)
        for _ in range(writes):
            time.sleep(interval_s * (1.0 + rng.random()))
            store.write("ping", {"t_ns": time.monotonic_ns()}, 0.0)
        latencies, cpu = out.get(timeout=30.0)
    finally:
        child.join(10.0)
        store.close()
    us = np.asarray(latencies) / 1e3
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "reader_cpu": float(cpu),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writes", type=int, default=2000)
    ap.add_argument("--interval-ms", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if not 10 <= a.writes <= 1_000_000:
        ap.error("--writes: 10 to 1000000")
    if not 0.1 <= a.interval_ms <= 1000.0:
        ap.error("--interval-ms: 0.1 to 1000")
    res = {
        "wait_new": measure(a.writes, a.interval_ms * 1e-3, poll=False),
        f"poll every {POLL_S * 1e3:g} ms": measure(a.writes, a.interval_ms * 1e-3, poll=True),
    }
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"wake latency, {a.writes} writes {a.interval_ms:g}–{2 * a.interval_ms:g} ms apart")
    print(f"{'':22s} {'p50 µs':>8s} {'p99 µs':>8s} {'max µs':>8s} {'reader CPU':>11s}")
    for name, r in res.items():
        print(
            f"{name:22s} {r['p50_us']:8.0f} {r['p99_us']:8.0f} {r['max_us']:8.0f} "
            f"{r['reader_cpu']:10.1%}"
        )


if __name__ == "__main__":
    main()
