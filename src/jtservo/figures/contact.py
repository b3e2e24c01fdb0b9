"""The seed's Figure 5: expected and measured Z forces after table contact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

Array = NDArray[np.float64]


def contact_forces(
    log: dict[str, Array],
    kp_z: float,
    surface_z: float,
    path: str | Path,
    expected_contact_s: float | None = None,
    actual_contact_s: float | None = None,
) -> Path:
    """Draws measured Fz and the expected Kp_z × (surface − z_d) over time as a PNG.

    Args:
        log: arrays ``t`` (s), ``z_d`` (goal height, m) and ``fz`` (the force/torque
            sensor's normal force, N).
        kp_z: the Z position gain, N/m.
        surface_z: height of the sensor's top, m (the expected force counts from here).
        path: the PNG to write.
        expected_contact_s, actual_contact_s: marked with vertical lines if given.
    """
    t, z_d, fz = log["t"], log["z_d"], log["fz"]
    # The expected force, as the seed draws it: the servo's Z spring stretched from the
    # sensor's top (so its thickness counts) to the goal, from the moment the goal
    # passes the surface. The actual force starts later when the arm lags the goal.
    expected = kp_z * np.maximum(surface_z - z_d, 0.0)
    fig = Figure(figsize=(8.0, 4.5), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot(t, fz, color="tab:blue", lw=1.2, label="actual (force/torque sensor)")
    ax.plot(
        t, expected, color="tab:orange", lw=1.5, ls="--", label="expected, Kp_z × (surface − z_d)"
    )
    if expected_contact_s is not None:
        ax.axvline(expected_contact_s, color="grey", ls=":", lw=1, label="expected contact")
    if actual_contact_s is not None:
        ax.axvline(actual_contact_s, color="black", ls=":", lw=1, label="actual contact")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("Z force (N)")
    ax.set_title("Expected and actual Z forces after table contact (seed Figure 5)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    out = Path(path)
    fig.savefig(out)
    return out
