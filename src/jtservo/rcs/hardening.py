"""Real-time hardening of a child OS process: SCHED_FIFO, one CPU, locked memory, and
the garbage collector kept out of the cycle.

A child asks the OS for each step separately, before its cycle loop
(:func:`harden`): the affinity (``sched_setaffinity``), the scheduling class
(``sched_setscheduler``), ``mlockall(MCL_CURRENT | MCL_FUTURE)`` and a collection with
the surviving objects frozen. A step the OS refuses (no CAP_SYS_NICE, a CPU outside
the allowed set, an RLIMIT_MEMLOCK and no CAP_IPC_LOCK) is noted in what it got
(:class:`Applied`) and the child runs on without it. The parent collects every child's
:class:`Applied` with its ready message and says what was refused once, in one line
(:func:`refusal_line`, :func:`say`).

The cycle loop runs with the collector disabled (:class:`CycleGc`); a processor with
idle time before its next release collects the youngest generations there, never
inside a cycle. After the loop the child goes back to the default scheduler
(:func:`relax`), so that packing its results up does not run at real-time priority.

``JTSERVO_REALTIME_HARDENING=off`` (or ``0``, ``no``, ``false``) in a child's
environment asks the OS for nothing (on a shared machine, where a real-time process
would take CPU time from everyone else): the run is the one of a config without
hardening, and the report says why.
"""

from __future__ import annotations

import ctypes
import gc
import os
import resource
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

#: The environment variable that turns the hardening off for a run.
ENV = "JTSERVO_REALTIME_HARDENING"
_OFF = frozenset({"off", "0", "no", "false"})

#: SCHED_FIFO's priorities on Linux.
PRIORITIES = (1, 99)

# <sys/mman.h>
_MCL_CURRENT, _MCL_FUTURE = 1, 2
# The capability bits of /proc/self/status's CapEff.
_CAP_IPC_LOCK = 14


@dataclass(frozen=True)
class Hardening:
    """What one real-time child asks of the OS before its cycle loop.

    Attributes:
        priority: its SCHED_FIFO priority, 1 (lowest) to 99; None: the default
            scheduler.
        cpu: the one CPU it runs on; None: any.
        lock_memory: lock its pages in RAM (``mlockall``), now and to come, so that a
            cycle never waits for a page fault.
        gc_off: keep the garbage collector out of the cycle loop.
    """

    priority: int | None = None
    cpu: int | None = None
    lock_memory: bool = False
    gc_off: bool = False

    @property
    def asked(self) -> bool:
        """True if it asks for anything."""
        return self.priority is not None or self.cpu is not None or self.lock_memory or self.gc_off


@dataclass(frozen=True)
class Refusal:
    """A step the OS refused: which (``SCHED_FIFO``, ``CPU affinity``, ``mlockall``) and
    why, in words."""

    step: str
    reason: str


@dataclass(frozen=True)
class Applied:
    """What a child got of its :class:`Hardening`.

    Attributes:
        fifo: the SCHED_FIFO priority in force, or None (the default scheduler).
        cpu: the CPU it is pinned to, or None.
        mlock: True if its memory is locked.
        gc: ``"off in cycle"`` or ``"on"``.
        refused: the steps asked for and refused.
        off: why nothing was asked (the environment variable), or "".
    """

    fifo: int | None = None
    cpu: int | None = None
    mlock: bool = False
    gc: str = "on"
    refused: tuple[Refusal, ...] = ()
    off: str = ""

    @property
    def gc_off(self) -> bool:
        """True if the cycle loop runs with the collector disabled."""
        return self.gc == "off in cycle"

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary: ``{fifo, cpu, mlock, gc}``, with ``refused`` (step:
        reason) and ``off`` where there are any."""
        out: dict[str, Any] = {"fifo": self.fifo, "cpu": self.cpu, "mlock": self.mlock}
        out["gc"] = self.gc
        if self.refused:
            out["refused"] = {r.step: r.reason for r in self.refused}
        if self.off:
            out["off"] = self.off
        return out


def disabled(environ: Mapping[str, str] | None = None) -> str:
    """Why the hardening is off in this environment (``"JTSERVO_REALTIME_HARDENING=off"``),
    or "" if it is not."""
    env = os.environ if environ is None else environ
    value = env.get(ENV, "").strip()
    return f"{ENV}={value}" if value.lower() in _OFF else ""


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc.strerror or exc}" if isinstance(exc, OSError) else str(exc)


def _capability(bit: int) -> bool:
    """True if this process has the capability in its effective set."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError):
        pass
    return False


