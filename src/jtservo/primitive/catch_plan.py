"""The ball catch's plan (seed §4.2): its parameters, as ``data/catch.toml`` gives them.

"The Primitive Planning process sends parameters such as the minimum and maximum gains,
maximum Cartesian force and torque, nominal goal orientation, and maximum pivot rotation
to the Execution process." :class:`CatchPlan` is those parameters: read from the plan
file, sent through common memory (:meth:`CatchPlan.record`, the ``catch_plan`` record of
:mod:`jtservo.primitive.buffers`) and checked again where they are read back
(:meth:`CatchPlan.from_record`). The packaged file documents each.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar

import numpy as np

from jtservo.primitive.exceptions import PlanningFileError
from jtservo.settings import Flag, Real, SettingsBase, Vector, settings

#: The plan file's sections and their keys (the class is flat).
SECTIONS: dict[str, tuple[str, ...]] = {
    "cup": ("mouth_in_tool",),
    "line": ("drop_m", "back_m", "u_limit_m", "cup_tilt_deg", "aim_out_m"),
    "gains": ("Kp_min", "Kp_max", "Kv_min", "Kv_max"),
    "limits": ("force_max_n", "torque_max_nm"),
    "pivot": ("gain_rad_per_m", "max_deg"),
    "prediction": ("w", "pullback", "feedforward"),
    "match": ("fraction", "time_s"),
    "accel_limit": ("accel_max", "speed_max"),
    "replan": ("min_time_s",),
    "estimate": (
        "estimate_Kp",
        "estimate_Kv",
        "estimate_force_max_n",
        "horizon_periods",
        "gate_m",
        "window",
        "slide_from",
    ),
    "end": ("done_after_s",),
}
_GAIN = Annotated[tuple[float, ...], Vector(6, 0.0, 1e5)]


@settings
class CatchPlan(SettingsBase):
    """The catch's parameters (the packaged ``catch.toml`` documents each).

    Gains are diagonals, translation first. Lengths m, angles deg, times s.

    Raises:
        PlanningFileError: a value is out of range, a minimum gain above its maximum, or
            a Kp_min entry not positive (``field`` names the file and the key).
    """

    error = PlanningFileError
    sections: ClassVar[Mapping[str, str]] = {k: s for s, keys in SECTIONS.items() for k in keys}
    packaged = ("jtservo.primitive", "data/catch.toml")

    mouth_in_tool: Annotated[tuple[float, ...], Vector(3, -0.5, 0.5, "m")] = (-0.0851, 0.0, -0.075)
    drop_m: Annotated[float, Real(0.0, 0.3, "m")] = 0.06
    back_m: Annotated[float, Real(0.0, 0.3, "m")] = 0.08
    u_limit_m: Annotated[float, Real(0.0, 0.6, "m")] = 0.27
    cup_tilt_deg: Annotated[float, Real(-45.0, 45.0, "deg")] = 10.0
    aim_out_m: Annotated[float, Real(-0.1, 0.1, "m")] = 0.0
    Kp_min: _GAIN = (1500.0, 1500.0, 1500.0, 300.0, 300.0, 300.0)
    Kp_max: _GAIN = (4000.0, 4000.0, 4000.0, 700.0, 700.0, 700.0)
    Kv_min: _GAIN = (100.0, 100.0, 100.0, 20.0, 20.0, 20.0)
    Kv_max: _GAIN = (200.0, 200.0, 200.0, 30.0, 30.0, 30.0)
    force_max_n: Annotated[float, Real(1.0, 5000.0, "N")] = 250.0
    torque_max_nm: Annotated[float, Real(0.1, 500.0, "N·m")] = 40.0
    gain_rad_per_m: Annotated[float, Real(0.0, 50.0, "rad/m")] = 1.5
    max_deg: Annotated[float, Real(0.0, 60.0, "deg")] = 20.0
    w: Annotated[float, Real(0.0, 5.0)] = 1.0
    pullback: Flag = True
    feedforward: Flag = True
    fraction: Annotated[float, Real(0.0, 1.5)] = 0.0
    time_s: Annotated[float, Real(0.0, 1.0, "s")] = 0.2
    accel_max: Annotated[float, Real(0.01, 100.0, "m/s²")] = 4.0
    speed_max: Annotated[float, Real(0.01, 10.0, "m/s")] = 1.0
    min_time_s: Annotated[float, Real(0.005, 2.0, "s")] = 0.08
    estimate_Kp: _GAIN = (8000.0, 8000.0, 8000.0, 700.0, 700.0, 700.0)
    estimate_Kv: _GAIN = (300.0, 300.0, 300.0, 30.0, 30.0, 30.0)
    estimate_force_max_n: Annotated[float, Real(1.0, 5000.0, "N")] = 1000.0
    horizon_periods: Annotated[float, Real(0.0, 20.0, "vision update periods")] = 1.0
    gate_m: Annotated[float, Real(0.001, 0.2, "m")] = 0.008
    window: Annotated[float, Real(2.0, 50.0, "samples")] = 6.0
    slide_from: Annotated[float, Real(0.0, 50.0, "samples")] = 4.0
    done_after_s: Annotated[float, Real(0.05, 10.0, "s")] = 0.6
    source: str = dataclasses.field(default="", compare=False)

    def __post_init__(self) -> None:
        for lo, hi in (("Kp_min", "Kp_max"), ("Kv_min", "Kv_max")):
            if any(a > b for a, b in zip(getattr(self, lo), getattr(self, hi), strict=True)):
                raise PlanningFileError(lo, "above the maximum", f"≤ gains.{hi}")
        for name in ("Kp_min", "estimate_Kp"):
            if min(getattr(self, name)) <= 0.0:
                raise PlanningFileError(name, "not positive", "> 0 (definite)")
        if 0.0 < self.slide_from < 3.0 or self.slide_from != int(self.slide_from):
            raise PlanningFileError(
                "slide_from", f"{self.slide_from:g}", "0 (never), or a whole 3 to 50 samples"
            )

    # -- common memory: Primitive Planning sends the plan to Execution (seed §4.2) -----
    def record(self) -> dict[str, Any]:
        """The plan as ``catch_plan`` record values."""
        return {
            f.name: np.asarray(getattr(self, f.name), dtype=np.float64)
            for f in dataclasses.fields(self)
            if f.name != "source"
        }

    @classmethod
    def from_record(cls, rec: Any) -> CatchPlan:
        """The plan from a ``catch_plan`` record (checked again)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name == "source":
                continue
            v = np.asarray(rec[f.name])
            if f.name in ("pullback", "feedforward"):
                out[f.name] = bool(v > 0.5)
            elif v.shape == ():
                out[f.name] = float(v)
            else:
                out[f.name] = tuple(float(x) for x in v)
        return cls(**out, source="catch_plan record")


def record_fields() -> tuple[tuple[str, tuple[int, ...]], ...]:
    """(name, shape) of each plan parameter in the ``catch_plan`` record, in order."""
    plan = CatchPlan()
    return tuple(
        (f.name, np.shape(getattr(plan, f.name)))
        for f in dataclasses.fields(CatchPlan)
        if f.name != "source"
    )
