"""Servo gains: validated once when built, then used every cycle without checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import symmetric_psd
from jtservo.servo.exceptions import InvalidGainsError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Gains:
    """A pair of stiffness and damping matrices, symmetric positive semi-definite.

    n = 6 for the Cartesian laws (units N/m and N·m/rad for Kp; N·s/m and N·m·s/rad for
    Kv, translation first), 7 for eq. (8) (the 7th row is the elbow angle, N·m/rad) or
    for joint gains (N·m/rad, N·m·s/rad).

    Attributes:
        Kp: (n, n) stiffness.
        Kv: (n, n) damping.
    """

    Kp: Array
    Kv: Array

    def __post_init__(self) -> None:
        Kp = np.asarray(self.Kp, dtype=np.float64)
        n = Kp.shape[0] if Kp.ndim == 2 else -1
        if n not in (6, 7):
            raise InvalidGainsError("Kp", f"shape {Kp.shape}", "(6, 6) or (7, 7)")
        object.__setattr__(self, "Kp", symmetric_psd("Kp", Kp, n, error=InvalidGainsError))
        object.__setattr__(self, "Kv", symmetric_psd("Kv", self.Kv, n, error=InvalidGainsError))
        self.Kp.flags.writeable = False
        self.Kv.flags.writeable = False

    @property
    def n(self) -> int:
        """Task dimension, 6 or 7."""
        return int(self.Kp.shape[0])

    @classmethod
    def diagonal(cls, kp: ArrayLike, kv: ArrayLike) -> Gains:
        """Gains from their diagonals (6 or 7 values each)."""
        return cls(
            np.diag(np.asarray(kp, dtype=np.float64)), np.diag(np.asarray(kv, dtype=np.float64))
        )


#: The largest gains the seed used with eq. (7) in free space (§4.1).
FREE_SPACE = Gains.diagonal([4000, 4000, 4000, 700, 700, 700], [200, 200, 200, 30, 30, 30])
#: The seed's table-contact gains (§4.1, Figure 4): soft in world Z.
TABLE = Gains.diagonal([2500, 2500, 300, 500, 500, 500], [55, 55, 20, 30, 30, 30])


def to_joint_space(J: Array, K: Array) -> Array:
    """JᵀKJ (7, 7): a Cartesian gain seen in joint space (seed §2), unchecked."""
    return J.T @ K @ J


def joint_gains_from_cartesian(J: Array, gains: Gains) -> Gains:
    """Joint-space gains K1 = JᵀKpJ, K2 = JᵀKvJ of the seed's joint-space variant (§2)."""
    K1, K2 = to_joint_space(J, gains.Kp), to_joint_space(J, gains.Kv)
    return Gains(0.5 * (K1 + K1.T), 0.5 * (K2 + K2.T))
