"""Common memory: record schemas, the local and shared stores, and the seqlock."""

from __future__ import annotations

import math
import multiprocessing as mp
import threading
import time

import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.rcs.clock import ClockDomain
from jtservo.rcs.exceptions import BufferUsageError, ClockDomainError, ConfigError, ReadTimeoutError
from jtservo.rcs.network import Endpoints, ZenohTransport
from jtservo.rcs.schema import HEADER, Field, RecordSchema
from jtservo.rcs.store import LocalStore, SharedStore
from zenoh_helpers import free_port, wait_connected

EXPORTED = frozenset({"sample", "other"})

N = 64

SAMPLE = RecordSchema(
    "sample",
    (
        Field("x", (N,), "f8", "a long array"),
        Field("n", (), "i8", "the write's number"),
        Field("m", (3, 3), "f8", "a matrix"),
        Field("flag", (), "u1", "a byte"),
    ),
)
OTHER = RecordSchema("other", (Field("v", (2,), "f8"),))


# -- schemas -------------------------------------------------------------------------


def test_layout_is_generated_from_the_fields():
    dt = SAMPLE.dtype
    assert dt.names == ("seq", "stamp", "t_sample", "clock", "x", "n", "m", "flag")
    assert [h for h, _ in HEADER] == ["seq", "stamp", "t_sample", "clock"]
    assert dt["seq"] == np.dtype("<u8")
    assert dt["stamp"] == np.dtype("<f8")
    assert dt["t_sample"] == np.dtype("<f8")
    assert dt["clock"] == np.dtype("<u8")
    assert dt["x"].shape == (N,) and dt["x"].base == np.dtype("<f8")
    assert dt["n"].shape == () and dt["n"] == np.dtype("<i8")
    assert dt["m"].shape == (3, 3) and dt["m"].base == np.dtype("<f8")
    assert dt["flag"] == np.dtype("u1")
    assert SAMPLE.field_names() == ("x", "n", "m", "flag")
    assert SAMPLE.nbytes == dt.itemsize
    # 4 header words, 64 + 1 + 9 words of fields, one byte padded to a word (aligned)
    assert SAMPLE.nbytes == 8 * (4 + N + 1 + 9 + 1)


@pytest.mark.parametrize(
    "fields",
    [
        (Field("a"), Field("a", (3,))),
        (Field("a"), Field("b"), Field("a")),
        (Field("seq"),),
        (Field("stamp", (2,)),),
        (Field("t_sample"),),
        (Field("clock"),),
    ],
    ids=["twice", "thrice-apart", "header-seq", "header-stamp", "header-t_sample", "header-clock"],
)
def test_repeated_field_names_are_rejected(fields):
    with pytest.raises(ConfigError) as err:
        RecordSchema("rec", fields)
    assert err.value.field == "record rec"
    assert isinstance(err.value, InvalidInputError)


@pytest.mark.parametrize("dtype", ["f4", "float64", "i4", "", "u8"])
def test_bad_dtype_is_rejected(dtype):
    with pytest.raises(ConfigError) as err:
        Field("a", (3,), dtype)
    assert err.value.field == "field a.dtype"


@pytest.mark.parametrize("shape", [(0,), (3, 0), (-1,)])
def test_bad_shape_is_rejected(shape):
    with pytest.raises(ConfigError) as err:
        Field("a", shape)
    assert err.value.field == "field a.shape"


def test_two_records_of_one_name_are_rejected():
    with pytest.raises(ConfigError):
        LocalStore([SAMPLE, RecordSchema("sample", (Field("y"),))])


# -- both stores ---------------------------------------------------------------------


class _OverZenoh:
    """Two nodes' stores over Zenoh seen as one: writes on node A, reads on node B
    (after the write has arrived), so every contract below crosses the network."""

    def __init__(self) -> None:
        port = free_port()
        self.a = ZenohTransport(
            Endpoints((f"tcp/127.0.0.1:{port}",)), "contract", (SAMPLE, OTHER), EXPORTED
        ).connect()
        self.b = ZenohTransport(
            Endpoints((), (f"tcp/127.0.0.1:{port}",)),
            "contract",
            (SAMPLE, OTHER),
            imports=EXPORTED,
        ).connect()
        wait_connected(self.a, self.b)

    @property
    def clock(self) -> ClockDomain:
        return self.b.clock

    @clock.setter
    def clock(self, value: ClockDomain) -> None:
        self.a.clock = self.b.clock = value  # one clock: records cross unchanged

    def write(self, name, values, stamp, t_sample=math.nan):
        return self.a.write(name, values, stamp, t_sample)

    def read(self, name):
        self._arrived(name)
        return self.b.read(name)

    def seq(self, name):
        self._arrived(name)
        return self.b.seq(name)

    def wait_new(self, name, after_seq, timeout_s):
        return self.b.wait_new(name, after_seq, timeout_s)

    def schema(self, name):
        return self.b.schema(name)

    def _arrived(self, name) -> None:
        want = self.a.seq(name)
        self.b.wait_new(name, want - 1, 5.0)

    def close(self) -> None:
        self.a.close()
        self.b.close()


