"""Joint-torque figure: the servo's commanded torque of each joint beside its limit.

:func:`joint_torques` draws one small panel per joint (seven, sharing the time axis) with
the commanded torque, optionally the torque the arm applied, and the ±limit as dashed
lines; each panel's title gives the peak |τ| as a percentage of the limit and flags a
joint at or over it. :func:`peak_fraction` computes those peaks without drawing, and
:func:`joint_titles` the titles. The K-1607's limits are
``jtservo.robot.k1607.spec().limits.torque``.

Drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no
global backend state) and saved as a PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.figures._series import sample_times, save_with_time_axis, series

Array = NDArray[np.float64]

NJ = 7

#: A peak at or above this fraction of the limit is reported as saturated.
SATURATED = 0.995

COMMANDED_COLOUR = "tab:blue"
APPLIED_COLOUR = "tab:orange"
LIMIT_COLOUR = "tab:red"


def _torques(name: str, value: ArrayLike, n: int | None = None, need_row: bool = True) -> Array:
    """``value`` as an (n, 7) float array, N·m; NaN rows allowed, Inf not (and, if
    ``need_row``, at least one finite row)."""
    a = series(name, value, (n, NJ), "N·m", nan="rows")
    if need_row and not np.isfinite(a).all(axis=1).any():
        raise InvalidInputError(name, "no finite row", "at least one sample of 7 torques")
    return a


def _limits(value: ArrayLike) -> Array:
    try:
        lim = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError("limits", "not numeric", f"({NJ},) values > 0, N·m") from None
    if lim.shape != (NJ,):
        raise InvalidInputError("limits", f"shape {lim.shape}", f"shape ({NJ},), N·m")
    if not (np.isfinite(lim).all() and (lim > 0).all()):
        raise InvalidInputError("limits", f"values {lim.tolist()}", "finite values > 0, N·m")
    return lim


def _fractions(name: str, value: ArrayLike) -> Array:
    f = np.asarray(value, dtype=np.float64)
    if f.shape != (NJ,) or not np.isfinite(f).all() or (f < 0).any():
        raise InvalidInputError(name, f"shape {f.shape}", f"({NJ},) finite values ≥ 0")
    return f


def peak_fraction(tau: ArrayLike, limits: ArrayLike) -> Array:
    """Each joint's peak |τ| as a fraction of its torque limit.

    Args:
        tau: (N, 7) joint torques, N·m; rows with a NaN are skipped.
        limits: (7,) the joint torque limits (symmetric ±), N·m, > 0.

    Returns:
        (7,) max over the finite rows of |τ[:, i]| / limits[i], dimensionless: 1.0 is
        at the limit, above 1.0 over it (× 100 for the percentage the figure shows).

    Raises:
        InvalidInputError: ``tau`` is not (N, 7), has an Inf or no finite row, or
            ``limits`` is not (7,) finite and positive.
    """
    t = _torques("tau", tau)
    lim = _limits(limits)
    rows = t[np.isfinite(t).all(axis=1)]
    return np.asarray(np.abs(rows).max(axis=0) / lim, dtype=np.float64)


def joint_titles(
    fraction: ArrayLike, limits: ArrayLike, applied_fraction: ArrayLike | None = None
) -> list[str]:
    """The panel titles: ``joint i: peak P % of L N·m``, flagged when saturated or over.

    Args:
        fraction: (7,) peak |τ| / limit of the commanded torque (:func:`peak_fraction`).
        limits: (7,) the joint torque limits, N·m.
        applied_fraction: optional (7,) the same for the applied torque.

    Returns:
        Seven titles, joints numbered 1 to 7 as in the seed; a peak at or above
        :data:`SATURATED` of the limit ends in "(saturated)", one above it in
        "(OVER LIMIT)".
    """
    lim = _limits(limits)
    f = _fractions("fraction", fraction)
    fa = None if applied_fraction is None else _fractions("applied_fraction", applied_fraction)
    out = []
    for i in range(NJ):
        text = f"joint {i + 1}: peak {100 * f[i]:.0f} % of {lim[i]:g} N·m"
        if fa is not None:
            text += f" (applied {100 * fa[i]:.0f} %)"
        worst = max(f[i], fa[i] if fa is not None else 0.0)
        if worst > 1.0:
            text += " (OVER LIMIT)"
        elif worst >= SATURATED:
            text += " (saturated)"
        out.append(text)
    return out


def joint_torques(
    t: ArrayLike,
    tau: ArrayLike,
    limits: ArrayLike,
    path: str | Path,
    title: str = "",
    tau_applied: ArrayLike | None = None,
) -> Path:
    """Draws each joint's commanded torque against its ±limit, one panel per joint, as a PNG.

    Args:
        t: (N,) sample times, s, finite and non-decreasing.
        tau: (N, 7) the servo's commanded joint torque τ_act (seed eq. 7), N·m; NaN rows
            (no command yet) are left out and the lines break there.
        limits: (7,) the joint torque limits (symmetric ±), N·m; for the K-1607
            ``k1607.spec().limits.torque``.
        path: the PNG to write.
        title: figure title (default "Joint torques").
        tau_applied: optional (N, 7) the torque the arm applied, N·m (NaN rows skipped;
            if every row is NaN it is not drawn).

    Returns:
        ``path`` as a :class:`~pathlib.Path`. A joint at or over its limit is named in
        its panel's title (see :func:`joint_titles`), drawn in red.

    Raises:
        InvalidInputError: a shape is wrong (the message names the argument), a value is
            Inf, ``t`` is not non-decreasing, a torque array has no finite row, or a limit
            is not positive. Nothing is written then.
    """
    ts = sample_times(t)
    n = ts.size
    cmd = _torques("tau", tau, n)
    lim = _limits(limits)
    applied = None
    if tau_applied is not None:
        applied = _torques("tau_applied", tau_applied, n, need_row=False)
        if not np.isfinite(applied).all(axis=1).any():
            applied = None  # no applied torque recorded while commands were sent
    frac = peak_fraction(cmd, lim)
    frac_applied = None if applied is None else peak_fraction(applied, lim)
    titles = joint_titles(frac, lim, frac_applied)

    fig = Figure(figsize=(9.0, 13.0), dpi=110)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.045, top=0.945, hspace=0.42)
    FigureCanvasAgg(fig)
    axes = fig.subplots(NJ, 1, sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(ts, cmd[:, i], color=COMMANDED_COLOUR, lw=1.1, label="commanded τ")
        if applied is not None:
            ax.plot(ts, applied[:, i], color=APPLIED_COLOUR, lw=0.9, label="applied τ")
        ax.axhline(lim[i], color=LIMIT_COLOUR, lw=1.0, ls="--", label="± limit")
        ax.axhline(-lim[i], color=LIMIT_COLOUR, lw=1.0, ls="--")
        ax.axhline(0.0, color="0.7", lw=0.5)
        flagged = max(frac[i], frac_applied[i] if frac_applied is not None else 0.0)
        span = 1.15 * lim[i] * max(1.0, flagged)
        ax.set_ylim(-span, span)
        ax.set_ylabel("τ (N·m)", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(True, alpha=0.3)
        ax.set_title(
            titles[i],
            fontsize=9,
            loc="left",
            color=LIMIT_COLOUR if flagged >= SATURATED else "black",
            fontweight="bold" if flagged > 1.0 else "normal",
        )
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    worst = int(np.argmax(frac))
    fig.suptitle(
        f"{title or 'Joint torques'}: highest peak joint {worst + 1}, "
        f"{100 * frac[worst]:.0f} % of its limit"
    )
    return save_with_time_axis(fig, axes[-1], ts, path)
