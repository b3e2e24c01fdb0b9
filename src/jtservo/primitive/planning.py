"""Primitive Planning inputs: the planning file and the per-contact-object gains file.

Seed §4.1: the fraction of time spent accelerating "is read from a planning file", and
"gains are obtained from a file associated with the name of the contact object". Every
malformed file raises :class:`PlanningFileError` naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from jtservo.primitive.buffers import TRAJECTORIES
from jtservo.primitive.exceptions import InvalidMotionError, PlanningFileError, UnknownObjectError
from jtservo.primitive.profile import Profile, QuinticProfile, TrapezoidProfile
from jtservo.servo.exceptions import InvalidGainsError
from jtservo.servo.gains import Gains

#: Trajectory kinds a motion may name (the codes of the common-memory records).
TRAJECTORY_KINDS = TRAJECTORIES
#: The gains entry used when a motion names no contact object.
FREE_SPACE = "free_space"


def read_data_file(path: str | Path | None, packaged: str) -> tuple[str, dict[str, Any]]:
    """(file name for messages, parsed TOML) of ``path`` or of the packaged file."""
    if path is None:
        name = f"jtservo/primitive/data/{packaged}"
        try:
            text = resources.files("jtservo.primitive").joinpath(f"data/{packaged}").read_text()
        except OSError as exc:
            raise PlanningFileError.at(
                name, "(file)", f"cannot read ({exc})", "a TOML file"
            ) from None
    else:
        name = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise PlanningFileError.at(
                name, "(file)", f"cannot read ({exc})", "a readable UTF-8 TOML file"
            ) from None
    try:
        return name, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanningFileError.at(name, "(file)", f"not TOML ({exc})", "valid TOML") from None


def _no_unknown(file: str, prefix: str, table: Mapping[str, Any], known: tuple[str, ...]) -> None:
    for key in table:
        if key not in known:
            raise PlanningFileError.at(
                file, f"{prefix}{key}", "unknown key", ", ".join(known) or "no keys"
            )


def _table(file: str, key: str, value: object) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise PlanningFileError.at(file, key, f"{type(value).__name__}, not a table", "a table")
    return value


@dataclass(frozen=True)
class PlanningSettings:
    """What the Planning process reads from its planning file.

    Attributes:
        accel_fraction: trapezoid acceleration time over motion time, in (0, 0.5].
        default_trajectory: "trapezoid" or "quintic", for motions that name neither.

    Raises:
        InvalidMotionError: a value is out of range.
    """

    accel_fraction: float = 0.05
    default_trajectory: str = "trapezoid"

    def __post_init__(self) -> None:
        # The profile owns the fraction's range; building one checks it.
        TrapezoidProfile(1.0, self.accel_fraction)
        object.__setattr__(self, "accel_fraction", float(self.accel_fraction))
        if self.default_trajectory not in TRAJECTORY_KINDS:
            raise InvalidMotionError(
                "default_trajectory", f"{self.default_trajectory!r}", " or ".join(TRAJECTORY_KINDS)
            )

    @classmethod
    def load(cls, path: str | Path | None = None) -> PlanningSettings:
        """Reads a planning file (the packaged ``data/planning.toml`` when ``path`` is None).

        Raises:
            PlanningFileError: the file is missing, not TOML, has unknown or missing keys,
                or a value is out of range; ``field`` names the file and key.
        """
        file, raw = read_data_file(path, "planning.toml")
        _no_unknown(file, "", raw, ("default_trajectory", "trapezoid", "quintic"))
        trap = _table(file, "trapezoid", raw.get("trapezoid"))
        _no_unknown(file, "trapezoid.", trap, ("accel_fraction",))
        _no_unknown(file, "quintic.", _table(file, "quintic", raw.get("quintic", {})), ())
        if "accel_fraction" not in trap:
            raise PlanningFileError.at(
                file, "trapezoid.accel_fraction", "missing", "a number in (0, 0.5]"
            )
        fraction = trap["accel_fraction"]
        kind = raw.get("default_trajectory", "trapezoid")
        try:
            return cls(accel_fraction=fraction, default_trajectory=kind)
        except InvalidMotionError as exc:
            # The profile names the fraction "accel_fraction"; the file nests it.
            key = exc.field if exc.field == "default_trajectory" else f"trapezoid.{exc.field}"
            raise PlanningFileError.at(file, key, exc.problem, exc.allowed) from None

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


def _gain_matrix(file: str, key: str, value: object) -> np.ndarray:
    """A Kp or Kv entry (diagonal list or list of rows) as a square matrix, or raises."""

    def numbers(row: object, where: str) -> list[float]:
        if not isinstance(row, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in row
        ):
            raise PlanningFileError.at(file, where, f"{row!r}", "a list of numbers")
        if not all(math.isfinite(x) for x in row):
            raise PlanningFileError.at(file, where, "contains NaN or Inf", "finite numbers")
        return [float(x) for x in row]

    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        rows = [numbers(r, key) for r in value]
        n = len(rows)
        if n not in (6, 7) or any(len(r) != n for r in rows):
            raise PlanningFileError.at(
                file, key, f"rows of lengths {[len(r) for r in rows]}", "a 6×6 or 7×7 matrix"
            )
        return np.array(rows)
    diag = numbers(value, key)
    if len(diag) not in (6, 7):
        raise PlanningFileError.at(
            file, key, f"{len(diag)} values", "a diagonal of 6 or 7 values, or a full matrix"
        )
    return np.diag(diag)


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
                missing keys, wrong lengths, non-finite values, or gains that are not
                symmetric positive semi-definite; ``field`` names the file and key.
        """
        file, raw = read_data_file(path, "gains.toml")
        if not raw:
            raise PlanningFileError.at(file, "(file)", "no contact objects", "[name] tables")
        entries: dict[str, Gains] = {}
        for name, value in raw.items():
            entry = _table(file, name, value)
            _no_unknown(file, f"{name}.", entry, ("Kp", "Kv"))
            for k in ("Kp", "Kv"):
                if k not in entry:
                    raise PlanningFileError.at(file, f"{name}.{k}", "missing", "Kp and Kv")
            Kp = _gain_matrix(file, f"{name}.Kp", entry["Kp"])
            Kv = _gain_matrix(file, f"{name}.Kv", entry["Kv"])
            if Kp.shape != Kv.shape:
                raise PlanningFileError.at(
                    file, f"{name}.Kv", f"shape {Kv.shape}", f"the shape of Kp, {Kp.shape}"
                )
            try:
                entries[name] = Gains(Kp, Kv)
            except InvalidGainsError as exc:
                raise PlanningFileError.at(
                    file, f"{name}.{exc.field}", exc.problem, exc.allowed
                ) from None
            for key, K in (("Kp", Kp), ("Kv", Kv)):
                # A motion's gains must hold every direction: definite, not just PSD.
                low = float(np.linalg.eigvalsh(K).min())
                if low <= 0.0:
                    raise PlanningFileError.at(
                        file,
                        f"{name}.{key}",
                        f"smallest eigenvalue {low:.3g}",
                        "symmetric positive definite",
                    )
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