def _mlockall() -> None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``.

    Refused up front where RLIMIT_MEMLOCK is finite and the process lacks CAP_IPC_LOCK:
    with MCL_FUTURE every later allocation would count against the limit, and the first
    one over it (a numpy array in a cycle) would fail instead of the lock.

    Raises:
        OSError: refused, with the reason.
    """
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft != resource.RLIM_INFINITY and not _capability(_CAP_IPC_LOCK):
        raise PermissionError(
            f"RLIMIT_MEMLOCK is {soft // 1024} KiB and no CAP_IPC_LOCK "
            "(later allocations would fail)"
        )
    libc = ctypes.CDLL(None, use_errno=True)  # the interpreter's own libc: no search
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def harden(h: Hardening, environ: Mapping[str, str] | None = None) -> Applied:
    """Asks the OS for what ``h`` asks, each step on its own; returns what was applied.

    Never raises for a refusal: it is in :attr:`Applied.refused`. The affinity comes
    first, so that the process is on its CPU before it may preempt anything there; the
    memory is locked (every page faulted in) and the collection made before it runs
    at real-time priority.

    Whatever it asks, the objects made so far (the setup's and, in a forked child, the
    parent's whole heap) are moved out of the collector's reach (``gc.freeze``): a
    collection of the oldest generation would otherwise walk them all in the middle of
    a cycle (a forked child of a long test run held the arm on a stale Jacobian).
    """
    if not h.asked:
        gc.freeze()
        return Applied()
    off = disabled(environ)
    if off:
        gc.freeze()
        return Applied(off=off)
    refused: list[Refusal] = []
    cpu = fifo = None
    mlock = False
    if h.cpu is not None:
        try:
            os.sched_setaffinity(0, {h.cpu})
            cpu = h.cpu
        except (OSError, ValueError) as exc:
            refused.append(Refusal("CPU affinity", f"CPU {h.cpu}: {_why(exc)}"))
    if h.lock_memory:
        try:
            _mlockall()
            mlock = True
        except (OSError, AttributeError) as exc:  # AttributeError: a libc without it
            refused.append(Refusal("mlockall", _why(exc)))
    if h.gc_off:
        # Whatever setup left is collected now, and what survives is frozen: the
        # collections in idle time then look at young objects only.
        gc.collect()
        gc.freeze()
    else:
        gc.freeze()
    if h.priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(h.priority))
            fifo = h.priority
        except (OSError, ValueError) as exc:
            refused.append(Refusal("SCHED_FIFO", _why(exc)))
    return Applied(fifo, cpu, mlock, "off in cycle" if h.gc_off else "on", tuple(refused))


def relax(applied: Applied) -> None:
    """Back to the default scheduler after the cycle loop (packing the results up is
    no real-time work); nothing if the child was not under SCHED_FIFO."""
    if applied.fifo is None:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass  # it may only stay as it is: it ends soon


@dataclass
class CycleGc:
    """The garbage collector kept out of a cycle loop (a context manager).

    Inside, the collector is disabled (if ``enabled``); :meth:`idle` collects the
    youngest two generations when there are enough new objects to look at and the idle
    time ahead is at least ``min_idle_ns``. Generation 2 (the trace of the whole run,
    mostly) is not collected until the loop ends.

    Attributes:
        enabled: False: the collector runs as usual, and :meth:`idle` does nothing.
        min_idle_ns: the least idle time a collection is started in, ns.
        threshold: the new objects (generation 0's count) that make a collection worth it.
        collections: collections made in idle time.
        max_ns: the longest of them, ns.
        garbage_at_stop: unreachable objects the collection at the end found (what
            cycles of the loop left behind), or None before it.
    """

    enabled: bool
    min_idle_ns: int = 1_000_000
    threshold: int = 700
    collections: int = 0
    max_ns: int = 0
    garbage_at_stop: int | None = None
    _was_enabled: bool = field(default=True, repr=False)

    def __enter__(self) -> CycleGc:
        if self.enabled:
            self._was_enabled = gc.isenabled()
            gc.disable()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.garbage_at_stop = gc.collect()
            if self._was_enabled:
                gc.enable()

    def idle(self, idle_ns: int) -> None:
        """A collection of generations 0 and 1, if worth it and ``idle_ns`` (the time
        until the next release, ns) leaves room for it."""
        if not self.enabled or idle_ns < self.min_idle_ns:
            return
        if gc.get_count()[0] < self.threshold:
            return
        t0 = time.perf_counter_ns()
        gc.collect(1)
        self.collections += 1
        self.max_ns = max(self.max_ns, time.perf_counter_ns() - t0)

    def describe(self) -> dict[str, Any]:
        """What it did: idle collections, the longest in ms, garbage found at the stop."""
        if not self.enabled:
            return {}
        return {
            "idle_collections": self.collections,
            "idle_collection_max_ms": self.max_ns / 1e6,
            "garbage_at_stop": self.garbage_at_stop,
        }


def refusal_line(applied: Mapping[str, Applied]) -> str | None:
    """One line that says which steps were refused, for which children, and why (each
    reason once); None if nothing was."""
    groups: dict[tuple[str, str], list[str]] = {}
    for who, a in applied.items():
        for r in a.refused:
            groups.setdefault((r.step, r.reason), []).append(who)
    if not groups:
        return None
    parts = [f"{step} for {', '.join(who)} ({reason})" for (step, reason), who in groups.items()]
    return (
        "real-time hardening refused, running without it: "
        + "; ".join(parts)
        + f" (set {ENV}=off not to ask)"
    )


def say(line: str) -> None:
    """Writes a warning of the run, one line, to stderr."""
    sys.stderr.write(f"jtservo: warning: {line}\n")
    sys.stderr.flush()