@pytest.fixture(params=["local", "shared", "zenoh"])
def store(request):
    if request.param == "local":
        yield LocalStore([SAMPLE, OTHER])
        return
    if request.param == "zenoh":
        pair = _OverZenoh()
        try:
            yield pair
        finally:
            pair.close()
        return
    s = SharedStore.create([SAMPLE, OTHER])
    try:
        yield s
    finally:
        s.close()


def values(k: int) -> dict:
    return {
        "x": np.arange(N, dtype=float) + k,
        "n": k,
        "m": np.full((3, 3), 0.5 * k),
        "flag": k % 256,
    }


def test_unwritten_record_is_empty(store):
    rec = store.read("sample")
    assert rec.empty and rec.seq == 0 and store.seq("sample") == 0
    assert rec.stamp == 0.0
    assert np.array_equal(rec["x"], np.zeros(N)) and rec["n"] == 0
    assert rec.age(10.0, store.clock) == math.inf
    assert rec.sample_age(10.0, store.clock) == math.inf


def test_write_read_round_trip(store):
    seq = store.write("sample", values(3), stamp=1.25, t_sample=1.0)
    assert seq == 1
    rec = store.read("sample")
    assert not rec.empty
    assert rec.name == "sample"
    assert rec.seq == 1 and store.seq("sample") == 1
    assert rec.stamp == 1.25 and rec.t_sample == 1.0
    assert np.array_equal(rec["x"], np.arange(N) + 3.0)
    assert rec["n"] == 3
    assert np.array_equal(rec["m"], np.full((3, 3), 1.5))
    assert rec["flag"] == 3
    assert rec.age(2.0, store.clock) == pytest.approx(0.75)
    assert rec.sample_age(2.0, store.clock) == pytest.approx(1.0)
    # The other record is untouched.
    assert store.read("other").empty and store.seq("other") == 0


def test_seq_increments_and_latest_value_wins(store):
    for k in range(1, 6):
        assert store.write("sample", values(k), stamp=0.1 * k) == k
        assert store.seq("sample") == k
    rec = store.read("sample")
    assert rec.seq == 5 and rec["n"] == 5 and rec.stamp == pytest.approx(0.5)
    assert store.write("other", {"v": [1.0, 2.0]}, stamp=0.0) == 1
    assert store.seq("sample") == 5


def test_a_partial_write_zeroes_the_other_fields(store):
    store.write("sample", values(7), stamp=0.0)
    store.write("sample", {"n": 9}, stamp=1.0)
    rec = store.read("sample")
    assert rec["n"] == 9
    assert np.array_equal(rec["x"], np.zeros(N))


def test_t_sample_defaults_to_nan_and_sample_age_is_then_inf(store):
    store.write("sample", values(1), stamp=2.0)
    rec = store.read("sample")
    assert math.isnan(rec.t_sample)
    assert rec.age(2.5, store.clock) == pytest.approx(0.5)
    assert rec.sample_age(2.5, store.clock) == math.inf


def test_a_reader_cannot_change_common_memory(store):
    """A read is a private copy (shared memory) or read-only (a local store's reads of
    one write share it, and the stores over it): either way the value stays."""
    store.write("sample", values(2), stamp=0.0)
    rec = store.read("sample")
    try:
        rec["x"][:] = -1.0
    except ValueError as exc:
        assert "read-only" in str(exc)
    assert np.array_equal(store.read("sample")["x"], np.arange(N) + 2.0)
    # Nor does a later write change a record already read.
    store.write("sample", values(4), stamp=0.0)
    assert rec["n"] == 2


def test_unknown_buffer_raises(store):
    with pytest.raises(BufferUsageError, match="nope"):
        store.read("nope")
    with pytest.raises(BufferUsageError, match="nope"):
        store.write("nope", {"v": 1.0}, stamp=0.0)
    with pytest.raises(BufferUsageError, match="nope"):
        store.seq("nope")
    with pytest.raises(BufferUsageError):
        store.schema("nope")


