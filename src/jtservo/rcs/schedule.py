"""One processor's scheduling: triggers, round-robin order, releases, overruns, jitter.

Both executors use it, so the lockstep simulation and the real-time run schedule the same
way; only the clock and the cost of a cycle differ.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from jtservo.rcs.config import ProcessorSpec, RcsConfig, to_ns
from jtservo.rcs.process import Free, OnNew, Period
from jtservo.rcs.store import Store

_PERIOD, _ON_NEW, _FREE = 0, 1, 2


def _kind(trigger: object) -> int:
    if isinstance(trigger, Period):
        return _PERIOD
    if isinstance(trigger, OnNew):
        return _ON_NEW
    if isinstance(trigger, Free):
        return _FREE
    return -1  # never ready


@dataclass
class ProcessStats:
    """Per-process counts and the release jitter of periodic processes (start − release, ns).

    An overrun is a periodic run that finished after its next release, or a run on new
    data that found more than one new value (it missed one: it could not keep up).
    ``skipped`` counts the releases or values missed.
    """

    runs: int = 0
    overruns: int = 0
    skipped: int = 0
    jitter_ns: list[int] = field(default_factory=list)


class ProcessorSchedule:
    """Picks the next process to run on one processor.

    Args:
        spec: the processor.
        config: the whole allocation (for each process's trigger).
        store: common memory, for "new data" triggers.
        active: tells whether a process is active now.
    """

    def __init__(
        self,
        spec: ProcessorSpec,
        config: RcsConfig,
        store: Store,
        active: Callable[[str], bool],
    ) -> None:
        self.name = spec.name
        self.members = spec.processes
        self.store = store
        self.active = active
        self.killed: set[str] = set()
        self._trig = {n: config.processes[n].trigger for n in self.members}
        self._period = {
            n: (to_ns(t.period_s), to_ns(t.phase_s))
            for n, t in self._trig.items()
            if isinstance(t, Period)
        }
        self._release = {n: ph for n, (_, ph) in self._period.items()}
        self._seen = dict.fromkeys(self.members, 0)
        # The trigger of each member as (name, kind, buffer): the hot loop's form of it
        # (kinds: _PERIOD, _ON_NEW, _FREE).
        self._kinds = tuple(
            (n, _kind(t), t.buffer if isinstance(t, OnNew) else "") for n, t in self._trig.items()
        )
        self._rr = 0
        self._pending_release: dict[str, int] = {}
        self.stats: Mapping[str, ProcessStats] = {n: ProcessStats() for n in self.members}

    def _skip_inactive(self, name: str, now: int) -> None:
        # An inactive periodic process keeps its phase but does not pile up missed releases.
        if name in self._period:
            period, _ = self._period[name]
            rel = self._release[name]
            if now >= rel:
                self._release[name] = rel + period * ((now - rel) // period + 1)
        trig = self._trig[name]
        if isinstance(trig, OnNew):
            self._seen[name] = self.store.seq(trig.buffer)

    def begin(self, start_ns: int) -> None:
        """Counts the periodic releases from ``start_ns`` (the clock's reading at the
        start) instead of 0."""
        self._release = {n: ph + start_ns for n, (_, ph) in self._period.items()}

    def pick(self, now: int) -> str | None:
        """The next process to start at ``now`` (ns), in round-robin order, or None."""
        kinds, killed, active = self._kinds, self.killed, self.active
        n = len(kinds)
        for k in range(n):
            i = (self._rr + k) % n
            name, kind, buffer = kinds[i]
            if killed and name in killed:
                continue
            if not active(name):
                self._skip_inactive(name, now)
                continue
            if kind == _PERIOD:
                ready = now >= self._release[name]
            elif kind == _ON_NEW:
                ready = self.store.seq(buffer) != self._seen[name]
            else:
                ready = kind == _FREE
            if ready:
                self._rr = (i + 1) % n
                self._started(name, now)
                return name
        return None

    def _started(self, name: str, now: int) -> None:
        st = self.stats[name]
        st.runs += 1
        trig = self._trig[name]
        if isinstance(trig, OnNew):
            seq = self.store.seq(trig.buffer)
            missed = seq - self._seen[name] - 1
            if self._seen[name] and missed > 0:
                st.overruns += 1
                st.skipped += missed
            self._seen[name] = seq
        elif name in self._period:
            period, _ = self._period[name]
            rel = self._release[name]
            st.jitter_ns.append(now - rel)
            missed = (now - rel) // period  # releases that passed while it waited
            st.skipped += missed
            self._release[name] = rel + period * (missed + 1)
            self._pending_release[name] = self._release[name]

    def finished(self, name: str, now: int) -> None:
        """Books the end of a run: a periodic run that ends after its next release overran."""
        deadline = self._pending_release.pop(name, None)
        if deadline is not None and now > deadline:
            self.stats[name].overruns += 1

    def waiting(self) -> list[tuple[str, int]]:
        """(buffer, the write count last seen) of each active process that waits for new
        data, in the processor's declared order (an idle processor sleeps on the first,
        the process that comes first in its chain, and looks at the others)."""
        return [
            (trig.buffer, self._seen[n])
            for n in self.members
            if isinstance(trig := self._trig[n], OnNew) and n not in self.killed and self.active(n)
        ]

    def next_release(self, now: int) -> int | None:
        """The earliest future release of an active periodic process, ns, or None."""
        best = None
        release, killed = self._release, self.killed
        for n in self._period:
            t = release[n]
            if t > now and (best is None or t < best) and n not in killed and self.active(n):
                best = t
        return best
