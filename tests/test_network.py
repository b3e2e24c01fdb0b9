"""Common memory over Zenoh: records across clocks, large records, the latest value,
liveliness. (The store contract itself runs over Zenoh in test_rcs_store.py.)"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from jtservo.rcs.clock import NS, Clock
from jtservo.rcs.exceptions import BufferUsageError, ClockDomainError
from jtservo.rcs.network import (
    SHM_MIN_BYTES,
    Endpoints,
    Liveliness,
    ZenohStore,
    ZenohTransport,
    alive_key,
    buffer_key,
    declare_alive,
)
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import LocalStore
from zenoh_helpers import free_port, wait_connected

STAMPED = RecordSchema(
    "stamped",
    (
        Field("x", (3,), "f8", "a value"),
        Field("source_stamp", (), "f8", "when its source was written, s", True),
    ),
)
BIG = RecordSchema("big", (Field("image", (480, 640), "u1", "an image"),))
SCHEMAS = (STAMPED, BIG)


def _pair(offset_b_s: float = 0.0, timers: bool = True):
    """Node A (writes) and node B (reads), on two clocks ``offset_b_s`` apart."""
    port = free_port()
    epoch = time.monotonic_ns()
    a = ZenohTransport(
        Endpoints((f"tcp/127.0.0.1:{port}",)), "t", SCHEMAS, frozenset({"stamped", "big"})
    ).connect()
    b = ZenohTransport(
        Endpoints((), (f"tcp/127.0.0.1:{port}",)),
        "t",
        SCHEMAS,
        imports=frozenset({"stamped", "big"}),
    ).connect()
    ca, cb = Clock(epoch), Clock(epoch, round(offset_b_s * NS))
    a.clock, b.clock = ca.domain, cb.domain
    if timers:
        a.timer, b.timer = ca, cb
    wait_connected(a, b)
    return a, b, ca, cb


def _arrive(b: ZenohStore, name: str, seq: int) -> None:
    assert b.wait_new(name, seq - 1, 5.0) >= seq, "the record did not arrive"


@pytest.mark.parametrize("offset_s", [0.003, 1.0, -1.0, 250.0])
def test_a_record_from_another_clock_is_moved_onto_the_readers(offset_s):
    a, b, ca, cb = _pair(offset_s)
    try:
        t = ca.now()
        a.write("stamped", {"x": [1, 2, 3], "source_stamp": t - 0.02}, t, t - 0.01)
        _arrive(b, "stamped", 1)
        rec = b.read("stamped")
        now_b = cb.now()
        assert rec.clock == b.clock.id != a.clock.id
        # Ages on B's clock are the ages on A's, plus the transit: never the offset.
        assert 0.0 <= rec.age(now_b, b.clock) < 0.1
        assert 0.01 <= rec.sample_age(now_b, b.clock) < 0.11
        assert 0.02 <= now_b - rec["source_stamp"] < 0.12
        assert rec["x"].tolist() == [1.0, 2.0, 3.0]
        assert abs(rec.stamp - t) > 0.5 * abs(offset_s)  # it is not A's reading
        # No sample behind it: NaN stays NaN.
        a.write("stamped", {"x": [0, 0, 0]}, ca.now())
        _arrive(b, "stamped", 2)
        assert math.isnan(b.read("stamped").t_sample)
    finally:
        a.close()
        b.close()


def test_without_the_readers_clock_a_record_keeps_the_writers_and_no_age_is_taken():
    a, b, _ca, cb = _pair(1.0, timers=False)
    try:
        a.write("stamped", {"x": [1, 2, 3]}, 0.5, 0.4)
        _arrive(b, "stamped", 1)
        rec = b.read("stamped")
        assert rec.stamp == 0.5 and rec.clock == a.clock.id
        with pytest.raises(ClockDomainError):
            rec.age(cb.now(), b.clock)
    finally:
        a.close()
        b.close()


def test_an_imported_record_is_not_written_here_and_one_record_has_one_direction():
    a, b, _, _ = _pair()
    try:
        with pytest.raises(BufferUsageError, match="another node"):
            b.write("stamped", {"x": [1, 2, 3]}, 0.0)
        with pytest.raises(BufferUsageError, match="both"):
            ZenohStore(LocalStore(SCHEMAS), b._session, "t", {"big"}, {"big"})
    finally:
        a.close()
        b.close()


def test_a_large_record_crosses_whole():
    assert BIG.nbytes >= SHM_MIN_BYTES  # sent from Zenoh's shared memory
    a, b, ca, _ = _pair()
    try:
        rng = np.random.default_rng(3)
        for k in range(1, 6):
            img = rng.integers(0, 256, (480, 640), dtype=np.uint8)
            a.write("big", {"image": img}, ca.now())
            _arrive(b, "big", k)
            assert np.array_equal(b.read("big")["image"], img)
        assert b.links["big"].received == 5 and b.links["big"].malformed == 0
    finally:
        a.close()
        b.close()


def test_a_reader_gets_the_newest_value_without_a_queue():
    a, b, ca, _ = _pair()
    try:
        for k in range(2000):
            a.write("stamped", {"x": [k, k, k]}, ca.now())
        deadline = time.monotonic() + 10.0
        while b.read("stamped")["x"][0] != 1999.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert b.read("stamped")["x"][0] == 1999.0
        summary = b.link_latency()["stamped"]
        assert summary["received"] <= 2000 and summary["p50_ms"] is not None
    finally:
        a.close()
        b.close()


def test_a_malformed_sample_is_dropped_and_counted():
    a, b, _, _ = _pair()
    try:
        a._session.put(buffer_key("t", "stamped"), b"not a record")
        deadline = time.monotonic() + 5.0
        while b.links["stamped"].malformed == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert b.links["stamped"].malformed == 1
        assert b.read("stamped").empty
    finally:
        a.close()
        b.close()


def test_liveliness_follows_the_tokens_and_the_session():
    port = free_port()
    watcher = Endpoints((f"tcp/127.0.0.1:{port}",)).open()
    node = Endpoints((), (f"tcp/127.0.0.1:{port}",)).open()
    seen: list[frozenset[str]] = []
    live = Liveliness(watcher, "t", seen.append)
    try:
        tokens = declare_alive(node, "t", "world", ["gravity", "jacobian"])

        def wait_for(expected: frozenset[str]) -> None:
            deadline = time.monotonic() + 5.0
            while live.processes() != expected and time.monotonic() < deadline:
                time.sleep(0.01)
            assert live.processes() == expected

        wait_for(frozenset({"gravity", "jacobian"}))
        assert live.alive["gravity"] == "world"
        tokens["gravity"].undeclare()
        wait_for(frozenset({"jacobian"}))
        node.close()  # the whole node goes: its tokens with it
        wait_for(frozenset())
        assert seen[-1] == frozenset()
        assert alive_key("t", "world", "gravity") == "jtservo/t/alive/world/gravity"
    finally:
        live.close()
        watcher.close()
