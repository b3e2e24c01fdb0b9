"""Servo Level parameters: friction, joint-limit and null-space terms, limits, period.

The parameter file (``servo/data/servo.toml``) is read by :mod:`jtservo.settings`
(:class:`ServoFile`: its keys, types and ranges); :meth:`ServoParams.load` builds the
servo's terms from it and the arm's nominal data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.spec import ArmSpec
from jtservo.servo.exceptions import InvalidCommandError
from jtservo.servo.terms import FrictionDeadband, JointCentering, JointLimitSprings
from jtservo.settings import Flag, Real, SettingsBase, Vector, settings

Array = NDArray[np.float64]

_STIFFNESS = Annotated[float, Real(0.0, 1e4, "N·m/rad")]
#: A lag-lead time constant, s: up to 1 s, 200 servo periods.
_TAU = Annotated[float | None, Real(0.0, 1.0, "s")]


@settings
class _Friction(SettingsBase):
    """``[friction]``: the deadband compensation of seed eq. (4)."""

    error = InvalidCommandError
    #: c1 = +fraction × the arm's nominal Coulomb friction, c2 = −c1.
    fraction_of_coulomb: Annotated[float, Real(0.0, 2.0)]
    #: The deadband |q̇| ≤ this, rad/s.
    deadband_rad_s: Annotated[float, Real(0.0, 1.0, "rad/s")]


@settings
class _JointLimits(SettingsBase):
    """``[joint_limits]``: the springs of seed eq. (5)."""

    error = InvalidCommandError
    #: Each spring starts this far inside its joint's limits, deg.
    margin_deg: Annotated[float, Real(0.0, 45.0, "deg")]
    k_Nm_per_rad: Annotated[tuple[float, ...], Vector(7, 0.0, 1e5, "N·m/rad")]


@settings
class _Nullspace(SettingsBase):
    """``[nullspace]``: the self-motion vector of seed §2 and its joint damping."""

    error = InvalidCommandError
    k_Nm_per_rad: _STIFFNESS
    centre_rad: Annotated[float, Real(-math.pi, math.pi, "rad")]
    damping_Nms_per_rad: Annotated[float, Real(0.0, 1e4, "N·m·s/rad")] = 0.0


@settings
class _LeadLag(SettingsBase):
    """``[leadlag]``: the optional lag-lead on the velocity feedback path (seed §2)."""

    error = InvalidCommandError
    enabled: Flag = False
    tau_zero_s: _TAU = None
    tau_pole_s: _TAU = None

    def __post_init__(self) -> None:
        if self.enabled and (self.tau_zero_s is None or self.tau_pole_s is None):
            raise InvalidCommandError("", "enabled without tau_zero_s and tau_pole_s", "both")


@settings
class ServoFile(SettingsBase):
    """A servo parameter file (``servo/data/servo.toml`` documents each key)."""

    error = InvalidCommandError
    packaged = ("jtservo.servo", "data/servo.toml")
    period_s: Annotated[float, Real(1e-4, 0.1, "s")]
    friction: _Friction
    joint_limits: _JointLimits
    nullspace: _Nullspace
    leadlag: _LeadLag


@dataclass(frozen=True)
class ServoParams:
    """Everything the Execution process needs besides the command and the world model.

    Attributes:
        period: servo period, s.
        friction: eq. (4) deadband compensation.
        joint_limits: eq. (5) springs.
        centering: self-motion vector for eq. (6).
        torque_limit: (7,) saturation, N·m.
        leadlag: (τ_z, τ_p) in s for the velocity feedback path, or None.
    """

    period: float
    friction: FrictionDeadband
    joint_limits: JointLimitSprings
    centering: JointCentering
    torque_limit: Array
    leadlag: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.period) and 1e-4 <= self.period <= 0.1):
            raise InvalidCommandError("period", f"{self.period} s", "1e-4 to 0.1 s")
        tl = np.asarray(self.torque_limit, dtype=np.float64)
        if tl.shape != (7,) or not np.isfinite(tl).all() or (tl <= 0).any():
            raise InvalidCommandError("torque_limit", f"{self.torque_limit}", "7 values > 0 N·m")
        tl = tl.copy()
        tl.flags.writeable = False
        object.__setattr__(self, "torque_limit", tl)

    @classmethod
    def load(cls, arm: ArmSpec, path: str | Path | None = None, **overrides: Any) -> ServoParams:
        """Reads a servo parameter file (the packaged default when ``path`` is None).

        Args:
            arm: the controller's nominal arm data (limits, nominal friction).
            path: TOML file in the format of ``servo/data/servo.toml``.
            overrides: fields to replace, e.g. ``period=0.0025``.

        Raises:
            InvalidCommandError: the file is unreadable, has unknown or missing keys, or a
                value is out of range (``field`` names the file and key); or an override
                is bad.
        """
        return cls.from_file(arm, ServoFile.load(path), **overrides)

    @classmethod
    def from_file(cls, arm: ArmSpec, file: ServoFile, **overrides: Any) -> ServoParams:
        """The servo's terms from a checked parameter file and the arm's nominal data."""
        f, jl, ns, ll = file.friction, file.joint_limits, file.nullspace, file.leadlag
        c = f.fraction_of_coulomb * arm.drive.coulomb
        v = f.deadband_rad_s
        margin = np.deg2rad(jl.margin_deg)
        leadlag = None
        if ll.enabled and ll.tau_zero_s is not None and ll.tau_pole_s is not None:
            leadlag = (ll.tau_zero_s, ll.tau_pole_s)
        params = cls(
            period=file.period_s,
            friction=FrictionDeadband(c, -c, np.full(7, v), np.full(7, -v)),
            joint_limits=JointLimitSprings(
                arm.limits.upper - margin,
                arm.limits.lower + margin,
                np.asarray(jl.k_Nm_per_rad, dtype=np.float64),
            ),
            centering=JointCentering(ns.k_Nm_per_rad, ns.centre_rad, ns.damping_Nms_per_rad),
            torque_limit=arm.limits.torque.copy(),
            leadlag=leadlag,
        )
        if overrides:
            params = replace(params, **overrides)
        return params
