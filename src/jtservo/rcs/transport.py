"""How a process opens common memory: a transport spec, made by the parent, that each
child (on this host or another) uses to build its own :class:`~jtservo.rcs.store.Store`.

A spec is a small picklable value; opening it is the child's business, so an executor
hands its children the same spec whatever carries the records: one host's shared
memory now (:class:`~jtservo.rcs.store.SharedMemoryTransport`), Zenoh between hosts
next. The store contract tests run against every store a transport gives.
"""

from __future__ import annotations

from typing import Protocol

from jtservo.rcs.clock import ClockDomain
from jtservo.rcs.store import SharedMemoryTransport, Store


class Transport(Protocol):
    """A picklable spec of common memory."""

    def connect(self, clock: ClockDomain | None = None) -> Store:
        """The store, in the process that calls it; its writes are stamped on ``clock``
        (set it later, when the run's epoch is known, if None)."""
        ...


__all__ = ["SharedMemoryTransport", "Transport"]
