"""Typed record schemas for common memory, from which every fixed layout is generated.

A record is a fixed-size block: a header written by the runtime and the fields of its
schema. The same numpy structured dtype lays the record out in a process-local store, in
``multiprocessing.shared_memory``, or in a network message, so a transport can be
swapped without touching process code.

Header fields (every record):
    seq: the write count, 0 before the first write.
    stamp: the writer's clock when the value was written, s.
    t_sample: when the joint feedback this value derives from was sampled, s (NaN if
        none). Carried along the data path, it lets the trace measure the
        around-the-loop time from the data themselves.
    clock: the :class:`~jtservo.rcs.clock.ClockDomain` id of the writer's clock, which
        ``stamp`` and ``t_sample`` are on (0 before the first write).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jtservo.rcs.exceptions import BufferUsageError, ConfigError

HEADER: tuple[tuple[str, str], ...] = (
    ("seq", "<u8"),
    ("stamp", "<f8"),
    ("t_sample", "<f8"),
    ("clock", "<u8"),
)
HEADER_BYTES = 32  # the header's size; the fields start after it
#: The header's bytes as (seq, stamp, t_sample, clock): read and written in one call
#: (a record's hot path; the four fields one by one cost five times as much).
HEADER_STRUCT = struct.Struct("<QddQ")
#: (stamp, t_sample, clock), from byte 8 on: what a write stamps.
STAMP_STRUCT = struct.Struct("<ddQ")
STAMP_OFFSET = 8
HEADER_NAMES = frozenset(n for n, _ in HEADER)
_KINDS = {"f8": "<f8", "i8": "<i8", "u1": "u1"}


@dataclass(frozen=True)
class Field:
    """One field of a record.

    Attributes:
        name: the field's name.
        shape: its array shape, () for a scalar.
        dtype: "f8" (float64), "i8" (int64) or "u1" (uint8).
        doc: units and frame.
        writer_time: True for a time on the writer's clock, s (like the header's
            ``stamp``): a transport that carries the record to another clock moves it
            onto the reader's clock with the header (:mod:`jtservo.rcs.network`).
    """

    name: str
    shape: tuple[int, ...] = ()
    dtype: str = "f8"
    doc: str = ""
    writer_time: bool = False

    def __post_init__(self) -> None:
        if self.dtype not in _KINDS:
            raise ConfigError(f"field {self.name}.dtype", f"'{self.dtype}'", "f8, i8 or u1")
        if any(n < 1 for n in self.shape):
            raise ConfigError(f"field {self.name}.shape", str(self.shape), "positive sizes")


@dataclass(frozen=True)
class RecordSchema:
    """A named record layout.

    Attributes:
        name: the buffer's name in common memory.
        fields: its fields, in layout order.
        doc: what the record holds.
    """

    name: str
    fields: tuple[Field, ...]
    doc: str = ""
    dtype: np.dtype[Any] = field(init=False, repr=False, compare=False)
    _names: frozenset[str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [f.name for f in self.fields]
        clash = {n for n in names if names.count(n) > 1} | ({n for n, _ in HEADER} & set(names))
        if clash:
            raise ConfigError(f"record {self.name}", f"repeated fields {sorted(clash)}", "unique")
        spec = list(HEADER) + [(f.name, _KINDS[f.dtype], f.shape) for f in self.fields]
        dtype = np.dtype(spec, align=True)
        assert dtype.fields is not None and dtype.fields["clock"][1] + 8 == HEADER_BYTES
        assert [dtype.fields[n][1] for n, _ in HEADER] == [0, 8, 16, 24]  # HEADER_STRUCT
        object.__setattr__(self, "dtype", dtype)
        object.__setattr__(self, "_names", frozenset(names))  # what a write may set

    @property
    def nbytes(self) -> int:
        """Size of one record, bytes."""
        return int(self.dtype.itemsize)

    def writer_times(self) -> tuple[str, ...]:
        """The fields that hold times on the writer's clock (:attr:`Field.writer_time`)."""
        return tuple(f.name for f in self.fields if f.writer_time)

    def field_names(self) -> tuple[str, ...]:
        """The schema's own field names (without the header)."""
        return tuple(f.name for f in self.fields)

    def pack(self, out: np.ndarray, values: Mapping[str, Any]) -> None:
        """Writes ``values`` into the (1,) structured array ``out``; unknown names raise."""
        names = self._names
        for name, value in values.items():
            if name not in names:
                raise BufferUsageError(f"{self.name}: no field '{name}'")
            try:
                out[name][0] = value
            except (ValueError, TypeError) as exc:
                shape = self.dtype[name].shape
                raise BufferUsageError(
                    f"{self.name}.{name}: {exc} (expected shape {shape})"
                ) from None


def schema_map(schemas: Iterable[RecordSchema]) -> dict[str, RecordSchema]:
    """Schemas by name; repeated names raise."""
    out: dict[str, RecordSchema] = {}
    for s in schemas:
        if s.name in out:
            raise ConfigError("schema", f"record '{s.name}' defined twice", "unique names")
        out[s.name] = s
    return out
