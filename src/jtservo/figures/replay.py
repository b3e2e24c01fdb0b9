"""Every figure of a run, drawn from its MCAP record alone (``jtservo plot RUN.mcap``).

The commands draw their figures this way too, after closing the record, so a figure a
run wrote and the one ``jtservo plot`` draws again are the same. Which figures a segment
gives depends on its kind (:mod:`jtservo.record.system`):

- ``timing``: the seed's Figure 3 timing diagram and the around-the-loop histogram;
- ``contact``: the seed's Figure 5 forces, the tracking errors and the joint torques;
- ``task``, ``move``, ``teach``: the tracking errors (not in float mode) and the torques;
- ``catch_trial``: the catch paths of every trial, and the joint torques of the first
  one of each series;
- ``catch_series``: one bar chart of the outcomes of every series.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import multiprocessing.util as mp_util
import os
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.exceptions import JtservoError
from jtservo.figures.catch import catch_paths, catch_summary
from jtservo.figures.contact import contact_forces
from jtservo.figures.timing import around_the_loop_histogram, timing_diagram
from jtservo.figures.torques import joint_torques
from jtservo.figures.tracking import tracking_errors
from jtservo.primitive.buffers import STATES
from jtservo.rcs.trace import Trace
from jtservo.record.exceptions import RecordError
from jtservo.record.reader import RunReader
from jtservo.sim.board import BoardScene, PinLayout

Array = NDArray[np.float64]
NS = 1_000_000_000
Progress = Callable[[int, int], None]


@dataclass
class SegmentView:
    """One segment of a record: its begin and end messages and its span on the clock."""

    name: str
    kind: str
    offset_ns: int
    info: dict[str, Any]
    result: dict[str, Any]
    end_ns: int

    def span(self) -> tuple[int, int]:
        """The segment's [start, end) on the file's clock, ns (the reader's end is
        exclusive; the segment's last messages are at its end)."""
        return self.offset_ns, self.end_ns + 1

    def ros2(self, reader: RunReader, topic: str) -> dict[str, np.ndarray]:
        """A standard ROS 2 channel's arrays in the segment (``RunReader.ros2_arrays``),
        its ``stamp`` moved from the run's clock to the segment's simulated time, s: the
        time of its ``/rcs`` records' stamps."""
        arrays = reader.ros2_arrays(topic, *self.span())
        arrays["stamp"] = arrays["stamp"] - self.offset_ns / 1e9
        return arrays


def segments(reader: RunReader) -> list[SegmentView]:
    """The record's segments in order. One that began but never ended (the run was
    stopped hard) reaches to the next one's start, or to the end of the file."""
    out: dict[str, SegmentView] = {}
    ended: set[str] = set()
    if "/run/segment" not in reader.topics():
        return []
    for t, m in reader.messages("/run/segment"):
        name, event = m.get("name"), m.get("event")
        if not isinstance(name, str) or event not in ("begin", "end"):
            continue  # not one of ours
        if event == "begin":
            info = m.get("info") or {}
            out[name] = SegmentView(name, str(m.get("kind", "")), int(m["offset_ns"]), info, {}, t)
        elif name in out:
            sv = out[name]
            sv.result = m.get("result") or {}
            sv.end_ns = max(sv.end_ns, t)
            ended.add(name)
    segs = sorted(out.values(), key=lambda sv: sv.offset_ns)
    for k, sv in enumerate(segs):
        if sv.name not in ended:
            sv.end_ns = segs[k + 1].offset_ns - 1 if k + 1 < len(segs) else 2**62
    return segs


def trace_of(reader: RunReader, seg: SegmentView) -> Trace:
    """The segment's timing trace, as the run had it."""
    tr = Trace()
    lo, hi = seg.span()
    for _, m in reader.messages("/rcs/trace", lo, hi):
        tr.events.extend(
            zip(m["t_ns"], m["kind"], m["name"], m["seq"], m["t_sample_ns"], strict=True)
        )
    tr.processor.update(seg.result.get("processors", {}))
    return tr


def _held(t: Array, t_src: Array, values: Array) -> Array:
    """``values`` sampled at ``t_src`` (N,), held until the next sample, at times ``t``;
    NaN before the first."""
    idx = np.searchsorted(t_src, t, side="right") - 1
    out = np.full((len(t), *values.shape[1:]), np.nan)
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def torque_limits(reader: RunReader) -> Array:
    """The arm's joint torque limits kept in the record's metadata, N·m (7,)."""
    arm = reader.metadata().get("arm", {})
    if "torque_limits_Nm" not in arm:
        raise RecordError(f"{reader.path}: no arm metadata (torque limits)")
    return np.asarray(json.loads(arm["torque_limits_Nm"]), dtype=float)


def _timing(reader: RunReader, seg: SegmentView, out: Path) -> list[Path]:
    if not _has(reader, "/rcs/trace"):
        return []
    tr = trace_of(reader, seg)
    if not tr.events:
        return []
    cfg = seg.info.get("config", {})
    name = cfg.get("name", seg.name)
    settle = float(seg.info.get("settle_s", 0.0))
    window = float(seg.info.get("window_s", 0.03))
    if tr.events:  # a run shorter than its settling time: its last window instead
        settle = max(0.0, min(settle, tr.events[-1][0] / NS - window))
    fig = timing_diagram(
        tr,
        out / f"fig3_timing_{name}.png",
        settle,
        window,
        title=f"Servo timing ({name}): {cfg.get('description', '')}",
    )
    if not len(tr.around_the_loop_ns(round(settle * NS))):
        return [fig]  # no torque reached the arm: nothing to draw a histogram of
    hist = around_the_loop_histogram(tr, out / f"around_the_loop_{name}.png", since_s=settle)
    return [fig, hist]


def _has(reader: RunReader, *topics: str) -> bool:
    """Whether the record has every one of ``topics`` (a run writes only what it ran)."""
    known = reader.topics()
    return all(t in known for t in topics)


def _running_code(reader: RunReader) -> int:
    """Primitive Execution's "running" state code, as the recording version had it."""
    codes = reader.metadata().get("codes", {})
    if "primitive_states" in codes:
        return int(json.loads(codes["primitive_states"]).index("running"))
    return STATES.index("running")  # a record without its codes: this version's


def _desired(reader: RunReader, lo: int, hi: int) -> tuple[Array, Array, Array]:
    """Times (s), x_d (N, 3) and R_d (N, 3, 3) Primitive Execution sent while a motion
    ran (NaN otherwise)."""
    st = reader.record_arrays("/rcs/primitive_status", lo, hi)
    running = st["state"].astype(int) == _running_code(reader)
    p = np.where(running[:, None], st["p_desired"], np.nan)
    R = np.where(running[:, None, None], st["R_desired"], np.nan)
    return st["stamp"], p, R


def _tracking(reader: RunReader, seg: SegmentView, out: Path) -> list[Path]:
    lo, hi = seg.span()
    if not _has(reader, "/truth/tool", "/rcs/primitive_status"):
        return []  # no Primitive motion in this run (float mode, a hold)
    truth = seg.ros2(reader, "/truth/tool")
    t_d, p_d, R_d = _desired(reader, lo, hi)
    if len(truth["stamp"]) == 0 or not np.isfinite(p_d).any():
        return []
    t = truth["stamp"]
    # x_d between two of its updates: on the line between them (a trajectory is
    # continuous; holding it would draw the update period as a sawtooth).
    p_goal = np.column_stack([np.interp(t, t_d, p_d[:, k], np.nan, np.nan) for k in range(3)])
    angle = None
    if _has(reader, "/rcs/cartesian_feedback"):
        cf = reader.record_arrays("/rcs/cartesian_feedback", lo, hi)
    if _has(reader, "/rcs/cartesian_feedback") and len(cf["stamp"]):
        R_goal = _held(cf["stamp"], t_d, R_d)
        rel = np.einsum("nji,njk->nik", cf["R"], R_goal)
        cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        angle = _held(t, cf["stamp"], np.arccos(cos))
    fig = tracking_errors(
        t,
        p_goal,
        truth["p"],
        out / f"tracking_{seg.name}.png",
        title=f"Tracking error ({seg.name}): the arm's tool point against x_d",
        angle_error=angle,
    )
    return [fig]


def _torques(reader: RunReader, seg: SegmentView, out: Path) -> list[Path]:
    if not _has(reader, "/joint_torque_command"):
        return []
    cmd = seg.ros2(reader, "/joint_torque_command")
    if len(cmd["stamp"]) == 0:
        return []
    tau_applied = None
    if _has(reader, "/truth/joint_states"):
        applied = seg.ros2(reader, "/truth/joint_states")
        if len(applied["stamp"]):
            tau_applied = _held(cmd["stamp"], applied["stamp"], applied["effort"])
    fig = joint_torques(
        cmd["stamp"],
        cmd["effort"],
        torque_limits(reader),
        out / f"torques_{seg.name}.png",
        title=f"Joint torques ({seg.name}) against the K-1607's limits",
        tau_applied=tau_applied,
    )
    return [fig]


def _contact(reader: RunReader, seg: SegmentView, out: Path) -> list[Path]:
    lo, hi = seg.span()
    figs = _tracking(reader, seg, out) + _torques(reader, seg, out)
    if not _has(reader, "/ft_sensor", "/rcs/primitive_status") or "kp_z_n_per_m" not in seg.info:
        return figs
    ft = seg.ros2(reader, "/ft_sensor")
    st = reader.record_arrays("/rcs/primitive_status", lo, hi)
    if len(ft["stamp"]) == 0 or len(st["stamp"]) == 0:
        return figs
    # The goal as the run's own log had it: the latest x_d at each tick, whatever the
    # motion's state (the dwell holds the last one).
    z_d = _held(ft["stamp"], st["stamp"], st["p_desired"][:, 2])
    res = seg.result
    fig = contact_forces(
        {"t": ft["stamp"], "z_d": z_d, "fz": ft["force"][:, 2]},
        float(seg.info["kp_z_n_per_m"]),
        float(seg.info["surface_z_m"]),
        out / "fig5_contact_forces.png",
        expected_contact_s=res.get("expected_contact_s"),
        actual_contact_s=res.get("actual_contact_s"),
    )
    return [fig, *figs]


def _catch_trial(reader: RunReader, seg: SegmentView, out: Path, first: bool) -> list[Path]:
    if (
        not _has(reader, "/truth/ball", "/truth/cup_mouth", "/catch/goal")
        or "board" not in seg.info
    ):
        return []
    ball = seg.ros2(reader, "/truth/ball")
    if len(ball["stamp"]) < 2:
        return []  # stopped before the release
    mouth = seg.ros2(reader, "/truth/cup_mouth")
    goal = seg.ros2(reader, "/catch/goal")
    paths = {
        "t": ball["stamp"],
        "ball": ball["p"],
        "mouth": mouth["p"],
        "goal_t": goal["stamp"],
        "goal": goal["p"],
    }
    b = seg.info["board"]
    board = BoardScene(
        tilt_deg=b["tilt_deg"],
        edge_centre=tuple(b["edge_centre"]),
        yaw_deg=b["yaw_deg"],
        pins=PinLayout(
            np.asarray(b["pins"], dtype=float).reshape(-1, 2), b["pin_radius"], b["layout"]
        ),
        pin_height=b["pin_height"],
    )
    i = seg.info
    figs = [
        catch_paths(
            paths,
            board,
            out / f"catch_paths_{seg.name}.png",
            title=f"trial {i['index']} (seed {i['seed']}), {i['strategy']}: "
            f"{seg.result.get('outcome', '?')}",
        )
    ]
    if first:
        figs += _torques(reader, seg, out)
    return figs


def plot_record(
    path: str | Path,
    out_dir: str | Path,
    progress: Progress | None = None,
    catch_paths: int = 10,
    extra_trials: tuple[int, ...] = (),
    damaged: list[int] | None = None,
    workers: int | None = 1,
) -> list[Path]:
    """Draws every figure of the run recorded in ``path`` into ``out_dir``.

    Args:
        path: the record.
        out_dir: where the PNG files go (created).
        progress: called with (segments done, segments).
        catch_paths: catch-path figures of each strategy's first trials.
        extra_trials: trial indices whose paths are drawn as well.
        damaged: given, the record is read past damage (what the damaged chunks held
            is left out of the figures) and their file offsets are put in it.
        workers: OS processes drawing at once (None: up to 2, by the CPUs; the
            command line's default); 1, the library's default, draws in this process. A
            record with fewer than :data:`PARALLEL_FROM` figure jobs is drawn here
            whatever it says (starting a process costs more than it saves). The
            processes are spawned: a script that asks for them needs the usual
            ``if __name__ == "__main__":`` guard; if they cannot start or die, the
            figures are drawn here instead.

    Returns:
        The PNG files written, in the order of the segments.

    Raises:
        RecordError: the file is missing, not an MCAP file, truncated, or not a jtservo
            run record.
    """
    salvage = damaged is not None
    with RunReader(path, salvage=salvage) as reader:
        segs = segments(reader)
        if not segs:
            raise RecordError(f"{path}: no /run/segment messages: not a jtservo run record")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        jobs, series = _jobs(segs, catch_paths, extra_trials)
        n = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
        figures: list[Path] = []
        done = 0

        def advance(k: int) -> None:
            nonlocal done
            done = k + 1
            if progress is not None:
                progress(done, len(segs))

        lost: set[int] = set()
        drawn_elsewhere = False
        if n > 1 and len(jobs) >= PARALLEL_FROM:
            try:
                for k, drawn, seen in _drawn_elsewhere(path, salvage, segs, out, jobs, n):
                    figures += drawn
                    lost.update(seen)
                    advance(k)
                drawn_elsewhere = True
            except BrokenProcessPool:  # (a script without a __main__ guard, a killed worker)
                figures, lost = [], set()
        if not drawn_elsewhere:
            for k, what, first in jobs:
                figures += _draw(reader, segs[k], out, what, first)
                advance(k)
        if damaged is not None:  # this reader's (the segments') and the workers'
            lost.update(reader.damaged)
            damaged.extend(sorted(lost - set(damaged)))
        if progress is not None and done < len(segs):
            progress(len(segs), len(segs))
    if series:
        figures.append(catch_summary(series, out / "catch_outcomes.png"))
    _replace_manifest(out, figures)
    return figures


#: Figure jobs from which :func:`plot_record` draws in several processes (the demo has
#: about 15; a process takes about a second to start, importing the plotting).
PARALLEL_FROM = 12


def _jobs(
    segs: list[SegmentView], catch_paths: int, extra_trials: tuple[int, ...]
) -> tuple[list[tuple[int, str, bool]], list[dict[str, Any]]]:
    """What to draw of each segment, (segment index, kind, first of its catch series),
    and the catch series' results (one summary figure of them all)."""
    jobs: list[tuple[int, str, bool]] = []
    series: list[dict[str, Any]] = []
    seen_series: set[str] = set()
    for k, seg in enumerate(segs):
        if seg.info.get("realtime"):  # OS processes: the timing, and what they did
            jobs.append((k, "realtime", False))
        elif seg.kind in ("timing", "contact"):
            jobs.append((k, seg.kind, False))
        elif seg.kind in ("task", "move", "teach", "hold"):
            jobs.append((k, "tracking", False))
        elif seg.kind == "catch_trial":
            strategy = seg.info.get("strategy", "")
            index = int(seg.info.get("index", 0))
            if index < catch_paths or index in extra_trials:
                jobs.append((k, "catch", strategy not in seen_series))
                seen_series.add(strategy)
        elif seg.kind == "catch_series":
            series.append(seg.result)
    return jobs, series


def _draw(reader: RunReader, seg: SegmentView, out: Path, what: str, first: bool) -> list[Path]:
    """One job's figures."""
    if what == "realtime":
        return _timing(reader, seg, out) + _tracking(reader, seg, out) + _torques(reader, seg, out)
    if what == "timing":
        return _timing(reader, seg, out)
    if what == "contact":
        return _contact(reader, seg, out)
    if what == "tracking":
        return _tracking(reader, seg, out) + _torques(reader, seg, out)
    return _catch_trial(reader, seg, out, first)


#: A job's rough drawing time, relative (its figures: a torques figure is the slowest).
_COST = {"realtime": 5.0, "contact": 5.0, "tracking": 3.0, "timing": 2.0, "catch": 1.0}

_worker_reader: RunReader | None = None


def _open_in_worker(path: str, salvage: bool) -> None:
    # The parent handles Ctrl-C (it reaches the whole group): a worker ignores it (the
    # parent started it with SIGINT blocked, so one that came while it started waits
    # here and is dropped) and is stopped with the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    global _worker_reader
    _worker_reader = RunReader(path, salvage=salvage)
    mp_util.Finalize(_worker_reader, _worker_reader.close, exitpriority=10)


def _draw_in_worker(
    seg: SegmentView, out: str, what: str, first: bool
) -> tuple[list[Path], list[int], tuple[bool, str] | None]:
    # The figures, the damaged chunks met, and a project error as (a record's?, its
    # message): the project's exceptions do not all survive pickling. Any other
    # exception goes to the parent as it is, with the worker's traceback.
    assert _worker_reader is not None
    try:
        drawn = _draw(_worker_reader, seg, Path(out), what, first)
    except JtservoError as exc:
        return [], list(_worker_reader.damaged), (isinstance(exc, RecordError), str(exc))
    return drawn, list(_worker_reader.damaged), None


def _drawn_elsewhere(
    path: str | Path,
    salvage: bool,
    segs: list[SegmentView],
    out: Path,
    jobs: list[tuple[int, str, bool]],
    workers: int,
) -> Iterator[tuple[int, list[Path], list[int]]]:
    """The jobs drawn in ``workers`` spawned processes, each with its own reader; yields
    (segment index, figures, damaged chunks) in the jobs' order."""
    ctx = mp.get_context("spawn")  # (fork: the progress bar's thread may hold a lock)
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_open_in_worker, initargs=(str(path), salvage)
    )
    try:
        # The longest first, so that the last to finish is a short one. The workers
        # start (on the first submits) with SIGINT blocked: see _open_in_worker.
        order = sorted(range(len(jobs)), key=lambda i: -_COST[jobs[i][1]] - jobs[i][2])
        futures: list[Any] = [None] * len(jobs)
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            for i in order:
                k, what, first = jobs[i]
                futures[i] = pool.submit(_draw_in_worker, segs[k], str(out), what, first)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
        for (k, _, _), fut in zip(jobs, futures, strict=True):
            drawn, lost, failure = fut.result()
            if failure is not None:
                record_error, message = failure
                raise (RecordError if record_error else JtservoError)(message)
            yield k, drawn, lost
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


#: The figures last drawn into a folder (so that a new run's replace them all).
MANIFEST = ".jtservo-figures.json"


def _replace_manifest(out: Path, figures: list[Path]) -> None:
    """Removes the figures an earlier run drew into ``out`` that this one did not (a
    catch run of 3 trials after one of 20 would leave 17 stale paths), then lists this
    run's. Only files jtservo listed are removed."""
    manifest = out / MANIFEST
    names = {f.name for f in figures}
    try:
        old = json.loads(manifest.read_text()) if manifest.is_file() else []
    except (OSError, ValueError):
        old = []
    for name in old if isinstance(old, list) else []:
        if isinstance(name, str) and name not in names and "/" not in name:
            (out / name).unlink(missing_ok=True)
    manifest.write_text(json.dumps(sorted(names)))
