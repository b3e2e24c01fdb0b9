"""Cyclic processes, their triggers, and the interface an executor gives them.

A process is executor-agnostic code: it reads buffers at the start of a cycle, computes,
and writes. The executor decides when it runs (its trigger), on which processor, and
when its writes become visible: at once in real time, at start + modelled execution time
in lockstep. A process that waits on a device (RRC Communications waits for the
controller's reply) is a generator that yields :class:`Await`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Generator
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

from jtservo.rcs.clock import ClockDomain
from jtservo.rcs.store import Record


@dataclass(frozen=True)
class Period:
    """Run every ``period_s``, released at absolute times phase + k·period (s)."""

    period_s: float
    phase_s: float = 0.0


@dataclass(frozen=True)
class OnNew:
    """Run when buffer ``buffer`` has been written since this process last ran."""

    buffer: str


@dataclass(frozen=True)
class Free:
    """Run whenever the processor is free: "one after another, as fast as they go"."""


Trigger = Period | OnNew | Free


@dataclass(frozen=True)
class Await:
    """What a generator process yields to wait for a device.

    Attributes:
        poll: called with the time now (s); returns the awaited value, or None.
        timeout_s: give up after this long; the process then receives None.
    """

    poll: Callable[[float], Any]
    timeout_s: float


class Io(Protocol):
    """What a process sees of the executor."""

    @property
    def now(self) -> float:
        """The executor's clock, s (simulated in lockstep, monotonic in real time)."""
        ...

    @property
    def clock(self) -> ClockDomain:
        """The domain of :attr:`now`: a record's age is taken on it (``rec.age(io.now,
        io.clock)``), and refused for a record stamped on another clock."""
        ...

    def read(self, name: str) -> Record:
        """The latest value of a buffer."""
        ...

    def seq(self, name: str) -> int:
        """A buffer's write count, without copying its value (to read it only when it
        has changed)."""
        ...

    def write(self, name: str, t_sample: float = math.nan, **values: Any) -> None:
        """Publishes a new value of a buffer (visible when the process finishes)."""
        ...

    def device(self, name: str) -> Any:
        """A device endpoint the executor provides (the serial link to the K-1607)."""
        ...


class State(StrEnum):
    """Lifecycle of a process or a processor in an executor."""

    CREATED = "created"
    READY = "ready"  # set up, waiting for its trigger
    RUNNING = "running"
    STOPPED = "stopped"
    FAILED = "failed"
    KILLED = "killed"


RunResult = Generator[Await, Any, None] | None


class CyclicProcess(ABC):
    """One cyclic process.

    Subclasses set ``reads`` and ``writes`` (buffer names) and implement :meth:`run`.
    :meth:`setup` runs once in the OS process that will run the process (so heavy
    objects such as Pinocchio models are built there, not pickled).

    Attributes:
        name: unique name, as in the config.
        reads: buffers it reads.
        writes: buffers it writes (its outputs).
    """

    name: str = ""
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()

    def setup(self) -> None:  # noqa: B027 - optional hook
        """Builds what the process needs; called once before the first cycle."""

    @abstractmethod
    def run(self, io: Io) -> RunResult:
        """One cycle. May be a generator yielding :class:`Await` to wait for a device."""
