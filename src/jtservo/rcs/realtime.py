"""The real-time executor: each processor is an OS process on common shared memory.

Every child attaches to the same :class:`~jtservo.rcs.store.SharedStore`, builds its
processes (``setup`` runs in the child), reports ready, and starts on a common epoch.
Periodic processes are released at absolute deadlines (phase + k·period from the
epoch), so lateness never accumulates; a run that ends after its next release is an
overrun. Errors in a child are sent to the parent with their traceback, and every wait
has a timeout.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import time
import traceback
from collections.abc import Callable, Generator, Iterator, Mapping
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Protocol

import numpy as np

from jtservo.rcs.config import NS, ProcessorSpec, RcsConfig, to_ns
from jtservo.rcs.exceptions import (
    BufferUsageError,
    ProcessFailedError,
    RcsError,
    ReadTimeoutError,
    StartTimeoutError,
)
from jtservo.rcs.process import Await, CyclicProcess, State
from jtservo.rcs.schedule import ProcessorSchedule
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.store import Record, SharedLayout, SharedStore, Store
from jtservo.rcs.trace import FINISH, START, WRITE, Trace

POLL_S = 0.00025  # how long an idle processor waiting on new data sleeps between looks


class Factory(Protocol):
    """Builds, inside a child, what its processes need. Must be picklable.

    It may also have ``recording(store, who)``, a context manager the processor loop
    runs in (to record the child's common-memory writes).
    """

    def processes(self, names: tuple[str, ...]) -> dict[str, CyclicProcess]:
        """The process objects (not yet set up)."""
        ...

    def activation(self, store: Store) -> Callable[[str], bool]:
        """Whether a process is active."""
        ...

    def endpoints(
        self, store: Store, on_write: Callable[[str, int, float, float], None]
    ) -> Mapping[str, Any]:
        """Devices reached through ``io.device``; ``on_write`` records their writes."""
        ...


class StopFlag:
    """A stop request every child polls: one int in shared memory, no lock.

    ``multiprocessing.Event`` takes a lock on every ``is_set``; a child killed while it
    holds that lock (SIGKILL is a failure this executor must survive) would leave the
    parent and every other child blocked on it for good. A plain shared int cannot.
    """

    def __init__(self, ctx: Any) -> None:
        self._flag = ctx.RawValue(ctypes.c_int, 0)

    def set(self) -> None:
        """Asks every child to stop."""
        self._flag.value = 1

    def is_set(self) -> bool:
        """True once a stop was asked."""
        return bool(self._flag.value)


class Clock:
    """Seconds and nanoseconds since a common epoch (CLOCK_MONOTONIC is system-wide)."""

    def __init__(self, epoch_ns: int) -> None:
        self.epoch_ns = epoch_ns

    def ns(self) -> int:
        """Now, ns since the epoch."""
        return time.monotonic_ns() - self.epoch_ns

    def sleep_until(self, t_ns: int) -> None:
        """Sleeps until ``t_ns`` (returns at once if it has passed)."""
        dt = t_ns - self.ns()
        if dt > 0:
            time.sleep(dt / NS)


class _RtIo:
    def __init__(
        self,
        store: Store,
        clock: Clock,
        process: CyclicProcess,
        trace: Trace,
        endpoints: Mapping[str, Any],
    ) -> None:
        self._store, self._clock, self._trace = store, clock, trace
        self._allowed = frozenset(process.writes)
        self._name = process.name
        self._endpoints = endpoints
        self.read_timeouts = 0

    @property
    def now(self) -> float:
        return self._clock.ns() / NS

    def read(self, name: str) -> Record:
        try:
            return self._store.read(name)
        except ReadTimeoutError:
            # Its writer died mid-write or stalls: to the reader the value is simply
            # missing, and the process's own age checks decide what to do.
            self.read_timeouts += 1
            schema = self._store.schema(name)
            return Record(name, np.zeros(1, dtype=schema.dtype))

    def write(self, name: str, t_sample: float = float("nan"), **values: Any) -> None:
        if name not in self._allowed:
            raise BufferUsageError(f"{self._name} may not write '{name}'")
        t = self._clock.ns()
        seq = self._store.write(name, values, t / NS, t_sample)
        self._trace.add(t, WRITE, name, seq, t_sample)

    def device(self, name: str) -> Any:
        try:
            return self._endpoints[name]
        except KeyError:
            raise BufferUsageError(f"no device '{name}'") from None


def _run_one(proc: CyclicProcess, io: _RtIo, clock: Clock, stop: Any) -> None:
    res = proc.run(io)
    if not isinstance(res, Generator):
        return
    gen = res
    try:
        wait: Await = next(gen)
        while True:
            t0 = clock.ns()
            deadline = t0 + to_ns(wait.timeout_s)
            value = None
            while not stop.is_set():
                value = wait.poll(clock.ns() / NS)
                if value is not None or clock.ns() >= deadline:
                    break
                time.sleep(POLL_S / 2)
            wait = gen.send(value)
    except StopIteration:
        return


@contextmanager
def child_session(conn: Connection, layout: SharedLayout) -> Iterator[SharedStore]:
    """A child's life on the shared store: any error goes to the parent, with its traceback.

    Ctrl-C and SIGTERM (a terminal or a service manager signals the whole group) are
    left to the parent, which stops the children in order.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    store: SharedStore | None = None
    try:
        store = SharedStore.attach(layout)
        yield store
    except BaseException:
        try:
            conn.send(("error", traceback.format_exc()))
        except (OSError, ValueError):
            pass
    finally:
        if store is not None:
            store.close()


def await_start(conn: Connection, who: str, timeout_s: float, stop: Any) -> Clock:
    """Reports ready, then waits (with a timeout) for the parent's common epoch.

    Gives up at once if the parent stops the run (another child failed to start).
    """
    conn.send(("ready", os.getpid()))
    deadline = time.monotonic() + timeout_s
    while not conn.poll(0.05):
        if stop.is_set():
            raise StartTimeoutError(f"{who}: stopped before the start")
        if time.monotonic() > deadline:
            raise StartTimeoutError(f"{who}: no start from the parent in {timeout_s} s")
    _, epoch_ns = conn.recv()
    return Clock(epoch_ns)


class ParentWatch:
    """Tells a child that its parent is gone (killed, so it never set the stop event)."""

    def __init__(self) -> None:
        self._ppid = os.getppid()
        self._n = 0

    def gone(self) -> bool:
        """True once the parent has died; checked every 64th call (it is a system call)."""
        self._n += 1
        return self._n % 64 == 0 and os.getppid() != self._ppid


def processor_main(
    conn: Connection,
    layout: SharedLayout,
    config: RcsConfig,
    spec: ProcessorSpec,
    factory: Factory,
    stop: Any,
    start_timeout_s: float,
) -> None:
    """The body of one processor's OS process."""
    with child_session(conn, layout) as store:
        procs = factory.processes(spec.processes)
        for p in procs.values():
            p.setup()
        sched = ProcessorSchedule(spec, config, store, factory.activation(store))
        trace = Trace()
        endpoints = factory.endpoints(store, trace.recorder())
        for n in spec.processes:
            trace.processor[n] = spec.name
        clock = await_start(conn, spec.name, start_timeout_s, stop)
        ios = {n: _RtIo(store, clock, p, trace, endpoints) for n, p in procs.items()}
        parent = ParentWatch()
        clock.sleep_until(0)
        cpu0 = time.process_time()
        recording = getattr(factory, "recording", None)  # the factory may record the writes
        with recording(store, spec.name) if recording is not None else nullcontext():
            _processor_loop(procs, ios, sched, clock, trace, stop, parent)
        stats = {
            n: {
                "runs": s.runs,
                "overruns": s.overruns,
                "skipped": s.skipped,
                "jitter_ns": s.jitter_ns,
                "read_timeouts": ios[n].read_timeouts,
            }
            for n, s in sched.stats.items()
        }
        conn.send(("done", {"trace": trace, "stats": stats, "cpu_s": time.process_time() - cpu0}))


def _processor_loop(
    procs: Mapping[str, CyclicProcess],
    ios: Mapping[str, _RtIo],
    sched: ProcessorSchedule,
    clock: Clock,
    trace: Trace,
    stop: Any,
    parent: ParentWatch,
) -> None:
    """Runs the processor's processes until the stop (or the parent is gone)."""
    while not stop.is_set() and not parent.gone():
        now = clock.ns()
        name = sched.pick(now)
        if name is None:
            nxt = sched.next_release(now)
            if sched.polls() or nxt is None:
                wake = now + to_ns(POLL_S)
                nxt = wake if nxt is None else min(nxt, wake)
            clock.sleep_until(nxt)
            continue
        trace.add(now, START, name)
        t0 = time.perf_counter_ns()
        _run_one(procs[name], ios[name], clock, stop)
        trace.host_ns[name].append(time.perf_counter_ns() - t0)
        end = clock.ns()
        trace.add(end, FINISH, name)
        sched.finished(name, end)


@dataclass
class _Child:
    name: str
    process: Any
    conn: Connection
    state: State = State.CREATED
    pid: int = 0
    result: Any = None


class RealtimeExecutor:
    """Starts one OS process per processor, plus extra children (the plant), on shared memory.

    Args:
        config: allocation and triggers (execution times are not used).
        schemas: every buffer's schema.
        factory: builds processes, activation and endpoints in each child.
        extra: other children, name → (main function, extra args); each main is called
            as ``main(conn, layout, stop, start_timeout_s, *args)`` and must follow the
            same ready / start / done protocol.
        start_method: "spawn", "fork" or "forkserver".
        start_timeout_s: how long children may take to set up.
    """

    def __init__(
        self,
        config: RcsConfig,
        schemas: tuple[RecordSchema, ...],
        factory: Factory,
        extra: Mapping[str, tuple[Callable[..., None], tuple[Any, ...]]] | None = None,
        start_method: str = "spawn",
        start_timeout_s: float = 120.0,
    ) -> None:
        self.config = config
        self.schemas = schemas
        self.factory = factory
        self.extra = dict(extra or {})
        self.ctx: Any = mp.get_context(start_method)
        self.start_timeout_s = start_timeout_s
        self.state = State.CREATED
        self.children: dict[str, _Child] = {}
        self.store: SharedStore | None = None
        self.clock: Clock | None = None
        self._stop = StopFlag(self.ctx)

    def start(self, lead_s: float = 0.1) -> None:
        """Starts every child, waits until all are ready, then releases them together.

        Raises:
            StartTimeoutError: a child was not ready in time.
            ProcessFailedError: a child failed while setting up.
        """
        self.store = SharedStore.create(self.schemas)
        layout = self.store.layout
        targets: list[tuple[str, Callable[..., None], tuple[Any, ...]]] = []
        for spec in self.config.processors:
            args = (layout, self.config, spec, self.factory, self._stop, self.start_timeout_s)
            targets.append((spec.name, processor_main, args))
        for name, (main, extra_args) in self.extra.items():
            targets.append((name, main, (layout, self._stop, self.start_timeout_s, *extra_args)))
        for name, main, args in targets:
            parent, child = self.ctx.Pipe()
            proc = self.ctx.Process(
                target=main, args=(child, *args), name=f"jtservo-{name}", daemon=True
            )
            proc.start()
            child.close()
            self.children[name] = _Child(name, proc, parent)
        deadline = time.monotonic() + self.start_timeout_s
        try:
            for c in self.children.values():
                left = deadline - time.monotonic()
                if not c.conn.poll(max(left, 0.0)):
                    raise StartTimeoutError(
                        f"{c.name} was not ready within {self.start_timeout_s} s"
                    )
                try:
                    kind, payload = c.conn.recv()
                except EOFError:
                    c.process.join(timeout=5)
                    raise ProcessFailedError(
                        c.name, f"exited with code {c.process.exitcode} before it was ready"
                    ) from None
                if kind == "error":
                    raise ProcessFailedError(c.name, payload)
                c.state, c.pid = State.READY, payload
        except BaseException:
            self.state = State.FAILED
            self._teardown()
            raise
        epoch = time.monotonic_ns() + to_ns(lead_s)
        self.clock = Clock(epoch)
        for c in self.children.values():
            c.conn.send(("start", epoch))
            c.state = State.RUNNING
        self.state = State.RUNNING

    def now(self) -> float:
        """Seconds since the common epoch."""
        if self.clock is None:
            raise RcsError("the executor has not started")
        return self.clock.ns() / NS

    def _receive(self, c: _Child) -> tuple[str, Any]:
        """A child's message; a child that died without one (SIGKILL, a crash) is an error."""
        try:
            msg: tuple[str, Any] = c.conn.recv()
        except (EOFError, OSError):
            c.process.join(timeout=1)
            return ("error", f"died without a word (exit code {c.process.exitcode})")
        return msg

    def check(self) -> None:
        """Raises :class:`ProcessFailedError` (after stopping the rest) if a child failed."""
        for c in self.children.values():
            if c.state is State.RUNNING and c.conn.poll(0):
                kind, payload = self._receive(c)
                if kind == "error":
                    c.state = State.FAILED
                    self.state = State.FAILED
                    self._teardown()
                    for other in self.children.values():  # their pipes are closed now
                        if other.state is State.RUNNING:
                            other.state = State.STOPPED
                    raise ProcessFailedError(c.name, payload)
                c.result, c.state = payload, State.STOPPED

    def sleep(self, duration_s: float, check_every_s: float = 0.1) -> None:
        """Waits in the parent, checking the children for errors meanwhile."""
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            time.sleep(min(left, check_every_s))
            self.check()

    def kill(self, name: str) -> None:
        """Kills a child with SIGKILL (failure injection: a processor loses power)."""
        c = self.children[name]
        c.process.kill()
        c.process.join(timeout=5)
        c.state = State.KILLED

    def stop(self, timeout_s: float = 20.0) -> dict[str, Any]:
        """Stops every child and collects their results (traces and statistics).

        Raises:
            ProcessFailedError: a child reported an error instead of its results.
        """
        self._stop.set()
        deadline = time.monotonic() + timeout_s
        failure: ProcessFailedError | None = None
        try:
            for c in self.children.values():
                if c.state is not State.RUNNING:
                    continue
                if c.conn.poll(max(deadline - time.monotonic(), 0.0)):
                    kind, payload = self._receive(c)
                    if kind == "error":
                        c.state = State.FAILED
                        failure = failure or ProcessFailedError(c.name, payload)
                    else:
                        c.result, c.state = payload, State.STOPPED
                else:
                    c.state = State.FAILED
                    failure = failure or ProcessFailedError(c.name, "did not stop in time")
        finally:
            self._teardown()
        self.state = State.FAILED if failure else State.STOPPED
        if failure:
            raise failure
        return {n: c.result for n, c in self.children.items() if c.result is not None}

    def _teardown(self) -> None:
        self._stop.set()
        for c in self.children.values():
            c.conn.close()  # a child still waiting for the start sees EOF and exits
        for c in self.children.values():
            c.process.join(timeout=5)
            if c.process.is_alive():
                c.process.kill()
                c.process.join(timeout=5)
        if self.store is not None:
            self.store.close()
            self.store = None