def test_unknown_field_raises(store):
    with pytest.raises(BufferUsageError, match="bogus"):
        store.write("sample", {"bogus": 1.0}, stamp=0.0)
    # Header fields are written by the store only.
    with pytest.raises(BufferUsageError, match="seq"):
        store.write("sample", {"seq": 5}, stamp=0.0)
    assert store.seq("sample") == 0
    store.write("sample", values(1), stamp=0.0)
    with pytest.raises(BufferUsageError, match="bogus"):
        store.read("sample")["bogus"]


@pytest.mark.parametrize(
    "field, value",
    [("x", np.zeros(N - 1)), ("x", np.zeros((2, N))), ("m", np.zeros(9)), ("n", np.zeros(3))],
    ids=["short", "2d", "flat-matrix", "array-into-scalar"],
)
def test_wrong_shape_raises(store, field, value):
    with pytest.raises(BufferUsageError, match=field):
        store.write("sample", {field: value}, stamp=0.0)
    assert store.seq("sample") == 0  # nothing was written


def test_a_write_carries_the_writers_clock_and_an_age_on_another_clock_is_refused(store):
    store.clock = ClockDomain("host-a")
    store.write("sample", values(1), stamp=1.0, t_sample=0.5)
    rec = store.read("sample")
    assert rec.clock == ClockDomain("host-a").id != 0
    assert rec.age(1.5, ClockDomain("host-a")) == pytest.approx(0.5)
    with pytest.raises(ClockDomainError, match="sample"):
        rec.age(1.5, ClockDomain("host-b"))
    with pytest.raises(ClockDomainError):
        rec.sample_age(1.5, ClockDomain("host-b"))
    store.clock = ClockDomain("host-b")
    store.write("other", {"v": [1.0, 2.0]}, stamp=2.0)
    with pytest.raises(ClockDomainError):
        store.read("other").written_after(rec)
    assert store.read("other").written_after(store.read("other")) is False


def test_wait_new_returns_at_once_for_a_newer_value_and_times_out_otherwise(store):
    assert store.wait_new("sample", 0, 0.0) == 0
    store.write("sample", values(1), stamp=0.0)
    t0 = time.monotonic()
    assert store.wait_new("sample", 0, 5.0) == 1  # already newer: no wait
    assert time.monotonic() - t0 < 0.5
    t0 = time.monotonic()
    assert store.wait_new("sample", 1, 0.05) == 1  # nothing newer: the timeout
    assert 0.04 <= time.monotonic() - t0 < 1.0
    with pytest.raises(BufferUsageError):
        store.wait_new("nope", 0, 0.0)


def test_wait_new_wakes_when_another_thread_writes(store):
    def later() -> None:
        time.sleep(0.05)
        store.write("other", {"v": [1.0, 2.0]}, stamp=0.0)

    t = threading.Thread(target=later)
    t0 = time.monotonic()
    t.start()
    try:
        assert store.wait_new("other", 0, 5.0) == 1
        assert time.monotonic() - t0 < 2.0  # woken by the write, not the 5 s timeout
    finally:
        t.join()


# -- the shared store across OS processes ---------------------------------------------

READS = 100_000


def _writer(layout, stop, started, count):
    store = SharedStore.attach(layout)
    try:
        x = np.empty(N)
        k = 0
        started.value = 1
        while not stop.value:
            k += 1
            x.fill(float(k))
            store.write("sample", {"x": x, "n": k}, stamp=float(k))
        count.value = k
    finally:
        store.close()


def _reader(layout, started, result):
    store = SharedStore.attach(layout)
    store.read_timeout = 10.0  # a preempted writer is not a dead one
    try:
        while not started.value:
            pass
        torn = 0
        seen = set()
        last = 0
        backwards = 0
        for _ in range(READS):
            rec = store.read("sample")
            x = rec["x"]
            k = int(rec["n"])
            if (
                not np.all(x == x[0])
                or x[0] != k
                or rec.seq != k
                or (k > 0 and rec.stamp != float(k))
            ):
                torn += 1
            if rec.seq < last:
                backwards += 1
            last = rec.seq
            seen.add(k)
        result[0] = torn
        result[1] = len(seen)
        result[2] = backwards
        result[3] = 1  # done
    finally:
        store.close()


