"""Common memory: latest-value record buffers behind one interface, the transport seam.

Process code sees only :class:`Store`: ``read`` returns a :class:`Record` (a private copy
with its header), ``write`` replaces the latest value. Two stores implement it here:

- :class:`LocalStore`, for the lockstep executor in one OS process;
- :class:`SharedStore`, one ``multiprocessing.shared_memory`` segment shared by OS
  processes, each record guarded by a seqlock so that a read is never torn.

A network transport (Zenoh, issue 7) implements the same two calls.
"""

from __future__ import annotations

import math
import platform
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from jtservo.rcs.exceptions import BufferUsageError, ReadTimeoutError
from jtservo.rcs.schema import HEADER_BYTES, RecordSchema, schema_map

_ALIGN = 64  # records on their own cache lines, so two writers never share one
_COUNTER = 8  # the seqlock word before each record


class Record:
    """One read of a buffer: a private copy of the value and its header.

    Attributes:
        name: the buffer.
        seq: write count; 0 means never written.
        stamp: when the writer wrote it, s (writer's clock).
        t_sample: when the joint feedback it derives from was sampled, s (NaN if none).
    """

    __slots__ = ("_data", "name", "seq", "stamp", "t_sample")

    def __init__(self, name: str, data: np.ndarray) -> None:
        self.name = name
        self._data = data
        self.seq = int(data["seq"][0])
        self.stamp = float(data["stamp"][0])
        self.t_sample = float(data["t_sample"][0]) if self.seq else math.nan

    def __getitem__(self, field: str) -> Any:
        try:
            value = self._data[field][0]
        except (ValueError, KeyError):
            raise BufferUsageError(f"{self.name}: no field '{field}'") from None
        return value

    def content(self) -> bytes:
        """The value's bytes without the header: equal bytes, equal value."""
        return self._data.tobytes()[HEADER_BYTES:]

    @property
    def empty(self) -> bool:
        """True if the buffer was never written."""
        return self.seq == 0

    def age(self, now: float) -> float:
        """How old the value is, s: now − stamp (inf if never written)."""
        return math.inf if self.seq == 0 else now - self.stamp

    def sample_age(self, now: float) -> float:
        """How old the feedback behind it is, s: now − t_sample (inf if unknown)."""
        return math.inf if self.seq == 0 or math.isnan(self.t_sample) else now - self.t_sample


class Store(ABC):
    """Latest-value buffers named by their schemas. One writer per buffer."""

    def __init__(self, schemas: Iterable[RecordSchema]) -> None:
        self.schemas = schema_map(schemas)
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
        rec["stamp"] = stamp
        rec["t_sample"] = t_sample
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


class LocalStore(Store):
    """Buffers in this process's memory (the lockstep executor's common memory)."""

    def __init__(self, schemas: Iterable[RecordSchema]) -> None:
        super().__init__(schemas)
        self._recs = {n: np.zeros(1, dtype=s.dtype) for n, s in self.schemas.items()}

    def read(self, name: str) -> Record:
        self.schema(name)
        return Record(name, self._recs[name].copy())

    def write(
        self, name: str, values: Mapping[str, Any], stamp: float, t_sample: float = math.nan
    ) -> int:
        rec = self._pack(name, values, stamp, t_sample)
        seq = int(self._recs[name]["seq"][0]) + 1
        rec["seq"] = seq
        self._recs[name] = rec
        for tap in self.taps:
            tap(name, rec)
        return seq

    def seq(self, name: str) -> int:
        self.schema(name)
        return int(self._recs[name]["seq"][0])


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

    def __init__(self, layout: SharedLayout, shm: shared_memory.SharedMemory, owner: bool):
        super().__init__(layout.schemas)
        self.layout = layout
        self._shm = shm
        self._owner = owner
        buf = shm.buf
        self._ctr: dict[str, np.ndarray] = {}
        self._val: dict[str, np.ndarray] = {}
        for s, off in zip(layout.schemas, layout.offsets, strict=True):
            self._ctr[s.name] = np.ndarray((1,), dtype="<u8", buffer=buf, offset=off)
            self._val[s.name] = np.ndarray((1,), dtype=s.dtype, buffer=buf, offset=off + _COUNTER)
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
    def attach(cls, layout: SharedLayout) -> SharedStore:
        """Opens an existing segment (in a child process)."""
        return cls(layout, shared_memory.SharedMemory(name=layout.segment), owner=False)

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
                    return Record(name, copy)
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
        ctr = self._ctr[name]
        c = int(ctr[0])
        if c & 1:  # a previous writer died mid-write: its value is lost anyway
            c += 1
        seq = c // 2 + 1
        rec["seq"] = seq
        ctr[0] = c + 1
        self._val[name][:] = rec
        ctr[0] = c + 2
        for tap in self.taps:
            tap(name, rec)
        return seq

    def seq(self, name: str) -> int:
        self.schema(name)
        return int(self._ctr[name][0]) // 2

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
