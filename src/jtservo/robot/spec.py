"""The arm's data, read once from its TOML file and converted to SI units.

:class:`ArmFile` is the file as written (its keys, the source's inches and pounds, the
allowed values), checked by the one settings loader (:mod:`jtservo.settings`);
:func:`spec_of` converts it to an :class:`ArmSpec`.

Both the controller's world model (:mod:`jtservo.robot.model`) and the simulated plant
(:mod:`jtservo.sim.mjcf`) are built from an :class:`ArmSpec`; neither keeps a copy of
the numbers. A plant with inaccurate masses is an :class:`ArmSpec` made by
:meth:`ArmSpec.perturbed`, so the controller is never handed the plant's truth.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from jtservo.robot.exceptions import ArmDataError
from jtservo.settings import Allowed, Real, SettingsBase, Text, Vector, read_toml, settings

# The spec's conversion factors (../shared/spec/k1607.md).
INCH_M = 0.0254
LB_KG = 4.44822 / 9.80665
LBINS2_KGM2 = 4.44822 * 0.0254 / 9.80665

NJ = 7  # joints

Array = NDArray[np.float64]


def _rot_x(angle: float) -> Array:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# "R" of the spec: a rotation of −π/2 about x, placing a roll module in its link frame.
_PART_ROTATIONS = {"I": np.eye(3), "R": _rot_x(-np.pi / 2)}


@dataclass(frozen=True)
class RigidBodyInertia:
    """Mass properties of one rigid link, in its link frame.

    Attributes:
        mass: kg.
        com: (3,) centre of mass in the link frame, m.
        inertia: (3, 3) inertia about the centre of mass, link axes, kg·m².
    """

    mass: float
    com: Array
    inertia: Array

    @staticmethod
    def combine(parts: list[RigidBodyInertia]) -> RigidBodyInertia:
        """Joins pieces into one body: summed mass, mass-weighted CG, parallel-axis inertia."""
        mass = sum(p.mass for p in parts)
        if mass <= 0.0:
            return RigidBodyInertia(0.0, np.zeros(3), np.zeros((3, 3)))
        com = np.sum([p.mass * p.com for p in parts], axis=0) / mass
        inertia = np.zeros((3, 3))
        for p in parts:
            r = p.com - com
            inertia += p.inertia + p.mass * (float(r @ r) * np.eye(3) - np.outer(r, r))
        return RigidBodyInertia(mass, com, inertia)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits and drive properties, all (7,) arrays, SI units."""

    lower: Array  # rad
    upper: Array  # rad
    torque: Array  # N·m, symmetric ±
    velocity: Array  # rad/s


@dataclass(frozen=True)
class DriveFriction:
    """Per-joint drive properties of the real arm, (7,) arrays. Assumed values."""

    armature: Array  # kg·m², reflected rotor inertia
    damping: Array  # N·m·s/rad
    coulomb: Array  # N·m, sliding friction
    stiction: Array  # N·m, breakaway friction, >= coulomb
    stribeck_velocity: float  # rad/s


@dataclass(frozen=True)
class Gripper:
    """The simple gripper on the tool plate; its length is part of the tool frame."""

    length: float  # m beyond the tool-plate face, along z7
    mass: float  # kg
    com: float  # m beyond the tool-plate face, along z7
    radius: float  # m


