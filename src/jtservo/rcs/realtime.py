"""The real-time executor: each processor is an OS process on common memory.

Every child opens common memory from the transport spec it is given (one host's shared
memory: :class:`~jtservo.rcs.store.SharedMemoryTransport`), builds its processes
(``setup`` runs in the child), reports ready, and starts on a common epoch, through the
control plane of :mod:`jtservo.rcs.supervisor`. Periodic processes are released at
absolute deadlines (phase + k·period from the epoch), so lateness never accumulates; a
run that ends after its next release is an overrun. A processor with nothing to run
sleeps until its next release or, if a process waits on new data, in
:meth:`~jtservo.rcs.store.Store.wait_new` on that buffer. Errors in a child reach the
parent with their type and traceback, and every wait has a timeout.

Before its cycle loop each child is hardened as its config asks
(:mod:`jtservo.rcs.hardening`: SCHED_FIFO, a CPU, locked memory, the garbage
collector out of the cycle); it tells the parent what it got with its ready message,
and the parent says once, in one line, what the OS refused (the run goes on without
it). Every child's :class:`~jtservo.rcs.hardening.Applied` is in
:attr:`RealtimeExecutor.hardening` and in its results.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Generator, Iterator, Mapping
from contextlib import contextmanager, nullcontext
from typing import Any, Protocol

import numpy as np

from jtservo.rcs.clock import NS, Clock, ClockDomain
from jtservo.rcs.config import ProcessorSpec, RcsConfig, to_ns
from jtservo.rcs.exceptions import (
    BufferUsageError,
    ProcessFailedError,
    RcsError,
    ReadTimeoutError,
    StartTimeoutError,
)
from jtservo.rcs.hardening import Applied, CycleGc, harden, refusal_line, relax, say
from jtservo.rcs.process import Await, CyclicProcess, State
from jtservo.rcs.schedule import ProcessorSchedule
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.store import POLL_S, Record, SharedStore, Store
from jtservo.rcs.supervisor import ChildControl, PipeSupervisor, Supervisor, child_life
from jtservo.rcs.trace import FINISH, START, WRITE, Trace
from jtservo.rcs.transport import Transport

#: The longest an idle processor sleeps before it looks at the stop again, s. (With a
#: second trigger buffer it looks at it every ``store.POLL_S``, sleeping in
#: ``wait_new`` on the first.)
IDLE_MAX_S = 0.01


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
        return self._clock.now()

    @property
    def clock(self) -> ClockDomain:
        return self._clock.domain

    def read(self, name: str) -> Record:
        try:
            return self._store.read(name)
        except ReadTimeoutError:
            # Its writer died mid-write or stalls: to the reader the value is simply
            # missing, and the process's own age checks decide what to do.
            self.read_timeouts += 1
            schema = self._store.schema(name)
            return Record(name, np.zeros(1, dtype=schema.dtype))

    def seq(self, name: str) -> int:
        return self._store.seq(name)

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


class AwaitPace:
    """When a process's awaited device usually answers: the shortest of its recent
    waits. Under SCHED_FIFO (where a short sleep is as short as asked) the wait looks
    at the device every ``POLL_S / 2`` until shortly before that, and every
    :data:`FINE_POLL_S` from then on, so that an answer is taken in within tens of
    microseconds instead of up to ``POLL_S / 2`` later, for a few more wake-ups per
    wait (RRC Communications' reply: in the last 0.1 ms or so of its wait).

    Args:
        fine: look finely once an answer is due (False: every ``POLL_S / 2``, always).
    """

    #: The recent waits kept, and how long before the shortest of them the fine looks
    #: begin, s.
    KEPT, LEAD_S = 16, 0.0001

    def __init__(self, fine: bool) -> None:
        self.fine = fine
        self._recent: deque[int] = deque(maxlen=self.KEPT)

    def fine_from(self, t0_ns: int, deadline_ns: int) -> int:
        """From when on the wait that began at ``t0_ns`` looks finely, ns."""
        if not self.fine or not self._recent:
            return deadline_ns
        return t0_ns + max(min(self._recent) - to_ns(self.LEAD_S), 0)

    def answered(self, waited_ns: int) -> None:
        """Books a wait that got its answer after ``waited_ns``."""
        self._recent.append(waited_ns)


#: How often a wait looks at its device once the answer is due, s (:class:`AwaitPace`).
FINE_POLL_S = 0.00002


def _run_one(
    proc: CyclicProcess,
    io: _RtIo,
    clock: Clock,
    control: ChildControl,
    pace: AwaitPace | None = None,
) -> None:
    res = proc.run(io)
    if not isinstance(res, Generator):
        return
    gen = res
    pace = pace or AwaitPace(False)
    coarse = to_ns(POLL_S / 2)
    try:
        wait: Await = next(gen)
        while True:
            t0 = clock.ns()
            deadline = t0 + to_ns(wait.timeout_s)
            fine_from = pace.fine_from(t0, deadline)
            value = None
            while not control.stopping():
                now = clock.ns()
                value = wait.poll(now / NS)
                if value is not None:
                    pace.answered(now - t0)
                    break
                if now >= deadline:
                    break
                step = FINE_POLL_S if now >= fine_from else min(coarse, fine_from - now) / NS
                time.sleep(step)
            wait = gen.send(value)
    except StopIteration:
        return


@contextmanager
def child_session(control: ChildControl, transport: Transport) -> Iterator[Store]:
    """A child's life on common memory: its store, opened from the transport; any
    error goes to the parent with its type (:func:`~jtservo.rcs.supervisor.child_life`)."""
    with child_life(control):
        store = transport.connect()
        try:
            yield store
        finally:
            close = getattr(store, "close", None)
            if close is not None:
                close()


def await_start(
    control: ChildControl,
    store: Store,
    who: str,
    timeout_s: float,
    hardening: Applied | None = None,
) -> Clock:
    """Reports ready (with the ``hardening`` the child got, for the parent), then waits
    (with a timeout) for the parent's common epoch; from then on ``store``'s writes are
    stamped on the run's clock.

    Gives up at once if the parent stops the run (another child failed to start).
    """
    control.ready(None if hardening is None else {"hardening": hardening})
    try:
        start = control.wait_start(timeout_s)
    except StartTimeoutError as exc:
        raise StartTimeoutError(f"{who}: {exc}") from None
    clock = Clock(start.epoch_ns, start.offset_ns)
    store.clock = clock.domain
    return clock


def processor_main(
    control: ChildControl,
    transport: Transport,
    start_timeout_s: float,
    config: RcsConfig,
    spec: ProcessorSpec,
    factory: Factory,
) -> None:
    """The body of one processor's OS process."""
    with child_session(control, transport) as store:
        procs = factory.processes(spec.processes)
        for p in procs.values():
            p.setup()
        sched = ProcessorSchedule(spec, config, store, factory.activation(store))
        trace = Trace()
        endpoints = factory.endpoints(store, trace.recorder())
        for n in spec.processes:
            trace.processor[n] = spec.name
        applied = harden(config.hardening(spec.name))  # after the setup: never at RT priority
        clock = await_start(control, store, spec.name, start_timeout_s, applied)
        sched.begin(clock.start_ns)
        ios = {n: _RtIo(store, clock, p, trace, endpoints) for n, p in procs.items()}
        clock.sleep_until(clock.start_ns)
        cpu0 = time.process_time()
        recording = getattr(factory, "recording", None)  # the factory may record the writes
        cycle_gc = CycleGc(applied.gc_off)
        paces = {n: AwaitPace(applied.fifo is not None) for n in procs}
        with recording(store, spec.name) if recording is not None else nullcontext():
            with cycle_gc:
                _processor_loop(procs, ios, sched, store, clock, trace, control, cycle_gc, paces)
        relax(applied)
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
        control.done(
            {
                "trace": trace,
                "stats": stats,
                "cpu_s": time.process_time() - cpu0,
                "hardening": {**applied.describe(), **cycle_gc.describe()},
            }
        )


def _idle(
    sched: ProcessorSchedule, store: Store, clock: Clock, now: int, cycle_gc: CycleGc
) -> None:
    """Sleeps until the next release or, if an active process waits on new data, until
    its buffer is written (in ``wait_new``: no polling), whichever comes first.

    With the garbage collector out of the cycle, a collection is made first where only
    periodic processes wait and the next release is far enough (:meth:`CycleGc.idle`);
    never where new data may come at any time.
    """
    nxt = sched.next_release(now)
    waits = sched.waiting()
    if nxt is not None and not waits:
        cycle_gc.idle(nxt - now)
    if not waits:
        # Only periodic processes, or none active yet (an activation is looked for).
        until = min(nxt, now + to_ns(IDLE_MAX_S)) if nxt is not None else now + to_ns(POLL_S)
        clock.sleep_until(until)
        return
    cap = now + to_ns(IDLE_MAX_S)  # the stop is looked at this often, at least
    until = min(nxt, cap) if nxt is not None else cap
    left = max(until - clock.ns(), 0)
    buffer, seen = waits[0]
    if len({b for b, _ in waits}) > 1:
        left = min(left, to_ns(POLL_S))  # the other buffers are looked at this often
    store.wait_new(buffer, seen, left / NS)


def _processor_loop(
    procs: Mapping[str, CyclicProcess],
    ios: Mapping[str, _RtIo],
    sched: ProcessorSchedule,
    store: Store,
    clock: Clock,
    trace: Trace,
    control: ChildControl,
    cycle_gc: CycleGc,
    paces: Mapping[str, AwaitPace],
) -> None:
    """Runs the processor's processes until the stop (or the parent is gone)."""
    while not control.stopping():
        now = clock.ns()
        name = sched.pick(now)
        if name is None:
            _idle(sched, store, clock, now, cycle_gc)
            continue
        trace.add(now, START, name)
        t0 = time.perf_counter_ns()
        _run_one(procs[name], ios[name], clock, control, paces[name])
        trace.host_ns[name].append(time.perf_counter_ns() - t0)
        end = clock.ns()
        trace.add(end, FINISH, name)
        sched.finished(name, end)


class RealtimeExecutor:
    """Starts one OS process per processor, plus extra children (the plant), on common
    memory.

    Args:
        config: allocation and triggers (execution times are not used).
        transport: how every child (and this process) opens common memory; None: a new
            shared-memory segment holding ``schemas``, made at the start and removed at
            the stop (:meth:`on_shared_memory`).
        factory: builds processes, activation and endpoints in each child.
        extra: other children, name → (main function, extra args); each main is called
            as ``main(control, transport, start_timeout_s, *args)`` and must follow the
            same ready / start / done protocol (:func:`await_start`).
        supervisor: the control plane (default: :class:`PipeSupervisor`, spawn).
        start_timeout_s: how long children may take to set up.
        schemas: the records of a new segment (with ``transport`` None).
    """

    def __init__(
        self,
        config: RcsConfig,
        transport: Transport | None,
        factory: Factory,
        extra: Mapping[str, tuple[Callable[..., None], tuple[Any, ...]]] | None = None,
        supervisor: Supervisor | None = None,
        start_timeout_s: float = 120.0,
        schemas: tuple[RecordSchema, ...] = (),
    ) -> None:
        if transport is None and not schemas:
            raise RcsError("a real-time executor needs a transport, or the schemas of one")
        self.config = config
        self.transport = transport
        self.factory = factory
        self.extra = dict(extra or {})
        self.supervisor = supervisor or PipeSupervisor("spawn")
        self.start_timeout_s = start_timeout_s
        self.state = State.CREATED
        self.store: Store | None = None
        self.clock: Clock | None = None
        self._schemas = tuple(schemas)
        self._owner: SharedStore | None = None
        #: Every child's results, once stopped (those that sent theirs).
        self.results: dict[str, Any] = {}
        #: What each child got of its hardening, once ready (those that asked).
        self.hardening: dict[str, Applied] = {}
        #: The line that said what the OS refused, or None.
        self.refused: str | None = None
        self._stopped = False

    @classmethod
    def on_shared_memory(
        cls,
        config: RcsConfig,
        schemas: tuple[RecordSchema, ...],
        factory: Factory,
        extra: Mapping[str, tuple[Callable[..., None], tuple[Any, ...]]] | None = None,
        start_method: str = "spawn",
        start_timeout_s: float = 120.0,
    ) -> RealtimeExecutor:
        """An executor on a new shared-memory segment holding ``schemas`` (made at the
        start, removed at the stop), with its children on this host."""
        return cls(
            config, None, factory, extra, PipeSupervisor(start_method), start_timeout_s, schemas
        )

    def start(self, lead_s: float = 0.1) -> None:
        """Starts every child, waits until all are ready, then releases them together
        ``lead_s`` from now (:meth:`prepare`, then :meth:`release`).

        Raises:
            StartTimeoutError: a child was not ready in time.
            ProcessFailedError: a child failed while setting up.
        """
        self.prepare()
        self.release(time.monotonic_ns() + to_ns(lead_s))

    def prepare(self) -> None:
        """Starts every child and waits until all are ready (they wait for the epoch).

        Raises:
            StartTimeoutError: a child was not ready in time.
            ProcessFailedError: a child failed while setting up.
        """
        if self.transport is None:
            self._owner = SharedStore.create(self._schemas)
            self.transport = self._owner.transport()
            self.store = self._owner
        else:
            self.store = self.transport.connect()
        common = (self.transport, self.start_timeout_s)
        for spec in self.config.processors:
            args = (*common, self.config, spec, self.factory)
            self.supervisor.spawn(spec.name, processor_main, args)
        for name, (main, extra_args) in self.extra.items():
            self.supervisor.spawn(name, main, (*common, *extra_args))
        try:
            self.supervisor.wait_ready(self.start_timeout_s)
        except BaseException:
            self.state = State.FAILED
            self._teardown()
            raise
        self._hardened(self.supervisor.ready_info())
        self.state = State.READY

    def _hardened(self, info: Mapping[str, Any]) -> None:
        """Keeps what each child got of its hardening, and says once what was refused."""
        self.hardening = {
            n: i["hardening"]
            for n, i in info.items()
            if isinstance(i, Mapping) and isinstance(i.get("hardening"), Applied)
        }
        self.refused = refusal_line(self.hardening)
        if self.refused is not None:
            say(self.refused)

    def release(self, epoch_ns: int, offset_ns: int = 0) -> None:
        """Starts every (ready) child on the common epoch, CLOCK_MONOTONIC ns; their
        clocks read ``offset_ns`` then (0, but for a test of a host whose clock differs:
        :class:`~jtservo.rcs.clock.Clock`)."""
        if self.state is not State.READY or self.store is None:
            raise RcsError(f"release of an executor that is {self.state.value}, not ready")
        self.clock = Clock(epoch_ns, offset_ns)
        self.store.clock = self.clock.domain
        self.supervisor.release(epoch_ns, offset_ns)
        self.state = State.RUNNING

    def now(self) -> float:
        """Seconds since the common epoch."""
        if self.clock is None:
            raise RcsError("the executor has not started")
        return self.clock.now()

    def check(self) -> None:
        """Raises :class:`ProcessFailedError` if a child failed. The others run on, and
        common memory stays, until :meth:`stop` (which stops them in order and gathers
        what they kept) or :meth:`teardown`."""
        try:
            self.supervisor.check()
        except BaseException:
            self.state = State.FAILED
            raise

    def sleep(self, duration_s: float, check_every_s: float = 0.1) -> None:
        """Waits in the parent, checking the children for errors meanwhile."""
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            time.sleep(min(left, check_every_s))
            self.check()

    def kill(self, name: str) -> None:
        """Kills a child with SIGKILL (failure injection: a processor loses power)."""
        self.supervisor.kill(name)

    def stop(self, timeout_s: float = 20.0, hold_s: float = 0.0) -> dict[str, Any]:
        """Stops every child still running and collects their results (traces and
        statistics), then frees common memory.

        With ``hold_s`` the processors stop first and the other children (the
        hardware's: the plant) ``hold_s`` later, so that the hardware sees its commands
        stop and holds the arm itself (the controller's watchdog sets the brakes).

        Raises:
            ProcessFailedError: a child reported an error instead of its results, or did
                not stop; what the others sent is still in :attr:`results`.
        """
        if self._stopped:
            return self.results
        failure: ProcessFailedError | None = None
        try:
            if hold_s > 0 and self.extra:
                procs = [p.name for p in self.config.processors]
                failure = self.supervisor.stop_some(procs, timeout_s)
                time.sleep(hold_s)
            everyone = [*(p.name for p in self.config.processors), *self.extra]
            rest = self.supervisor.stop_some(everyone, timeout_s)
            failure = failure or rest
        finally:
            self.results = self.supervisor.results()
            self._stopped = True
            self._teardown()
        if failure is not None:
            self.state = State.FAILED
            raise failure
        if self.state is not State.FAILED:
            self.state = State.STOPPED
        return self.results

    def teardown(self) -> None:
        """Stops and reaps every child at once, whatever its state, and frees common
        memory (without collecting results: :meth:`stop` does that)."""
        self.state = State.STOPPED if self.state is State.RUNNING else self.state
        self._teardown()

    def _teardown(self) -> None:
        self.supervisor.teardown()
        if self.store is not None and self.store is not self._owner:
            self.store.close()
        self.store = None
        if self._owner is not None:  # the segment goes with it
            self._owner.close()
            self._owner = None
