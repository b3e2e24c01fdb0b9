"""The stability map figure: the largest stable gains against the around-the-loop time,
lag-lead off and on (seed §2, §4.1).

Drawn from the document :func:`jtservo.experiments.stability.stability_map` returns: one
panel per swept gain (translational and rotational Kp and Kv), the x axis the *measured*
around-the-loop time of each loop-time point (ms), the y axis the largest stable value of
that gain (log scale, its unit), the other gains at the seed's free-space values. A
filled marker is a measured largest stable value; an up-pointing open triangle is a lower
bound (the top of the grid was stable); a down-pointing open triangle an upper bound
(even the smallest swept value was unstable: the marker is at that value). The dotted
line is the seed's own value (§4.1).

A bare :class:`matplotlib.figure.Figure` on the Agg canvas (no pyplot, no global backend
state), saved as a PNG.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

#: Line style of each lag-lead setting: (label, colour, marker, marker size, line style);
#: "off" is drawn larger, so that it shows round an "on" marker at the same value.
_STYLE = {
    "off": ("lag-lead off", "#1f77b4", "o", 9.0, "-"),
    "on": ("lag-lead on", "#d62728", "s", 5.0, "--"),
}


def _series(
    doc: Mapping[str, Any], axis: str, setting: str
) -> tuple[list[float], list[float], list[tuple[float, float, str]]]:
    """(x ms, y) of one curve, and (x, y, kind) of those of its points that are bounds."""
    xs: list[float] = []
    ys: list[float] = []
    bounds: list[tuple[float, float, str]] = []
    for p in doc["points"]:
        x = p["around_the_loop_ms"]
        e = p["largest"][setting].get(axis)
        if x is None or e is None:
            continue
        if e["value"] is None:  # even the smallest value was unstable: an upper bound
            y, kind = float(e["first_unstable"]), "below"
        else:
            y, kind = float(e["value"]), "above" if e["censored"] else ""
        if kind:
            bounds.append((x, y, kind))
        xs.append(x)  # a bound stays on the curve, drawn with its own marker
        ys.append(y)
    return xs, ys, bounds


def _panel(ax: Axes, doc: Mapping[str, Any], axis: str) -> None:
    a = doc["axes"][axis]
    ys_all = [float(a["seed"])]
    for setting, (label, colour, marker, size, ls) in _STYLE.items():
        xs, ys, bounds = _series(doc, axis, setting)
        ys_all += ys
        order = sorted(range(len(xs)), key=lambda i: xs[i])
        exact = {(x, y) for x, y, _ in bounds}
        ax.plot(
            [xs[i] for i in order],
            [ys[i] for i in order],
            color=colour,
            linestyle=ls,
            label=label,
            marker=marker,
            markersize=size,
            markevery=[k for k, i in enumerate(order) if (xs[i], ys[i]) not in exact],
        )
        for x, y, kind in bounds:
            ax.plot(
                x,
                y,
                marker="^" if kind == "above" else "v",
                markersize=size + 4,
                markerfacecolor="none",
                markeredgecolor=colour,
                linestyle="none",
            )
    ax.axhline(a["seed"], color="0.4", linestyle=":", linewidth=1.0, label="seed §4.1 value")
    ax.set_yscale("log")
    ax.set_ylim(min(ys_all) / 1.35, max(ys_all) * 1.35)  # room for a labelled tick each side
    # Labels at 1, 2, 3 and 5 of each decade: a gain's value reads off the axis.
    ax.yaxis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 3.0, 5.0)))
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("measured around-the-loop time (ms)")
    ax.set_ylabel(f"largest stable ({a['unit']})")
    ax.set_title(a["label"])
    ax.grid(True, which="both", alpha=0.3)


def stability_map_figure(doc: Mapping[str, Any], path: str | Path) -> Path:
    """Draws the stability map of ``doc`` as a PNG at ``path``; returns it as a Path.

    Raises:
        ValueError: ``doc`` has no points or no axes.
    """
    axes = list(doc.get("axes", {}))
    if not axes or not doc.get("points"):
        raise ValueError("the stability map has no points or no gain axes to draw")
    cols = 2 if len(axes) > 1 else 1
    rows = (len(axes) + cols - 1) // cols
    fig = Figure(figsize=(6.0 * cols, 3.8 * rows + 0.9), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(rows, cols, squeeze=False)
    for k, axis in enumerate(axes):
        _panel(grid[k // cols][k % cols], doc, axis)
    for k in range(len(axes), rows * cols):
        grid[k // cols][k % cols].set_visible(False)
    grid[0][0].legend(loc="best", fontsize=8)
    rule = doc["leadlag_rule"]["text"]
    fig.suptitle(
        "Largest stable gain against the measured loop time (other gains at the seed's)\n"
        f"lag-lead on: {rule} (T = servo period)\n"
        "open ▲: top of the grid stable (a lower bound); open ▼: smallest value unstable",
        fontsize=9,
    )
    out = Path(path)
    fig.savefig(out)
    return out
