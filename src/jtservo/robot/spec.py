"""The arm's data, read once from its TOML file and converted to SI units.

Both the controller's world model (:mod:`jtservo.robot.model`) and the simulated plant
(:mod:`jtservo.sim.mjcf`) are built from an :class:`ArmSpec`; neither keeps a copy of
the numbers. A plant with inaccurate masses is an :class:`ArmSpec` made by
:meth:`ArmSpec.perturbed`, so the controller is never handed the plant's truth.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.exceptions import ArmDataError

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
        if not (0.0 <= mass_fraction < 1.0) or not (0.0 <= com_offset < 0.1):
            raise ArmDataError(
                "perturbation: mass_fraction must be in [0, 1) and com_offset in [0, 0.1) m"
            )
        rng = np.random.default_rng(seed)
        links = []
        for link in self.links:
            scale = 1.0 + rng.uniform(-mass_fraction, mass_fraction)
            com = link.com + rng.uniform(-com_offset, com_offset, 3)
            links.append(RigidBodyInertia(link.mass * scale, com, link.inertia * scale))
        return dataclasses.replace(self, links=tuple(links))


def _floats(table: dict[str, Any], key: str, n: int, where: str) -> Array:
    try:
        arr = np.asarray(table[key], dtype=np.float64)
    except KeyError:
        raise ArmDataError(f"{where}: missing '{key}'") from None
    except (TypeError, ValueError):
        raise ArmDataError(f"{where}.{key}: not a list of numbers") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise ArmDataError(f"{where}.{key}: expected {n} finite numbers, got {table[key]!r}")
    return arr


_COMPLETIONS = ("triangle", "none")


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


def _module_inertia(m: dict[str, Any]) -> RigidBodyInertia:
    where = f"modules[{m.get('name', '?')}]"
    if "mass_lb" not in m:
        raise ArmDataError(f"{where}: missing 'mass_lb'")
    mass = float(m["mass_lb"]) * LB_KG + float(m.get("mass_extra_kg", 0.0))
    if not (np.isfinite(mass) and mass >= 0.0):
        raise ArmDataError(f"{where}.mass_lb: {mass} kg (allowed: finite, >= 0)")
    cg = _floats(m, "cg_in", 3, where) * INCH_M
    principal = _floats(m, "inertia_lbins2", 3, where).copy()
    principal[1] += float(m.get("added_iyy_lbins2", 0.0))
    return RigidBodyInertia(mass, cg, np.diag(principal * LBINS2_KGM2))


def _link_inertia(
    link: dict[str, Any], modules: dict[str, RigidBodyInertia], i: int
) -> RigidBodyInertia:
    pieces = []
    for part in link["parts"]:
        name = part["module"]
        if name not in modules:
            raise ArmDataError(f"links[{i}]: unknown module '{name}'")
        rot = part.get("rot", "I")
        if rot not in _PART_ROTATIONS:
            raise ArmDataError(f"links[{i}].rot: '{rot}' (allowed: 'I', 'R')")
        R = _PART_ROTATIONS[rot]
        p = _floats(part, "pos_in", 3, f"links[{i}]") * INCH_M
        mod = modules[name]
        pieces.append(RigidBodyInertia(mod.mass, p + R @ mod.com, R @ mod.inertia @ R.T))
    return RigidBodyInertia.combine(pieces)


def load(path: str | Path | None = None) -> ArmSpec:
    """Reads an arm data file; the packaged K-1607 file when ``path`` is None.

    Raises:
        ArmDataError: the file is missing, is not TOML, or a field is malformed.
    """
    try:
        if path is None:
            text = resources.files("jtservo.robot").joinpath("data/k1607.toml").read_text()
        else:
            text = Path(path).read_text()
        raw = tomllib.loads(text)
    except OSError as exc:
        raise ArmDataError(f"arm data file: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ArmDataError(f"arm data file: not valid TOML ({exc})") from None
    try:
        kin = raw["kinematics"]
        completion = str(raw.get("inertia_completion", "triangle"))
        if completion not in _COMPLETIONS:
            raise ArmDataError(
                f"inertia_completion: '{completion}' (allowed: {', '.join(_COMPLETIONS)})"
            )
        modules = {m["name"]: _module_inertia(m) for m in raw["modules"]}
        links = tuple(_link_inertia(link, modules, i) for i, link in enumerate(raw["links"]))
        if completion == "triangle":
            links = tuple(_complete_triangle(link) for link in links)
        if len(links) != NJ:
            raise ArmDataError(f"links: expected {NJ} links, got {len(links)}")
        g = raw["gripper"]
        asm = raw["assumptions"]
        limits = JointLimits(
            lower=np.deg2rad(_floats(asm, "lower_deg", NJ, "assumptions")),
            upper=np.deg2rad(_floats(asm, "upper_deg", NJ, "assumptions")),
            torque=_floats(asm, "torque_limit_Nm", NJ, "assumptions"),
            velocity=_floats(asm, "velocity_limit_rad_s", NJ, "assumptions"),
        )
        drive = DriveFriction(
            armature=_floats(asm, "armature_kgm2", NJ, "assumptions"),
            damping=_floats(asm, "damping_Nms", NJ, "assumptions"),
            coulomb=_floats(asm, "coulomb_Nm", NJ, "assumptions"),
            stiction=_floats(asm, "stiction_Nm", NJ, "assumptions"),
            stribeck_velocity=float(asm["stribeck_velocity_rad_s"]),
        )
        spec = ArmSpec(
            name=str(raw["name"]),
            gravity=float(raw["gravity_m_s2"]),
            a=_floats(kin, "a_in", NJ, "kinematics") * INCH_M,
            alpha=np.deg2rad(_floats(kin, "alpha_deg", NJ, "kinematics")),
            d=_floats(kin, "d_in", NJ, "kinematics") * INCH_M,
            links=links,
            tool_plate=float(raw["tool_plate"]["offset_in"]) * INCH_M
            + float(raw["tool_plate"]["extra_m"]),
            gripper=Gripper(
                length=float(g["length_m"]),
                mass=float(g["mass_kg"]),
                com=float(g["com_m"]),
                radius=float(g["radius_m"]),
            ),
            limits=limits,
            drive=drive,
            ready_q=_floats(asm, "ready_q_rad", NJ, "assumptions"),
        )
    except KeyError as exc:
        raise ArmDataError(f"arm data file: missing field {exc}") from None
    _check(spec)
    return spec


def _check(spec: ArmSpec) -> None:
    lim, drv = spec.limits, spec.drive
    if not (lim.lower < lim.upper).all():
        raise ArmDataError("assumptions: every lower_deg must be below upper_deg")
    if (lim.torque <= 0).any() or (lim.velocity <= 0).any():
        raise ArmDataError("assumptions: torque and velocity limits must be > 0")
    if (drv.armature < 0).any() or (drv.damping < 0).any() or (drv.coulomb < 0).any():
        raise ArmDataError("assumptions: armature, damping and coulomb must be >= 0")
    if (drv.stiction < drv.coulomb).any():
        raise ArmDataError("assumptions: stiction_Nm must be >= coulomb_Nm at every joint")
    if not (lim.lower <= spec.ready_q).all() or not (spec.ready_q <= lim.upper).all():
        raise ArmDataError("assumptions.ready_q_rad: must lie within the joint limits")
    if spec.gripper.length < 0 or spec.gripper.mass < 0:
        raise ArmDataError("gripper: length_m and mass_kg must be >= 0")
