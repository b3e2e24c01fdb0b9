"""The control plane of a real-time run: children report ready, start together, stop,
and send their results or their error (with its type) to the parent.

Two interfaces, one per side, so that the executor does not depend on how the message
travels:

- :class:`ChildControl`, what a child sees: ``ready`` (with what the child wants the
  parent to know before the start: the hardening it got), ``wait_start`` (the common
  epoch, with a timeout), ``stopping`` (a stop was asked, or the parent is gone),
  ``done`` and ``failed``;
- :class:`Supervisor`, what the parent sees: ``spawn``, ``wait_ready``, ``release``,
  ``check``, ``stop``, ``kill``, and each child's :class:`~jtservo.rcs.process.State`.

:class:`PipeSupervisor` implements both on one host: a ``multiprocessing`` pipe per
child for the messages, a lock-free shared int for the stop, and the parent's pid for
its liveness. A network deployment implements them on its transport (Zenoh: queries and
liveliness tokens).
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from enum import StrEnum
from multiprocessing.connection import Connection
from typing import Any, Protocol

from jtservo.rcs.exceptions import ProcessFailedError, StartTimeoutError
from jtservo.rcs.process import State


class StartMethod(StrEnum):
    """How a child OS process is started (``multiprocessing``'s start methods)."""

    SPAWN = "spawn"  # a fresh interpreter: portable, the safe default
    FORK = "fork"  # a copy of the parent: fast, Linux and macOS
    FORKSERVER = "forkserver"


# -- messages ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Ready:
    """A child has built its processes and waits for the start.

    Attributes:
        pid: its OS process.
        info: what it tells the parent before the start (``{"hardening": Applied}``),
            or None.
    """

    pid: int
    info: Any = None


@dataclass(frozen=True)
class Start:
    """Every child starts on this common epoch (CLOCK_MONOTONIC ns), where its clock
    reads ``offset_ns`` (0 but in a test of a host whose clock differs)."""

    epoch_ns: int
    offset_ns: int = 0


@dataclass(frozen=True)
class Failure:
    """What went wrong in a child, for the parent: the error's type is kept, not only its
    traceback's text.

    Attributes:
        error_type: the exception's qualified name (``jtservo.rcs.exceptions.ReadTimeoutError``).
        message: ``str(exc)``.
        traceback: the formatted traceback.
    """

    error_type: str
    message: str
    traceback: str

    @classmethod
    def of(cls, exc: BaseException) -> Failure:
        """The failure an exception describes."""
        kind = type(exc)
        return cls(
            f"{kind.__module__}.{kind.__qualname__}",
            str(exc),
            "".join(traceback.format_exception(exc)),
        )


@dataclass(frozen=True)
class Done:
    """A child stopped as asked; its results (traces, statistics, logs)."""

    result: Any


Message = Ready | Start | Failure | Done


def failed(who: str, failure: Failure | str) -> ProcessFailedError:
    """The parent's error for a child's failure (or for a death without a word)."""
    if isinstance(failure, str):
        return ProcessFailedError(who, failure)
    return ProcessFailedError(who, failure.traceback, failure.error_type, failure.message)


# -- the child's side --------------------------------------------------------------------


class ChildControl(Protocol):
    """What a child of a real-time run sees of its parent."""

    def ready(self, info: Any = None) -> None:
        """Reports that the child is set up, with ``info`` for the parent (picklable)."""
        ...

    def wait_start(self, timeout_s: float) -> Start:
        """Waits for the start (the common epoch, CLOCK_MONOTONIC ns); returns it.

        Raises:
            StartTimeoutError: none came in ``timeout_s``, or the run was stopped first.
        """
        ...

    def stopping(self) -> bool:
        """True once a stop was asked, or the parent is gone."""
        ...

    def done(self, result: Any) -> None:
        """Sends the results after the stop."""
        ...

    def fail(self, exc: BaseException) -> None:
        """Sends an error to the parent (with its type)."""
        ...


class StopFlag:
    """A stop request every child polls: one int in shared memory, no lock.

    ``multiprocessing.Event`` takes a lock on every ``is_set``; a child killed while it
    holds that lock (SIGKILL is a failure this executor must survive) would leave the
    parent and every other child blocked on it for good. A plain shared int cannot.
    """

    def __init__(self, ctx: Any) -> None:
        self._flag = ctx.RawValue(ctypes.c_int, 0)

    def set(self) -> None:
        """Asks every child to stop."""
        self._flag.value = 1

    def is_set(self) -> bool:
        """True once a stop was asked."""
        return bool(self._flag.value)


class PipeControl:
    """The child's end of :class:`PipeSupervisor` (picklable with the child's args).

    The parent's death is seen through its pid (checked every 64th call of
    :meth:`stopping`, as it is a system call): a killed parent never sets the flag.
    """

    def __init__(self, conn: Connection, stop: StopFlag) -> None:
        self._conn = conn
        self._stop = stop
        self._ppid = 0
        self._calls = 0

    def ready(self, info: Any = None) -> None:
        self._ppid = os.getppid()
        self._conn.send(Ready(os.getpid(), info))

    def wait_start(self, timeout_s: float) -> Start:
        deadline = time.monotonic() + timeout_s
        while not self._conn.poll(0.05):
            if self._stop.is_set():
                raise StartTimeoutError("stopped before the start")
            if time.monotonic() > deadline:
                raise StartTimeoutError(f"no start from the parent in {timeout_s} s")
        msg = self._conn.recv()
        if not isinstance(msg, Start):
            raise StartTimeoutError(f"expected the start, got {type(msg).__name__}")
        return msg

    def stopping(self) -> bool:
        if self._stop.is_set():
            return True
        self._calls += 1
        return self._calls % 64 == 0 and os.getppid() != self._ppid

    def done(self, result: Any) -> None:
        self._conn.send(Done(result))

    def fail(self, exc: BaseException) -> None:
        try:
            self._conn.send(Failure.of(exc))
        except (OSError, ValueError):
            pass  # the parent is gone: nobody to tell


@contextmanager
def child_life(control: ChildControl) -> Iterator[None]:
    """A child's whole life: any error goes to the parent, with its type.

    Ctrl-C and SIGTERM (a terminal or a service manager signals the whole group) are
    left to the parent, which stops the children in order.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        yield
    except BaseException as exc:
        control.fail(exc)


# -- the parent's side -------------------------------------------------------------------


class Supervisor(Protocol):
    """What the parent of a real-time run sees of its children."""

    def spawn(self, name: str, main: Callable[..., None], args: tuple[Any, ...]) -> None:
        """Starts a child: ``main(control, *args)``, ``control`` its :class:`ChildControl`."""
        ...

    def wait_ready(self, timeout_s: float) -> None:
        """Waits until every child is ready.

        Raises:
            StartTimeoutError: a child was not ready in time.
            ProcessFailedError: a child failed while setting up.
        """
        ...

    def release(self, epoch_ns: int, offset_ns: int = 0) -> None:
        """Starts every child on the common epoch (their clocks reading ``offset_ns``)."""
        ...

    def ready_info(self) -> dict[str, Any]:
        """What each ready child sent with its ready message (those that sent any)."""
        ...

    def check(self) -> None:
        """Raises :class:`ProcessFailedError` if a child failed (the others run on: the
        caller stops them, in the order it wants, with :meth:`stop_some`)."""
        ...

    def stop_some(self, names: Iterable[str], timeout_s: float) -> ProcessFailedError | None:
        """Asks those children to stop and collects their results (:meth:`results`);
        returns the first failure among them (an error instead of results, or no stop
        in time), or None."""
        ...

    def results(self) -> dict[str, Any]:
        """The results collected so far, by child."""
        ...

    def stop(self, timeout_s: float) -> dict[str, Any]:
        """Stops every child, collects their results and tears down.

        Raises:
            ProcessFailedError: a child reported an error instead, or did not stop.
        """
        ...

    def kill(self, name: str) -> None:
        """Kills a child at once (failure injection: its board loses power)."""
        ...

    def teardown(self) -> None:
        """Stops and reaps every child, whatever state it is in (safe to call twice: a
        failed start, check or stop has already done it)."""
        ...


@dataclass
class _Child:
    name: str
    process: Any
    conn: Connection
    state: State = State.CREATED
    pid: int = 0
    result: Any = None
    info: Any = None


class PipeSupervisor:
    """:class:`Supervisor` for children on this host (``multiprocessing``).

    Args:
        start_method: "spawn", "fork" or "forkserver".
    """

    def __init__(self, start_method: str = "spawn") -> None:
        self.ctx: Any = mp.get_context(start_method)
        self.children: dict[str, _Child] = {}
        # A stop flag per child: the parent stops them in an order (the controllers
        # before the hardware, whose watchdog then sets the brakes).
        self._stops: dict[str, StopFlag] = {}

    def spawn(self, name: str, main: Callable[..., None], args: tuple[Any, ...]) -> None:
        parent, child = self.ctx.Pipe()
        self._stops[name] = StopFlag(self.ctx)
        control = PipeControl(child, self._stops[name])
        proc = self.ctx.Process(
            target=main, args=(control, *args), name=f"jtservo-{name}", daemon=True
        )
        proc.start()
        child.close()
        self.children[name] = _Child(name, proc, parent)

    def _receive(self, c: _Child) -> Message | str:
        """A child's message; a child that died without one (SIGKILL, a crash) says so."""
        try:
            msg: Message = c.conn.recv()
        except (EOFError, OSError):
            c.process.join(timeout=1)
            return f"died without a word (exit code {c.process.exitcode})"
        return msg

    def wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        try:
            for c in self.children.values():
                left = deadline - time.monotonic()
                if not c.conn.poll(max(left, 0.0)):
                    raise StartTimeoutError(f"{c.name} was not ready within {timeout_s} s")
                msg = self._receive(c)
                if isinstance(msg, str):
                    c.process.join(timeout=5)
                    raise failed(
                        c.name, f"exited with code {c.process.exitcode} before it was ready"
                    )
                if isinstance(msg, Failure):
                    c.state = State.FAILED
                    raise failed(c.name, msg)
                assert isinstance(msg, Ready)
                c.state, c.pid, c.info = State.READY, msg.pid, msg.info
        except BaseException:
            self.teardown()
            raise

    def release(self, epoch_ns: int, offset_ns: int = 0) -> None:
        for c in self.children.values():
            c.conn.send(Start(epoch_ns, offset_ns))
            c.state = State.RUNNING

    def ready_info(self) -> dict[str, Any]:
        return {n: c.info for n, c in self.children.items() if c.info is not None}

    def check(self) -> None:
        for c in self.children.values():
            if c.state is State.RUNNING and c.conn.poll(0):
                msg = self._receive(c)
                if isinstance(msg, Done):
                    c.result, c.state = msg.result, State.STOPPED
                    continue
                c.state = State.FAILED
                raise failed(c.name, msg if isinstance(msg, Failure | str) else repr(msg))

    def stop_some(self, names: Iterable[str], timeout_s: float) -> ProcessFailedError | None:
        chosen = [self.children[n] for n in names if n in self.children]
        for c in chosen:
            self._stops[c.name].set()
        deadline = time.monotonic() + timeout_s
        failure: ProcessFailedError | None = None
        for c in chosen:
            if c.state is not State.RUNNING:
                continue
            if c.conn.poll(max(deadline - time.monotonic(), 0.0)):
                msg = self._receive(c)
                if isinstance(msg, Done):
                    c.result, c.state = msg.result, State.STOPPED
                else:
                    c.state = State.FAILED
                    error = msg if isinstance(msg, Failure | str) else repr(msg)
                    failure = failure or failed(c.name, error)
            else:
                c.state = State.FAILED
                failure = failure or failed(c.name, "did not stop in time")
        return failure

    def results(self) -> dict[str, Any]:
        return {n: c.result for n, c in self.children.items() if c.result is not None}

    def stop(self, timeout_s: float) -> dict[str, Any]:
        try:
            failure = self.stop_some(list(self.children), timeout_s)
        finally:
            self.teardown()
        if failure:
            raise failure
        return self.results()

    def kill(self, name: str) -> None:
        c = self.children[name]
        c.process.kill()
        c.process.join(timeout=5)
        c.state = State.KILLED

    def teardown(self) -> None:
        """Stops and reaps every child, whatever state it is in."""
        for flag in self._stops.values():
            flag.set()
        for c in self.children.values():
            c.conn.close()  # a child still waiting for the start sees EOF and exits
        for c in self.children.values():
            c.process.join(timeout=5)
            if c.process.is_alive():
                c.process.kill()
                c.process.join(timeout=5)
