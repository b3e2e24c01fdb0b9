"""Cartesian tracking-error figure: the tool's position error against its goal over time.

:func:`tracking_errors` draws the x, y and z components of p_actual − p_desired (world
frame) and its norm in mm, and, if given, the orientation error in degrees on a second
panel, with the RMS and the maximum in the legend. Rows without an active goal (NaN) are
left out: the lines break there. :func:`tracking_summary` computes the same statistics
without drawing.

Drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no
global backend state) and saved as a PNG.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.figures._series import sample_times, save_with_time_axis, series

Array = NDArray[np.float64]

#: Colours of the x, y, z components and the norm.
COMPONENT_COLOURS = ("tab:red", "tab:green", "tab:blue", "black")
#: Fill colours of the shaded phases (cycled).
PHASE_COLOURS = ("#deebf7", "#fee6ce", "#e5f5e0", "#efedf5", "#fde0ef")


def _rms_max(x: Array) -> tuple[float, float]:
    """RMS and maximum of |x| over its finite entries (NaN, NaN if there are none)."""
    v = np.abs(x[np.isfinite(x)])
    if v.size == 0:
        return math.nan, math.nan
    return float(np.sqrt(np.mean(v**2))), float(v.max())


def _validated(
    t: ArrayLike, p_desired: ArrayLike, p_actual: ArrayLike, angle_error: ArrayLike | None
) -> tuple[Array, Array, Array | None]:
    """(t (N,), error (N, 3) m with NaN rows where no goal, angle (N,) rad or None)."""
    ts = sample_times(t)
    n = ts.size
    pd = series("p_desired", p_desired, (n, 3), nan="where no goal")
    pa = series("p_actual", p_actual, (n, 3), nan="where no goal")
    err = pa - pd
    err[~np.isfinite(err).all(axis=1)] = np.nan
    if not np.isfinite(err).any():
        raise InvalidInputError(
            "p_desired",
            "no row where both p_desired and p_actual are finite",
            "at least one sample with an active goal",
        )
    ang = (
        None
        if angle_error is None
        else series("angle_error", angle_error, (n,), nan="where no goal")
    )
    return ts, err, ang


def tracking_summary(
    p_desired: ArrayLike, p_actual: ArrayLike, angle_error: ArrayLike | None = None
) -> dict[str, Any]:
    """RMS and maximum tracking errors over the rows where a goal was active.

    Args:
        p_desired: (N, 3) goal positions, world frame, m; NaN rows where no goal.
        p_actual: (N, 3) actual tool positions, world frame, m; NaN rows are skipped.
        angle_error: optional (N,) orientation error angle, rad (NaN where no goal).

    Returns:
        ``samples`` (rows used), ``rms_mm``, ``max_mm`` of ‖p_actual − p_desired‖, per
        component ``rms_xyz_mm`` and ``max_xyz_mm`` (lists of 3, of |component|), and,
        with ``angle_error``, ``rms_deg`` and ``max_deg`` of |angle|.

    Raises:
        InvalidInputError: a shape is wrong, a value is Inf, or no row has both positions.
    """
    pd = series("p_desired", p_desired, (None, 3), nan="where no goal")
    n = pd.shape[0]
    _, err, ang = _validated(np.arange(n, dtype=float), pd, p_actual, angle_error)
    ok = np.isfinite(err).all(axis=1)
    e_mm = err[ok] * 1e3
    norm = np.linalg.norm(e_mm, axis=1)
    out: dict[str, Any] = {
        "samples": int(ok.sum()),
        "rms_mm": float(np.sqrt(np.mean(norm**2))),
        "max_mm": float(norm.max()),
        "rms_xyz_mm": [float(x) for x in np.sqrt(np.mean(e_mm**2, axis=0))],
        "max_xyz_mm": [float(x) for x in np.abs(e_mm).max(axis=0)],
    }
    if ang is not None:
        out["rms_deg"], out["max_deg"] = (math.degrees(x) for x in _rms_max(ang))
    return out


def _phases(phases: Sequence[tuple[float, float, str]] | None) -> list[tuple[float, float, str]]:
    out: list[tuple[float, float, str]] = []
    for i, item in enumerate(phases or ()):
        try:
            a, b, label = item
            a, b = float(a), float(b)
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"phases[{i}]", f"got {item!r}", "(t_start s, t_end s, label)"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b)) or b < a:
            raise InvalidInputError(
                f"phases[{i}]", f"times {a!r} to {b!r}", "finite, t_start <= t_end"
            )
        out.append((a, b, str(label)))
    return out


def tracking_errors(
    t: ArrayLike,
    p_desired: ArrayLike,
    p_actual: ArrayLike,
    path: str | Path,
    title: str = "",
    angle_error: ArrayLike | None = None,
    phases: Sequence[tuple[float, float, str]] | None = None,
) -> Path:
    """Draws the tool's position error (and orientation error) over time as a PNG.

    Args:
        t: (N,) sample times, s, non-decreasing.
        p_desired: (N, 3) the goal position x_d of each sample, world frame, m; NaN rows
            where no goal was active (those samples are left out and the lines break).
        p_actual: (N, 3) the actual tool position, world frame, m (NaN rows skipped too).
        path: the PNG to write.
        title: figure title (default "Tracking error").
        angle_error: optional (N,) orientation error angle, rad (the rotation-vector norm
            of R_d·inv(R)); drawn in degrees on a second panel. NaN where no goal.
        phases: optional (t_start s, t_end s, label) intervals, shaded and labelled on
            every panel (e.g. each motion of a task).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        InvalidInputError: a shape is wrong (the message names the argument), a value is
            Inf, ``t`` is not non-decreasing, no row has both positions, or a phase is
            malformed. Nothing is written then.
    """
    ts, err, ang = _validated(t, p_desired, p_actual, angle_error)
    spans = _phases(phases)
    stats = tracking_summary(p_desired, p_actual, angle_error)
    e_mm = err * 1e3
    norm = np.linalg.norm(e_mm, axis=1)  # NaN rows stay NaN

    panels = 2 if ang is not None else 1
    fig = Figure(figsize=(11.0, 3.2 * panels + 1.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]

    ax = axes[0]
    for k, name in enumerate("xyz"):
        ax.plot(
            ts,
            e_mm[:, k],
            color=COMPONENT_COLOURS[k],
            lw=1.0,
            label=f"{name} (RMS {stats['rms_xyz_mm'][k]:.3g}, max {stats['max_xyz_mm'][k]:.3g} mm)",
        )
    ax.plot(
        ts,
        norm,
        color=COMPONENT_COLOURS[3],
        lw=1.6,
        label=f"‖e‖ (RMS {stats['rms_mm']:.3g}, max {stats['max_mm']:.3g} mm)",
    )
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_ylabel("position error p − x_d, world (mm)")

    if ang is not None:
        ax2 = axes[1]
        ax2.plot(
            ts,
            np.degrees(ang),
            color="tab:purple",
            lw=1.2,
            label=f"angle (RMS {stats['rms_deg']:.3g}°, max {stats['max_deg']:.3g}°)",
        )
        ax2.axhline(0.0, color="0.6", lw=0.6)
        ax2.set_ylabel("orientation error (deg)")

    for i, (a, b, label) in enumerate(spans):
        colour = PHASE_COLOURS[i % len(PHASE_COLOURS)]
        for axk in axes:
            axk.axvspan(a, b, color=colour, alpha=0.7, lw=0, zorder=0)
            axk.axvline(a, color="0.5", lw=0.6, ls=":", zorder=1)
        axes[0].text(
            a,
            0.98,
            f" {label}",
            transform=axes[0].get_xaxis_transform(),
            ha="left",
            va="top",
            fontsize=8,
            clip_on=True,
        )

    for axk in axes:
        axk.grid(True, alpha=0.3)
        axk.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.suptitle(
        f"{title or 'Tracking error'}: RMS {stats['rms_mm']:.3g} mm, max "
        f"{stats['max_mm']:.3g} mm over {stats['samples']} samples"
    )
    return save_with_time_axis(fig, axes[-1], ts, path)
