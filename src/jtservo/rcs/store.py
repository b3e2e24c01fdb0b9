"""Common memory: latest-value record buffers behind one interface, the transport seam.

Process code sees only :class:`Store`: ``read`` returns a :class:`Record` (a private copy
with its header), ``write`` replaces the latest value and stamps it with the store's
clock domain, ``wait_new`` blocks until a buffer has a newer value. Two stores
implement it here:

- :class:`LocalStore`, in one OS process (the lockstep executor's, or threads');
- :class:`SharedStore`, one ``multiprocessing.shared_memory`` segment shared by OS
  processes, each record guarded by a seqlock so that a read is never torn, and a
  futex on its counter so that a wait for new data sleeps in the kernel.

A network transport (Zenoh) implements the same calls; :mod:`jtservo.rcs.transport`
says how a process opens its store. ``tests/test_rcs_store.py`` runs one contract
against every store.
"""

from __future__ import annotations

import ctypes
import math
import platform
import struct
import sys
import threading
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any, ClassVar

import numpy as np

from jtservo.rcs.clock import SIMULATED, ClockDomain
from jtservo.rcs.exceptions import BufferUsageError, ClockDomainError, ReadTimeoutError
from jtservo.rcs.schema import (
    HEADER_BYTES,
    HEADER_STRUCT,
    STAMP_OFFSET,
    STAMP_STRUCT,
    RecordSchema,
    schema_map,
)

#: The domain of writes made before a real-time run's clock is set.
UNSTARTED = ClockDomain("unstarted")
_ALIGN = 64  # records on their own cache lines, so two writers never share one
_COUNTER = 8  # the seqlock word before each record


_SEQ_STRUCT = struct.Struct("<Q")  # the header's first field


class Record:
    """One read of a buffer: the value and its header, read-only (the writer never
    changes a record it wrote; a :class:`LocalStore`'s reads of one write share it, a
    :class:`SharedStore`'s are private copies).

    Attributes:
        name: the buffer.
        seq: write count; 0 means never written.
        stamp: when the writer wrote it, s (writer's clock).
        t_sample: when the joint feedback it derives from was sampled, s (NaN if none).
        clock: the id of the writer's clock domain (0 if never written).
    """

    __slots__ = ("_data", "clock", "name", "seq", "stamp", "t_sample")

    def __init__(self, name: str, data: np.ndarray) -> None:
        self.name = name
        self._data = data
        # (An ndarray is a buffer; numpy's stubs do not say so to Python 3.11's typing.)
        header = HEADER_STRUCT.unpack_from(data)  # type: ignore[arg-type]
        self.seq, self.stamp, t_sample, self.clock = header
        self.t_sample = t_sample if self.seq else math.nan

    def __getitem__(self, field: str) -> Any:
        try:
            value = self._data[field][0]
        except (ValueError, KeyError):
            raise BufferUsageError(f"{self.name}: no field '{field}'") from None
        return value

    def raw(self) -> np.ndarray:
        """The whole record, header included: the (1,) structured array of its schema
        (this read's private copy; a transport sends its bytes)."""
        return self._data

    def content(self) -> bytes:
        """The value's bytes without the header: equal bytes, equal value."""
        return self._data.tobytes()[HEADER_BYTES:]

    @property
    def empty(self) -> bool:
        """True if the buffer was never written."""
        return self.seq == 0

    def check_clock(self, clock: ClockDomain) -> None:
        """Raises :class:`ClockDomainError` if the value was written on another clock than
        ``clock`` (a never-written value passes)."""
        if self.seq == 0:
            return
        if self.clock != clock.id:
            raise ClockDomainError(
                f"{self.name}: stamped on another clock than the reader's ({clock.name}); "
                "an age across two clocks means nothing"
            )

    def age(self, now: float, clock: ClockDomain) -> float:
        """How old the value is, s: now − stamp (inf if never written).

        Args:
            now: the reader's time, s.
            clock: the reader's clock domain.

        Raises:
            ClockDomainError: the value was stamped on another clock.
        """
        if self.seq == 0:
            return math.inf
        self.check_clock(clock)
        return now - self.stamp

    def sample_age(self, now: float, clock: ClockDomain) -> float:
        """How old the feedback behind it is, s: now − t_sample (inf if unknown).

        Raises:
            ClockDomainError: the value was stamped on another clock than ``clock``.
        """
        if self.seq == 0 or math.isnan(self.t_sample):
            return math.inf
        self.check_clock(clock)
        return now - self.t_sample

    def written_after(self, other: Record) -> bool:
        """True if this value was written later than ``other`` was.

        Raises:
            ClockDomainError: both were written, on two clocks.
        """
        if self.seq and other.seq and self.clock != other.clock:
            raise ClockDomainError(
                f"{self.name} and {other.name} were stamped on two clocks; "
                "their write times do not compare"
            )
        return self.stamp > other.stamp


