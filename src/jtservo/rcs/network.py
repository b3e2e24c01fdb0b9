"""Common memory over Zenoh: latest-value records between nodes, liveliness, key names.

A node's boards share one host's memory (:class:`~jtservo.rcs.store.SharedStore`); the
records that a board on another node reads cross the network, and only those. A
:class:`ZenohStore` is a node's side of that: it wraps the node's local store, publishes
each record the node *exports* whenever it is written there (by any of the node's OS
processes: a thread per record sleeps in ``wait_new``), and puts each record it
*imports* into the local store as it arrives, so the node's processes read it like any
other. Every process keeps seeing one :class:`~jtservo.rcs.store.Store`.

Keys: ``jtservo/<system>/rcs/<buffer>`` for a record (system ``k1607`` by default),
``jtservo/<system>/alive/<node>/<process>`` for a process's liveliness token. The
payload is the record's bytes, header included (the layout of its schema); the
attachment says when and on which clock it was sent (:data:`ATTACHMENT`). A subscriber's
callback overwrites the latest value: no queue builds up (a sample is renumbered in the
reader's count, :meth:`~jtservo.rcs.store.Store.put_record`; Zenoh's reliable links keep
each writer's samples in order). Records of :data:`SHM_MIN_BYTES` and more (camera image pairs) are
sent from Zenoh's shared memory, which Zenoh hands over without a copy where both ends
are on one host.

Clocks. Hosts do not share a clock, so no time read on one host is ever compared with
another's clock. A record that arrives from another clock domain is moved onto the
reader's: each of its times (the header's ``stamp`` and ``t_sample``, and the fields
marked :attr:`~jtservo.rcs.schema.Field.writer_time`) becomes ``arrival − (sent − t)``,
where ``sent − t`` is an age measured on the sender's clock and ``arrival`` the
reader's clock when it came. Every age is then local; what it leaves out is the one-way
transit (measured per link: :meth:`ZenohStore.link_latency`, about 0.1 ms here). A
stopped sender is still caught: nothing arrives, and the ages grow.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
import threading
import time
import tomllib
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from jtservo.rcs.clock import NS, Clock, ClockDomain, boot_id
from jtservo.rcs.exceptions import BufferUsageError, ConfigError, RcsError
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.store import LocalStore, Record, Store

KEY_ROOT = "jtservo"
DEFAULT_SYSTEM = "k1607"
#: The attachment of a record sample: the sender's clock at the send, ns since its
#: epoch; the sender's CLOCK_MONOTONIC then, ns; a hash of the sender's boot (equal
#: hashes: one host, so the monotonic times give the one-way latency).
ATTACHMENT = struct.Struct("<qqQ")
#: Records at least this large are sent from Zenoh's shared memory.
SHM_MIN_BYTES = 64 * 1024
#: How long a link's liveliness survives a silent peer (a stopped process), ms.
LEASE_MS = 1000
#: How long a client (a remote operator) tries to reach the running system, ms.
CLIENT_TIMEOUT_MS = 5000
_LATENCY_KEEP = 20_000  # one-way latencies kept per record, for p50/p99/max


def buffer_key(system: str, buffer: str) -> str:
    """The key expression of a record."""
    return f"{KEY_ROOT}/{system}/rcs/{buffer}"


def alive_key(system: str, node: str = "*", process: str = "*") -> str:
    """The key of a process's liveliness token (``*`` wildcards)."""
    return f"{KEY_ROOT}/{system}/alive/{node}/{process}"


def control_key(system: str, node: str) -> str:
    """Where a node answers the operator's queries."""
    return f"{KEY_ROOT}/{system}/node/{node}/control"


def node_token_key(system: str, node: str) -> str:
    """A node's own liveliness token."""
    return f"{KEY_ROOT}/{system}/node/{node}"


def event_key(system: str, node: str) -> str:
    """Where a node publishes a board's failure."""
    return f"{KEY_ROOT}/{system}/node/{node}/event"


