"""Servo Level parameters: friction, joint-limit and null-space terms, limits, period."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.spec import ArmSpec
from jtservo.servo.exceptions import InvalidCommandError
from jtservo.servo.terms import FrictionDeadband, JointCentering, JointLimitSprings

Array = NDArray[np.float64]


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
            InvalidCommandError: the file is unreadable or a value is out of range.
        """
        try:
            if path is None:
                text = resources.files("jtservo.servo").joinpath("data/servo.toml").read_text()
            else:
                text = Path(path).read_text()
            raw = tomllib.loads(text)
            f, jl, ns, ll = raw["friction"], raw["joint_limits"], raw["nullspace"], raw["leadlag"]
            c = float(f["fraction_of_coulomb"]) * arm.drive.coulomb
            v = float(f["deadband_rad_s"])
            margin = np.deg2rad(float(jl["margin_deg"]))
            params = cls(
                period=float(raw["period_s"]),
                friction=FrictionDeadband(c, -c, np.full(7, v), np.full(7, -v)),
                joint_limits=JointLimitSprings(
                    arm.limits.upper - margin, arm.limits.lower + margin, jl["k_Nm_per_rad"]
                ),
                centering=JointCentering(
                    float(ns["k_Nm_per_rad"]),
                    float(ns["centre_rad"]),
                    float(ns.get("damping_Nms_per_rad", 0.0)),
                ),
                torque_limit=arm.limits.torque.copy(),
                leadlag=(float(ll["tau_zero_s"]), float(ll["tau_pole_s"]))
                if ll.get("enabled", False)
                else None,
            )
        except InvalidCommandError:
            raise
        except OSError as exc:
            raise InvalidCommandError("servo file", f"cannot read ({exc})", "a TOML file") from None
        except tomllib.TOMLDecodeError as exc:
            raise InvalidCommandError("servo file", f"not TOML ({exc})", "valid TOML") from None
        except KeyError as exc:
            raise InvalidCommandError(
                "servo file", f"missing {exc}", "see servo/data/servo.toml"
            ) from None
        except (TypeError, ValueError) as exc:
            raise InvalidCommandError("servo file", f"bad value ({exc})", "numbers") from None
        if overrides:
            params = replace(params, **overrides)
        return params