class Store(ABC):
    """Latest-value buffers named by their schemas. One writer per buffer.

    Attributes:
        clock: the clock domain this process's writes are stamped on (set by the
            executor when the run's clock is known).
    """

    def __init__(self, schemas: Iterable[RecordSchema], clock: ClockDomain = SIMULATED) -> None:
        self.schemas = schema_map(schemas)
        self.clock = clock
        #: Called with (buffer, record) after every write; the record is never written
        #: again, so a tap may keep it without copying (the run recorder does).
        self.taps: list[Callable[[str, np.ndarray], None]] = []

    def schema(self, name: str) -> RecordSchema:
        """The schema of buffer ``name``; unknown names raise."""
        try:
            return self.schemas[name]
        except KeyError:
            raise BufferUsageError(
                f"no buffer '{name}' (known: {', '.join(sorted(self.schemas))})"
            ) from None

    def _pack(
        self, name: str, values: Mapping[str, Any], stamp: float, t_sample: float
    ) -> np.ndarray:
        s = self.schema(name)
        rec = np.zeros(1, dtype=s.dtype)
        s.pack(rec, values)
        STAMP_STRUCT.pack_into(rec, STAMP_OFFSET, stamp, t_sample, self.clock.id)  # type: ignore[arg-type]
        return rec

    @abstractmethod
    def read(self, name: str) -> Record:
        """The latest value of ``name`` (seq 0 and zeros if never written)."""

    @abstractmethod
    def write(
        self, name: str, values: Mapping[str, Any], stamp: float, t_sample: float = math.nan
    ) -> int:
        """Replaces the value of ``name``; returns its new seq."""

    @abstractmethod
    def seq(self, name: str) -> int:
        """The write count of ``name``, without copying the value."""

    @abstractmethod
    def put_record(self, name: str, rec: np.ndarray) -> int:
        """Stores a whole record as it comes, its header's times and clock included (a
        transport's import of a value written elsewhere), as the next write: its seq is
        renumbered in this store's count, so that a record with writers on two nodes
        (an operator's and the Primitive's Servo commands) is still one latest value.
        Taps are not called (a value is recorded where it was written). Returns the seq.
        """

    def close(self) -> None:  # noqa: B027 - a store that holds nothing to free
        """Frees what the store holds in this process (a shared segment's mapping)."""

    @abstractmethod
    def wait_new(self, name: str, after_seq: int, timeout_s: float) -> int:
        """Blocks until ``name`` has been written more than ``after_seq`` times, or for
        ``timeout_s``; returns its write count then (still ``after_seq`` on a timeout).

        The call that replaces polling ``seq``: it returns at once if the value is
        already newer, and otherwise sleeps until a writer wakes it.
        """


def _frozen(rec: np.ndarray) -> np.ndarray:
    rec.flags.writeable = False
    return rec


class LocalStore(Store):
    """Buffers in this process's memory (the lockstep executor's common memory, or
    threads' of one process: :meth:`wait_new` sleeps on a condition variable).

    A write makes a new record and never changes it again (it is read-only), so every
    read of it can share one :class:`Record`: a read is a lookup, not a copy (the
    lockstep executor reads about 7,000 times per simulated second).
    """

    def __init__(self, schemas: Iterable[RecordSchema], clock: ClockDomain = SIMULATED) -> None:
        super().__init__(schemas, clock)
        self._latest = {
            n: Record(n, _frozen(np.zeros(1, dtype=s.dtype))) for n, s in self.schemas.items()
        }
        self._changed = threading.Condition()
        self._waiting = 0  # waiters in wait_new: a write notifies only when there are

    def read(self, name: str) -> Record:
        try:
            return self._latest[name]
        except KeyError:
            self.schema(name)  # raises, naming the known buffers
            raise

    def _store(self, name: str, rec: np.ndarray) -> int:
        seq = self._latest[name].seq + 1
        _SEQ_STRUCT.pack_into(rec, 0, seq)  # type: ignore[arg-type]  # rec["seq"] = seq, faster
        self._latest[name] = Record(name, _frozen(rec))
        return seq

    def _notify(self) -> None:
        if self._waiting:
            with self._changed:
                self._changed.notify_all()

    def write(
        self, name: str, values: Mapping[str, Any], stamp: float, t_sample: float = math.nan
    ) -> int:
        rec = self._pack(name, values, stamp, t_sample)
        seq = self._store(name, rec)
        for tap in self.taps:
            tap(name, rec)
        self._notify()
        return seq

    def seq(self, name: str) -> int:
        try:
            return self._latest[name].seq
        except KeyError:
            self.schema(name)
            raise

    def put_record(self, name: str, rec: np.ndarray) -> int:
        s = self.schema(name)
        if rec.dtype != s.dtype or rec.shape != (1,):
            raise BufferUsageError(f"{name}: a record of another layout")
        seq = self._store(name, rec.copy())
        self._notify()
        return seq

    def wait_new(self, name: str, after_seq: int, timeout_s: float) -> int:
        seq = self.seq(name)
        if seq > after_seq or timeout_s <= 0.0:
            return seq
        deadline = time.monotonic() + timeout_s
        with self._changed:
            self._waiting += 1
            try:
                while (seq := self.seq(name)) <= after_seq:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        break
                    self._changed.wait(left)
            finally:
                self._waiting -= 1
        return seq


