"""Scheduling on simulated processors: ProcessorSchedule and the lockstep executor.

Tiny dummy processes only; no servo. Times are integer nanoseconds on the simulated clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import pytest

from jtservo.rcs.config import RcsConfig, parse, to_ns
from jtservo.rcs.exceptions import BufferUsageError, ProcessFailedError
from jtservo.rcs.lockstep import LockstepExecutor
from jtservo.rcs.process import Await, CyclicProcess
from jtservo.rcs.schedule import ProcessorSchedule
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import LocalStore
from jtservo.rcs.trace import FINISH, START, WRITE

STEP = 0.0005
MS = 1_000_000  # ns
SCHEMAS = (
    RecordSchema("buf", (Field("v"),)),
    RecordSchema("out", (Field("v"),)),
    RecordSchema("aux", (Field("v"),)),
)
BUFFERS = tuple(s.name for s in SCHEMAS)


class Dummy(CyclicProcess):
    """Records when it ran (and what it read); ``body(self, io)`` does the work."""

    def __init__(
        self,
        name: str,
        body: Callable[[Dummy, Any], Any] | None = None,
        reads: Iterable[str] = (),
        writes: Iterable[str] = (),
    ) -> None:
        self.name = name
        self.reads = tuple(reads)
        self.writes = tuple(writes)
        self.body = body
        self.starts: list[float] = []
        self.seen: list[tuple[float, int, float, float]] = []  # now, seq, stamp, v
        self.setups = 0

    def setup(self) -> None:
        self.setups += 1

    def run(self, io):
        self.starts.append(io.now)
        for r in self.reads:
            rec = io.read(r)
            self.seen.append((io.now, rec.seq, rec.stamp, float(rec["v"])))
        if self.body is not None:
            return self.body(self, io)
        return None


def counter(buf: str) -> Callable[[Dummy, Any], None]:
    """A body writing 1, 2, 3, ... into ``buf``."""

    def body(self: Dummy, io: Any) -> None:
        io.write(buf, v=float(len(self.starts)))

    return body


class Kick:
    """A device with events at the given times (ns); it makes the executor stop there."""

    def __init__(self, times: Iterable[int]) -> None:
        self.times = sorted(times)
        self.advanced: list[int] = []
        self.on_advance: Callable[[int], None] | None = None

    def next_event_ns(self, now_ns: int) -> int | None:
        later = [t for t in self.times if t > now_ns or (t == now_ns and t not in self.advanced)]
        return later[0] if later else None

    def advance(self, t_ns: int) -> None:
        for t in self.times:
            if t <= t_ns and t not in self.advanced:
                self.advanced.append(t)
                if self.on_advance is not None:
                    self.on_advance(t)


def make_config(processes: dict[str, dict], processors: dict[str, list[str]]) -> RcsConfig:
    table = {
        "processes": processes,
        "processors": [{"name": k, "processes": v} for k, v in processors.items()],
    }
    return parse(table, list(processes), BUFFERS, STEP)


def make(
    processes: dict[str, dict],
    processors: dict[str, list[str]],
    procs: Iterable[Dummy],
    active: Callable[[str], bool] = lambda name: True,
    **kw: Any,
) -> LockstepExecutor:
    cfg = make_config(processes, processors)
    store = LocalStore(SCHEMAS)
    return LockstepExecutor(cfg, {p.name: p for p in procs}, store, active, **kw)


def starts(ex: LockstepExecutor, name: str | None = None) -> list[int] | list[tuple[int, str]]:
    if name is None:
        return [(t, n) for t, k, n, _, _ in ex.trace.events if k == START]
    return [t for t, k, n, _, _ in ex.trace.events if k == START and n == name]


# -- ProcessorSchedule on its own --------------------------------------------------------


def schedule(
    processes: dict[str, dict], active=lambda n: True
) -> tuple[ProcessorSchedule, LocalStore]:
    cfg = make_config(processes, {"cpu": list(processes)})
    store = LocalStore(SCHEMAS)
    return ProcessorSchedule(cfg.processors[0], cfg, store, active), store


def test_schedule_releases_a_periodic_process_at_its_phase_and_period():
    s, _ = schedule({"p": {"period_s": 0.005, "phase_s": 0.002, "exec_s": 0.001}})
    assert s.next_release(0) == 2 * MS
    assert s.pick(0) is None
    assert s.pick(2 * MS - 1) is None
    assert s.pick(2 * MS) == "p"
    assert s.next_release(2 * MS) == 7 * MS
    assert s.pick(3 * MS) is None
    s.finished("p", 3 * MS)
    assert s.pick(7 * MS) == "p"
    st = s.stats["p"]
    assert st.runs == 2 and st.jitter_ns == [0, 0] and st.skipped == 0 and st.overruns == 0


def test_schedule_counts_late_starts_skipped_releases_and_overruns():
    s, _ = schedule({"p": {"period_s": 0.005, "exec_s": 0.001}})
    assert s.pick(0) == "p"
    s.finished("p", 6 * MS)  # ended after its next release (5 ms): an overrun
    assert s.stats["p"].overruns == 1
    # Started 12 ms late for the 5 ms release: the 10 ms release passed too.
    assert s.pick(17 * MS) == "p"
    st = s.stats["p"]
    assert st.jitter_ns == [0, 12 * MS]
    assert st.skipped == 2
    assert s.next_release(17 * MS) == 20 * MS  # the phase is kept
    s.finished("p", 18 * MS)
    assert st.overruns == 1


def test_schedule_on_new_is_ready_once_per_change():
    s, store = schedule({"c": {"on_new": "buf", "exec_s": 0.001}})
    assert s.pick(0) is None
    store.write("buf", {"v": 1.0}, 0.0)
    assert s.pick(1) == "c"
    s.finished("c", 2)
    assert s.pick(3) is None
    store.write("buf", {"v": 2.0}, 0.0)
    store.write("buf", {"v": 3.0}, 0.0)
    assert s.pick(4) == "c"  # two writes since: one run, with the latest value
    assert s.pick(5) is None
    assert s.next_release(5) is None  # data triggers have no release time


def test_schedule_round_robin_and_kill():
    s, _ = schedule({n: {"free": True, "exec_s": 0.001} for n in ("a", "b", "c")})
    assert [s.pick(t) for t in range(6)] == ["a", "b", "c", "a", "b", "c"]
    s.killed.add("b")
    assert [s.pick(t) for t in range(4)] == ["a", "c", "a", "c"]


def test_schedule_skips_inactive_processes_without_piling_up_releases():
    on = {"p": False, "f": True}
    s, _ = schedule(
        {"p": {"period_s": 0.005, "exec_s": 0.001}, "f": {"free": True, "exec_s": 0.001}},
        active=lambda n: on[n],
    )
    assert s.pick(0) == "f"
    assert s.pick(12 * MS) == "f"  # p inactive: its releases at 0, 5 and 10 ms lapse
    assert s.next_release(12 * MS) is None
    on["p"] = True
    assert s.next_release(12 * MS) == 15 * MS
    assert s.pick(13 * MS) == "f"
    assert s.pick(15 * MS) == "p"
    st = s.stats["p"]
    assert st.runs == 1 and st.jitter_ns == [0] and st.skipped == 0


# -- the lockstep executor ---------------------------------------------------------------


@pytest.mark.parametrize(
    "phase",
    [
        0.0015,
        0.005,
        0.0,
    ],
)
def test_periodic_process_runs_at_phase_plus_k_period_with_zero_jitter(phase):
    p = Dummy("p")
    ex = make({"p": {"period_s": 0.005, "phase_s": phase, "exec_s": 0.001}}, {"cpu": ["p"]}, [p])
    ex.run_until(0.05)
    expected = [
        to_ns(phase) + k * 5 * MS for k in range(20) if to_ns(phase) + k * 5 * MS <= 50 * MS
    ]
    assert starts(ex, "p") == expected
    spans = ex.trace.spans("p")
    assert np.all(spans[:, 1] - spans[:, 0] == 1 * MS)
    st = ex.stats()["p"]
    assert st["jitter_ns"] == [0] * len(expected)
    assert st["runs"] == len(expected) and st["overruns"] == 0 and st["skipped"] == 0
    assert p.starts == pytest.approx([t / 1e9 for t in expected])
    assert p.setups == 1


def test_periodic_process_sharing_a_busy_processor_starts_late_and_records_the_jitter():
    p, f = Dummy("p"), Dummy("f")
    ex = make(
        {
            "p": {"period_s": 0.005, "phase_s": 0.001, "exec_s": 0.001},
            "f": {"free": True, "exec_s": 0.0035},
        },
        {"cpu": ["f", "p"]},
        [p, f],
        devices={"kick": Kick([0])},
    )
    ex.run_until(0.0205)
    # f runs 0-3.5 ms; p (released at 1 ms) starts at 3.5 ms, then f again, and so on.
    assert starts(ex)[:4] == [(0, "f"), (3_500_000, "p"), (4_500_000, "f"), (8_000_000, "p")]
    st = ex.stats()["p"]
    assert st["jitter_ns"][:2] == [2_500_000, 2_000_000]
    assert all(j >= 0 for j in st["jitter_ns"])


def test_round_robin_among_free_running_processes_alternates():
    a, b = Dummy("a"), Dummy("b")
    ex = make(
        {"a": {"free": True, "exec_s": 0.001}, "b": {"free": True, "exec_s": 0.001}},
        {"cpu": ["a", "b"]},
        [a, b],
    )
    ex.run_until(0.001)
    ex.run_until(0.02)
    events = starts(ex)
    names = [n for _, n in events]
    assert len(names) >= 18
    assert names == [names[0], names[1]] * (len(names) // 2) + names[: len(names) % 2]
    assert set(names[:2]) == {"a", "b"}
    times = [t for t, _ in events]
    # Back to back: each starts the instant the previous finishes.
    assert np.all(np.diff(times) == 1 * MS)


def test_free_running_processes_start_at_time_zero():
    a, b = Dummy("a"), Dummy("b")
    ex = make(
        {"a": {"free": True, "exec_s": 0.001}, "b": {"free": True, "exec_s": 0.001}},
        {"cpu": ["a", "b"]},
        [a, b],
    )
    ex.run_until(0.004)
    assert starts(ex) == [(0, "a"), (1 * MS, "b"), (2 * MS, "a"), (3 * MS, "b"), (4 * MS, "a")]


def test_three_free_processes_share_a_processor_in_order():
    procs = [Dummy(n) for n in ("x", "y", "z")]
    ex = make(
        {
            "x": {"free": True, "exec_s": 0.001},
            "y": {"free": True, "exec_s": 0.002},
            "z": {"free": True, "exec_s": 0.0005},
        },
        {"cpu": ["x", "y", "z"]},
        procs,
        devices={"kick": Kick([0])},
    )
    ex.run_until(0.0105)
    assert starts(ex) == [
        (0, "x"),
        (1_000_000, "y"),
        (3_000_000, "z"),
        (3_500_000, "x"),
        (4_500_000, "y"),
        (6_500_000, "z"),
        (7_000_000, "x"),
        (8_000_000, "y"),
        (10_000_000, "z"),
        (10_500_000, "x"),
    ]


def test_on_new_runs_once_per_write():
    prod = Dummy("prod", counter("buf"), writes=["buf"])
    cons = Dummy("cons", reads=["buf"], writes=["out"], body=lambda s, io: io.write("out", v=1.0))
    ex = make(
        {
            "prod": {"period_s": 0.005, "phase_s": 0.001, "exec_s": 0.001},
            "cons": {"on_new": "buf", "exec_s": 0.0005},
        },
        {"cpu1": ["prod"], "cpu2": ["cons"]},
        [prod, cons],
    )
    ex.run_until(0.05)
    writes = ex.trace.writes("buf")
    assert len(writes) == 10 and ex.store.seq("buf") == 10
    # Each write starts the consumer at the write's instant, exactly once.
    assert starts(ex, "cons") == list(writes[:, 0])
    assert [int(v) for _, _, _, v in cons.seen] == list(range(1, 11))
    assert [seq for _, seq, _, _ in cons.seen] == list(range(1, 11))
    assert ex.stats()["cons"]["runs"] == 10
    assert ex.store.seq("out") == 10


def test_on_new_does_not_run_without_a_write():
    cons = Dummy("cons", reads=["buf"])
    tick = Dummy("tick")
    ex = make(
        {
            "cons": {"on_new": "buf", "exec_s": 0.0005},
            "tick": {"period_s": 0.001, "phase_s": 0.001, "exec_s": 0.0001},
        },
        {"cpu1": ["cons"], "cpu2": ["tick"]},
        [cons, tick],
    )
    ex.run_until(0.02)
    assert cons.starts == []
    assert len(tick.starts) == 20


def test_slow_on_new_consumer_takes_only_the_latest_value():
    prod = Dummy("prod", counter("buf"), writes=["buf"])
    cons = Dummy("cons", reads=["buf"])
    ex = make(
        {
            "prod": {"period_s": 0.001, "phase_s": 0.001, "exec_s": 0.0005},
            "cons": {"on_new": "buf", "exec_s": 0.0025},
        },
        {"cpu1": ["prod"], "cpu2": ["cons"]},
        [prod, cons],
    )
    ex.run_until(0.0201)
    # Writes at 1.5, 2.5, ... ms; the consumer is busy 2.5 ms each time.
    assert starts(ex, "cons")[:3] == [1_500_000, 4_000_000, 6_500_000]
    assert [int(v) for _, _, _, v in cons.seen][:3] == [1, 3, 6]
    assert len(cons.starts) < len(prod.starts)


def test_writes_become_visible_only_at_start_plus_exec_s():
    def body(self: Dummy, io: Any) -> None:
        io.write("buf", v=42.0)
        # Not even the writer sees it before it finishes.
        self.own = io.read("buf").seq

    writer = Dummy("writer", body, writes=["buf"])
    reader = Dummy("reader", reads=["buf"])
    ex = make(
        {
            "writer": {"period_s": 0.01, "phase_s": 0.001, "exec_s": 0.003},
            "reader": {"period_s": 0.0005, "phase_s": 0.0005, "exec_s": 0.0001},
        },
        {"cpu1": ["writer"], "cpu2": ["reader"]},
        [writer, reader],
    )
    ex.run_until(0.006)
    assert writer.own == 0
    seen = {round(now * 1e9): (seq, stamp, v) for now, seq, stamp, v in reader.seen}
    assert set(seen) == {k * 500_000 for k in range(1, 13)}
    for t, (seq, stamp, v) in seen.items():
        if t < 4 * MS:
            assert (seq, v) == (0, 0.0), t
        else:
            assert (seq, stamp, v) == (1, 0.004, 42.0), t
    assert ex.trace.writes("buf").tolist() == [[4 * MS, 1, -1]]
    assert ex.trace.spans("writer").tolist() == [[1 * MS, 4 * MS]]


def test_a_process_may_write_only_its_own_buffers():
    bad = Dummy("bad", lambda s, io: io.write("out", v=1.0), writes=["buf"])
    ex = make(
        {"bad": {"period_s": 0.001, "phase_s": 0.001, "exec_s": 0.0001}}, {"c": ["bad"]}, [bad]
    )
    with pytest.raises(ProcessFailedError) as err:
        ex.run_until(0.01)
    assert "'bad'" in err.value.who
    assert isinstance(err.value.__cause__, BufferUsageError)
    assert ex.store.seq("out") == 0


def test_an_inactive_process_never_runs():
    idle_p = Dummy("idle_p")
    idle_n = Dummy("idle_n")
    idle_f = Dummy("idle_f")
    prod = Dummy("prod", counter("buf"), writes=["buf"])
    busy = Dummy("busy")
    ex = make(
        {
            "idle_p": {"period_s": 0.001, "phase_s": 0.001, "exec_s": 0.0001},
            "idle_n": {"on_new": "buf", "exec_s": 0.0001},
            "idle_f": {"free": True, "exec_s": 0.0001},
            "prod": {"period_s": 0.002, "phase_s": 0.001, "exec_s": 0.0001},
            "busy": {"free": True, "exec_s": 0.0005},
        },
        {"cpu1": ["idle_p", "idle_f", "busy"], "cpu2": ["prod", "idle_n"]},
        [idle_p, idle_n, idle_f, prod, busy],
        active=lambda n: not n.startswith("idle"),
        devices={"kick": Kick([0])},
    )
    ex.run_until(0.03)
    assert idle_p.starts == idle_n.starts == idle_f.starts == []
    assert not {n for _, n in starts(ex)} & {"idle_p", "idle_n", "idle_f"}
    st = ex.stats()
    assert st["idle_p"]["runs"] == st["idle_n"]["runs"] == st["idle_f"]["runs"] == 0
    assert ex.store.seq("buf") == 15
    # busy has cpu1 to itself, back to back from 0.
    assert starts(ex, "busy") == [k * 500_000 for k in range(61)]


def test_an_activated_periodic_process_keeps_its_phase():
    on = {"p": False}
    p = Dummy("p")
    ex = make(
        {"p": {"period_s": 0.005, "phase_s": 0.001, "exec_s": 0.001}},
        {"cpu": ["p"]},
        [p],
        active=lambda n: on.get(n, True),
        devices={"clock": Kick(range(0, 40 * MS, MS // 2))},  # a 0.5 ms physics tick
    )
    ex.run_until(0.0125)
    assert p.starts == []
    on["p"] = True
    ex.run_until(0.03)
    assert starts(ex, "p") == [16 * MS, 21 * MS, 26 * MS]
    assert ex.stats()["p"]["jitter_ns"] == [0, 0, 0]
    assert ex.stats()["p"]["skipped"] == 0


def test_kill_process_stops_it_and_drops_the_run_in_progress():
    w = Dummy("w", counter("buf"), writes=["buf"])
    other = Dummy("other")
    ex = make(
        {
            "w": {"period_s": 0.01, "phase_s": 0.001, "exec_s": 0.004},
            "other": {"period_s": 0.005, "phase_s": 0.001, "exec_s": 0.0005},
        },
        {"cpu1": ["w"], "cpu2": ["other"]},
        [w, other],
    )
    ex.run_until(0.012)  # w's second run started at 11 ms; it would finish at 15 ms
    assert ex.store.seq("buf") == 1
    assert starts(ex, "w") == [1 * MS, 11 * MS]
    ex.kill_process("w")
    ex.run_until(0.05)
    assert starts(ex, "w") == [1 * MS, 11 * MS]
    assert ex.trace.spans("w").tolist() == [[1 * MS, 5 * MS]]  # the second never finished
    assert ex.store.seq("buf") == 1  # its write was lost
    assert len(ex.trace.writes("buf")) == 1
    assert ex.store.read("buf")["v"] == 1.0
    # The rest of the system goes on.
    assert len(starts(ex, "other")) == 10
    with pytest.raises(BufferUsageError):
        ex.kill_process("nope")


def test_kill_process_frees_its_processor_for_the_others():
    a = Dummy("a")
    b = Dummy("b")
    ex = make(
        {"a": {"free": True, "exec_s": 0.002}, "b": {"free": True, "exec_s": 0.001}},
        {"cpu": ["a", "b"]},
        [a, b],
        devices={"kick": Kick([0])},
    )
    ex.run_until(0.001)  # a runs 0-2 ms
    assert starts(ex) == [(0, "a")]
    ex.kill_process("a")
    ex.run_until(0.005)
    assert starts(ex, "a") == [0]
    b_starts = starts(ex, "b")
    # b is not held up beyond the moment a would have finished, then runs back to back.
    assert b_starts[0] <= 2 * MS
    assert b_starts[-1] == 5 * MS
    assert np.all(np.diff(b_starts) == MS)


class Reply:
    """A device whose reply becomes available at a given time."""

    def __init__(self, at_ns: int) -> None:
        self.at_ns = at_ns
        self.value: str | None = None

    def next_event_ns(self, now_ns: int) -> int | None:
        return self.at_ns if self.value is None else None

    def advance(self, t_ns: int) -> None:
        if self.value is None and t_ns >= self.at_ns:
            self.value = "pong"


def waiter(
    device: Reply, timeout_s: float, got: list, buf: str = "buf"
) -> Callable[[Dummy, Any], Any]:
    def body(self: Dummy, io: Any):
        def gen():
            value = yield Await(lambda now: device.value, timeout_s)
            got.append((io.now, value))
            io.write(buf, v=1.0 if value == "pong" else -1.0)

        return gen()

    return body


def test_an_awaiting_process_is_resumed_when_its_poll_returns_a_value():
    dev = Reply(at_ns=3 * MS)
    got: list = []
    w = Dummy("w", waiter(dev, 0.01, got), writes=["buf"])
    ex = make(
        {"w": {"period_s": 0.02, "phase_s": 0.001, "exec_s": 0.0005}},
        {"cpu": ["w"]},
        [w],
        devices={"reply": dev},
    )
    ex.run_until(0.01)
    assert got == [(pytest.approx(0.003), "pong")]
    assert ex.trace.spans("w").tolist() == [[1 * MS, 3_500_000]]  # resume + exec_s
    assert ex.trace.writes("buf").tolist() == [[3_500_000, 1, -1]]
    assert ex.store.read("buf")["v"] == 1.0


def test_an_awaiting_process_wakes_at_the_wake_hint():
    ready_at = 2_500_000
    got: list = []

    def body(self: Dummy, io: Any):
        def gen():
            value = yield Await(lambda now: "pong" if now * 1e9 >= ready_at - 1 else None, 0.01)
            got.append((io.now, value))

        return gen()

    w = Dummy("w", body)
    ex = make(
        {"w": {"period_s": 0.02, "phase_s": 0.001, "exec_s": 0.0005}},
        {"cpu": ["w"]},
        [w],
        wake_hint=lambda: ready_at,
    )
    ex.run_until(0.01)
    assert got == [(pytest.approx(0.0025), "pong")]
    assert ex.trace.spans("w").tolist() == [[1 * MS, 3 * MS]]


def test_an_awaiting_process_gets_none_after_its_timeout():
    dev = Reply(at_ns=50 * MS)  # too late
    got: list = []
    w = Dummy("w", waiter(dev, 0.002, got), writes=["buf"])
    ex = make(
        {"w": {"period_s": 0.01, "phase_s": 0.001, "exec_s": 0.0005}},
        {"cpu": ["w"]},
        [w],
        devices={"reply": dev},
    )
    ex.run_until(0.015)
    assert got == [(pytest.approx(0.003), None), (pytest.approx(0.013), None)]
    assert ex.trace.spans("w").tolist() == [[1 * MS, 3_500_000], [11 * MS, 13_500_000]]
    assert ex.store.read("buf")["v"] == -1.0


def test_a_waiting_process_holds_its_processor():
    dev = Reply(at_ns=4 * MS)
    got: list = []
    w = Dummy("w", waiter(dev, 0.01, got), writes=["buf"])
    f = Dummy("f")
    ex = make(
        {
            "w": {"period_s": 0.02, "phase_s": 0.001, "exec_s": 0.0005},
            "f": {"period_s": 0.001, "phase_s": 0.002, "exec_s": 0.0001},
        },
        {"cpu": ["w", "f"]},
        [w, f],
        devices={"reply": dev},
    )
    ex.run_until(0.0061)
    # f's releases at 2, 3 and 4 ms wait until w finishes at 4.5 ms.
    assert starts(ex, "f")[0] == 4_500_000
    assert ex.stats()["f"]["skipped"] == 2


def test_an_exception_in_a_process_surfaces_as_process_failed_error():
    def boom(self: Dummy, io: Any) -> None:
        if len(self.starts) == 3:
            raise ZeroDivisionError("third time unlucky")

    ex = make(
        {"boom": {"period_s": 0.001, "phase_s": 0.001, "exec_s": 0.0001}},
        {"cpu": ["boom"]},
        [Dummy("boom", boom)],
    )
    with pytest.raises(ProcessFailedError) as err:
        ex.run_until(0.01)
    assert "'boom'" in err.value.who
    assert "0.0030" in err.value.who  # when it failed
    assert "third time unlucky" in err.value.remote_traceback
    assert "ZeroDivisionError" in err.value.remote_traceback
    assert isinstance(err.value.__cause__, ZeroDivisionError)


def test_an_exception_after_an_await_surfaces_as_process_failed_error():
    dev = Reply(at_ns=2 * MS)

    def body(self: Dummy, io: Any):
        def gen():
            yield Await(lambda now: dev.value, 0.01)
            raise RuntimeError("bad reply")

        return gen()

    ex = make(
        {"gen": {"period_s": 0.01, "phase_s": 0.001, "exec_s": 0.0001}},
        {"cpu": ["gen"]},
        [Dummy("gen", body)],
        devices={"reply": dev},
    )
    with pytest.raises(ProcessFailedError) as err:
        ex.run_until(0.01)
    assert "'gen'" in err.value.who
    assert "bad reply" in err.value.remote_traceback


def scenario() -> LockstepExecutor:
    dev = Reply(at_ns=7 * MS)
    got: list = []
    procs = [
        Dummy("prod", counter("buf"), writes=["buf"]),
        Dummy("cons", reads=["buf"], writes=["out"], body=lambda s, io: io.write("out", v=2.0)),
        Dummy("w", waiter(dev, 0.004, got, "aux"), writes=["aux"]),
        Dummy("f1"),
        Dummy("f2", reads=["out"]),
    ]
    ex = make(
        {
            "prod": {"period_s": 0.002, "phase_s": 0.0005, "exec_s": 0.0007},
            "cons": {"on_new": "buf", "exec_s": 0.0013},
            "w": {"period_s": 0.005, "phase_s": 0.001, "exec_s": 0.0002},
            "f1": {"free": True, "exec_s": 0.0009},
            "f2": {"free": True, "exec_s": 0.0021},
        },
        {"cpu1": ["prod", "w"], "cpu2": ["cons"], "cpu3": ["f1", "f2"]},
        procs,
        devices={"reply": dev, "clock": Kick(range(0, 60 * MS, MS // 2))},
    )
    ex.run_until(0.02)
    ex.kill_process("f1")
    ex.run_until(0.05)
    assert got[0] == (pytest.approx(0.0052), None)  # started at 1.2 ms, timed out
    assert got[1] == (pytest.approx(0.007), "pong")
    return ex


def test_the_same_scenario_gives_an_identical_trace():
    a, b = scenario(), scenario()
    assert len(a.trace.events) > 100
    assert {k for _, k, _, _, _ in a.trace.events} == {START, FINISH, WRITE}
    assert a.trace.events == b.trace.events
    assert a.stats() == b.stats()
    assert a.trace.exec_ms() == b.trace.exec_ms()


def test_a_process_on_new_data_that_cannot_keep_up_counts_overruns():
    """Data every 1 ms, a reader that takes 2.5 ms: it misses values and says so."""
    writer = Dummy("writer", counter("buf"), writes=("buf",))
    reader = Dummy("reader", reads=("buf",))
    ex = make(
        {
            "writer": {"period_s": 0.001, "exec_s": 0.0001},
            "reader": {"on_new": "buf", "exec_s": 0.0025},
        },
        {"a": ["writer"], "b": ["reader"]},
        [writer, reader],
    )
    ex.run_until(0.05)
    st = ex.stats()["reader"]
    assert st["overruns"] >= st["runs"] - 2  # nearly every run found more than one new value
    assert st["skipped"] > 0.5 * st["runs"]
    assert ex.stats()["writer"]["overruns"] == 0