def operator_key(system: str) -> str:
    """The operator's liveliness token."""
    return f"{KEY_ROOT}/{system}/operator"


def remote_key(system: str, record: str = "*") -> str:
    """Where a remote operator puts a command record for the running operator to relay
    (``*``: any of them)."""
    return f"{KEY_ROOT}/{system}/operator/remote/{record}"


def session_id(system: str, name: str) -> str:
    """The Zenoh id of a deployment's session (a node's, the operator's): fixed by its
    name, so that every other session's access-control list can name it."""
    return hashlib.blake2b(f"{system}/{name}".encode(), digest_size=16).hexdigest()


def _boot_hash() -> int:
    return ClockDomain(boot_id()).id


@dataclass(frozen=True)
class Credentials:
    """A session's Zenoh user/password authentication: who it is, and whom it accepts.

    A credentials file is TOML: ``user``, ``password`` and ``dictionary_file`` (the
    ``user:password`` lines of every peer it accepts, relative to the file's folder).
    Both files are written mode 0600.

    Attributes:
        user: the session's user name (a node's name, or ``operator``).
        password: its password.
        dictionary_file: the accepted peers' file, or None (the session only connects).
    """

    user: str
    password: str
    dictionary_file: str | None = None

    @classmethod
    def load(cls, path: str | Path) -> Credentials:
        """Reads a credentials file.

        Raises:
            ConfigError: missing, unreadable, not TOML, or without a user and password.
        """
        p = Path(path)
        try:
            table = tomllib.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(
                "credentials", f"cannot read {p}: {exc}", "a credentials file"
            ) from None
        user, password = table.get("user"), table.get("password")
        if not (isinstance(user, str) and user and isinstance(password, str) and password):
            raise ConfigError(f"{p}: user, password", "missing", "a user name and a password")
        dictionary = table.get("dictionary_file")
        if dictionary is not None:
            dictionary = str((p.parent / str(dictionary)).resolve())
        return cls(user, password, dictionary)

    def save(self, path: str | Path) -> None:
        """Writes the file, mode 0600 (the dictionary file is named relative to it)."""
        p = Path(path)
        lines = [f"user = {json.dumps(self.user)}", f"password = {json.dumps(self.password)}"]
        if self.dictionary_file is not None:
            d = Path(self.dictionary_file)
            rel = d.name if d.parent.resolve() == p.parent.resolve() else str(d)
            lines.append(f"dictionary_file = {json.dumps(rel)}")
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")

    def config(self) -> dict[str, Any]:
        """Zenoh's ``transport/auth/usrpwd`` table."""
        out: dict[str, Any] = {"user": self.user, "password": self.password}
        if self.dictionary_file is not None:
            out["dictionary_file"] = self.dictionary_file
        return out