class _Futex:
    """Linux futexes on a 32-bit word of shared memory: a sleep until the word changes,
    and a wake of every sleeper. Not private futexes: the sleepers are other OS
    processes. None where the system call is not available (then waits poll)."""

    WAIT, WAKE = 0, 1
    #: SYS_futex by machine.
    NUMBERS: ClassVar[Mapping[str, int]] = {"x86_64": 202, "amd64": 202, "aarch64": 98}

    def __init__(self, number: int) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        self._call = libc.syscall
        self._call.restype = ctypes.c_long
        self._call.argtypes = (
            ctypes.c_long,
            ctypes.c_void_p,
            ctypes.c_int,
            ctypes.c_uint32,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_uint32,
        )
        self._number = number

    @classmethod
    def make(cls) -> _Futex | None:
        number = cls.NUMBERS.get(platform.machine().lower())
        if sys.platform != "linux" or number is None:
            return None
        try:
            return cls(number)
        except (OSError, AttributeError):
            return None

    def wait(self, address: int, expected: int, timeout_s: float) -> None:
        """Sleeps while the word at ``address`` holds ``expected``, at most ``timeout_s``
        (returns early on a wake, a change, or a signal)."""
        sec = int(timeout_s)
        ts = (ctypes.c_long * 2)(sec, int((timeout_s - sec) * 1e9))
        self._call(self._number, address, self.WAIT, expected & 0xFFFFFFFF, ts, None, 0)

    def wake(self, address: int) -> None:
        """Wakes every process sleeping on the word at ``address``."""
        self._call(self._number, address, self.WAKE, 0x7FFFFFFF, None, None, 0)


_FUTEX = _Futex.make()
#: How long an idle wait sleeps between looks where there is no futex, s.
POLL_S = 0.00025


@dataclass(frozen=True)
class SharedLayout:
    """Where each record lives in the segment; picklable, so children can attach.

    Attributes:
        segment: the shared-memory block's name.
        schemas: the record schemas.
        offsets: byte offset of each record's seqlock word.
    """

    segment: str
    schemas: tuple[RecordSchema, ...]
    offsets: tuple[int, ...]


