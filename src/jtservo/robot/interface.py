"""The K-1607 controller's interface data: torque-interface timing, serial link, raw
feedback units and the hold. Loaded from ``data/k1607_interface.toml``.

Both the emulated controller (``jtservo.sim.controller``) and the Joint Feedback process
use these numbers, as a real system's drive and its calibration file would agree.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.exceptions import ArmDataError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RawUnits:
    """Conversion between SI joint feedback and the controller's raw units.

    Attributes:
        counts_per_rad: (7,) encoder counts per joint radian.
        volts_per_rad_s: (7,) tachometer volts per joint rad/s.
        full_scale_v: the tachometer ADC's range, ±V.
        adc_bits: its resolution.
    """

    counts_per_rad: Array
    volts_per_rad_s: Array
    full_scale_v: float
    adc_bits: int

    @property
    def volt_lsb(self) -> float:
        """One ADC step, V."""
        return 2.0 * self.full_scale_v / (1 << self.adc_bits)

    def to_raw(self, q: Array, qd: Array) -> tuple[NDArray[np.int64], Array]:
        """(counts, volts): quantised encoder counts and ADC-quantised, clipped volts."""
        counts = np.rint(q * self.counts_per_rad).astype(np.int64)
        v = np.clip(qd * self.volts_per_rad_s, -self.full_scale_v, self.full_scale_v)
        return counts, np.rint(v / self.volt_lsb) * self.volt_lsb

    def to_si(self, counts: Array, volts: Array) -> tuple[Array, Array]:
        """(q rad, q̇ rad/s) from raw counts and volts."""
        return counts / self.counts_per_rad, volts / self.volts_per_rad_s


@dataclass(frozen=True)
class Interface:
    """The controller's interface.

    Attributes:
        tick_s: torque-interface period, s.
        watchdog_s: longest gap between new torque commands before the hold, s.
        command_transfer_s, feedback_transfer_s: serial packet transfer times, s.
        raw: raw feedback units.
        brake_stiffness, brake_damping: (7,) the hold's joint lock.
    """

    tick_s: float
    watchdog_s: float
    command_transfer_s: float
    feedback_transfer_s: float
    raw: RawUnits
    brake_stiffness: Array
    brake_damping: Array

    def replace(self, **changes: Any) -> Interface:
        """A copy with some timing values changed (checked like the file's)."""
        from dataclasses import replace

        out = replace(self, **changes)
        _check(out)
        return out


def _vec(table: dict[str, Any], key: str, where: str) -> Array:
    try:
        v = np.asarray(table[key], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ArmDataError(f"{where}.{key}: missing or not numbers") from None
    if v.shape != (7,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ArmDataError(f"{where}.{key}: {v.tolist()} (allowed: 7 positive finite numbers)")
    return v


def _check(i: Interface) -> None:
    for name in ("tick_s", "watchdog_s", "command_transfer_s", "feedback_transfer_s"):
        v = getattr(i, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ArmDataError(f"{name}: {v!r} (allowed: a positive number of seconds)")
    if i.watchdog_s < i.tick_s:
        raise ArmDataError(
            f"watchdog_s: {i.watchdog_s} s (allowed: at least one tick, {i.tick_s} s)"
        )


def load_interface(path: str | Path | None = None) -> Interface:
    """Reads the interface data file (the packaged one by default)."""
    try:
        if path is None:
            text = (
                resources.files("jtservo.robot").joinpath("data/k1607_interface.toml").read_text()
            )
        else:
            text = Path(path).read_text()
        d = tomllib.loads(text)
        ti, sl, fb, hold = d["torque_interface"], d["serial_link"], d["feedback"], d["hold"]
        raw = RawUnits(
            _vec(fb, "counts_per_rad", "feedback"),
            _vec(fb, "volts_per_rad_s", "feedback"),
            float(fb["tach_full_scale_v"]),
            int(fb["adc_bits"]),
        )
        out = Interface(
            float(ti["tick_s"]),
            float(ti["watchdog_s"]),
            float(sl["command_transfer_s"]),
            float(sl["feedback_transfer_s"]),
            raw,
            _vec(hold, "brake_stiffness_Nm_per_rad", "hold"),
            _vec(hold, "brake_damping_Nms_per_rad", "hold"),
        )
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ArmDataError(f"interface file {path or 'k1607_interface.toml'}: {exc}") from None
    _check(out)
    return out


@cache
def interface() -> Interface:
    """The packaged K-1607 interface data (cached)."""
    return load_interface()