@dataclass(frozen=True)
class Endpoints:
    """Where a Zenoh session listens and what it connects to (``tcp/HOST:PORT``, ...).

    Scouting (multicast and gossip) is always off: Zenoh's documentation warns that
    it can reach past a node's access control, and every peer here is named.
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    #: "peer" (a node), "router" (an operator that relays a remote operator's commands)
    #: or "client" (a remote operator).
    mode: str = "peer"

    def config(
        self,
        shared_memory: bool = True,
        lease_ms: int = LEASE_MS,
        credentials: Credentials | None = None,
        access_control: Mapping[str, Any] | None = None,
        zid: str | None = None,
    ) -> zenoh.Config:
        """The session's Zenoh configuration (with its authentication, its access
        control list and its Zenoh id, if given)."""
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode == "client":  # a remote operator: the system is up, or it is an error
            c.insert_json5("connect/timeout_ms", str(CLIENT_TIMEOUT_MS))
            c.insert_json5("connect/exit_on_failure", "true")
        else:  # keep retrying a peer that is not up yet (nodes start in any order)
            c.insert_json5("connect/timeout_ms", "-1")
            c.insert_json5("connect/exit_on_failure", "false")
        c.insert_json5("transport/shared_memory/enabled", json.dumps(shared_memory))
        c.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
        if credentials is not None:
            c.insert_json5("transport/auth/usrpwd", json.dumps(credentials.config()))
        if access_control is not None:
            c.insert_json5("access_control", json.dumps(access_control))
        if zid is not None:
            c.insert_json5("id", json.dumps(zid))
        return c

    def open(
        self,
        shared_memory: bool = True,
        credentials: Credentials | None = None,
        access_control: Mapping[str, Any] | None = None,
        zid: str | None = None,
    ) -> zenoh.Session:
        """A new session on these endpoints.

        Raises:
            RcsError: Zenoh refused (an endpoint in use or malformed, a bad ACL).
        """
        try:
            return zenoh.open(
                self.config(
                    shared_memory, credentials=credentials, access_control=access_control, zid=zid
                )
            )
        except zenoh.ZError as exc:
            raise RcsError(f"cannot open a Zenoh session on {self}: {exc}") from None


@dataclass
class LinkStats:
    """What arrived on one record's link.

    Attributes:
        received: samples stored; malformed: samples of the wrong size or without the
        attachment (dropped); latency_ns: one-way latencies (same host only), the
        newest :data:`_LATENCY_KEEP`.
    """

    received: int = 0
    malformed: int = 0
    latency_ns: deque[int] = field(default_factory=lambda: deque(maxlen=_LATENCY_KEEP))

    def summary(self) -> dict[str, Any]:
        """Counts and one-way latency p50/p99/max, ms (None where not measured)."""
        lat = np.asarray(self.latency_ns, dtype=float) / 1e6
        pct = (
            {
                "p50_ms": float(np.percentile(lat, 50)),
                "p99_ms": float(np.percentile(lat, 99)),
                "max_ms": float(lat.max()),
            }
            if len(lat)
            else {"p50_ms": None, "p99_ms": None, "max_ms": None}
        )
        return {"received": self.received, "malformed": self.malformed, **pct}


class ZenohStore(Store):
    """A node's common memory: its local store, plus records to and from other nodes.

    Args:
        local: the node's store (its shared segment, or a process-local one).
        session: the node's Zenoh session (not closed by :meth:`close` unless
            ``owns_session``).
        system: the system name in the keys.
        exports: records written on this node that other nodes read.
        imports: records written on other nodes that this node reads.
        timer: this node's clock, to time arrivals from other clocks (set it at the
            start; until then such records keep their sender's clock).

    Attributes:
        links: per imported record, what arrived.
        sent: per exported record, samples sent.
    """

    def __init__(
        self,
        local: Store,
        session: zenoh.Session,
        system: str,
        exports: Iterable[str] = (),
        imports: Iterable[str] = (),
        timer: Clock | None = None,
        owns_session: bool = False,
    ) -> None:
        self._local = local
        super().__init__(local.schemas.values(), local.clock)
        self.system = system
        self.exports = frozenset(exports)
        self.imports = frozenset(imports)
        both = self.exports & self.imports
        if both:
            raise BufferUsageError(f"{sorted(both)} both exported and imported (one writer each)")
        for n in self.exports | self.imports:
            self.schema(n)
        self.timer = timer
        self._session = session
        self._owns = owns_session
        self._boot = _boot_hash()
        self._closing = threading.Event()
        self.links = {n: LinkStats() for n in self.imports}
        self.sent = dict.fromkeys(self.exports, 0)
        self._shm: Any = None
        if any(self.schemas[n].nbytes >= SHM_MIN_BYTES for n in self.exports):
            try:
                self._shm = zenoh.shm.ShmProvider.default_backend(32 << 20)
            except Exception:
                self._shm = None
        self._subs = [
            session.declare_subscriber(buffer_key(system, n), self._receiver(n))
            for n in sorted(self.imports)
        ]
        self._pubs = {
            n: session.declare_publisher(
                buffer_key(system, n),
                congestion_control=zenoh.CongestionControl.DROP,  # latest value: never block
                express=True,  # no batching: each record goes at once
            )
            for n in sorted(self.exports)
        }
        self._threads = [
            threading.Thread(target=self._export, args=(n,), name=f"zenoh-{n}", daemon=True)
            for n in sorted(self.exports)
        ]
        for t in self._threads:
            t.start()

    # The clock domain is the local store's: one for the node.
    @property
    def clock(self) -> ClockDomain:
        return self._local.clock

    @clock.setter
    def clock(self, value: ClockDomain) -> None:
        self._local.clock = value

    @property
    def local(self) -> Store:
        """The node's own store."""
        return self._local

    def read(self, name: str) -> Record:
        return self._local.read(name)

    def seq(self, name: str) -> int:
        return self._local.seq(name)

    def wait_new(self, name: str, after_seq: int, timeout_s: float) -> int:
        return self._local.wait_new(name, after_seq, timeout_s)

    def write(
        self, name: str, values: Mapping[str, Any], stamp: float, t_sample: float = math.nan
    ) -> int:
        if name in self.imports:
            raise BufferUsageError(f"'{name}' is written on another node")
        seq = self._local.write(name, values, stamp, t_sample)
        for tap in self.taps:
            tap(name, self._local.read(name).raw())
        return seq

    def put_record(self, name: str, rec: np.ndarray) -> int:
        return self._local.put_record(name, rec)

    # -- the network side ---------------------------------------------------------------

    def _export(self, name: str) -> None:
        """Publishes ``name`` each time it is written on this node."""
        pub = self._pubs[name]
        big = self._shm is not None and self.schemas[name].nbytes >= SHM_MIN_BYTES
        seen = self._local.seq(name)
        try:
            while not self._closing.is_set():
                seq = self._local.wait_new(name, seen, 0.1)
                if seq <= seen:
                    continue
                seen = seq
                data = self._local.read(name).raw().tobytes()
                timer = self.timer
                att = ATTACHMENT.pack(
                    timer.ns() if timer is not None else 0, time.monotonic_ns(), self._boot
                )
                payload: Any = data
                if big:
                    buf = self._shm.alloc(
                        len(data),
                        zenoh.shm.GarbageCollect(
                            zenoh.shm.JustAlloc(), zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())
                        ),
                    )
                    buf[:] = data
                    payload = zenoh.ZBytes(buf)
                pub.put(payload, attachment=att)
                self.sent[name] += 1
        except zenoh.ZError:
            if not self._closing.is_set():
                raise

    def unmatched(self) -> list[str]:
        """The exports that no other session subscribes to (yet)."""
        # A MatchingStatus at run time (its stub says bool): take either.
        return [
            n
            for n, p in self._pubs.items()
            if not bool(getattr(p.matching_status, "matching", p.matching_status))
        ]

    def wait_matched(self, timeout_s: float) -> None:
        """Waits until every export has a subscriber elsewhere, so that no write is sent
        before a reader is there (an operator's one-off command would be lost).

        Raises:
            RcsError: some still had none after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while left := self.unmatched():
            if time.monotonic() > deadline:
                raise RcsError(f"no subscriber for {left} within {timeout_s} s")
            time.sleep(0.01)

    def _receiver(self, name: str) -> Callable[[zenoh.Sample], None]:
        schema = self.schemas[name]
        times = ("stamp", "t_sample", *schema.writer_times())
        stats = self.links[name]

        def receive(sample: zenoh.Sample) -> None:
            arrival_mono = time.monotonic_ns()
            payload = sample.payload.to_bytes()
            att = sample.attachment
            if len(payload) != schema.nbytes or att is None:
                stats.malformed += 1
                return
            try:
                sent_ns, sent_mono, boot = ATTACHMENT.unpack(att.to_bytes())
            except struct.error:
                stats.malformed += 1
                return
            rec = np.frombuffer(payload, dtype=schema.dtype).copy()
            timer, here = self.timer, self._local.clock
            if timer is not None and int(rec["clock"][0]) != here.id:
                # Onto this node's clock: arrival − (sent − t), the age taken on the
                # sender's clock (see the module).
                arrival = timer.now()
                sent = sent_ns / NS
                for f in times:
                    rec[f] = arrival - (sent - rec[f])  # NaN (no sample) stays NaN
                rec["clock"] = here.id
            self._local.put_record(name, rec)
            stats.received += 1
            if boot == self._boot:
                stats.latency_ns.append(arrival_mono - sent_mono)

        return receive

    def link_latency(self) -> dict[str, dict[str, Any]]:
        """Per imported record: counts and one-way latency p50/p99/max, ms."""
        return {n: s.summary() for n, s in sorted(self.links.items())}

    def close(self) -> None:
        """Stops publishing and receiving (and closes the session if it owns it); the
        local store stays open for its owner."""
        self._closing.set()
        for t in self._threads:
            t.join(timeout=2.0)
        undeclare_all([*self._subs, *self._pubs.values()])
        self._subs, self._pubs = [], {}
        if self._owns:
            self._session.close()


def undeclare_all(declared: Iterable[Any]) -> None:
    """Undeclares Zenoh publishers, subscribers, tokens, queryables (one whose session
    has closed already is let be)."""
    for d in declared:
        try:
            d.undeclare()
        except zenoh.ZError:
            pass


@dataclass(frozen=True)
class ZenohTransport:
    """A picklable spec of a node's common memory over Zenoh in one OS process: a
    process-local store, with these exports and imports on its own session (an operator,
    or a test's second node).

    Attributes:
        endpoints: where its session listens and connects.
        system: the system name in the keys.
        schemas: every record.
        exports, imports: the records it sends and receives.
    """

    endpoints: Endpoints
    system: str
    schemas: tuple[RecordSchema, ...]
    exports: frozenset[str] = frozenset()
    imports: frozenset[str] = frozenset()

    def connect(self, clock: ClockDomain | None = None) -> ZenohStore:
        """Opens the session and the store (its writes on ``clock`` if given)."""
        local = LocalStore(self.schemas) if clock is None else LocalStore(self.schemas, clock)
        session = self.endpoints.open()
        return ZenohStore(local, session, self.system, self.exports, self.imports, None, True)


class Liveliness:
    """The processes alive in a system, from their liveliness tokens.

    Args:
        session: a Zenoh session.
        system: the system name in the keys.
        on_change: called (from a Zenoh thread) with the set of alive processes after
            each change.

    Attributes:
        alive: process name → the node that runs it.
    """

    def __init__(
        self,
        session: zenoh.Session,
        system: str,
        on_change: Callable[[frozenset[str]], None] | None = None,
    ) -> None:
        self.alive: dict[str, str] = {}
        self._lock = threading.Lock()
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(
            alive_key(system, "*", "*"), self._update, history=True
        )

    def _update(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        node, process = parts[-2], parts[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive[process] = node
            elif self.alive.get(process) == node:
                del self.alive[process]
            now = frozenset(self.alive)
        if self._on_change is not None:
            self._on_change(now)

    def processes(self) -> frozenset[str]:
        """The processes alive now."""
        with self._lock:
            return frozenset(self.alive)

    def close(self) -> None:
        """Stops watching."""
        self._sub.undeclare()


def declare_alive(
    session: zenoh.Session, system: str, node: str, processes: Iterable[str]
) -> dict[str, zenoh.LivelinessToken]:
    """A liveliness token per process (undeclare one when its process dies; all go when
    the session does)."""
    return {p: session.liveliness().declare_token(alive_key(system, node, p)) for p in processes}


__all__ = [
    "ATTACHMENT",
    "DEFAULT_SYSTEM",
    "KEY_ROOT",
    "LEASE_MS",
    "SHM_MIN_BYTES",
    "Credentials",
    "Endpoints",
    "LinkStats",
    "Liveliness",
    "ZenohStore",
    "ZenohTransport",
    "alive_key",
    "buffer_key",
    "control_key",
    "declare_alive",
    "event_key",
    "node_token_key",
    "operator_key",
    "remote_key",
    "session_id",
    "undeclare_all",
]
