"""An episode's record written by an OS process of its own, beside the simulation.

As ``ros2 bag record`` runs beside a ROS 2 system, a lockstep episode's record can be
encoded and written by another process while the simulation goes on. Encoding a
trial's messages (about 12,500: every common-memory write as its ``/rcs`` record and
its ROS 2 views, the plant's truth at every tick, the frames and markers) costs about
as much CPU time as the rest of the trial; on a 2-core machine running one simulation
the second core is otherwise idle.

The simulation keeps only what the recorder would have read: each common-memory
write's bytes (the store never writes a record again, so it is read as it is) and, at
each tick, the plant's state the recorder reads (q, q̇, the applied torque, the tool,
the force sensor, the moving geoms' poses). These go in batches over a pipe; the
recorder process runs the same encoders (:class:`~jtservo.record.system.SystemChannels`)
on them in the same order, so the file is the one an in-process
:class:`~jtservo.record.system.SystemRecorder` writes, message for message.

Failures: the simulation never waits on the recorder (a thread of its process sends
the batches) except where a pool merges an episode's file: it then waits for the file,
at most :data:`CLOSE_TIMEOUT_S`. If the recorder process dies, fails or does not answer
by then, the simulation's process, which keeps what it sent until the file is closed,
writes the whole file itself (the same file; it says so once, as a warning), and the
recorder is stopped. The recorder ignores Ctrl-C (the terminal sends it to the whole
process group): the simulation's hold comes first, and the record is finished after
it, as in one process.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import queue
import signal
import threading
import time
import warnings
from collections import deque
from collections.abc import Collection
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from jtservo.rcs import interrupt
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.trace import Trace
from jtservo.record import scene3d
from jtservo.record.system import Segment, SystemChannels, write_trace
from jtservo.record.writer import RunWriter

#: Events (writes and ticks) per batch sent to the recorder.
BATCH = 1500
#: What the simulation keeps of an episode's record for the fallback, bytes (about 12 MB
#: for a catch trial, its camera images most of it); past it, a recorder that fails
#: loses the episode's file (the pool then marks its segment ``lost``).
KEEP_BYTES = 1 << 30
#: How long a merge waits for the recorder to finish an episode's file before writing
#: it itself, s (a catch trial's takes well under a second after the trial).
CLOSE_TIMEOUT_S = 120.0
#: How long the recorder process may take to start and load its imports, s.
START_TIMEOUT_S = 60.0


class RecorderProcess:
    """The recorder: a spawned OS process that writes one episode's file at a time.

    One serves a process's episodes in turn (a pool's in-process loop); :meth:`stop`
    ends it, and it ends by itself when its parent goes (its pipe closes).
    """

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_serve, args=(child,), name="jtservo-recorder", daemon=True)
        self._proc.start()
        child.close()
        self._started = time.monotonic()
        self.failed: str | None = None
        # The simulation hands its batches to a thread that sends them: it never waits
        # on the pipe (the recorder may still be loading, or a batch behind).
        self._queue: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._sender = threading.Thread(target=self._send_loop, name="jtservo-record-send")
        self._sender.daemon = True
        self._sender.start()
        #: Files asked to close whose answer is not taken yet, in order.
        self.pending: deque[BackgroundRecorder] = deque()

    @property
    def alive(self) -> bool:
        """True while the process runs and has not failed."""
        return self.failed is None and self._proc.is_alive()

    def send(self, msg: tuple[Any, ...]) -> None:
        """Queues a command for the recorder (never waits)."""
        if self.failed is None:
            self._queue.put(msg)

    def _send_loop(self) -> None:
        while (msg := self._queue.get()) is not None:
            if self.failed is not None:
                continue
            try:
                self._conn.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))
            except (OSError, ValueError) as exc:  # BrokenPipeError: it is gone
                self.failed = f"the recorder process is gone ({type(exc).__name__})"

    def reply(self, timeout_s: float) -> tuple[Any, ...] | None:
        """The recorder's answer to the last command that asks for one, or None (it died,
        or said nothing for ``timeout_s``, or ``timeout_s`` after it started if it is
        still loading); marks it failed then."""
        deadline = time.monotonic() + timeout_s
        while self.failed is None:
            try:
                if self._conn.poll(0.2):
                    return pickle.loads(self._conn.recv_bytes())
            except (EOFError, OSError) as exc:
                self.failed = f"the recorder process is gone ({type(exc).__name__})"
                break
            if not self._proc.is_alive():
                self.failed = f"the recorder process died (exit code {self._proc.exitcode})"
            elif time.monotonic() > max(deadline, self._started + START_TIMEOUT_S):
                self.failed = f"the recorder process did not answer in {timeout_s:g} s"
        return None

    def settle(self, paths: Collection[str] | None = None) -> None:
        """Waits until every file asked to close (or those of ``paths``, and the ones
        asked before them) is whole: the recorder's or, where it failed, written here.
        A Ctrl-C meanwhile waits."""
        with interrupt.simulating():
            n = len(self.pending)
            if paths is not None:
                n = max((i + 1 for i, r in enumerate(self.pending) if r.path in paths), default=0)
            for _ in range(n):
                self.pending.popleft()._settle()

    def stop(self) -> None:
        """Ends the process once its files are whole (it is killed if it does not end
        10 s after)."""
        self.settle()
        self.send(("exit",))
        self._queue.put(None)
        self._sender.join(10.0)
        self._proc.join(10.0)
        self.kill()

    def kill(self) -> None:
        """Ends the process now (a failed one: nothing it does counts any more)."""
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        self.failed = self.failed or "stopped"
        self._queue.put(None)
        self._sender.join(10.0)
        self._conn.close()


class BackgroundRecorder:
    """A lockstep system's record, written by a :class:`RecorderProcess` (the face of
    :class:`~jtservo.record.system.SystemRecorder`: hooked to the system's store and
    tick recorders at construction; :meth:`write_points`, :meth:`finish`, then
    :meth:`close`).

    Args:
        process: the recorder.
        path: the episode's own file (the pool merges it into the run record).
        segment: its segment (``offset_ns`` 0 for a file of its own).
        system: the :class:`~jtservo.system.LockstepSystem`.
        truth: record the plant's state every controller tick.
    """

    def __init__(
        self,
        process: RecorderProcess,
        path: str | Path,
        segment: Segment,
        system: Any,
        truth: bool = True,
    ) -> None:
        self.process = process
        #: The file.
        self.path = str(path)
        self.system = system
        plant = system.plant
        ft = plant.has_sensor("ft_force")
        self._ft = ft
        self._moving = scene3d.scene_geoms(plant.model)[2]  # as SystemChannels.moving
        seg = (segment.name, segment.kind, segment.offset_ns)
        schemas = dict(system.store.schemas)
        #: Every command sent, kept until the file is closed (the fallback replays them;
        #: None past KEEP_BYTES).
        opening = ("open", str(path), seg, schemas, plant.model, ft)
        self._sent: list[tuple[Any, ...]] | None = [opening]
        self._events: list[tuple[Any, bytes]] = []
        self._event_bytes = self._kept_bytes = 0
        self.process.send(opening)
        #: Why this process wrote the file itself, if it did (None: the recorder did).
        self.fallback: str | None = None
        self.result: dict[str, Any] = {}
        self.finished = self.closed = False
        system.store.taps.append(self._on_write)
        if truth:
            system.recorders.append(self._on_tick)

    def _on_write(self, name: str, rec: np.ndarray) -> None:
        raw = rec.tobytes()
        self._events.append((name, raw))
        self._event_bytes += len(raw)
        if len(self._events) >= BATCH:
            self._flush()

    def _on_tick(self, t_s: float, plant: Any) -> None:
        parts = [plant.q, plant.qd, plant.commanded_torque, plant.tool_position]
        if self._ft:
            parts += [plant.sensor_mean("ft_force"), plant.sensor_mean("ft_torque")]
        if self._moving:
            data = plant.data
            parts += [data.geom_xpos[self._moving].ravel(), data.geom_xmat[self._moving].ravel()]
        raw = np.concatenate(parts).tobytes()
        self._events.append((t_s, raw))
        self._event_bytes += len(raw)
        if len(self._events) >= BATCH:
            self._flush()

    def _flush(self) -> None:
        if self._events:
            msg = ("events", self._events)
            self._events = []
            self._keep(msg, self._event_bytes)
            self._event_bytes = 0
            self.process.send(msg)

    def _keep(self, msg: tuple[Any, ...], nbytes: int) -> None:
        if self._sent is None:
            return
        self._kept_bytes += nbytes
        if self._kept_bytes > KEEP_BYTES:  # a long episode: no fallback for it
            self._sent = None
        else:
            self._sent.append(msg)

    def write_points(self, topic: str, t_s: np.ndarray, p: np.ndarray) -> None:
        """Writes a path (N,) s, (N, 3) world m, as PointStamped messages."""
        self._flush()
        # Copies: the sending thread pickles them later.
        msg = ("points", topic, np.array(t_s, dtype=float), np.array(p, dtype=float))
        self._keep(msg, msg[2].nbytes + msg[3].nbytes)
        self.process.send(msg)

    def finish(self) -> None:
        """Sends the timing trace and detaches from the system."""
        if self.finished:
            return
        self.finished = True
        store, recorders = self.system.store, self.system.recorders
        if self._on_write in store.taps:
            store.taps.remove(self._on_write)
        if self._on_tick in recorders:
            recorders.remove(self._on_tick)
        self._flush()
        msg = ("trace", list(self.system.trace.events))
        self._keep(msg, 40 * len(msg[1]))
        self.process.send(msg)

    def close(self, wait: bool = True) -> None:
        """Ends the file: waits until it is whole (written by the recorder or, if it
        failed, here), or with ``wait`` False only asks, and the file is whole once
        :meth:`RecorderProcess.settle` returns (the next episode runs meanwhile). Safe
        to call twice."""
        if self.closed:
            return
        self.finish()
        self.closed = True
        self.process.send(("close",))
        self.process.pending.append(self)
        if wait:
            self.process.settle()

    def _settle(self) -> None:
        """Takes the recorder's answer to this file's close (the next one it owes)."""
        answer = self.process.reply(CLOSE_TIMEOUT_S)
        if answer is not None and answer[0] == "closed":
            self._sent = []
            return
        if answer is not None:  # ("error", type, message): the recorder failed on it
            self.fallback = f"the recorder process failed: {answer[1]}: {answer[2]}"
            self.process.failed = self.fallback
        else:
            self.fallback = self.process.failed
        self.process.kill()  # no second writer of the file, however it stopped
        sent, self._sent = self._sent, []
        if sent is None:  # too long to keep: the file is as far as the recorder got
            warnings.warn(f"{self.fallback}; this episode's record is cut", RuntimeWarning, 3)
            return
        warnings.warn(
            f"{self.fallback}; this episode's record is written by the simulation's process",
            RuntimeWarning,
            3,
        )
        _Session.replay(sent)


class _Session:
    """The recorder's side of one file: the commands applied in order."""

    def __init__(
        self,
        path: str,
        seg: tuple[str, str, int],
        schemas: dict[str, RecordSchema],
        model: Any,
        ft: bool,
    ) -> None:
        self.writer = RunWriter(path)
        self.segment = Segment(*seg)
        self.channels = SystemChannels(self.writer, self.segment, schemas, model, ft)
        self._dtypes = {n: s.dtype for n, s in schemas.items()}
        self._ft = ft
        moving = self.channels.moving
        self._moving = moving
        # What on_tick reads of a plant, filled from each tick's vector.
        self._data = SimpleNamespace(
            geom_xpos=np.zeros((model.ngeom, 3)), geom_xmat=np.zeros((model.ngeom, 9))
        )
        self._plant = SimpleNamespace(model=model, data=self._data)
        self._sensor: dict[str, np.ndarray] = {}
        self._plant.sensor_mean = self._sensor.__getitem__

    def events(self, events: list[tuple[Any, bytes]]) -> None:
        on_write, on_tick, dtypes = self.channels.on_write, self.channels.on_tick, self._dtypes
        for key, raw in events:
            if isinstance(key, str):
                on_write(key, np.frombuffer(raw, dtype=dtypes[key]))
            else:
                on_tick(key, self._tick_state(raw))

    def _tick_state(self, raw: bytes) -> Any:
        v = np.frombuffer(raw, dtype=np.float64)
        p = self._plant
        p.q, p.qd, p.commanded_torque, p.tool_position = v[0:7], v[7:14], v[14:21], v[21:24]
        i = 24
        if self._ft:
            self._sensor["ft_force"], self._sensor["ft_torque"] = v[24:27], v[27:30]
            i = 30
        n = len(self._moving)
        if n:
            self._data.geom_xpos[self._moving] = v[i : i + 3 * n].reshape(n, 3)
            self._data.geom_xmat[self._moving] = v[i + 3 * n : i + 12 * n].reshape(n, 9)
        return p

    def apply(self, msg: tuple[Any, ...]) -> None:
        op = msg[0]
        if op == "events":
            self.events(msg[1])
        elif op == "points":
            self.channels.write_points(msg[1], msg[2], msg[3])
        elif op == "trace":
            write_trace(self.writer, self.segment, Trace(events=msg[1]))
        else:
            raise ValueError(f"unknown recorder command '{op}'")

    @staticmethod
    def replay(sent: list[tuple[Any, ...]]) -> None:
        """Writes a whole file from the commands sent for it (``open`` first)."""
        session = _Session(*sent[0][1:])
        try:
            for msg in sent[1:]:
                session.apply(msg)
        finally:
            session.writer.close()


def _serve(conn: Any) -> None:
    """The recorder process's loop: files one at a time, until ``exit`` or the pipe
    closes (the parent is gone: the open file is closed as far as it got)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    session: _Session | None = None
    error: tuple[str, str] | None = None
    try:
        while True:
            try:
                msg = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):
                return
            op = msg[0]
            if op == "exit":
                return
            if op == "open":
                error = None
                try:
                    session = _Session(*msg[1:])
                except Exception as exc:  # told at close; the parent writes it
                    session, error = None, (type(exc).__name__, str(exc))
            elif op == "close":
                answer: tuple[Any, ...] = ("closed",)
                try:
                    if session is not None:
                        session.writer.close()
                except Exception as exc:
                    error = error or (type(exc).__name__, str(exc))
                if error is not None:
                    answer = ("error", *error)
                session = None
                conn.send_bytes(pickle.dumps(answer))
            elif session is not None and error is None:
                try:
                    session.apply(msg)
                except Exception as exc:
                    error = (type(exc).__name__, str(exc))
    finally:
        if session is not None:
            session.writer.close()


__all__ = ["BackgroundRecorder", "RecorderProcess"]
