"""Ball-catching figures (seed §4.2): one trial's paths, and the outcomes of a run.

:func:`catch_paths` draws one trial as the board camera sees it (board u to the right,
v up the slope) beside the lateral positions over time, from the ``paths`` a trial keeps
with ``CatchSettings(record_paths=True)``. :func:`catch_summary` draws the outcomes
(caught, and each miss cause) of one or several strategies' reports, as
:func:`jtservo.experiments.catch.summarize` returns them.

Both draw on a bare :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no
global backend state) and save a PNG.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from numpy.typing import NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.experiments.catch_judge import CAUSES, wilson
from jtservo.sim.board import BOARD_SIZE, BoardScene

Array = NDArray[np.float64]

#: Line colours: the ball, the cup mouth, the catch goal.
BALL_COLOUR = "tab:orange"
MOUTH_COLOUR = "tab:blue"
GOAL_COLOUR = "tab:green"


def _track(paths: Mapping[str, Any], key: str, n: int | None) -> Array:
    """``paths[key]`` as a finite (n, 3) array (any n if ``n`` is None)."""
    if key not in paths:
        raise InvalidInputError(f"paths[{key!r}]", "missing", "an (N, 3) array, world m")
    try:
        a = np.asarray(paths[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(f"paths[{key!r}]", "not numeric", "an (N, 3) array, m") from None
    if a.size == 0:
        a = a.reshape(0, 3)
    want = "N" if n is None else str(n)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        raise InvalidInputError(f"paths[{key!r}]", f"shape {a.shape}", f"({want}, 3), world m")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"paths[{key!r}]", "has NaN or Inf", "finite values, m")
    return a


def _times(paths: Mapping[str, Any], key: str, n: int | None) -> Array:
    """``paths[key]`` as a finite, non-decreasing (n,) array of times, s."""
    if key not in paths:
        raise InvalidInputError(f"paths[{key!r}]", "missing", "an (N,) array of times, s")
    t = np.asarray(paths[key], dtype=np.float64).reshape(-1)
    if n is not None and t.shape[0] != n:
        raise InvalidInputError(f"paths[{key!r}]", f"{t.shape[0]} samples", f"{n} samples")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0.0):
        raise InvalidInputError(f"paths[{key!r}]", "not finite and non-decreasing", "times, s")
    return t


def exit_point(t: Array, uv: Array) -> tuple[float, Array, int] | None:
    """When and where a path on the board first crosses its bottom edge (v from ≥ 0 to < 0).

    Args:
        t: sample times (N,), s.
        uv: the path in board coordinates (N, 2) (u, v), m.

    Returns:
        (time s, (u, v) (2,) m, index of the first sample off the board): the time and
        place linearly interpolated between the two samples around the crossing (so
        v = 0); None if the path never crosses.
    """
    v = uv[:, 1]
    idx = np.flatnonzero((v[:-1] >= 0.0) & (v[1:] < 0.0))
    if idx.size == 0:
        return None
    i = int(idx[0])
    f = v[i] / (v[i] - v[i + 1])  # in [0, 1): v[i] ≥ 0 > v[i + 1]
    return float(t[i] + f * (t[i + 1] - t[i])), uv[i] + f * (uv[i + 1] - uv[i]), i + 1


def catch_paths(
    paths: Mapping[str, Any],
    board: BoardScene,
    out: str | Path,
    title: str = "",
    t0: float | None = None,
) -> Path:
    """Draws one catch trial as a two-panel PNG.

    Left, the board as its camera sees it (u to the right, v up the slope, m): the
    outline, the pins, the ball's path on the board (solid) and after it leaves (dashed),
    the cup mouth's and the catch goal's paths projected onto the board plane (their
    board (u, v); v < 0 is beyond the bottom edge, toward the arm), and the exit point.
    Right, the lateral position u (m) of the ball, the mouth and the goal against time
    (s), with the moment the ball leaves the board (v crosses 0) marked.

    Args:
        paths: a trial's recorded paths (``TrialResult.paths``): ``t`` (N,) s, ``ball``
            (N, 3) and ``mouth`` (N, 3) world m, at the controller's ticks; optionally
            ``goal_t`` (M,) s and ``goal`` (M, 3) world m (the catch goal of the mouth,
            at the goal's updates; M may be 0).
        board: the trial's board scene (its pose and pins).
        out: the PNG to write.
        title: the figure's title (default: "Ball catch: paths").
        t0: the time axis's origin, simulated s (default: the first sample's; a trial
            records from the release, so times then match ``TrialResult.exit_t``).

    Returns:
        ``out`` as a :class:`~pathlib.Path`.

    Raises:
        InvalidInputError: a path is missing, misshapen or not finite, or ``t`` is empty
            or decreasing (``field`` names it, e.g. ``paths['ball']``).
    """
    t = _times(paths, "t", None)
    n = t.shape[0]
    if n == 0:
        raise InvalidInputError("paths['t']", "empty", "at least one sample, s")
    ball = board.to_board(_track(paths, "ball", n))[:, :2]
    mouth = board.to_board(_track(paths, "mouth", n))[:, :2]
    if "goal" in paths or "goal_t" in paths:
        g = _track(paths, "goal", None)
        g_t = _times(paths, "goal_t", g.shape[0])
        goal = board.to_board(g)[:, :2]
    else:
        g_t, goal = np.zeros(0), np.zeros((0, 2))
    if t0 is not None and not math.isfinite(t0):
        raise InvalidInputError("t0", repr(t0), "a finite time, s, or None")
    origin = float(t[0]) if t0 is None else float(t0)
    t, g_t = t - origin, g_t - origin
    exit_ = exit_point(t, ball)

    fig = Figure(figsize=(12.0, 5.5), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax_t = fig.subplots(1, 2, width_ratios=(1.0, 1.3))

    # --- the board, as the camera sees it (image right = +u, image up = +v).
    h = 0.5 * BOARD_SIZE
    ax.add_patch(
        Rectangle(
            (-h, 0.0), BOARD_SIZE, BOARD_SIZE, facecolor="0.93", edgecolor="0.3", lw=1.0, zorder=0
        )
    )
    # The bottom edge is open (the ball leaves there); drawn heavier, as the catch line.
    ax.plot([-h, h], [0.0, 0.0], color="black", lw=2.0, zorder=1, label="bottom edge (v = 0)")
    for i, (u, v) in enumerate(board.pins.positions):
        ax.add_patch(
            Circle(
                (float(u), float(v)),
                board.pins.radius,
                facecolor="0.45",
                edgecolor="0.2",
                lw=0.5,
                zorder=2,
                label="pins" if i == 0 else "_nolegend_",
            )
        )
    # Split the ball's path at its exit so the part off the board reads differently.
    if exit_ is not None:
        k = exit_[2]
        on = np.vstack([ball[:k], exit_[1]])
        off = np.vstack([exit_[1], ball[k:]])
    else:
        on, off = ball, np.zeros((0, 2))
    ax.plot(on[:, 0], on[:, 1], color=BALL_COLOUR, lw=1.8, zorder=4, label="ball on the board")
    if len(off):
        ax.plot(
            off[:, 0], off[:, 1], color=BALL_COLOUR, lw=1.5, ls="--", zorder=4, label="ball, off"
        )
    ax.plot(ball[0, 0], ball[0, 1], "o", color=BALL_COLOUR, ms=5, zorder=5, label="ball, first")
    ax.plot(mouth[:, 0], mouth[:, 1], color=MOUTH_COLOUR, lw=1.5, zorder=3, label="cup mouth")
    ax.plot(mouth[-1, 0], mouth[-1, 1], "s", color=MOUTH_COLOUR, ms=5, zorder=5, label="cup, last")
    if len(goal):
        ax.plot(
            goal[:, 0],
            goal[:, 1],
            color=GOAL_COLOUR,
            lw=1.2,
            ls=":",
            marker=".",
            ms=3,
            zorder=3,
            label="catch goal",
        )
    if exit_ is not None:
        ax.plot(
            *exit_[1],
            "x",
            color="crimson",
            ms=9,
            mew=2.0,
            zorder=6,
            label=f"exit, u = {exit_[1][0]:+.3f} m",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("board u (m), across")
    ax.set_ylabel("board v (m), up the slope")
    ax.set_title("Board, seen from the camera")
    ax.grid(True, alpha=0.3)
    # Below the axes: inside, it would hide the top of the board and its pins.
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=7, frameon=False)

    # --- lateral position against time.
    ax_t.plot(t, ball[:, 0], color=BALL_COLOUR, lw=1.6, label="ball")
    ax_t.plot(t, mouth[:, 0], color=MOUTH_COLOUR, lw=1.6, label="cup mouth")
    if len(goal):
        # The goal holds between updates: a step plot shows what the servo was given.
        ax_t.step(
            g_t, goal[:, 0], where="post", color=GOAL_COLOUR, lw=1.2, ls=":", label="catch goal"
        )
    if exit_ is not None:
        ax_t.axvline(
            exit_[0],
            color="crimson",
            lw=1.0,
            ls="--",
            label=f"ball leaves the board (v = 0), {exit_[0]:.3f} s",
        )
    ax_t.set_xlabel(
        "time from the first sample (s)" if t0 is None else f"time from t = {origin:g} s (s)"
    )
    ax_t.set_ylabel("lateral position, board u (m)")
    ax_t.set_title("Across the board over time")
    ax_t.grid(True, alpha=0.3)
    ax_t.legend(loc="best", fontsize=8)

    fig.suptitle(title or "Ball catch: paths")
    path = Path(out)
    fig.savefig(path, format="png")
    return path


def _reports(report: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    reports = [report] if isinstance(report, Mapping) else list(report)
    if not reports:
        raise InvalidInputError("report", "no reports", "one report dict or a list of them")
    for i, r in enumerate(reports):
        if not isinstance(r, Mapping):
            raise InvalidInputError(f"report[{i}]", type(r).__name__, "a report dict")
        for key in ("trials", "caught", "misses"):
            if key not in r:
                raise InvalidInputError(f"report[{i}].{key}", "missing", "summarize()'s keys")
        n = r["trials"]
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise InvalidInputError(f"report[{i}].trials", repr(n), "an integer ≥ 0")
        if not isinstance(r["misses"], Mapping):
            raise InvalidInputError(f"report[{i}].misses", repr(r["misses"]), "{cause: count}")
    return reports


def catch_summary(
    report: Mapping[str, Any] | Sequence[Mapping[str, Any]], out: str | Path, title: str = ""
) -> Path:
    """Draws the outcomes of one or several strategies' catch runs as a bar chart (PNG).

    One group of bars per outcome (caught, then each miss cause), one bar per report:
    the share of the trials (balls that left the board; "no exit" balls are left out,
    as in the rate) with that outcome, %, and its count written above the bar. Error
    bars are 95 % Wilson intervals: the report's ``ci95`` for "caught", and the same
    interval of count / trials for each miss cause.

    Args:
        report: a report dict (:func:`jtservo.experiments.catch.summarize`: keys
            ``strategy``, ``trials``, ``caught``, ``catch_rate``, ``ci95``, ``misses``
            {cause: count}), or a list of them (one per strategy).
        out: the PNG to write.
        title: the figure's title (default: "Ball catch outcomes").

    Returns:
        ``out`` as a :class:`~pathlib.Path`.

    Raises:
        InvalidInputError: no report, or a report lacks ``trials``, ``caught`` or
            ``misses`` (``field`` names it, e.g. ``report[1].misses``).
    """
    reports = _reports(report)
    causes = list(CAUSES)
    for r in reports:  # causes a report has beyond the known ones, in its order
        causes += [c for c in r["misses"] if c not in causes]
    outcomes = ["caught", *causes]

    fig = Figure(figsize=(max(6.4, 1.4 * len(outcomes) + 0.5 * len(reports)), 4.5), dpi=120)
    fig.set_layout_engine("constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.arange(len(outcomes), dtype=np.float64)
    width = 0.8 / len(reports)
    for j, r in enumerate(reports):
        n = int(r["trials"])
        counts = [int(r["caught"]), *(int(r["misses"].get(c, 0)) for c in causes)]
        share = [100.0 * c / n if n else math.nan for c in counts]
        intervals = [wilson(c, n) for c in counts]
        if "ci95" in r and r["ci95"] is not None:
            intervals[0] = (float(r["ci95"][0]), float(r["ci95"][1]))
        lo = [s - 100.0 * a if n else 0.0 for s, (a, _) in zip(share, intervals, strict=True)]
        hi = [100.0 * b - s if n else 0.0 for s, (_, b) in zip(share, intervals, strict=True)]
        no_exit = int(r.get("no_exit", 0) or 0)
        label = f"{r.get('strategy', f'run {j + 1}')} (n = {n}"
        label += f", {no_exit} no exit left out)" if no_exit else ")"
        xs = x - 0.4 + width * (j + 0.5)
        ax.bar(
            xs,
            np.nan_to_num(share),
            width * 0.92,
            yerr=np.maximum([lo, hi], 0.0),
            capsize=3,
            edgecolor="0.2",
            lw=0.6,
            error_kw={"lw": 1.0, "ecolor": "0.15"},
            label=label,
        )
        # Counts above the error bars (on the bars they would collide with the caps).
        for xi, si, hi_i, c in zip(xs, np.nan_to_num(share), hi, counts, strict=True):
            ax.text(xi, si + max(hi_i, 0.0) + 1.0, str(c), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, outcomes)
    ax.set_ylim(0.0, 110.0)
    ax.set_xlabel("outcome")
    ax.set_ylabel("share of trials (%); the count above each bar")
    ax.set_title(title or "Ball catch outcomes (95 % Wilson intervals)")
    ax.grid(True, axis="y", alpha=0.3)
    fig.legend(loc="outside right upper", fontsize=8, title="strategy", title_fontsize=8)
    path = Path(out)
    fig.savefig(path, format="png")
    return path
