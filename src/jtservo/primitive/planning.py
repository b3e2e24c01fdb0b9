"""Primitive Planning inputs: the planning file and the per-contact-object gains file.

Seed §4.1: the fraction of time spent accelerating "is read from a planning file", and
"gains are obtained from a file associated with the name of the contact object". Both
files are read by :mod:`jtservo.settings`; every malformed file raises
:class:`PlanningFileError` naming the file and the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any

import numpy as np
from pydantic import AfterValidator, BeforeValidator, Field, Strict

from jtservo._validate import symmetric_psd
from jtservo.exceptions import InvalidInputError
from jtservo.primitive.buffers import TRAJECTORIES
from jtservo.primitive.exceptions import InvalidMotionError, PlanningFileError, UnknownObjectError
from jtservo.primitive.profile import Profile, QuinticProfile, TrapezoidProfile
from jtservo.servo.exceptions import InvalidGainsError
from jtservo.servo.gains import Gains
from jtservo.settings import Allowed, Real, SettingsBase, read_toml, settings

#: Trajectory kinds a motion may name (the codes of the common-memory records).
TRAJECTORY_KINDS = TRAJECTORIES
#: The gains entry used when a motion names no contact object.
FREE_SPACE = "free_space"
#: The largest magnitude of a gains-file entry (N/m, N·m/rad, N·s/m, N·m·s/rad): the
#: catch plan's bound on its gains (``catch.toml``), 25 × the seed's stiffest gain.
GAIN_MAX = 1e5


def _known_kind(kind: str) -> str:
    if kind not in TRAJECTORY_KINDS:
        raise ValueError(kind)
    return kind


#: Trapezoid acceleration time over motion time (the range :class:`TrapezoidProfile` takes).
_FRACTION = Annotated[float, Real(0.0, 0.5, gt=True)]
_KIND = Annotated[
    str, Strict(), AfterValidator(_known_kind), Allowed(" or ".join(TRAJECTORY_KINDS))
]


@settings
class _Trapezoid(SettingsBase):
    """The planning file's ``[trapezoid]`` table."""

    error = PlanningFileError
    accel_fraction: _FRACTION


@settings
class _Quintic(SettingsBase):
    """The planning file's ``[quintic]`` table: nothing to plan (seed §4.1)."""

    error = PlanningFileError


@settings
class _PlanningFile(SettingsBase):
    """The planning file (``data/planning.toml``): keys, types and ranges."""

    error = PlanningFileError
    packaged = ("jtservo.primitive", "data/planning.toml")
    trapezoid: _Trapezoid
    quintic: _Quintic = _Quintic()
    default_trajectory: _KIND = "trapezoid"


@settings
class PlanningSettings(SettingsBase):
    """What the Planning process reads from its planning file.

    Attributes:
        accel_fraction: trapezoid acceleration time over motion time, in (0, 0.5].
        default_trajectory: "trapezoid" or "quintic", for motions that name neither.

    Raises:
        InvalidMotionError: a value is out of range (built in code).
    """

    error = InvalidMotionError
    accel_fraction: _FRACTION = 0.05
    default_trajectory: _KIND = "trapezoid"

    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], source: str = "", **overrides: Any
    ) -> PlanningSettings:
        """The settings of a parsed planning file (``[trapezoid] accel_fraction``, an
        empty ``[quintic]``, ``default_trajectory``), with keyword overrides.

        Raises:
            PlanningFileError: unknown or missing keys, or a value out of range; ``field``
                names the file and key.
            InvalidMotionError: a bad override.
        """
        plan = _PlanningFile.from_table(table, source)
        values = {
            "accel_fraction": plan.trapezoid.accel_fraction,
            "default_trajectory": plan.default_trajectory,
        }
        return cls(**{**values, **overrides})

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides: Any) -> PlanningSettings:
        """Reads a planning file (the packaged ``data/planning.toml`` when ``path`` is None).

        Raises:
            PlanningFileError: the file is missing, not TOML, has unknown or missing keys,
                or a value is out of range; ``field`` names the file and key.
        """
        source, table = read_toml(path, _PlanningFile.packaged, PlanningFileError)
        return cls.from_table(table, source, **overrides)

    def make_profile(self, duration_s: float, kind: str | None = None) -> Profile:
        """The profile of a ``duration_s`` motion of ``kind`` (default: the file's).

        Raises:
            InvalidMotionError: unknown kind or bad duration.
        """
        kind = self.default_trajectory if kind is None else kind
        if kind == "trapezoid":
            return TrapezoidProfile(duration_s, self.accel_fraction)
        if kind == "quintic":
            return QuinticProfile(duration_s)
        raise InvalidMotionError("kind", f"{kind!r}", " or ".join(TRAJECTORY_KINDS))


# -- the gains file ------------------------------------------------------------------------


