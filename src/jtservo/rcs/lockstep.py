"""The lockstep executor: every processor, the plant and its devices in simulated time.

Time is integer nanoseconds, so a run is a pure function of its inputs: the same config
and seed give a bit-identical trace. A process reads common memory when it starts and its
writes appear when it finishes, start + its modelled execution time, as they would on
its own processor. Devices (the emulated controller) advance with the same clock.

Order of events at one instant: devices, then finishing processes (processor order),
then processes woken from a device wait, then starts (processor order).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from jtservo.rcs import interrupt
from jtservo.rcs.clock import ClockDomain
from jtservo.rcs.config import NS, RcsConfig, to_ns
from jtservo.rcs.exceptions import BufferUsageError, ProcessFailedError
from jtservo.rcs.process import Await, CyclicProcess
from jtservo.rcs.schedule import ProcessorSchedule
from jtservo.rcs.store import LocalStore, Record
from jtservo.rcs.trace import FINISH, START, WRITE, Trace


class Device(Protocol):
    """Something outside the processors that lives on the same clock (the plant)."""

    def next_event_ns(self, now_ns: int) -> int | None:
        """The next time the device must act, ns, or None; times ≤ now are ignored."""
        ...

    def advance(self, t_ns: int) -> None:
        """Does everything due at or before ``t_ns``."""
        ...


class _Io:
    """A process's view of the lockstep executor; its writes wait for the finish."""

    def __init__(self, ex: LockstepExecutor, process: CyclicProcess) -> None:
        self._ex = ex
        self._allowed = frozenset(process.writes)
        self._name = process.name
        self.pending: list[tuple[str, dict[str, Any], float]] = []

    @property
    def now(self) -> float:
        return self._ex.now_ns / NS

    @property
    def clock(self) -> ClockDomain:
        return self._ex.store.clock

    def read(self, name: str) -> Record:
        return self._ex.store.read(name)

    def seq(self, name: str) -> int:
        return self._ex.store.seq(name)

    def write(self, name: str, t_sample: float = math.nan, **values: Any) -> None:
        if name not in self._allowed:
            raise BufferUsageError(
                f"{self._name} may not write '{name}' (it writes {sorted(self._allowed)})"
            )
        self._ex.store.schema(name)  # unknown buffers raise here, at the call
        self.pending.append((name, values, t_sample))

    def device(self, name: str) -> Any:
        try:
            return self._ex.endpoints[name]
        except KeyError:
            raise BufferUsageError(
                f"no device '{name}' (known: {sorted(self._ex.endpoints)})"
            ) from None


class _Job:
    """One run of a process on its board (a plain class: one is made per run)."""

    __slots__ = (
        "finish_ns",
        "gen",
        "host_ns",
        "io",
        "process",
        "start_ns",
        "wait",
        "wait_until_ns",
    )

    def __init__(self, process: CyclicProcess, io: _Io, start_ns: int) -> None:
        self.process = process
        self.io = io
        self.start_ns = start_ns
        self.gen: Generator[Await, Any, None] | None = None
        self.wait: Await | None = None
        self.wait_until_ns = 0  # when the wait times out
        self.finish_ns: int | None = None
        self.host_ns = 0  # wall-clock time of its code on this host, over all its segments


@dataclass
class _Board:
    schedule: ProcessorSchedule
    job: _Job | None = None
    killed: bool = False
    names: tuple[str, ...] = field(default_factory=tuple)


