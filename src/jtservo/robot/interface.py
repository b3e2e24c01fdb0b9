"""The K-1607 controller's interface data: torque-interface timing, serial link, raw
feedback units and the hold. Loaded from ``data/k1607_interface.toml`` by the one
settings loader (:class:`InterfaceFile`, :mod:`jtservo.settings`).

Both the emulated controller (``jtservo.sim.controller``) and the Joint Feedback process
use these numbers, as a real system's drive and its calibration file would agree.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Annotated, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.exceptions import ArmDataError
from jtservo.settings import Int, Real, SettingsBase, Vector, settings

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
        """A copy with some values changed (timing values, by their file keys: ``tick_s``,
        ``watchdog_s``, ``command_transfer_s``, ``feedback_transfer_s``), checked like the
        file's.

        Raises:
            ArmDataError: an unknown key, a value out of range, or a watchdog shorter
                than a tick (``field`` names the key).
        """
        f = InterfaceFile(
            tick_s=self.tick_s,
            watchdog_s=self.watchdog_s,
            command_transfer_s=self.command_transfer_s,
            feedback_transfer_s=self.feedback_transfer_s,
            counts_per_rad=tuple(self.raw.counts_per_rad),
            volts_per_rad_s=tuple(self.raw.volts_per_rad_s),
            tach_full_scale_v=self.raw.full_scale_v,
            adc_bits=self.raw.adc_bits,
            brake_stiffness_Nm_per_rad=tuple(self.brake_stiffness),
            brake_damping_Nms_per_rad=tuple(self.brake_damping),
        )
        return interface_of(dataclasses.replace(f, **changes))


#: The interface file's sections and their keys (the class is flat).
SECTIONS: dict[str, tuple[str, ...]] = {
    "torque_interface": ("tick_s", "watchdog_s"),
    "serial_link": ("command_transfer_s", "feedback_transfer_s"),
    "feedback": ("counts_per_rad", "volts_per_rad_s", "tach_full_scale_v", "adc_bits"),
    "hold": ("brake_stiffness_Nm_per_rad", "brake_damping_Nms_per_rad"),
}
_TRANSFER = Annotated[float, Real(0.0, 0.1, "s", gt=True)]


@settings
class InterfaceFile(SettingsBase):
    """The interface data file as it is written (the packaged
    ``data/k1607_interface.toml`` documents each key); :func:`interface_of` makes the
    :class:`Interface`.

    Raises:
        ArmDataError: a missing, unknown or out-of-range key, or a watchdog shorter than
            one tick (``field`` names the file and the key).
    """

    error = ArmDataError
    sections: ClassVar[Mapping[str, str]] = {k: s for s, keys in SECTIONS.items() for k in keys}
    packaged = ("jtservo.robot", "data/k1607_interface.toml")

    tick_s: Annotated[float, Real(0.0, 0.1, "s", gt=True)]
    watchdog_s: Annotated[float, Real(0.0, 1.0, "s", gt=True)]
    command_transfer_s: _TRANSFER
    feedback_transfer_s: _TRANSFER
    counts_per_rad: Annotated[tuple[float, ...], Vector(7, 1.0, 1e9, "counts/rad")]
    volts_per_rad_s: Annotated[tuple[float, ...], Vector(7, 1e-3, 1e3, "V·s/rad")]
    tach_full_scale_v: Annotated[float, Real(0.0, 100.0, "V", gt=True)]
    adc_bits: Annotated[int, Int(1, 32)]
    brake_stiffness_Nm_per_rad: Annotated[tuple[float, ...], Vector(7, 1.0, 1e8, "N·m/rad")]
    brake_damping_Nms_per_rad: Annotated[tuple[float, ...], Vector(7, 0.01, 1e6, "N·m·s/rad")]

    def __post_init__(self) -> None:
        if self.watchdog_s < self.tick_s:
            raise ArmDataError(
                "watchdog_s", f"{self.watchdog_s} s", f"at least one tick, {self.tick_s} s"
            )


def interface_of(f: InterfaceFile) -> Interface:
    """The :class:`Interface` of a checked interface file."""
    raw = RawUnits(
        np.asarray(f.counts_per_rad, dtype=float),
        np.asarray(f.volts_per_rad_s, dtype=float),
        f.tach_full_scale_v,
        f.adc_bits,
    )
    return Interface(
        f.tick_s,
        f.watchdog_s,
        f.command_transfer_s,
        f.feedback_transfer_s,
        raw,
        np.asarray(f.brake_stiffness_Nm_per_rad, dtype=float),
        np.asarray(f.brake_damping_Nms_per_rad, dtype=float),
    )


def load_interface(path: str | Path | None = None) -> Interface:
    """Reads the interface data file (the packaged one by default).

    Raises:
        ArmDataError: unreadable, not TOML, or a bad key (see :class:`InterfaceFile`).
    """
    return interface_of(InterfaceFile.load(path))


@cache
def interface() -> Interface:
    """The packaged K-1607 interface data (cached)."""
    return load_interface()