def _gain_rows(value: Any) -> tuple[tuple[float, ...], ...]:
    """A Kp or Kv entry as written, a diagonal (a list of 6 or 7 numbers) or a full
    matrix (a list of rows), as the rows of the square matrix."""

    def numbers(row: Any) -> list[float]:
        if not isinstance(row, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in row
        ):
            raise InvalidInputError("", f"{row!r}", "a list of numbers")
        if not all(math.isfinite(x) for x in row):
            raise InvalidInputError("", "contains NaN or Inf", "finite numbers")
        if any(abs(x) > GAIN_MAX for x in row):
            raise InvalidInputError("", f"{row!r}", f"numbers within ±{GAIN_MAX:g}")
        return [float(x) for x in row]

    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        rows = [numbers(r) for r in value]
        n = len(rows)
        if n not in (6, 7) or any(len(r) != n for r in rows):
            raise InvalidInputError(
                "", f"rows of lengths {[len(r) for r in rows]}", "a 6×6 or 7×7 matrix"
            )
        return tuple(tuple(r) for r in rows)
    diag = numbers(value)
    n = len(diag)
    if n not in (6, 7):
        raise InvalidInputError("", f"{n} values", "a diagonal of 6 or 7 values, or a full matrix")
    return tuple(tuple(diag[i] if i == j else 0.0 for j in range(n)) for i in range(n))


def _definite(rows: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    """A motion's gains must hold every direction: symmetric positive definite."""
    K = symmetric_psd("", np.array(rows), len(rows))
    low = float(np.linalg.eigvalsh(K).min())
    if low <= 0.0:
        raise InvalidInputError("", f"smallest eigenvalue {low:.3g}", "symmetric positive definite")
    return rows


_GAIN_MATRIX = Annotated[
    tuple[tuple[float, ...], ...],
    BeforeValidator(_gain_rows),
    AfterValidator(_definite),
    Allowed(f"a diagonal of 6 or 7 numbers or a 6×6 or 7×7 matrix, within ±{GAIN_MAX:g}"),
]


@settings
class _GainsEntry(SettingsBase):
    """One contact object's gains (Kp, Kv; the packaged file gives the units)."""

    error = PlanningFileError
    Kp: _GAIN_MATRIX
    Kv: _GAIN_MATRIX


@settings
class _GainsFile(SettingsBase):
    """The gains file (``data/gains.toml``): its top-level tables, by contact object."""

    error = PlanningFileError
    packaged = ("jtservo.primitive", "data/gains.toml")
    objects: Annotated[
        dict[str, _GainsEntry],
        Field(min_length=1),
        Allowed("[name] tables of Kp and Kv, at least one"),
    ]

    @classmethod
    def keys(cls) -> dict[str, str]:
        """The objects are the file's top-level tables: their keys are ``<name>.Kp``."""
        return {"objects": ""}


@dataclass(frozen=True)
class GainsTable:
    """Servo gains by contact-object name, as read from a gains file.

    Attributes:
        entries: name → :class:`Gains` (6×6 Cartesian or 7×7 joint).
    """

    entries: Mapping[str, Gains] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, gains in self.entries.items():
            if not isinstance(name, str) or not isinstance(gains, Gains):
                raise PlanningFileError(
                    f"entries[{name!r}]", f"{type(gains).__name__}", "str name → Gains"
                )
        # A read-only copy: the table is a value, shared by every motion that plans with it.
        object.__setattr__(self, "entries", MappingProxyType(dict(self.entries)))

    @property
    def names(self) -> tuple[str, ...]:
        """The known contact-object names, sorted."""
        return tuple(sorted(self.entries))

    def lookup(self, name: str | None) -> Gains:
        """The gains for contact object ``name``; None (no contact object) is "free_space".

        Raises:
            UnknownObjectError: no entry of that name; ``allowed`` lists the known names.
        """
        key = FREE_SPACE if name is None else name
        try:
            return self.entries[key]
        except (KeyError, TypeError):
            raise UnknownObjectError(
                "contact object", f"unknown name {key!r}", ", ".join(self.names)
            ) from None

    @classmethod
    def load(cls, path: str | Path | None = None) -> GainsTable:
        """Reads a gains file (the packaged ``data/gains.toml`` when ``path`` is None).

        Each top-level table is a contact object with keys Kp and Kv (see the packaged
        file for units and forms).

        Raises:
            PlanningFileError: the file is missing, not TOML, empty, has unknown or
                missing keys, wrong lengths, non-finite or too large values, or gains
                that are not symmetric positive definite; ``field`` names the file and key.
        """
        source, table = read_toml(path, _GainsFile.packaged, PlanningFileError)
        objects = _GainsFile.from_table({"objects": table}, source).objects
        entries: dict[str, Gains] = {}
        for name, entry in objects.items():
            try:
                entries[name] = Gains(np.array(entry.Kp), np.array(entry.Kv))
            except InvalidGainsError as exc:  # Kv's shape is not Kp's
                raise PlanningFileError.at(
                    source, f"{name}.{exc.field}", exc.problem, exc.allowed
                ) from None
        return cls(entries)


def gains_for_motion(table: GainsTable, name: str, kind: str) -> Gains:
    """The gains entry ``name`` for a "cartesian" (6×6) or "joint" (7×7) motion.

    Raises:
        UnknownObjectError: no such entry, or its gains are of the wrong size.
    """
    gains = table.lookup(name)
    need = 6 if kind == "cartesian" else 7
    if gains.n != need:
        raise UnknownObjectError(
            "contact" if need == 6 else "gains",
            f"'{name}' has {gains.n}×{gains.n} gains",
            f"an entry with {need}×{need} gains for a {kind} motion",
        )
    return gains
