"""A first-order lag-lead compensator for the velocity feedback path (seed §2, ref. [22])."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jtservo.servo.exceptions import InvalidCommandError

Array = NDArray[np.float64]


@dataclass
class LeadLag:
    """C(s) = (τ_z s + 1) / (τ_p s + 1) per channel, discretised by Tustin at period T.

    τ_p > τ_z is a lag (it removes high-frequency content from the velocity feedback);
    τ_z > τ_p is a lead. The DC gain is 1, so a steady velocity passes unchanged.

    Attributes:
        period: sample period T, s.
        tau_zero: τ_z, s, >= 0.
        tau_pole: τ_p, s, >= 0.
    """

    period: float
    tau_zero: float
    tau_pole: float
    _x1: Array | None = field(default=None, repr=False)
    _y1: Array | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for name in ("period", "tau_zero", "tau_pole"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InvalidCommandError(f"leadlag.{name}", f"{v}", "finite, >= 0 s")
        if self.period <= 0:
            raise InvalidCommandError("leadlag.period", f"{self.period}", "> 0 s")
        a = 2.0 / self.period
        den = a * self.tau_pole + 1.0
        self._b0 = (a * self.tau_zero + 1.0) / den
        self._b1 = (1.0 - a * self.tau_zero) / den
        self._a1 = (1.0 - a * self.tau_pole) / den

    def reset(self) -> None:
        """Forgets the past (at a mode switch); the next output starts from steady state."""
        self._x1 = self._y1 = None

    def __call__(self, x: Array) -> Array:
        """Filters one sample x (n,) and returns y (n,)."""
        if self._x1 is None or self._y1 is None or self._x1.shape != x.shape:
            self._x1, self._y1 = x.copy(), x.copy()
        y = self._b0 * x + self._b1 * self._x1 - self._a1 * self._y1
        self._x1, self._y1 = x.copy(), y
        return y
