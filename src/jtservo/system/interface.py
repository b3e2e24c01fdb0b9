"""What every running system offers, in lockstep or in real time, and the safe hold.

An operator (:class:`jtservo.primitive.runner.Operator`), an experiment or the command
line drives a system only through this interface, so the same code runs in simulated
time (:class:`~jtservo.system.lockstep.LockstepSystem`) and on the wall clock
(:class:`~jtservo.system.realtime.RealtimeSystem`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Protocol

from jtservo.rcs.store import Record
from jtservo.rcs.trace import Trace
from jtservo.servo.command import ServoCommand
from jtservo.system.config import SystemConfig


class System(Protocol):
    """A running system: its config, its clock, its common memory, time passing."""

    config: SystemConfig

    @property
    def now(self) -> float:
        """The system's clock, s (simulated in lockstep, since the common epoch in real
        time)."""
        ...

    def read(self, name: str) -> Record:
        """The latest value of a common-memory buffer."""
        ...

    def write(self, name: str, values: dict[str, Any]) -> None:
        """Writes a buffer as the operator (a Primitive command), traced."""
        ...

    def command(self, cmd: ServoCommand) -> None:
        """Sends a Servo command to the Job Assigner directly."""
        ...

    def run(self, duration: float) -> None:
        """Lets ``duration`` s pass (simulated, or on the wall clock); raises if a
        process failed."""
        ...

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """Brings the arm to a safe hold: in lockstep the servo holds the pose measured
        now for ``settle_s``; in real time the processes stop and the controller's
        watchdog sets the brakes."""
        ...

    @property
    def trace(self) -> Trace:
        """The timing trace so far (in real time, every OS process's, after the stop)."""
        ...


@contextmanager
def held_on_interrupt(system: System, settle_s: float = 1.0) -> Iterator[None]:
    """Ctrl-C (or SIGTERM, which the command line turns into it) inside the block brings
    the arm to a safe hold (:meth:`System.safe_hold`) before it propagates."""
    try:
        yield
    except KeyboardInterrupt:
        system.safe_hold(settle_s)
        raise