@dataclass(frozen=True)
class ArmSpec:
    """Everything known about one arm, in SI units.

    Attributes:
        name: arm name.
        gravity: magnitude of g, m/s²; gravity is −Z in the base frame.
        a, alpha, d: (7,) modified DH parameters a(i−1) [m], α(i−1) [rad], d_i [m].
        links: seven link inertias, link i in frame i.
        tool_plate: distance from frame 7 to the tool-plate face along z7, m.
        gripper: the gripper; the tool point is ``tool_plate + gripper.length`` along z7.
        limits: joint limits.
        drive: drive friction and rotor inertia (for the plant).
        ready_q: (7,) a non-singular pose, rad.
    """

    name: str
    gravity: float
    a: Array
    alpha: Array
    d: Array
    links: tuple[RigidBodyInertia, ...]
    tool_plate: float
    gripper: Gripper
    limits: JointLimits
    drive: DriveFriction
    ready_q: Array

    @property
    def tool_length(self) -> float:
        """Distance from frame 7 to the tool point along z7, m."""
        return self.tool_plate + self.gripper.length

    @property
    def moving_mass(self) -> float:
        """Total mass of links 1..7 (without the gripper), kg."""
        return float(sum(link.mass for link in self.links))

    def joint_placement(self, i: int) -> tuple[Array, Array]:
        """Pose of joint frame i (0-based) in frame i−1 at q_i = 0, Craig's convention.

        Returns:
            (R, p): (3, 3) rotation and (3,) translation, so x_parent = R x_i + p.
        """
        R = _rot_x(float(self.alpha[i]))
        p = np.array([self.a[i], 0.0, 0.0]) + R @ np.array([0.0, 0.0, self.d[i]])
        return R, p

    def perturbed(
        self, seed: int, mass_fraction: float = 0.05, com_offset: float = 0.005
    ) -> ArmSpec:
        """A copy whose link masses and CGs are off by a random, bounded amount.

        Args:
            seed: random seed; the same seed gives the same arm.
            mass_fraction: each link mass is scaled by 1 + U(−f, f).
            com_offset: each CG moves by up to this much per axis, m.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ArmDataError("seed", repr(seed)[:40], "an integer ≥ 0")
        if not (0.0 <= mass_fraction < 1.0) or not (0.0 <= com_offset < 0.1):
            raise ArmDataError(
                "perturbation",
                f"mass_fraction {mass_fraction!r}, com_offset {com_offset!r} m",
                "mass_fraction in [0, 1) and com_offset in [0, 0.1) m",
            )
        rng = np.random.default_rng(seed)
        links = []
        for link in self.links:
            scale = 1.0 + rng.uniform(-mass_fraction, mass_fraction)
            com = link.com + rng.uniform(-com_offset, com_offset, 3)
            links.append(RigidBodyInertia(link.mass * scale, com, link.inertia * scale))
        return dataclasses.replace(self, links=tuple(links))


# -- the file ---------------------------------------------------------------------------

_IN = "in"
_LBINS2 = "lb·in·s²"
_LENGTHS_IN = Annotated[tuple[float, ...], Vector(NJ, -100.0, 100.0, _IN)]
_POINT_IN = Annotated[tuple[float, ...], Vector(3, -100.0, 100.0, _IN)]
_LIMIT_DEG = Annotated[tuple[float, ...], Vector(NJ, -360.0, 360.0, "deg")]
_JOINT_KINDS = Annotated[tuple[Literal["roll", "pitch"], ...], Field(min_length=NJ, max_length=NJ)]


@settings
class ModuleData(SettingsBase):
    """One ``[[modules]]`` table: a module's mass data in its own frame, source units.

    ``mass_lb`` pounds plus ``mass_extra_kg`` kilograms (a split-off part); principal
    inertias about the CG, lb·in·s², with ``added_iyy_lbins2`` added to the second
    (a distal roll part's axial inertia the source folds in).
    """

    error = ArmDataError
    name: Text
    mass_lb: Annotated[float, Real(0.0, 500.0, "lb")]
    cg_in: _POINT_IN
    inertia_lbins2: Annotated[tuple[float, ...], Vector(3, 0.0, 1000.0, _LBINS2)]
    mass_extra_kg: Annotated[float, Real(-50.0, 50.0, "kg")] = 0.0
    added_iyy_lbins2: Annotated[float, Real(0.0, 1000.0, _LBINS2)] = 0.0


@settings
class PartData(SettingsBase):
    """One piece of a link: a module placed in the link frame at ``pos_in``, turned by
    ``rot`` ("R": −π/2 about x; "I": the identity)."""

    error = ArmDataError
    module: Text
    pos_in: _POINT_IN
    rot: Annotated[Literal["I", "R"], Allowed("'I' or 'R'")] = "I"


@settings
class LinkData(SettingsBase):
    """One ``[[links]]`` table: the module pieces that move with a joint."""

    error = ArmDataError
    parts: Annotated[tuple[PartData, ...], Field(min_length=1), Allowed("one or more parts")]


#: The arm data file's sections and their keys (the class is flat); ``name``,
#: ``gravity_m_s2``, ``inertia_completion``, ``[[modules]]`` and ``[[links]]`` are
#: top-level.
SECTIONS: dict[str, tuple[str, ...]] = {
    "kinematics": ("a_in", "alpha_deg", "d_in", "kind"),
    "tool_plate": ("offset_in", "extra_m"),
    "gripper": ("length_m", "mass_kg", "com_m", "radius_m"),
    "assumptions": (
        "lower_deg",
        "upper_deg",
        "torque_limit_Nm",
        "armature_kgm2",
        "damping_Nms",
        "coulomb_Nm",
        "stiction_Nm",
        "stribeck_velocity_rad_s",
        "velocity_limit_rad_s",
        "ready_q_rad",
    ),
}


@settings
class ArmFile(SettingsBase):
    """The arm data file as it is written: its keys, source units and allowed values
    (the packaged ``data/k1607.toml`` documents each). :func:`load` turns it into an
    :class:`ArmSpec`.

    Raises:
        ArmDataError: a missing, unknown or out-of-range key, a module's total mass
            below zero, a part naming no module, not seven links, a lower joint limit
            not below its upper one, stiction below Coulomb friction, or the ready pose
            outside the limits (``field`` names the file and the key).
    """

    error = ArmDataError
    sections: ClassVar[Mapping[str, str]] = {k: s for s, keys in SECTIONS.items() for k in keys}
    packaged = ("jtservo.robot", "data/k1607.toml")

    name: Text
    gravity_m_s2: Annotated[float, Real(0.0, 30.0, "m/s²")]
    modules: Annotated[
        tuple[ModuleData, ...], Field(min_length=1), Allowed("one or more [[modules]]")
    ]
    links: Annotated[
        tuple[LinkData, ...], Field(min_length=NJ, max_length=NJ), Allowed(f"{NJ} [[links]]")
    ]
    a_in: _LENGTHS_IN
    alpha_deg: Annotated[tuple[float, ...], Vector(NJ, -180.0, 180.0, "deg")]
    d_in: _LENGTHS_IN
    offset_in: Annotated[float, Real(0.0, 50.0, _IN)]
    extra_m: Annotated[float, Real(-0.1, 0.1, "m")]
    length_m: Annotated[float, Real(0.0, 1.0, "m")]
    mass_kg: Annotated[float, Real(0.0, 50.0, "kg")]
    com_m: Annotated[float, Real(-1.0, 1.0, "m")]
    radius_m: Annotated[float, Real(0.0, 0.5, "m")]
    lower_deg: _LIMIT_DEG
    upper_deg: _LIMIT_DEG
    torque_limit_Nm: Annotated[tuple[float, ...], Vector(NJ, 0.01, 1e4, "N·m")]
    armature_kgm2: Annotated[tuple[float, ...], Vector(NJ, 0.0, 100.0, "kg·m²")]
    damping_Nms: Annotated[tuple[float, ...], Vector(NJ, 0.0, 1e4, "N·m·s/rad")]
    coulomb_Nm: Annotated[tuple[float, ...], Vector(NJ, 0.0, 1000.0, "N·m")]
    stiction_Nm: Annotated[tuple[float, ...], Vector(NJ, 0.0, 1000.0, "N·m")]
    stribeck_velocity_rad_s: Annotated[float, Real(0.0, 10.0, "rad/s", gt=True)]
    velocity_limit_rad_s: Annotated[tuple[float, ...], Vector(NJ, 0.01, 100.0, "rad/s")]
    ready_q_rad: Annotated[tuple[float, ...], Vector(NJ, -6.3, 6.3, "rad")]
    inertia_completion: Annotated[Literal["triangle", "none"], Allowed("triangle, none")] = (
        "triangle"
    )
    kind: Annotated[
        _JOINT_KINDS | None, Allowed(f"{NJ} of 'roll', 'pitch' (documentation only)")
    ] = None

    def __post_init__(self) -> None:
        names = [m.name for m in self.modules]
        for i, m in enumerate(self.modules):
            if m.mass_lb * LB_KG + m.mass_extra_kg < 0.0:
                raise ArmDataError(
                    f"modules[{i}].mass_lb",
                    f"{m.mass_lb} lb + {m.mass_extra_kg} kg below zero",
                    "a total mass ≥ 0 (mass_lb plus mass_extra_kg)",
                )
        for i, link in enumerate(self.links):
            for k, part in enumerate(link.parts):
                if part.module not in names:
                    raise ArmDataError(
                        f"links[{i}].parts[{k}].module",
                        f"unknown module {part.module!r}",
                        "the name of a [[modules]] table",
                    )
        low, high = np.deg2rad(self.lower_deg), np.deg2rad(self.upper_deg)
        j = _first(a >= b for a, b in zip(self.lower_deg, self.upper_deg, strict=True))
        if j is not None:
            raise ArmDataError(
                "lower_deg",
                f"{self.lower_deg[j]} deg at joint {j + 1}, upper_deg {self.upper_deg[j]}",
                "every lower_deg below its upper_deg",
            )
        j = _first(s < c for s, c in zip(self.stiction_Nm, self.coulomb_Nm, strict=True))
        if j is not None:
            raise ArmDataError(
                "stiction_Nm",
                f"{self.stiction_Nm[j]} N·m at joint {j + 1}, coulomb_Nm {self.coulomb_Nm[j]}",
                "stiction_Nm ≥ coulomb_Nm at every joint",
            )
        j = _first(not lo <= q <= hi for lo, q, hi in zip(low, self.ready_q_rad, high, strict=True))
        if j is not None:
            raise ArmDataError(
                "ready_q_rad",
                f"{self.ready_q_rad[j]} rad at joint {j + 1}",
                "within the joint limits, lower_deg to upper_deg",
            )


def _first(flags: Iterable[bool]) -> int | None:
    """The index of the first true flag (a joint), or None."""
    return next((j for j, bad in enumerate(flags) if bad), None)


def _complete_triangle(body: RigidBodyInertia) -> RigidBodyInertia:
    """Raises the two smaller principal moments just enough that A + B >= C."""
    w, V = np.linalg.eigh(body.inertia)
    deficit = w[2] - w[0] - w[1]
    if deficit <= 0.0:
        return body
    # A hair over the bound, so the check holds in floating point after rotation.
    half = 0.5 * deficit + 1e-6 * w[2]
    w = w + np.array([half, half, 0.0])
    return RigidBodyInertia(body.mass, body.com, V @ np.diag(w) @ V.T)


def _module_inertia(m: ModuleData) -> RigidBodyInertia:
    mass = m.mass_lb * LB_KG + m.mass_extra_kg
    cg = np.asarray(m.cg_in, dtype=np.float64) * INCH_M
    principal = np.asarray(m.inertia_lbins2, dtype=np.float64).copy()
    principal[1] += m.added_iyy_lbins2
    return RigidBodyInertia(mass, cg, np.diag(principal * LBINS2_KGM2))


def _link_inertia(link: LinkData, modules: dict[str, RigidBodyInertia]) -> RigidBodyInertia:
    pieces = []
    for part in link.parts:
        R = _PART_ROTATIONS[part.rot]
        p = np.asarray(part.pos_in, dtype=np.float64) * INCH_M
        mod = modules[part.module]
        pieces.append(RigidBodyInertia(mod.mass, p + R @ mod.com, R @ mod.inertia @ R.T))
    return RigidBodyInertia.combine(pieces)


def _vec(values: tuple[float, ...]) -> Array:
    return np.asarray(values, dtype=np.float64)


def spec_of(f: ArmFile) -> ArmSpec:
    """The :class:`ArmSpec` of a checked arm data file: SI units, links from modules."""
    modules = {m.name: _module_inertia(m) for m in f.modules}
    links = tuple(_link_inertia(link, modules) for link in f.links)
    if f.inertia_completion == "triangle":
        links = tuple(_complete_triangle(link) for link in links)
    return ArmSpec(
        name=f.name,
        gravity=f.gravity_m_s2,
        a=_vec(f.a_in) * INCH_M,
        alpha=np.deg2rad(_vec(f.alpha_deg)),
        d=_vec(f.d_in) * INCH_M,
        links=links,
        tool_plate=f.offset_in * INCH_M + f.extra_m,
        gripper=Gripper(length=f.length_m, mass=f.mass_kg, com=f.com_m, radius=f.radius_m),
        limits=JointLimits(
            lower=np.deg2rad(_vec(f.lower_deg)),
            upper=np.deg2rad(_vec(f.upper_deg)),
            torque=_vec(f.torque_limit_Nm),
            velocity=_vec(f.velocity_limit_rad_s),
        ),
        drive=DriveFriction(
            armature=_vec(f.armature_kgm2),
            damping=_vec(f.damping_Nms),
            coulomb=_vec(f.coulomb_Nm),
            stiction=_vec(f.stiction_Nm),
            stribeck_velocity=f.stribeck_velocity_rad_s,
        ),
        ready_q=_vec(f.ready_q_rad),
    )


def load(path: str | Path | None = None) -> ArmSpec:
    """Reads an arm data file; the packaged K-1607 file when ``path`` is None.

    Raises:
        ArmDataError: the file is missing or is not TOML (``field`` ``"arm data file
            <file>: (file)"``), or a key is missing, unknown, malformed or out of range
            (``field`` ``"<file>: <section.key>"``; see :class:`ArmFile`).
    """
    try:
        source, table = read_toml(path, ArmFile.packaged, ArmDataError)
    except ArmDataError as exc:  # the file itself, in the words this error always used
        problem = exc.problem.replace("not TOML", "not valid TOML", 1)
        if not problem.startswith(("cannot read", "not valid TOML")):
            problem = f"cannot read ({problem})"
        raise ArmDataError(f"arm data file {exc.field}", problem, exc.allowed) from None
    return spec_of(ArmFile.from_table(table, source))