class LockstepExecutor:
    """Runs processes on simulated processors, together with devices, in one OS process.

    Args:
        config: allocation and execution times.
        processes: the process objects by name (set up here).
        store: common memory.
        active: whether a process is active (reads the Job Assigner's activation table).
        devices: named devices on the same clock.
        endpoints: objects processes reach through ``io.device(name)`` (the link).
        wake_hint: optional function giving the next time a waiting poll could succeed
            (for example a packet's arrival), ns; without it waits resolve at device events.
    """

    def __init__(
        self,
        config: RcsConfig,
        processes: Mapping[str, CyclicProcess],
        store: LocalStore,
        active: Callable[[str], bool],
        devices: Mapping[str, Device] | None = None,
        endpoints: Mapping[str, Any] | None = None,
        wake_hint: Callable[[], int | None] | None = None,
    ) -> None:
        self.config = config
        self.store = store
        self.processes = dict(processes)
        self.devices_by_name = dict(devices or {})
        self.endpoints = dict(endpoints or {})
        self.wake_hint = wake_hint
        self.trace = Trace()
        self.now_ns = 0
        self.boards: list[_Board] = []
        self._exec_ns = {n: max(1, to_ns(s.exec_s)) for n, s in config.processes.items()}
        # One view per process, reused by its runs (a run's writes are cleared when it
        # starts, so a run lost to a kill leaves nothing behind).
        self._ios = {n: _Io(self, p) for n, p in self.processes.items()}
        self._devices = tuple(self.devices_by_name.values())
        for spec in config.processors:
            sched = ProcessorSchedule(spec, config, store, active)
            self.boards.append(_Board(sched, names=spec.processes))
            for n in spec.processes:
                self.trace.processor[n] = spec.name
        for p in self.processes.values():
            p.setup()

    # -- failure injection -------------------------------------------------------------
    def kill_process(self, name: str) -> None:
        """Stops a process for good; a run in progress is lost (its writes never appear)."""
        for b in self.boards:
            if name in b.names:
                b.schedule.killed.add(name)
                if b.job is not None and b.job.process.name == name:
                    b.job = None
                return
        raise BufferUsageError(f"no process '{name}'")

    def kill_processor(self, name: str) -> None:
        """Stops a whole processor, as if its board lost power."""
        for b in self.boards:
            if b.schedule.name == name:
                b.killed, b.job = True, None
                return
        raise BufferUsageError(f"no processor '{name}'")

    # -- the event loop ----------------------------------------------------------------
    def _next_time(self, t_end: int) -> int:
        """The earliest event after now (or ``t_end``)."""
        now = self.now_ns
        best: float = t_end if t_end > now else math.inf
        for d in self._devices:
            t = d.next_event_ns(now)
            if t is not None and now < t < best:
                best = t
        waiting = False
        for b in self.boards:
            if b.killed:
                continue
            j = b.job
            if j is None:
                t = b.schedule.next_release(now)
            elif j.finish_ns is not None:
                t = j.finish_ns
            elif j.wait is not None:
                waiting = True
                t = j.wait_until_ns
            else:
                continue
            if t is not None and now < t < best:
                best = t
        if waiting and self.wake_hint is not None:
            t = self.wake_hint()
            if t is not None and now < t < best:
                best = t
        return now if best == math.inf else int(best)

    def _fail(self, job: _Job, exc: BaseException) -> ProcessFailedError:
        import traceback

        tb = "".join(traceback.format_exception(exc))
        return ProcessFailedError(
            f"process '{job.process.name}' at t = {self.now_ns / NS:.4f} s", tb
        )

    def _step_job(self, b: _Board, job: _Job, value: Any = None, first: bool = False) -> None:
        """Runs the process's code until it finishes its computation or waits."""
        t0 = time.perf_counter_ns()
        try:
            if first:
                res = job.process.run(job.io)
                if res is not None and isinstance(res, Generator):  # (most return None)
                    job.gen = res
                    job.wait = w = next(res)
                    job.wait_until_ns = self.now_ns + to_ns(w.timeout_s)
                else:
                    job.finish_ns = self.now_ns + self._exec_ns[job.process.name]
            else:
                assert job.gen is not None
                job.wait = w = job.gen.send(value)
                job.wait_until_ns = self.now_ns + to_ns(w.timeout_s)
        except StopIteration:
            job.wait = None
            job.finish_ns = self.now_ns + self._exec_ns[job.process.name]
        except Exception as exc:
            raise self._fail(job, exc) from exc
        finally:
            job.host_ns += time.perf_counter_ns() - t0

    def _commit(self, b: _Board) -> None:
        job = b.job
        assert job is not None
        name = job.process.name
        now_ns = self.now_ns
        for buf, values, t_sample in job.io.pending:  # (cleared when its next run starts)
            seq = self.store.write(buf, values, now_ns / NS, t_sample)
            self.trace.add(now_ns, WRITE, buf, seq, t_sample)
        self.trace.add(now_ns, FINISH, name)
        self.trace.host_ns[name].append(job.host_ns)
        b.schedule.finished(name, self.now_ns)
        b.job = None

    def _at(self, t: int) -> None:
        """Everything due at instant ``t``: devices, finishes, wake-ups, then starts."""
        self.now_ns = t
        for d in self._devices:
            d.advance(t)
        boards = self.boards
        for b in boards:
            if b.job is not None and b.job.finish_ns == t:
                self._commit(b)
        for b in boards:
            j = b.job
            if j is not None and j.wait is not None:
                v = j.wait.poll(t / NS)
                if v is not None or t >= j.wait_until_ns:
                    j.wait = None
                    self._step_job(b, j, v)
        for b in boards:
            if b.killed or b.job is not None:
                continue
            name = b.schedule.pick(t)
            if name is None:
                continue
            io = self._ios[name]
            io.pending = []  # (a run lost to a kill left its writes here)
            job = _Job(self.processes[name], io, t)
            b.job = job
            self.trace.add(t, START, name)
            self._step_job(b, job, first=True)

    def run_until(self, t_end_s: float) -> None:
        """Advances simulated time to ``t_end_s``, handling the present instant first."""
        t_end = to_ns(t_end_s)
        with interrupt.simulating():
            interrupt.check()
            self._at(self.now_ns)  # a release, kill or command at the present instant
            while self.now_ns < t_end:
                interrupt.check()  # Ctrl-C lands here, between two instants
                t = self._next_time(t_end)
                if t <= self.now_ns:
                    t = t_end
                self._at(min(t, t_end))

    def stats(self) -> dict[str, dict[str, Any]]:
        """Runs, overruns, skipped releases and release jitter of every process."""
        out: dict[str, dict[str, Any]] = {}
        for b in self.boards:
            for n, st in b.schedule.stats.items():
                out[n] = {
                    "runs": st.runs,
                    "overruns": st.overruns,
                    "skipped": st.skipped,
                    "jitter_ns": list(st.jitter_ns),
                }
        return out
