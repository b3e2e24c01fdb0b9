"""Allocation and timing of processes to processors, read from a config table, checked once.

The tables are typed (:class:`ProcessEntry`, :class:`ProcessorEntry`, read by the one
settings loader, :mod:`jtservo.settings`); then every period and phase must be an
integer multiple of the physics step (the time quantum of the lockstep executor), every
process must sit on exactly one processor, and every trigger must name a known buffer.
A bad config raises :class:`ConfigError` naming the entry and what is allowed, before
anything starts.

In real time a processor may also have a SCHED_FIFO priority and a CPU, and the
``[realtime]`` table says whether memory is locked and the garbage collector kept out
of the cycle (:class:`RealtimeTable`, applied by :mod:`jtservo.rcs.hardening`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import Field, Strict

from jtservo.rcs.clock import NS
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.hardening import PRIORITIES, Hardening
from jtservo.rcs.process import Free, OnNew, Period, Trigger
from jtservo.settings import Allowed, Flag, Real, SettingsBase, Text, settings


def to_ns(seconds: float) -> int:
    """Seconds to integer nanoseconds (the lockstep executor's exact clock)."""
    return round(seconds * NS)


def multiple_of(field: str, value: float, step: float, allow_zero: bool = False) -> float:
    """Checks that ``value`` is a (positive) integer multiple of ``step``; returns it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(field, f"{value!r}", f"a finite number of seconds, multiple of {step}")
    ratio = value / step
    if (value < 0 or (value == 0 and not allow_zero)) or abs(ratio - round(ratio)) > 1e-6:
        raise ConfigError(
            field,
            f"{value} s",
            f"a {'non-negative' if allow_zero else 'positive'} integer "
            f"multiple of the physics step {step} s",
        )
    return float(value)


@dataclass(frozen=True)
class ProcessSpec:
    """How one process is scheduled.

    Attributes:
        name: the process.
        trigger: when it runs.
        exec_s: its modelled execution time in lockstep, s (real time ignores it).
    """

    name: str
    trigger: Trigger
    exec_s: float


@dataclass(frozen=True)
class ProcessorSpec:
    """A processor (a board): processes run one after another, in round-robin order.

    Attributes:
        name: the processor.
        processes: its processes, in order.
        priority: in real time, its SCHED_FIFO priority (1 to 99), or None.
        cpu: in real time, the CPU its OS process is pinned to, or None.
    """

    name: str
    processes: tuple[str, ...]
    priority: int | None = None
    cpu: int | None = None


#: The CPUs a processor may be pinned to: those of this host.
CPUS = os.cpu_count() or 1

#: A SCHED_FIFO priority.
_PRIORITY = Annotated[
    int | None,
    Strict(),
    Field(ge=PRIORITIES[0], le=PRIORITIES[1]),
    Allowed(f"a SCHED_FIFO priority, an integer {PRIORITIES[0]} to {PRIORITIES[1]}"),
]
#: A CPU of this host.
_CPU = Annotated[
    int | None, Strict(), Field(ge=0, le=CPUS - 1), Allowed(f"a CPU of this host, 0 to {CPUS - 1}")
]


@settings
class Placement(SettingsBase):
    """Where a real-time child other than a processor (the plant) runs: its SCHED_FIFO
    ``priority`` (1 to 99) and ``cpu``, each optional."""

    error = ConfigError
    priority: _PRIORITY = None
    cpu: _CPU = None


@settings
class RealtimeTable(SettingsBase):
    """A config's ``[realtime]`` table: how each real-time child is hardened
    (:mod:`jtservo.rcs.hardening`); the processors' priorities and CPUs are in their
    own entries.

    Attributes:
        harden: False: ask the OS for nothing, whatever the entries say (the opt-out
            in a file; ``JTSERVO_REALTIME_HARDENING=off`` is the one for a run).
        lock_memory: lock every child's memory (``mlockall``).
        gc: ``"off-in-cycle"``: the garbage collector is disabled in the cycle loop
            (collections in idle time only); ``"on"``: as usual.
    """

    error = ConfigError
    harden: Flag = True
    lock_memory: Flag = False
    gc: Annotated[Literal["on", "off-in-cycle"], Allowed("'on' or 'off-in-cycle'")] = "on"

    def request(self, priority: int | None, cpu: int | None) -> Hardening:
        """What a child with this priority and CPU asks of the OS."""
        if not self.harden:
            return Hardening()
        return Hardening(priority, cpu, self.lock_memory, self.gc == "off-in-cycle")


@dataclass(frozen=True)
class RcsConfig:
    """Processes and their allocation to processors.

    Attributes:
        step_s: the physics step, s; every period is a multiple of it.
        processes: scheduling of each process, by name.
        processors: the processors, in order.
        realtime: how the real-time executor hardens each processor's OS process.
    """

    step_s: float
    processes: Mapping[str, ProcessSpec]
    processors: tuple[ProcessorSpec, ...]
    realtime: RealtimeTable = field(default_factory=RealtimeTable)

    def hardening(self, processor: str) -> Hardening:
        """What a processor's OS process asks of the OS (nothing if it is not one)."""
        for p in self.processors:
            if p.name == processor:
                return self.realtime.request(p.priority, p.cpu)
        return Hardening()

    def processor_of(self, process: str) -> str:
        """The processor a process runs on."""
        for p in self.processors:
            if process in p.processes:
                return p.name
        raise ConfigError("processors", f"'{process}' is on no processor", "one processor")

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary: allocation, triggers and execution times."""

        def trig(t: Trigger) -> dict[str, Any]:
            if isinstance(t, Period):
                return {"period_ms": t.period_s * 1e3, "phase_ms": t.phase_s * 1e3}
            if isinstance(t, OnNew):
                return {"on_new": t.buffer}
            return {"free": True}

        out = {
            "physics_step_ms": self.step_s * 1e3,
            "processors": {p.name: list(p.processes) for p in self.processors},
            "processes": {
                n: {**trig(s.trigger), "exec_ms": s.exec_s * 1e3} for n, s in self.processes.items()
            },
        }
        rt = self.describe_realtime()
        if rt["processors"] or self.realtime != RealtimeTable():  # only where a config asks
            out["realtime"] = rt
        return out

    def describe_realtime(self) -> dict[str, Any]:
        """The ``[realtime]`` table and the processors' priorities and CPUs (those that
        have any), JSON-ready."""
        return {
            "harden": self.realtime.harden,
            "lock_memory": self.realtime.lock_memory,
            "gc": self.realtime.gc,
            "processors": {
                p.name: {"priority": p.priority, "cpu": p.cpu}
                for p in self.processors
                if p.priority is not None or p.cpu is not None
            },
        }


#: A processor's name: it names a record file and an OS process, so no path characters.
_NAME = Annotated[
    str,
    Strict(),
    Field(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"),
    Allowed("1 to 64 letters, digits, '_', '-' or '.', not starting with '.' or '-'"),
]
_TIME = Annotated[float | None, Real(0.0, 10.0, "s")]


@settings
class ProcessEntry(SettingsBase):
    """One process's entry in a config's ``[processes]`` table: exactly one trigger
    (``period_s`` with an optional ``phase_s``, ``on_new``, or ``free = true``) and its
    modelled execution time in lockstep."""

    error = ConfigError
    exec_s: Annotated[float, Real(0.0, 10.0, "s", gt=True)]
    period_s: _TIME = None
    phase_s: _TIME = None
    on_new: Annotated[str | None, Strict(), Allowed("the name of a buffer")] = None
    free: Annotated[bool | None, Strict(), Allowed("true")] = None


@settings
class ProcessorEntry(SettingsBase):
    """One ``[[processors]]`` entry: a board and the processes it runs, in order; in real
    time, optionally its SCHED_FIFO ``priority`` (1 to 99) and the ``cpu`` it is pinned
    to (one of this host's)."""

    error = ConfigError
    name: _NAME
    processes: Annotated[tuple[Text, ...], Field(min_length=1), Allowed("a non-empty list")]
    priority: _PRIORITY = None
    cpu: _CPU = None


@settings
class RcsTable(SettingsBase):
    """The ``processes``, ``processors`` and ``realtime`` tables of a config, typed."""

    error = ConfigError
    processes: Annotated[
        dict[str, ProcessEntry], Field(min_length=1), Allowed("a table of process entries")
    ]
    processors: Annotated[
        tuple[ProcessorEntry, ...], Field(min_length=1), Allowed("a list of {name, processes}")
    ]
    realtime: RealtimeTable = field(default_factory=RealtimeTable)


def _trigger(name: str, entry: ProcessEntry, step: float, buffers: Collection[str]) -> Trigger:
    where = f"processes.{name}"
    kinds = [k for k in ("period_s", "on_new", "free") if getattr(entry, k) is not None]
    if len(kinds) != 1:
        raise ConfigError(
            where, f"triggers {kinds or 'none'}", "exactly one of period_s, on_new, free"
        )
    if entry.period_s is not None:
        period = multiple_of(f"{where}.period_s", entry.period_s, step)
        phase = multiple_of(f"{where}.phase_s", entry.phase_s or 0.0, step, allow_zero=True)
        return Period(period, phase)
    if entry.phase_s is not None:
        raise ConfigError(f"{where}.phase_s", "given without period_s", "only with period_s")
    if entry.on_new is not None:
        if entry.on_new not in buffers:
            raise ConfigError(f"{where}.on_new", f"'{entry.on_new}'", f"one of {sorted(buffers)}")
        return OnNew(entry.on_new)
    if entry.free is not True:
        raise ConfigError(f"{where}.free", repr(entry.free), "true")
    return Free()


def parse(
    table: Mapping[str, Any] | RcsTable,
    known: Collection[str],
    buffers: Collection[str],
    step_s: float,
) -> RcsConfig:
    """Builds and checks an :class:`RcsConfig` from a parsed TOML table (or its typed
    :class:`RcsTable`).

    Args:
        table: with ``processes`` (name → {trigger, exec_s}), ``processors``
            (a list of {name, processes, priority, cpu}) and optionally ``realtime``;
            other keys are not read.
        known: the process names that exist.
        buffers: the buffer names a trigger may name.
        step_s: the physics step, s.

    Raises:
        ConfigError: an unknown process, a bad trigger or period, a process on no
            processor or on two, an unknown key, a value of the wrong type or range.
    """
    if not isinstance(table, RcsTable):
        parts = {k: table[k] for k in ("processes", "processors", "realtime") if k in table}
        table = RcsTable.from_table(parts)
    specs: dict[str, ProcessSpec] = {}
    for name, entry in table.processes.items():
        if name not in known:
            raise ConfigError("processes", f"unknown process '{name}'", f"one of {sorted(known)}")
        specs[name] = ProcessSpec(name, _trigger(name, entry, step_s, buffers), entry.exec_s)
    placed: dict[str, str] = {}
    out: list[ProcessorSpec] = []
    for b in table.processors:
        for m in b.processes:
            if m not in specs:
                raise ConfigError(
                    f"processors.{b.name}",
                    f"process '{m}' is not configured",
                    f"one of {sorted(specs)}",
                )
            if m in placed:
                raise ConfigError(
                    f"processors.{b.name}",
                    f"'{m}' is also on {placed[m]}",
                    "each process on one processor",
                )
            placed[m] = b.name
        out.append(ProcessorSpec(b.name, b.processes, b.priority, b.cpu))
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise ConfigError("processors", f"repeated names {names}", "unique processor names")
    missing = sorted(set(specs) - set(placed))
    if missing:
        raise ConfigError("processors", f"{missing} on no processor", "every process on one")
    return RcsConfig(step_s, specs, tuple(out), table.realtime)
