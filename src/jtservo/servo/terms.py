"""The joint-space torque terms of seed eqs. (4) to (7), each a pure function.

All vectors are (7,), SI units: rad, rad/s, N·m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from jtservo._validate import finite_array
from jtservo.servo.exceptions import InvalidCommandError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FrictionDeadband:
    """Deadband Coulomb compensation of seed eq. (4), per joint.

    τ_fric[i] = c1[i] if q̇[i] > v1[i]; 0 if v2[i] <= q̇[i] <= v1[i]; c2[i] if q̇[i] < v2[i].

    Attributes:
        c1: torque above the deadband, N·m (normally > 0).
        c2: torque below the deadband, N·m (normally < 0).
        v1: upper deadband edge, rad/s.
        v2: lower deadband edge, rad/s, <= v1.
    """

    c1: Array
    c2: Array
    v1: Array
    v2: Array

    def __post_init__(self) -> None:
        for name in ("c1", "c2", "v1", "v2"):
            object.__setattr__(
                self, name, finite_array(f"friction.{name}", getattr(self, name), (7,))
            )
        if (self.v2 > self.v1).any():
            raise InvalidCommandError("friction.v2", "above v1", "v2 <= v1 at every joint")

    def __call__(self, qd: Array) -> Array:
        """τ_fric (7,) for joint velocities q̇ (7,)."""
        return np.where(qd > self.v1, self.c1, np.where(qd < self.v2, self.c2, 0.0))


@dataclass(frozen=True)
class JointLimitSprings:
    """Joint-limit avoidance springs of seed eq. (5), per joint.

    τ_jl[i] = k[i](l1[i] − q[i]) if q[i] > l1[i]; 0 in [l2, l1]; k[i](l2[i] − q[i]) below l2.

    Attributes:
        l1: upper onset, rad. l2: lower onset, rad, <= l1. k: stiffness, N·m/rad, >= 0.
    """

    l1: Array
    l2: Array
    k: Array

    def __post_init__(self) -> None:
        for name in ("l1", "l2", "k"):
            object.__setattr__(
                self, name, finite_array(f"joint_limits.{name}", getattr(self, name), (7,))
            )
        if (self.l2 > self.l1).any():
            raise InvalidCommandError("joint_limits.l2", "above l1", "l2 <= l1 at every joint")
        if (self.k < 0).any():
            raise InvalidCommandError("joint_limits.k", "negative", "k >= 0 N·m/rad")

    def __call__(self, q: Array) -> Array:
        """τ_jl (7,) for joint angles q (7,)."""
        # clip(q, l2, l1) − q is l1 − q above l1, l2 − q below l2, zero between.
        return self.k * (np.minimum(np.maximum(q, self.l2), self.l1) - q)


@dataclass(frozen=True)
class JointCentering:
    """The seed's self-motion vector (§2): τ[0] = −k (q[0] − centre), zero elsewhere.

    An optional joint damping −d q̇ (all joints) is added; once projected by eq. (6) it
    damps only the self-motion. The seed has d = 0; with joint-1 stiction, a self-motion
    that sticks and then jumps shakes the tool, and d > 0 keeps the jump slow.

    Attributes:
        k: stiffness, N·m/rad, >= 0.
        centre: centre of joint 1's travel, rad.
        damping: d, N·m·s/rad, >= 0.
        joint: which joint to centre (0-based); the seed's is joint 1 (index 0).
    """

    k: float
    centre: float = 0.0
    damping: float = 0.0
    joint: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k) and self.k >= 0):
            raise InvalidCommandError("nullspace.k", f"{self.k}", "finite k >= 0 N·m/rad")
        if not (np.isfinite(self.damping) and self.damping >= 0):
            raise InvalidCommandError("nullspace.damping", f"{self.damping}", "finite >= 0")
        if not (np.isfinite(self.centre) and abs(self.centre) <= np.pi):
            raise InvalidCommandError("nullspace.centre", f"{self.centre}", "−π to π rad")
        if not (0 <= self.joint < 7):
            raise InvalidCommandError("nullspace.joint", f"{self.joint}", "0..6")

    def __call__(self, q: Array, qd: Array) -> Array:
        """The self-motion vector τ (7,) before projection."""
        tau = qd * -self.damping
        tau[self.joint] -= self.k * (float(q[self.joint]) - self.centre)
        return tau


def nullspace_torque(P: Array, tau: Array) -> Array:
    """τ_ns = (I − J⁺J) τ, seed eq. (6): torque that only produces self-motion."""
    return P @ tau
