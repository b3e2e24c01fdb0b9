"""Ctrl-C (and SIGTERM) at a safe point of a simulation.

A ``KeyboardInterrupt`` raised in the middle of a lockstep instant could leave a process
half-way through its cycle (its generator closed, its writes half-committed), and the
safe hold that follows would run on that state. With :func:`install`, the signal only
marks a stop while a lockstep run is in progress; the executor raises it between two
instants (:func:`check`), where every process is consistent. Outside a run the signal
raises at once, as usual; a second signal before the first was taken also raises at once.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

_pending = False
_active = 0
_idle_ignores = False
#: A pool worker's stop request from its parent (:data:`STOP_SIGNAL`) came: the episode
#: running stops at its next safe point, and no new one starts.
_stop_requested = False
#: The signal a parent sends its pool workers to stop them (not SIGINT: a worker the
#: terminal signalled too must not take a second interrupt while its arm holds).
STOP_SIGNAL = signal.SIGUSR1


def _handler(signum: int, frame: FrameType | None) -> None:
    global _pending
    if _active and not _pending:
        _pending = True
        return
    if not _active and _idle_ignores:
        return  # a pool worker between trials: its parent stops the pool
    _pending = False
    raise KeyboardInterrupt


def _stop_handler(signum: int, frame: FrameType | None) -> None:
    global _pending, _stop_requested
    if not _stop_requested and _active:
        _pending = True  # taken at the next safe point, once
    _stop_requested = True


def stop_requested() -> bool:
    """True once this process's parent asked it to stop (:data:`STOP_SIGNAL`)."""
    return _stop_requested


def install(idle_ignores: bool = False) -> Callable[[], None]:
    """Routes SIGINT and SIGTERM through the safe-point handler (main thread only);
    returns a function that puts the previous handlers back.

    Args:
        idle_ignores: outside a simulation, ignore the signal instead of raising (a
            worker process whose parent handles the stop).
    """
    global _idle_ignores
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    _idle_ignores = idle_ignores
    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    if idle_ignores:  # a pool worker: its parent's stop request
        old[STOP_SIGNAL] = signal.signal(STOP_SIGNAL, _stop_handler)

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore


@contextmanager
def simulating() -> Iterator[None]:
    """Marks a simulation in progress: a signal now waits for :func:`check`."""
    global _active
    _active += 1
    try:
        yield
    finally:
        _active -= 1
    if _active == 0 and _pending:  # it came during the last instant: raise it now
        _take()


def check() -> None:
    """Raises the pending ``KeyboardInterrupt``, if a signal came."""
    if _pending:
        _take()


def _take() -> None:
    """Raises the pending stop; a parent's stop request after it is not taken again (the
    arm is holding by then)."""
    global _pending, _stop_requested
    _pending = False
    if _idle_ignores:  # a pool worker: its stop is taken
        _stop_requested = True
    raise KeyboardInterrupt
