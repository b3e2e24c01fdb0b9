"""One episode runner for every experiment (dm_control composer's lifecycle is the model).

An :class:`Episode` is one simulation of an experiment: its setup (the config, the
"real" arm, the scene), what happens when it starts (:meth:`~Episode.initialize`) and
after each controller tick (:meth:`~Episode.after_tick`, the judge's eyes), how it
advances (:meth:`~Episode.step`: a stretch of time, or one Primitive motion), when it
ends (:meth:`~Episode.should_end`) and what it measured (:meth:`~Episode.result`).

The runner alone owns the rest, the same for every experiment:

- building the system, in lockstep (:class:`~jtservo.system.LockstepSystem`) or in real
  time (:class:`~jtservo.system.RealtimeSystem`);
- the run record: a segment of the run's :class:`~jtservo.record.system.RunRecord`, a
  file of the episode's own (a pool worker's, merged by the parent), or, in real time,
  every OS process's writes merged after the stop;
- Ctrl-C and SIGTERM: the signal lands between two instants, the episode lets go of
  what it holds (:meth:`~Episode.on_interrupt`), the arm comes to a safe hold and the
  record is still written;
- progress, and worker pools for many episodes (:func:`run_pool`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import tempfile
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jtservo.exceptions import JtservoError
from jtservo.rcs import interrupt
from jtservo.rcs.exceptions import ProcessFailedError
from jtservo.record.background import BackgroundRecorder, RecorderProcess
from jtservo.record.exceptions import RecordError
from jtservo.record.system import (
    PathRecorder,
    RunRecord,
    Segment,
    SystemRecorder,
    merge_parts,
    parts_folder,
    recording,
    write_plant_log,
    write_scene,
    write_trace,
)
from jtservo.record.writer import RunWriter
from jtservo.robot.spec import ArmSpec
from jtservo.servo.processes import warm_up
from jtservo.sim.board import BallRolls
from jtservo.sim.plant import Plant, Scene
from jtservo.sim.viewer import ArmViewer
from jtservo.system import (
    LockstepSystem,
    RealtimeSystem,
    System,
    SystemConfig,
    held_on_interrupt,
)
from jtservo.system.deployed import DeployedSystem
from jtservo.system.deployment import Deployment
from jtservo.system.realtime import Referee

#: A progress callback: (done, total) in the episode's units.
Progress = Callable[[float, float], None]


@dataclass(frozen=True)
class Setup:
    """What an episode runs on.

    Attributes:
        config: the process config.
        arm: the "real" arm (its masses differ from the controller's model).
        scene: what is around the arm, or None.
        start_q: the arm's joint angles at the start, rad (None: the ready pose).
        log_plant: keep the plant's truth at every tick in the system's log.
        rolls: when the ball is released down the board (the scene must have it).
        referee: in real time, evaluation run in the plant's OS process every tick.
    """

    config: SystemConfig
    arm: ArmSpec
    scene: Scene | None = None
    start_q: tuple[float, ...] | None = None
    log_plant: bool = True
    rolls: BallRolls | None = None
    referee: Referee | None = None


class Episode(ABC):
    """One simulation of an experiment (see the module).

    Attributes:
        name: the record segment's name (unique in a run).
        kind: the segment's kind (which figures are drawn from it).
        interrupted: set by the runner when Ctrl-C stopped the episode (a real-time
            episode's result is still taken then).
        recorded: set by the runner when the episode is recorded (before ``setup``).
    """

    name: str = "episode"
    kind: str = ""
    interrupted: bool = False
    recorded: bool = False

    @property
    def label(self) -> str:
        """How an error names the episode (default: its name)."""
        return self.__dict__.get("label", self.name)

    @label.setter
    def label(self, value: str) -> None:
        self.__dict__["label"] = value

    @abstractmethod
    def setup(self) -> Setup:
        """The config, arm and scene (called once, first, in the process that runs it)."""

    def info(self) -> dict[str, Any]:
        """The episode's settings, for the record segment's beginning."""
        return {}

    def initialize(self, system: System) -> None:  # noqa: B027 - optional hook
        """What happens at the start: commands, checks, the first motions."""

    def after_tick(self, t: float, plant: Plant) -> None:  # noqa: B027 - optional hook
        """Called at every controller tick of a lockstep run, before its physics step,
        with the plant's truth (never the controller's)."""

    @abstractmethod
    def step(self, system: System) -> None:
        """One step of the episode: a stretch of time, or one Primitive motion."""

    @abstractmethod
    def should_end(self, system: System) -> bool:
        """True when the episode is over."""

    def progress(self) -> tuple[float, float] | None:
        """(done, total) after a step, in the episode's units, or None."""
        return None

    @abstractmethod
    def result(self, system: System) -> Any:
        """What the episode measured: a value with ``summary()`` (JSON-ready)."""

    def on_interrupt(self) -> None:  # noqa: B027 - optional hook
        """Lets go of what the episode holds before the safe hold (a hand on the arm)."""

    def record_extra(self, recorder: PathRecorder) -> None:  # noqa: B027 - optional hook
        """Writes channels of the episode's own into its record (paths, goals)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Frees what the episode opened (cameras, videos), however it ended."""


def summary_of(result: Any) -> dict[str, Any]:
    """A result's JSON-ready summary (its ``summary()``, or the mapping itself)."""
    summary = getattr(result, "summary", None)
    return dict(summary()) if callable(summary) else dict(result)


def _has_after_tick(episode: Episode) -> bool:
    return type(episode).after_tick is not Episode.after_tick


@contextmanager
def _let_go(episode: Episode) -> Iterator[None]:
    """On Ctrl-C, the episode lets go first; the safe hold around it follows."""
    try:
        yield
    except KeyboardInterrupt:
        episode.interrupted = True
        episode.on_interrupt()
        raise


def _drive(episode: Episode, system: System, progress: Progress | None) -> None:
    """The episode's lifecycle on a built system: initialise, then step to its end."""
    episode.initialize(system)
    while not episode.should_end(system):
        episode.step(system)
        done = episode.progress()
        if progress is not None and done is not None:
            progress(*done)


_live_view = False


def show_live(on: bool = True) -> None:
    """Every episode of this process from now on shows its arm in MuJoCo's viewer
    (``--viewer``; :class:`~jtservo.sim.viewer.ArmViewer`): a lockstep one paced to real
    time, a real-time one from its plant's process."""
    global _live_view
    _live_view = on


def lockstep_system(setup: Setup) -> LockstepSystem:
    """The lockstep system an episode's setup asks for (the plant built, reset to the
    start pose; a board scene's camera built by the system)."""
    config = setup.config
    plant = Plant(setup.arm, config.rcs.step_s, setup.scene)
    if setup.start_q is not None:
        plant.reset(setup.start_q)
    return LockstepSystem(config, plant, log_plant=setup.log_plant, rolls=setup.rolls)


def run_episode(
    episode: Episode,
    record: RunRecord | None = None,
    progress: Progress | None = None,
    *,
    record_file: str | Path | None = None,
    realtime: bool = False,
    start_method: str = "spawn",
    deployment: Deployment | None = None,
    listen: tuple[str, ...] = (),
    recorder: RecorderProcess | None = None,
) -> Any:
    """Runs one episode to its end and returns its result.

    Args:
        episode: the episode.
        record: record it as a segment of this run record.
        progress: called after each step with the episode's (done, total).
        record_file: record it in a file of its own instead (a pool worker's).
        realtime: every processor and the plant as OS processes, on the wall clock.
        start_method: how the real-time OS processes start.
        deployment: in real time, spread the boards over these nodes (Zenoh between
            them) instead of one host's shared memory.
        listen: with a deployment, where the operator's session also listens.
        recorder: with ``record_file``, the OS process that writes it, beside the
            simulation (:mod:`jtservo.record.background`); None: this one. The file
            is whole once ``recorder.settle()`` returns.

    Raises:
        KeyboardInterrupt: after Ctrl-C, once the arm holds and the record is written.
    """
    episode.recorded = record is not None or record_file is not None
    if realtime:
        return _run_realtime(episode, record, progress, start_method, deployment, listen)
    system = lockstep_system(episode.setup())
    viewer = ArmViewer(system.plant.model, system.plant.data) if _live_view else None
    if viewer is not None:
        system.recorders.append(viewer)
    file_recorder: SystemRecorder | BackgroundRecorder | None = None
    if record_file is not None:
        seg = Segment(episode.name, episode.kind, 0)
        if recorder is not None and recorder.alive:
            file_recorder = BackgroundRecorder(recorder, record_file, seg, system)
        else:
            file_recorder = SystemRecorder(RunWriter(record_file), seg, system)
    try:
        live = recording(record, system, episode.name, episode.kind, episode.info())
        with live as rec, held_on_interrupt(system), _let_go(episode):
            if _has_after_tick(episode):
                system.recorders.append(episode.after_tick)
            _drive(episode, system, progress)
            result = episode.result(system)
            if rec is not None:
                rec.result.update(summary_of(result))
                episode.record_extra(rec)
    finally:
        episode.close()
        system.close()
        if viewer is not None:
            viewer.close()
        if file_recorder is not None:
            try:
                file_recorder.finish()
                episode.record_extra(file_recorder)
            finally:  # whatever came: a whole file to merge
                if isinstance(file_recorder, BackgroundRecorder):
                    file_recorder.close(wait=False)  # whole once recorder.settle() returns
                else:
                    file_recorder.close()
    return result


def _run_realtime(
    episode: Episode,
    record: RunRecord | None,
    progress: Progress | None,
    start_method: str,
    deployment: Deployment | None = None,
    listen: tuple[str, ...] = (),
) -> Any:
    """A real-time episode: the OS processes start, the episode runs on the wall clock,
    they stop (after Ctrl-C too: the controller's watchdog then sets the brakes), and
    the record is made from what every OS process recorded."""
    setup = episode.setup()
    parts = None if record is None else parts_folder(record)
    system: RealtimeSystem | DeployedSystem
    common: dict[str, Any] = {
        "arm": setup.arm,
        "start_method": start_method,
        "record_dir": parts,
        "scene": setup.scene,
        "start_q": setup.start_q,
        "rolls": setup.rolls,
        "referee": setup.referee,
        "viewer": _live_view,  # shown from the plant's process
    }
    if deployment is None:
        system = RealtimeSystem(setup.config, **common)
    else:  # its credentials beside the record: <out>/credentials/
        creds = None if record is None else record.path.parent / "credentials"
        system = DeployedSystem(
            setup.config, deployment, listen=listen, credentials_dir=creds, **common
        )
    result: Any = None
    failed = False
    try:
        try:
            system.start()
            _drive(episode, system, progress)
        except KeyboardInterrupt:
            episode.interrupted = True
            episode.on_interrupt()
        except BaseException:
            failed = True
            raise
        finally:  # interrupted or failed: the plant stops last, on its brakes
            system.stop(brake=episode.interrupted or failed)
        # Interrupted before the arm's first ticks (or before the plant's process was
        # up: no log at all): nothing to say.
        if not (episode.interrupted and _ticks(system) < 2):
            result = episode.result(system)
    finally:
        episode.close()
        if record is not None and parts is not None:
            summary = {} if result is None else summary_of(result)
            record_realtime(
                record,
                system,
                episode.name,
                episode.kind,
                episode.info(),
                parts,
                summary,
                _scene_model(setup),
            )
    if episode.interrupted:
        raise KeyboardInterrupt
    return result


def _scene_model(setup: Setup) -> Any:
    """The work cell's MuJoCo model as the plant's process built it, for the record's 3D
    view; None if it cannot be built here (the record is kept without it, and whatever
    ended the run is what is raised)."""
    try:
        return Plant(setup.arm, setup.config.rcs.step_s, setup.scene).model
    except Exception:
        return None


def _ticks(system: RealtimeSystem | DeployedSystem) -> int:
    """The plant's ticks logged, 0 if its process left no results (stopped while it
    started)."""
    try:
        return len(system.plant_log()["t"])
    except KeyError:
        return 0


def record_realtime(
    record: RunRecord,
    system: RealtimeSystem | DeployedSystem,
    name: str,
    kind: str,
    info: dict[str, Any],
    parts: Path,
    result: dict[str, Any],
    scene_model: Any = None,
) -> None:
    """A real-time run, after its stop (whatever ended it), as a segment of ``record``:
    the merged trace, the plant's log and every OS process's common-memory writes, and
    with ``scene_model`` (the plant's MuJoCo model) the segment's fixed frames and scene.
    A run that never started leaves none; a process killed before it closed its file is
    named in the segment's end (``lost_processes``)."""
    results = getattr(system, "results", {}) or {}
    if not results:  # it never ran
        shutil.rmtree(parts, ignore_errors=True)
        return
    trace = system.trace
    seg = record.begin(name, kind, {**info, "realtime": True})
    if scene_model is not None:
        write_scene(record.writer, seg, scene_model)
    write_trace(record.writer, seg, trace)
    if "plant" in results:  # (a dead plant took its log with it)
        write_plant_log(record.writer, seg, system.plant_log())
    end: dict[str, Any] = {}
    controller = results.get("plant", {}).get("controller")
    if controller is not None:  # how the run ended at the arm: held, braked, and why
        end["controller"] = controller
    failure = getattr(system, "failure", None)
    if failure is not None:
        end["failure"] = f"{failure.who}: {failure.message or failure.error_type or 'died'}"
    shifts: dict[str, int] = {}
    if isinstance(system, DeployedSystem):
        shifts = system.shifts_ns()
        end = {
            "transport": "zenoh",
            "nodes": {n: system.deployment.node(n).boards for n in system.names},
            "lost_nodes": system.lost,
            "clock_shift_ns": shifts,
        }
        if system.goal_summary is not None:  # what became of each /jtservo/goal
            end["ros2_goals"] = system.goal_summary
        if system.remote_summary is not None:  # the remote operators' commands
            end["remote_commands"] = system.remote_summary
    lost = merge_parts(record, seg, parts, shifts)
    record.end(seg, {**result, **end, "processors": dict(trace.processor), "lost_processes": lost})


# -- many episodes ------------------------------------------------------------------------


#: How long an interrupted pool waits for its workers' arms to hold, s.
STOP_WAIT_S = 120.0
_in_worker = False


def _worker_init() -> None:
    """A pool worker's Ctrl-C (the terminal sends it to the whole group), or its
    parent's stop request (:data:`~jtservo.rcs.interrupt.STOP_SIGNAL`, when the signal
    reached the parent alone), lands between two instants of its episode, which then
    holds the arm; between episodes it is ignored, and no new episode starts."""
    global _in_worker
    _in_worker = True
    interrupt.install(idle_ignores=True)
    warm_up()


def _run_in_worker(job: tuple[Episode, str | None], recorder: RecorderProcess | None = None) -> Any:
    # The project's exceptions do not survive pickling (they take several arguments):
    # a worker sends the message back instead, and the parent raises it.
    episode, path = job
    if _in_worker and interrupt.stop_requested():
        return _Skipped()  # the pool is stopping: this one never starts
    try:
        return run_episode(episode, record_file=path, recorder=recorder)
    except JtservoError as exc:
        return _Failed(f"{episode.label}: {exc}")


@dataclass(frozen=True)
class _Failed:
    message: str


@dataclass(frozen=True)
class _Skipped:
    """An episode a stopping pool never started."""


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Asks every worker of ``pool`` to stop (their episodes hold their arms)."""
    for pid in list(getattr(pool, "_processes", {}) or {}):
        try:
            os.kill(pid, interrupt.STOP_SIGNAL)
        except ProcessLookupError:
            pass


def run_pool(
    episodes: Sequence[Episode],
    workers: int = 1,
    record: RunRecord | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_result: Callable[[Episode, Any], None] | None = None,
) -> list[Any]:
    """Runs episodes in order, in ``workers`` spawned OS processes (1: here), and
    returns their results in order.

    With ``record``, each episode records into a file of its own, merged into the run
    record as its segment when it finishes (in order); after Ctrl-C or a failure the
    episodes that finished are recorded, and the ones stopped are marked
    ``interrupted`` (or ``failed``, ``lost`` for a file cut short by a killed worker).

    Raises:
        JtservoError: an episode failed (its message; the pool is stopped).
        ProcessFailedError: a worker died.
    """
    tmp = (
        None if record is None else Path(tempfile.mkdtemp(prefix=".pool-", dir=record.path.parent))
    )
    jobs = [
        (e, None if tmp is None else str(tmp / f"episode{i:05d}.mcap"))
        for i, e in enumerate(episodes)
    ]
    results: list[Any] = []
    failed: dict[int, str] = {}
    late: dict[int, Any] = {}  # episodes that finished while the pool was stopping
    merged = 0  # the episodes merged into the record, in order
    # A core to spare with one worker: the records are written beside the simulation,
    # each merged while the next episode runs (its file was finished meanwhile).
    recorder = RecorderProcess() if workers <= 1 and tmp is not None and _spare_core() else None

    def merge(upto: int) -> None:
        nonlocal merged
        if record is None or tmp is None:
            return
        if recorder is not None:
            recorder.settle({jobs[k][1] or "" for k in range(merged, upto)})
        for k in range(merged, upto):
            _merge(record, episodes[k], Path(jobs[k][1] or ""), results[k], None)
        merged = max(merged, upto)

    def take(r: Any) -> None:
        if isinstance(r, _Failed):  # results come in order: this is the next one
            failed[len(results)] = r.message
            raise JtservoError(r.message)
        k = len(results)
        results.append(r)
        merge(k if recorder is not None else k + 1)  # into the record as they come
        if on_result is not None:
            on_result(episodes[k], r)
        if progress is not None:
            progress(len(results), len(episodes))

    try:
        if workers <= 1:
            try:
                warm_up()  # (a spawned worker warms up in its initializer)
                for j in jobs:
                    take(_run_in_worker(j, recorder))
                merge(len(results))
            finally:
                if recorder is not None:
                    recorder.stop()  # (every file whole first)
        else:
            try:
                with ProcessPoolExecutor(
                    workers, mp_context=mp.get_context("spawn"), initializer=_worker_init
                ) as pool:
                    futures = [pool.submit(_run_in_worker, j) for j in jobs]
                    try:
                        for f in futures:
                            take(f.result())
                    except KeyboardInterrupt:
                        # The signal may have reached this process alone: the workers
                        # are told, hold their arms, and the finished episodes count.
                        _stop_workers(pool)
                        for f in futures:
                            f.cancel()
                        wait([f for f in futures if not f.cancelled()], timeout=STOP_WAIT_S)
                        late.update(_finished(futures, len(results)))
                        raise
            except BrokenProcessPool as exc:
                raise ProcessFailedError("a pool worker", str(exc)) from None
    finally:
        if record is not None and tmp is not None:
            # Episodes stopped by Ctrl-C, or failed, left their files, closed, with the hold.
            try:
                for k, (episode, path) in enumerate(jobs):
                    part = Path(path or "")
                    cut = any(s.name == episode.name and not s.ended for s in record.segments)
                    if part.is_file() or cut:
                        result = results[k] if k < len(results) else late.get(k)
                        _merge(record, episode, part, result, failed.get(k))
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    return results


def _cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _spare_core(window_s: float = 0.1) -> bool:
    """A CPU beside the simulation's that nothing else keeps busy: over ``window_s`` now,
    the other processes' CPU time (``/proc/stat``; elsewhere the 1-minute load average)
    leaves at least 1.5 CPUs idle. (On a busy second core the recorder process slows the
    simulation down instead: 1.5 against 1.8 times real time here, beside a nice-19
    simulation.)"""
    cpus = _cpus()
    if cpus < 2:
        return False
    try:
        busy = _busy_cpus(window_s)
    except (OSError, ValueError, IndexError):  # no /proc/stat here
        try:
            busy = os.getloadavg()[0]
        except OSError:
            busy = 0.0
    return cpus - busy >= 1.5


def _busy_cpus(window_s: float) -> float:
    """How many CPUs were busy over the next ``window_s`` (this process sleeps), from
    the kernel's counters."""

    def sample() -> tuple[int, int]:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
        idle = fields[3] + fields[4]  # idle, iowait
        return sum(fields[:8]) - idle, sum(fields[:8])

    busy0, total0 = sample()
    time.sleep(window_s)
    busy1, total1 = sample()
    n = os.cpu_count() or 1
    return n * (busy1 - busy0) / max(total1 - total0, 1)


def _finished(futures: list[Future[Any]], taken: int) -> dict[int, Any]:
    """The results of the episodes after the first ``taken`` that finished (not
    interrupted, failed or skipped), by index."""
    out: dict[int, Any] = {}
    for k, f in enumerate(futures[taken:], start=taken):
        if f.done() and not f.cancelled() and f.exception() is None:
            r = f.result()
            if not isinstance(r, _Failed | _Skipped):
                out[k] = r
    return out


def _merge(
    record: RunRecord,
    episode: Episode,
    path: Path,
    result: Any | None,
    failure: str | None,
) -> None:
    """One episode's file as a segment of the run's record (then deleted); an episode
    without a result failed (``failure``) or was interrupted, or was not collected (the
    run was stopped while it finished)."""
    stopped = {
        "outcome": "failed" if failure else "interrupted",
        "detail": failure or "stopped (Ctrl-C), or finished after the stop and not counted",
        **getattr(episode, "identity", dict)(),
    }
    begun = [s for s in record.segments if s.name == episode.name]
    if begun:  # Ctrl-C came while it was being merged: it stays as far as it got
        if not begun[0].ended:
            record.end(begun[0], {**stopped, "detail": "counted; its record is cut"})
        path.unlink(missing_ok=True)
        return
    if not path.is_file():
        return
    seg = record.begin(episode.name, episode.kind, episode.info())
    try:
        duration = 0.0 if result is None else float(getattr(result, "sim_s", 0.0))
        record.merge(seg, path, duration)
    except RecordError as exc:  # a worker killed mid-write: its file is cut
        record.end(seg, {"outcome": "lost", "detail": f"its record was unreadable ({exc})"})
    else:
        record.end(seg, stopped if result is None else summary_of(result))
    path.unlink(missing_ok=True)


__all__ = [
    "Episode",
    "Progress",
    "Setup",
    "lockstep_system",
    "record_realtime",
    "run_episode",
    "run_pool",
    "summary_of",
]
