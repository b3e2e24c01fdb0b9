"""Checks and the time axis shared by the time-series figures (tracking, torques)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from jtservo.exceptions import InvalidInputError

Array = NDArray[np.float64]


def shape_text(shape: tuple[int | None, ...], unit: str = "") -> str:
    """ "an array of shape (N, 3)" (None: any length), with a unit if given."""
    dims = ", ".join("N" if n is None else str(n) for n in shape)
    text = f"an array of shape ({dims}{',' if len(shape) == 1 else ''})"
    return f"{text}, {unit}" if unit else text


def series(
    name: str, value: ArrayLike, shape: tuple[int | None, ...], unit: str = "", nan: str = ""
) -> Array:
    """``value`` as a float array of ``shape`` (None: any length); NaN allowed (``nan``
    says where, in the message), Inf not.

    Raises:
        InvalidInputError: not numeric, another shape, or an Inf; named ``name``.
    """
    want = shape_text(shape, unit)
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(name, "not numeric", want) from None
    if a.ndim != len(shape) or any(
        w is not None and n != w for n, w in zip(a.shape, shape, strict=True)
    ):
        raise InvalidInputError(name, f"shape {a.shape}", want)
    if np.isinf(a).any():
        raise InvalidInputError(name, "contains Inf", f"finite values, or NaN {nan}".strip())
    return a


def sample_times(t: ArrayLike) -> Array:
    """``t`` as (N,) sample times, s: at least one, finite and non-decreasing."""
    ts = series("t", t, (None,), "s")
    if ts.size == 0:
        raise InvalidInputError("t", "empty", "at least one sample time, s")
    if not np.isfinite(ts).all() or (np.diff(ts) < 0.0).any():
        raise InvalidInputError("t", "not finite and non-decreasing", "sample times, s")
    return ts


def save_with_time_axis(fig: Figure, bottom: Axes, ts: Array, path: str | Path) -> Path:
    """Labels the shared time axis on its bottom panel, fits it to ``ts`` (a second if
    there is one sample) and writes the PNG."""
    bottom.set_xlabel("time (s)")
    bottom.set_xlim(float(ts[0]), float(ts[-1]) if ts[-1] > ts[0] else float(ts[0]) + 1.0)
    out = Path(path)
    fig.savefig(out, format="png")
    return out
