"""Clock domains: which clock a time stamp was read from.

Every record's header carries the domain of the clock its writer stamped it with
(:attr:`jtservo.rcs.store.Record.clock`). An age, ``now − stamp``, means something only
when ``now`` is read from the same clock, so :meth:`Record.age` takes the reader's
domain and refuses another (:class:`ClockDomainError`) instead of computing a
difference between two clocks. One host's processes on a common epoch share a domain;
a lockstep run's simulated time is one; two hosts are two, unless a synchronised clock
(PTP) is declared as one.
"""

from __future__ import annotations

import hashlib
import platform
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

NS = 1_000_000_000


@dataclass(frozen=True)
class ClockDomain:
    """A clock that times are read from.

    Attributes:
        name: says which clock: ``simulated``, or ``monotonic:<boot id>:<epoch ns>``.
        id: the 63-bit code written into record headers (never 0, which means "never
            written").
    """

    name: str
    id: int = field(init=False, compare=False)

    def __post_init__(self) -> None:
        digest = hashlib.blake2b(self.name.encode(), digest_size=8).digest()
        object.__setattr__(self, "id", (int.from_bytes(digest, "little") >> 1) | 1)


#: The simulated time of a lockstep run (every process, device and the operator).
SIMULATED = ClockDomain("simulated")


@cache
def boot_id() -> str:
    """This host's boot (CLOCK_MONOTONIC restarts at each boot), or its name."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return platform.node()


def monotonic_domain(epoch_ns: int) -> ClockDomain:
    """The domain of this host's CLOCK_MONOTONIC counted from ``epoch_ns``."""
    return ClockDomain(f"monotonic:{boot_id()}:{epoch_ns}")


class Clock:
    """Seconds and nanoseconds since a common epoch on this host's CLOCK_MONOTONIC, which
    is system-wide: every OS process given the same epoch reads the same clock.

    Attributes:
        epoch_ns: the epoch, CLOCK_MONOTONIC ns.
        start_ns: what the clock reads at the epoch: 0, but for a test of a host whose
            clock differs from the others' (a deployment node's ``clock_offset_s``).
        domain: the clock domain of the times it reads.
    """

    def __init__(self, epoch_ns: int, offset_ns: int = 0) -> None:
        self.epoch_ns = epoch_ns
        self.start_ns = offset_ns
        self.domain = monotonic_domain(epoch_ns - offset_ns)

    def ns(self) -> int:
        """Now, ns since the epoch (plus the offset)."""
        return time.monotonic_ns() - self.epoch_ns + self.start_ns

    def now(self) -> float:
        """Now, s since the epoch."""
        return self.ns() / NS

    def sleep_until(self, t_ns: int) -> None:
        """Sleeps until ``t_ns`` (returns at once if it has passed)."""
        dt = t_ns - self.ns()
        if dt > 0:
            time.sleep(dt / NS)