class SharedStore(Store):
    """Buffers in one shared-memory segment, each under a seqlock.

    A write makes the record's counter odd, copies the value in and makes it even again;
    a read copies the value between two reads of the counter and retries until both are
    the same even number. Readers never block the writer, and a writer that dies half-way
    leaves the counter odd, which readers report as :class:`ReadTimeoutError` instead of
    returning a torn value. The stores are ordered on x86-64 (TSO), which this relies on.

    Use :meth:`create` in the parent and :meth:`attach` with its :attr:`layout` in a child.
    """

    def __init__(
        self,
        layout: SharedLayout,
        shm: shared_memory.SharedMemory,
        owner: bool,
        clock: ClockDomain | None = None,
    ):
        # Until the run's clock is known (its epoch), writes are stamped "unstarted": a
        # reader on the run's clock that takes their age gets a ClockDomainError.
        super().__init__(layout.schemas, clock or UNSTARTED)
        self.layout = layout
        self._shm = shm
        self._owner = owner
        buf = shm.buf
        self._ctr: dict[str, np.ndarray] = {}
        self._val: dict[str, np.ndarray] = {}
        self._addr: dict[str, int] = {}
        for s, off in zip(layout.schemas, layout.offsets, strict=True):
            ctr = np.ndarray((1,), dtype="<u8", buffer=buf, offset=off)
            self._ctr[s.name] = ctr
            self._val[s.name] = np.ndarray((1,), dtype=s.dtype, buffer=buf, offset=off + _COUNTER)
            # The futex word is the counter's low half (little-endian: at its address).
            self._addr[s.name] = ctr.ctypes.data
        self.read_timeout = 0.05

    @classmethod
    def create(cls, schemas: Iterable[RecordSchema]) -> SharedStore:
        """Makes a new zeroed segment holding every record."""
        if platform.machine().lower() not in ("x86_64", "amd64"):
            warnings.warn(
                f"SharedStore's seqlock relies on x86-64 store ordering; on "
                f"{platform.machine()} a read could be torn without memory fences",
                RuntimeWarning,
                stacklevel=2,
            )
        schemas = tuple(schemas)
        schema_map(schemas)
        offsets, size = [], 0
        for s in schemas:
            offsets.append(size)
            size += -(-(_COUNTER + s.nbytes) // _ALIGN) * _ALIGN
        shm = shared_memory.SharedMemory(create=True, size=max(size, _ALIGN))
        # A new segment is already zero-filled (it is a fresh file in /dev/shm).
        return cls(SharedLayout(shm.name, schemas, tuple(offsets)), shm, owner=True)

    @classmethod
    def attach(cls, layout: SharedLayout, clock: ClockDomain | None = None) -> SharedStore:
        """Opens an existing segment (in a child process)."""
        return cls(layout, shared_memory.SharedMemory(name=layout.segment), False, clock)

    def transport(self) -> SharedMemoryTransport:
        """The picklable spec other processes on this host open the same segment with."""
        return SharedMemoryTransport(self.layout)

    def read(self, name: str) -> Record:
        self.schema(name)
        ctr, val = self._ctr[name], self._val[name]
        deadline = None
        spins = 0
        while True:
            c1 = int(ctr[0])
            if not c1 & 1:
                copy = val.copy()
                if int(ctr[0]) == c1:
                    # Read-only, as a local store's reads: one kind of array for the
                    # compiled kernels (each kind is compiled apart, in its first cycle).
                    return Record(name, _frozen(copy))
            spins += 1
            if spins % 256 == 0:  # a writer is mid-copy, or died there: yield, then give up
                now = time.monotonic()
                if deadline is None:
                    deadline = now + self.read_timeout
                elif now > deadline:
                    raise ReadTimeoutError(
                        f"{name}: no consistent read in {self.read_timeout} s "
                        "(its writer stopped mid-write)"
                    )
                time.sleep(0)

    def write(
        self, name: str, values: Mapping[str, Any], stamp: float, t_sample: float = math.nan
    ) -> int:
        rec = self._pack(name, values, stamp, t_sample)
        seq = self._store(name, rec)
        for tap in self.taps:
            tap(name, rec)
        return seq

    def _store(self, name: str, rec: np.ndarray) -> int:
        """Writes ``rec`` under the seqlock as the next value; its seq is set here."""
        ctr = self._ctr[name]
        c = int(ctr[0])
        if c & 1:  # a previous writer died mid-write: its value is lost anyway
            c += 1
        seq = c // 2 + 1
        rec["seq"] = seq
        ctr[0] = c + 1
        self._val[name][:] = rec
        ctr[0] = c + 2
        if _FUTEX is not None:
            _FUTEX.wake(self._addr[name])
        return seq

    def seq(self, name: str) -> int:
        self.schema(name)
        return int(self._ctr[name][0]) // 2

    def put_record(self, name: str, rec: np.ndarray) -> int:
        s = self.schema(name)
        if rec.dtype != s.dtype or rec.shape != (1,):
            raise BufferUsageError(f"{name}: a record of another layout")
        return self._store(name, rec.copy())

    def wait_new(self, name: str, after_seq: int, timeout_s: float) -> int:
        self.schema(name)
        ctr, addr = self._ctr[name], self._addr[name]
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            c = int(ctr[0])  # odd: a write in progress, whose seq is not yet counted
            if c // 2 > after_seq:
                return c // 2
            left = deadline - time.monotonic()
            if left <= 0.0:
                return c // 2
            if _FUTEX is not None:
                _FUTEX.wait(addr, c, min(left, 0.1))  # returns at once if c changed
            else:
                time.sleep(min(left, POLL_S))

    def close(self) -> None:
        """Detaches; the creating store also removes the segment."""
        self._ctr.clear()
        self._val.clear()
        self._shm.close()
        if self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass


@dataclass(frozen=True)
class SharedMemoryTransport:
    """How a process on this host opens the shared-memory store (picklable: a spawned
    child gets it, and builds its own :class:`SharedStore` from it).

    Attributes:
        layout: the segment and the records in it.
    """

    layout: SharedLayout

    def connect(self, clock: ClockDomain | None = None) -> SharedStore:
        """The store, in the process that calls it."""
        return SharedStore.attach(self.layout, clock)