def _join_all(procs, timeout=60.0):
    try:
        for p in procs:
            p.join(timeout=timeout)
        hung = [p.name for p in procs if p.is_alive()]
        assert not hung, f"child processes did not finish: {hung}"
        codes = {p.name: p.exitcode for p in procs}
        assert all(c == 0 for c in codes.values()), f"child exit codes {codes}"
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_shared_reads_are_never_torn(method):
    ctx = mp.get_context(method)
    store = SharedStore.create([SAMPLE, OTHER])
    try:
        stop = ctx.RawValue("b", 0)
        started = ctx.RawValue("b", 0)
        count = ctx.RawValue("q", 0)
        result = ctx.RawArray("q", 4)
        writer = ctx.Process(
            target=_writer, args=(store.layout, stop, started, count), name="writer"
        )
        reader = ctx.Process(target=_reader, args=(store.layout, started, result), name="reader")
        writer.start()
        reader.start()
        try:
            reader.join(timeout=60)
        finally:
            stop.value = 1
        _join_all([reader, writer])
        torn, distinct, backwards, done = list(result)
        assert done == 1
        assert torn == 0
        assert backwards == 0
        assert distinct > 100, f"the reader saw only {distinct} values: no concurrency"
        assert count.value > 100
        # The parent sees the final value, consistent.
        rec = store.read("sample")
        assert rec.seq == count.value == rec["n"] == store.seq("sample")
        assert np.all(rec["x"] == float(count.value))
    finally:
        store.close()


def _attach_and_write(layout):
    store = SharedStore.attach(layout)
    try:
        store.write("other", {"v": [4.0, 5.0]}, stamp=3.0, t_sample=2.0)
    finally:
        store.close()


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_a_child_write_is_seen_by_the_parent(method):
    ctx = mp.get_context(method)
    store = SharedStore.create([SAMPLE, OTHER])
    try:
        p = ctx.Process(target=_attach_and_write, args=(store.layout,), name="child")
        p.start()
        _join_all([p])
        rec = store.read("other")
        assert rec.seq == 1 and rec.stamp == 3.0 and rec.t_sample == 2.0
        assert np.array_equal(rec["v"], [4.0, 5.0])
        assert store.read("sample").empty
    finally:
        store.close()


def test_a_writer_dead_mid_write_times_reads_out_and_a_new_write_recovers():
    store = SharedStore.create([SAMPLE, OTHER])
    try:
        store.read_timeout = 0.01
        assert store.write("sample", values(1), stamp=1.0) == 1
        store._ctr["sample"][0] += 1  # the counter left odd: a write never finished
        with pytest.raises(ReadTimeoutError, match="sample"):
            store.read("sample")
        # Other records are unaffected.
        assert store.read("other").empty
        seq = store.write("sample", values(2), stamp=2.0)
        assert seq > 1
        rec = store.read("sample")
        assert rec.seq == seq == store.seq("sample")
        assert rec["n"] == 2 and rec.stamp == 2.0
        assert np.array_equal(rec["x"], np.arange(N) + 2.0)
        assert int(store._ctr["sample"][0]) % 2 == 0
        # And the store keeps counting from there.
        assert store.write("sample", values(3), stamp=3.0) == seq + 1
    finally:
        store.close()


def _write_later(transport, delay_s):
    store = transport.connect()
    try:
        time.sleep(delay_s)
        store.write("other", {"v": [time.monotonic(), 0.0]}, stamp=0.0)
    finally:
        store.close()


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_wait_new_wakes_when_another_process_writes(method):
    """A child opens the segment from the transport spec; the parent, asleep in
    wait_new, wakes when the child writes (on Linux in the kernel, by a futex)."""
    ctx = mp.get_context(method)
    store = SharedStore.create([SAMPLE, OTHER])
    try:
        p = ctx.Process(target=_write_later, args=(store.transport(), 0.3), name="child")
        p.start()
        seq = store.wait_new("other", 0, 30.0)
        woke = time.monotonic()
        _join_all([p])
        assert seq == 1
        assert woke - store.read("other")["v"][0] < 0.05  # woken by the write
    finally:
        store.close()


def test_attach_sees_the_same_segment():
    store = SharedStore.create([SAMPLE, OTHER])
    try:
        other = SharedStore.attach(store.layout)
        try:
            store.write("sample", values(5), stamp=0.5)
            assert other.read("sample")["n"] == 5
            other.write("other", {"v": [1.0, 1.0]}, stamp=0.0)
            assert store.seq("other") == 1
        finally:
            other.close()
        # The non-owner's close leaves the segment in place.
        assert store.read("sample")["n"] == 5
    finally:
        store.close()
