"""Servo timing figures drawn from a :class:`~jtservo.rcs.trace.Trace` (seed §3, Figure 3).

:func:`timing_diagram` draws one horizontal lane per processor board with a box for each
run of each process, a top lane for the K-1607 (a tick at each feedback sample and each
torque application), and one complete around-the-loop path: the hops by which one joint
feedback sample travels through common memory to the torque applied at the plant, with
the around-the-loop time annotated. :func:`around_the_loop_histogram` shows the spread of
that time over a run.

Both draw on a bare :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no
global backend state) and save a PNG.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from jtservo.rcs.config import NS
from jtservo.rcs.trace import APPLY, FINISH, START, WRITE, Trace

#: Short box labels for the seed's processes (other processes are labelled by name).
SHORT = {
    "rrc_communications": "RRC",
    "joint_feedback": "JF",
    "execution": "Ex",
    "job_assigner": "JA",
    "forward_kinematics": "FK",
    "jacobian": "Jac",
    "jacobian_tool": "JacT",
    "gravity": "Grav",
    "nullspace": "Null",
    "primitive_planning": "PPl",
    "primitive_execution": "PEx",
}

#: Box colours for the seed's processes (others cycle through the fallback palette).
COLOUR = {
    "rrc_communications": "#9ecae1",
    "joint_feedback": "#fdae6b",
    "execution": "#e6550d",
    "job_assigner": "#c7e9c0",
    "forward_kinematics": "#31a354",
    "jacobian": "#bcbddc",
    "jacobian_tool": "#dadaeb",
    "gravity": "#756bb1",
    "nullspace": "#9e9ac8",
}
_FALLBACK = ["#fdd0a2", "#a1d99b", "#c6dbef", "#fcbba1", "#d9d9d9", "#f2f0f7"]

PLANT_LANE = "K-1607"
_MS = 1e6  # ns per ms


@dataclass(frozen=True)
class _Hop:
    """One common-memory write on the data path: buffer, writing process, time (ns)."""

    buffer: str
    process: str
    t_ns: int


def _label(process: str) -> str:
    return SHORT.get(process, process)


def _colours(processes: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    k = 0
    for p in processes:
        if p in COLOUR:
            out[p] = COLOUR[p]
        else:
            out[p] = _FALLBACK[k % len(_FALLBACK)]
            k += 1
    return out


def _writers(trace: Trace) -> list[tuple[int, str, str, int]]:
    """(t_ns, buffer, writing process, t_sample_ns) of every write.

    The executor records a run's writes immediately before that run's finish, so each
    write belongs to the next finish event.
    """
    out: list[tuple[int, str, str, int]] = []
    pending: list[tuple[int, str, int]] = []
    for t, kind, name, _, ts in trace.events:
        if kind == WRITE:
            pending.append((t, name, ts))
        elif kind == FINISH and pending:
            out.extend((tw, buf, name, tsw) for tw, buf, tsw in pending)
            pending = []
    return out


def _start_before(trace: Trace, process: str, t_ns: int) -> int:
    """Start time of the run of ``process`` that finished at ``t_ns``."""
    s = trace.spans(process)
    hit = s[s[:, 1] == t_ns]
    return int(hit[-1, 0]) if len(hit) else t_ns


#: The seed's bold arrows of Figure 2: feedback → Joint Feedback → Forward Kinematics →
#: Execution → (RRC) → controller. A buffer the run did not write (FK in joint mode) is
#: skipped.
DATA_PATH = ("rrc_feedback", "joint_feedback", "cartesian_feedback", "torque")


def _data_path(
    trace: Trace, t_sample_ns: int, t_apply_ns: int, buffers: tuple[str, ...] = DATA_PATH
) -> list[_Hop]:
    """The writes of ``buffers``, in that order, carrying ``t_sample_ns`` to the torque
    applied at ``t_apply_ns``.

    Walks back from the last write of the last buffer before the application: each
    earlier hop is the latest write of the previous buffer, with the same sample, that
    was already in common memory when the next hop's run started.
    """
    writes = [
        (t, buf, proc)
        for t, buf, proc, ts in _writers(trace)
        if ts == t_sample_ns and t <= t_apply_ns and buf in buffers
    ]
    chain: list[_Hop] = []
    limit = t_apply_ns
    for buf in reversed(buffers):
        hits = [w for w in writes if w[1] == buf and w[0] <= limit]
        if not hits:
            continue
        t, _, proc = hits[-1]
        chain.append(_Hop(buf, proc, t))
        limit = _start_before(trace, proc, t)
    return chain[::-1]


def _canvas(width_in: float, height_in: float) -> tuple[Figure, Axes]:
    fig = Figure(figsize=(width_in, height_in), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def timing_diagram(
    trace: Trace, path: str | Path, t0_s: float, window_s: float = 0.03, title: str = ""
) -> Path:
    """Draws a seed-Figure-3 servo timing diagram of ``[t0_s, t0_s + window_s]`` as a PNG.

    Args:
        trace: the run's timing trace (lockstep or real time).
        path: where to save the PNG.
        t0_s: start of the window, s (the x axis is in ms from here).
        window_s: width of the window, s.
        title: figure title (default: "Servo timing" and the window).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ValueError: ``window_s`` is not positive, or the window holds no trace events.
    """
    if not np.isfinite(window_s) or window_s <= 0:
        raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
    lo, hi = round(t0_s * NS), round((t0_s + window_s) * NS)
    if not any(lo <= e[0] <= hi for e in trace.events):
        span = (
            f"; the trace runs from {trace.events[0][0] / _MS:g} to "
            f"{trace.events[-1][0] / _MS:g} ms"
            if trace.events
            else "; the trace is empty"
        )
        raise ValueError(
            f"no trace events in the window {lo / _MS:g}–{hi / _MS:g} ms (t0_s={t0_s}, "
            f"window_s={window_s}){span}"
        )

    def ms(t_ns: float) -> float:
        return (t_ns - lo) / _MS

    processors = sorted(set(trace.processor.values()))
    lanes = [PLANT_LANE, *processors]
    y = {lane: float(len(lanes) - 1 - i) for i, lane in enumerate(lanes)}
    on = {b: [p for p in trace.processor if trace.processor[p] == b] for b in processors}
    colour = _colours(list(trace.processor))
    h = 0.6  # box height, lane units

    fig, ax = _canvas(12.0, 1.1 * len(lanes) + 1.6)
    width_ms = (hi - lo) / _MS
    ax.set_xlim(0.0, width_ms)
    ax.set_ylim(-0.6, len(lanes) - 1 + 1.25)
    px_per_ms = (12.0 - 1.6) * fig.dpi / width_ms  # roughly; decides which labels fit

    # Boxes: every run of every process that overlaps the window, clipped to it.
    drawn: set[str] = set()
    for proc, board in sorted(trace.processor.items()):
        spans = trace.spans(proc)
        keep = spans[(spans[:, 1] >= lo) & (spans[:, 0] <= hi)]
        for s, f in keep:
            a, b = ms(max(int(s), lo)), ms(min(int(f), hi))
            w = max(b - a, width_ms * 1e-3)
            ax.add_patch(
                _rect(a, y[board] - h / 2, w, h, colour[proc], clipped=int(s) < lo or int(f) > hi)
            )
            label = _label(proc)
            if w * px_per_ms >= 7 * len(label) + 4:
                ax.text(
                    a + w / 2, y[board], label, ha="center", va="center", fontsize=8, clip_on=True
                )
            drawn.add(proc)
        # A run still going at the end of the trace (started, never finished).
        starts = [e[0] for e in trace.events if e[2] == proc and e[1] == START]
        if len(starts) > len(spans) and lo <= starts[-1] <= hi:
            a = ms(starts[-1])
            ax.add_patch(_rect(a, y[board] - h / 2, width_ms - a, h, colour[proc], clipped=True))
            drawn.add(proc)

    # The plant lane: feedback samples and torque applications.
    yk = y[PLANT_LANE]
    applies = [(t, ts) for t, kind, _, _, ts in trace.events if kind == APPLY and lo <= t <= hi]
    samples = sorted({ts for _, kind, _, _, ts in trace.events if kind == WRITE and lo <= ts <= hi})
    ax.vlines(
        [ms(t) for t, _ in applies],
        yk - h / 2,
        yk + h / 2,
        colors="#b2182b",
        lw=2.0,
        label="torque applied at the K-1607",
    )
    ax.vlines(
        [ms(t) for t in samples],
        yk - h / 2,
        yk,
        colors="#2166ac",
        lw=2.0,
        label="joint feedback sampled",
    )

    # One complete around-the-loop path.
    full = [(t, ts) for t, ts in applies if ts >= lo]
    if full:
        t_apply, t_sample = full[0]
        xs, xa = ms(t_sample), ms(t_apply)
        top = len(lanes) - 1 + 0.75
        ax.axvline(xs, color="#2166ac", lw=1.0, ls="--", zorder=1)
        ax.axvline(xa, color="#b2182b", lw=1.0, ls="--", zorder=1)
        ax.annotate(
            "",
            xy=(xa, top),
            xytext=(xs, top),
            arrowprops={
                "arrowstyle": "<|-|>",
                "color": "black",
                "lw": 1.2,
                "shrinkA": 0,
                "shrinkB": 0,
            },
        )
        ax.text(
            (xs + xa) / 2,
            top + 0.08,
            f"around the loop = {(t_apply - t_sample) / _MS:.3g} ms",
            ha="center",
            va="bottom",
            fontsize=10,
            bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0},
        )
        # The hops: sample -> each common-memory write on the path -> application.
        hops = _data_path(trace, t_sample, t_apply)
        points = [(xs, yk)]
        points += [
            (ms(hp.t_ns), y[trace.processor[hp.process]])
            for hp in hops
            if hp.process in trace.processor
        ]
        points.append((xa, yk))
        for (x0, y0), (x1, y1) in pairwise(points):
            ax.annotate(
                "",
                xy=(x1, y1),
                xytext=(x0, y0),
                zorder=5,
                arrowprops={
                    "arrowstyle": "-|>",
                    "color": "black",
                    "lw": 1.3,
                    "shrinkA": 2,
                    "shrinkB": 2,
                    "connectionstyle": "arc3,rad=-0.15",
                },
            )
        for hp in hops:
            if hp.process in trace.processor:
                ax.plot(
                    ms(hp.t_ns), y[trace.processor[hp.process]], "o", color="black", ms=4, zorder=6
                )
        ax.plot(
            [],
            [],
            "-",
            color="black",
            marker="o",
            ms=4,
            label="data path of one sample (common-memory writes)",
        )
    else:
        ax.text(
            width_ms / 2,
            len(lanes) - 1 + 0.75,
            "no complete around-the-loop path in window",
            ha="center",
            va="center",
            fontsize=9,
            style="italic",
        )

    ax.set_yticks([y[lane] for lane in lanes])
    ax.set_yticklabels(
        [PLANT_LANE] + [f"{b}\n({', '.join(_label(p) for p in on[b])})" for b in processors]
    )
    ax.tick_params(axis="y", length=0)
    for lane in lanes:
        ax.axhline(y[lane], color="0.85", lw=0.6, zorder=0)
    ax.set_xlabel("time (ms)")
    ax.set_title(title or f"Servo timing, {window_s * 1e3:g} ms from t = {t0_s:g} s")
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    # Process colour key for the processes drawn, plus the event markers.
    for proc in [p for p in trace.processor if p in drawn]:
        ax.add_patch(_rect(0, 0, 0, 0, colour[proc], label=f"{_label(proc)} = {proc}"))
    ax.add_patch(_rect(0, 0, 0, 0, "white", clipped=True, label="run cut by the window edge"))
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=4, fontsize=8, frameon=False)

    out = Path(path)
    fig.savefig(out, format="png")
    return out


def _rect(
    x: float, y: float, w: float, h: float, colour: str, clipped: bool = False, label: str = ""
) -> Rectangle:
    return Rectangle(
        (x, y),
        w,
        h,
        facecolor=colour,
        edgecolor="0.2",
        lw=0.6,
        hatch="//" if clipped else None,
        label=label or "_nolegend_",
        zorder=2,
    )


def around_the_loop_histogram(trace: Trace, path: str | Path, since_s: float = 0.0) -> Path:
    """Histogram of the around-the-loop times (feedback sample to torque at the plant), PNG.

    Args:
        trace: the run's timing trace.
        path: where to save the PNG.
        since_s: count only torque applications at or after this time, s.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ValueError: no torque application since ``since_s`` carries a feedback sample time.
    """
    atl = trace.around_the_loop_ns(round(since_s * NS)) / _MS
    if not len(atl):
        raise ValueError(f"no around-the-loop times in the trace since t = {since_s:g} s")
    fig, ax = _canvas(6.4, 4.0)
    lo, hi = float(atl.min()), float(atl.max())
    single = hi - lo < 1e-9  # lockstep: every sample takes the same time around the loop
    if single:
        bins = [lo - 0.05, lo + 0.05]
    else:
        bins = np.linspace(lo, hi, min(40, max(5, len(atl) // 5)) + 1).tolist()
    ax.hist(atl, bins=bins, color="#6baed6", edgecolor="0.2")
    if single:
        ax.set_xlim(lo - 1.0, lo + 1.0)
    med = float(np.median(atl))
    ax.axvline(med, color="#b2182b", lw=1.2, ls="--", label=f"median {med:.3g} ms")
    if not single:
        ax.axvline(hi, color="0.3", lw=1.0, ls=":", label=f"max {hi:.3g} ms")
    ax.set_xlabel("around-the-loop time (ms)")
    ax.set_ylabel("torque applications (count)")
    ax.set_title(f"Around-the-loop time, {len(atl)} applications since t = {since_s:g} s")
    ax.legend(fontsize=8)
    out = Path(path)
    fig.savefig(out, format="png")
    return out
