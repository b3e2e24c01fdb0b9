"""The timing trace: every process start and finish, every buffer write, every torque
application at the plant; and the figures measured from it.

Times are integer nanoseconds on the executor's clock. In lockstep the trace is a pure
function of the config and seed (host timings are kept apart, in :attr:`Trace.host_ns`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jtservo.rcs.config import NS

START, FINISH, WRITE, APPLY = "start", "finish", "write", "apply"


@dataclass
class Trace:
    """Event lists, one row per event.

    Attributes:
        events: (t_ns, kind, name, seq, t_sample_ns) rows; ``name`` is the process for
            start/finish, the buffer for write, the device for apply; ``t_sample_ns`` is
            the feedback sample time a write or an applied torque derives from (−1 if none).
        processor: name of the processor each process ran on.
        host_ns: wall-clock duration of each run of each process on this host, ns.
    """

    events: list[tuple[int, str, str, int, int]] = field(default_factory=list)
    processor: dict[str, str] = field(default_factory=dict)
    host_ns: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))

    def add(
        self, t_ns: int, kind: str, name: str, seq: int = 0, t_sample: float = math.nan
    ) -> None:
        """Records one event (t_sample in s, NaN if none)."""
        ts = -1 if math.isnan(t_sample) else round(t_sample * NS)
        self.events.append((t_ns, kind, name, seq, ts))

    def recorder(self) -> Callable[[str, int, float, float], None]:
        """A callback that records a buffer write made outside a process's io, given
        (buffer, seq, stamp s, t_sample s)."""

        def record(name: str, seq: int, stamp: float, t_sample: float) -> None:
            self.add(round(stamp * NS), WRITE, name, seq, t_sample)

        return record

    def merge(self, other: Trace) -> None:
        """Adds another trace's events (from another OS process), keeping time order."""
        self.events.extend(other.events)
        self.events.sort(key=lambda e: e[0])
        self.processor.update(other.processor)
        for k, v in other.host_ns.items():
            self.host_ns[k].extend(v)

    def spans(self, process: str) -> np.ndarray:
        """(N, 2) start and finish times of the complete runs of ``process``, ns."""
        starts: list[int] = []
        out: list[tuple[int, int]] = []
        for t, kind, name, _, _ in self.events:
            if name != process:
                continue
            if kind == START:
                starts.append(t)
            elif kind == FINISH and starts:
                out.append((starts.pop(), t))
        return np.array(out, dtype=np.int64).reshape(-1, 2)

    def exec_ms(self) -> dict[str, float]:
        """Median execution time of each process from its spans, ms."""
        out = {}
        for p in sorted(self.processor):
            s = self.spans(p)
            if len(s):
                out[p] = float(np.median(s[:, 1] - s[:, 0])) / 1e6
        return out

    def host_exec_ms(self) -> dict[str, float]:
        """Median wall-clock time of each process's code on this host, ms."""
        return {k: float(np.median(v)) / 1e6 for k, v in sorted(self.host_ns.items()) if v}

    def around_the_loop_ns(self, since_ns: int = 0) -> np.ndarray:
        """Around-the-loop times (N,), ns: from the moment the joint feedback was sampled to
        the moment the torque computed from it reached the plant."""
        rows = [
            t - ts
            for t, kind, _, _, ts in self.events
            if kind == APPLY and ts >= 0 and t >= since_ns
        ]
        return np.array(rows, dtype=np.int64)

    def writes(self, buffer: str) -> np.ndarray:
        """(N, 3) time, seq and t_sample (ns, −1 if none) of each write of ``buffer``."""
        rows = [
            (t, s, ts) for t, kind, name, s, ts in self.events if kind == WRITE and name == buffer
        ]
        return np.array(rows, dtype=np.int64).reshape(-1, 3)

    def summary(self, since_ns: int = 0) -> dict[str, Any]:
        """Per-process execution times (trace and host) and around-the-loop statistics."""
        atl = self.around_the_loop_ns(since_ns) / 1e6
        stats: dict[str, Any] = {}
        if len(atl):
            stats = {
                "around_the_loop_ms": float(np.median(atl)),
                "around_the_loop_p50_ms": float(np.percentile(atl, 50)),
                "around_the_loop_p99_ms": float(np.percentile(atl, 99)),
                "around_the_loop_max_ms": float(atl.max()),
            }
        else:
            stats = {"around_the_loop_ms": None}
        return {**stats, "processes": self.exec_ms(), "host_processes": self.host_exec_ms()}
