"""Allocation and timing of processes to processors, read from a config table, checked once.

Every period and phase must be an integer multiple of the physics step (the time quantum
of the lockstep executor), every process must sit on exactly one processor, and every
trigger must name a known buffer. A bad config raises :class:`ConfigError` naming the
entry and what is allowed, before anything starts.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any

from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.process import Free, OnNew, Period, Trigger

NS = 1_000_000_000  # the executors' integer time base, ns per s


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
    """A processor (a board): processes run one after another, in round-robin order."""

    name: str
    processes: tuple[str, ...]


@dataclass(frozen=True)
class RcsConfig:
    """Processes and their allocation to processors.

    Attributes:
        step_s: the physics step, s; every period is a multiple of it.
        processes: scheduling of each process, by name.
        processors: the processors, in order.
    """

    step_s: float
    processes: Mapping[str, ProcessSpec]
    processors: tuple[ProcessorSpec, ...]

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

        return {
            "physics_step_ms": self.step_s * 1e3,
            "processors": {p.name: list(p.processes) for p in self.processors},
            "processes": {
                n: {**trig(s.trigger), "exec_ms": s.exec_s * 1e3} for n, s in self.processes.items()
            },
        }


def _trigger(name: str, entry: Mapping[str, Any], step: float, buffers: Collection[str]) -> Trigger:
    where = f"processes.{name}"
    kinds = [k for k in ("period_s", "on_new", "free") if k in entry]
    if len(kinds) != 1:
        raise ConfigError(
            where, f"triggers {kinds or 'none'}", "exactly one of period_s, on_new, free"
        )
    if "period_s" in entry:
        period = multiple_of(f"{where}.period_s", entry["period_s"], step)
        phase = multiple_of(f"{where}.phase_s", entry.get("phase_s", 0.0), step, allow_zero=True)
        return Period(period, phase)
    if "phase_s" in entry:
        raise ConfigError(f"{where}.phase_s", "given without period_s", "only with period_s")
    if "on_new" in entry:
        buf = entry["on_new"]
        if buf not in buffers:
            raise ConfigError(f"{where}.on_new", f"'{buf}'", f"one of {sorted(buffers)}")
        return OnNew(str(buf))
    if entry["free"] is not True:
        raise ConfigError(f"{where}.free", repr(entry["free"]), "true")
    return Free()


def parse(
    table: Mapping[str, Any],
    known: Collection[str],
    buffers: Collection[str],
    step_s: float,
) -> RcsConfig:
    """Builds and checks an :class:`RcsConfig` from a parsed TOML table.

    Args:
        table: with ``processes`` (name → {trigger, exec_s}) and ``processors``
            (a list of {name, processes}).
        known: the process names that exist.
        buffers: the buffer names a trigger may name.
        step_s: the physics step, s.

    Raises:
        ConfigError: an unknown process, a bad trigger or period, a process on no
            processor or on two, an unknown key.
    """
    procs = table.get("processes")
    boards = table.get("processors")
    if not isinstance(procs, Mapping) or not procs:
        raise ConfigError("processes", "missing or empty", "a table of process entries")
    if not isinstance(boards, list) or not boards:
        raise ConfigError("processors", "missing or empty", "a list of {name, processes}")
    specs: dict[str, ProcessSpec] = {}
    for name, entry in procs.items():
        if name not in known:
            raise ConfigError("processes", f"unknown process '{name}'", f"one of {sorted(known)}")
        if not isinstance(entry, Mapping):
            raise ConfigError(f"processes.{name}", repr(entry), "a table")
        extra = set(entry) - {"period_s", "phase_s", "on_new", "free", "exec_s"}
        if extra:
            raise ConfigError(
                f"processes.{name}",
                f"unknown keys {sorted(extra)}",
                "period_s, phase_s, on_new, free, exec_s",
            )
        exec_s = entry.get("exec_s")
        if (
            isinstance(exec_s, bool)
            or not isinstance(exec_s, (int, float))
            or not math.isfinite(exec_s)
            or exec_s <= 0
        ):
            raise ConfigError(f"processes.{name}.exec_s", repr(exec_s), "a positive number of s")
        specs[name] = ProcessSpec(name, _trigger(name, entry, step_s, buffers), float(exec_s))
    placed: dict[str, str] = {}
    out: list[ProcessorSpec] = []
    for i, b in enumerate(boards):
        if not isinstance(b, Mapping) or not isinstance(b.get("name"), str):
            raise ConfigError(f"processors[{i}]", repr(b), "{name = ..., processes = [...]}")
        if set(b) - {"name", "processes"}:
            raise ConfigError(
                f"processors.{b['name']}",
                f"unknown keys {sorted(set(b) - {'name', 'processes'})}",
                "name, processes",
            )
        members = b.get("processes")
        if not isinstance(members, list) or not members:
            raise ConfigError(f"processors[{i}].processes", repr(members), "a non-empty list")
        for m in members:
            if m not in specs:
                raise ConfigError(
                    f"processors.{b['name']}",
                    f"process '{m}' is not configured",
                    f"one of {sorted(specs)}",
                )
            if m in placed:
                raise ConfigError(
                    f"processors.{b['name']}",
                    f"'{m}' is also on {placed[m]}",
                    "each process on one processor",
                )
            placed[m] = b["name"]
        out.append(ProcessorSpec(b["name"], tuple(members)))
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise ConfigError("processors", f"repeated names {names}", "unique processor names")
    missing = sorted(set(specs) - set(placed))
    if missing:
        raise ConfigError("processors", f"{missing} on no processor", "every process on one")
    return RcsConfig(step_s, specs, tuple(out))
