"""The seed's ball-catching scene (§4.2, Figures 6–8): a pinned board, a ball, a cup.

A ping-pong ball rolls down a 2 ft × 2 ft board on a tripod; pins scatter its path, a
stationary camera watches it, and the arm catches it in an 8 oz measuring cup as it
rolls off the bottom edge. This module is the scene only, kept apart from any task (as
dm_control's composer keeps arenas apart from tasks): ``Plant(arm, scene=BoardScene())``,
or :meth:`BoardScene.bare_spec` for the board and ball alone.

Board frame (``board`` site): origin at the centre of the bottom edge, on the playing
surface; ``u`` across the board (to the right as seen from the arm: −y at zero yaw),
``v`` up the slope, ``n`` out of the playing surface; right-handed. Pin and ball
positions are given in it, in metres.

Collision bits (see :mod:`jtservo.sim.mjcf`): the board, rails, pins and chute are scene
geoms (1, 2), so they touch the gripper (to teach the board pose) and the ball but not
one another. The ball is (:data:`BALL_CONTYPE`, :data:`BALL_CONAFFINITY`) = (4, 3): it
touches scene geoms, the gripper and the cup. The tripod and the floor are (0, 4): they
touch the ball only. The cup has the gripper's bits (2, 1), as it is part of the gripper.

Contacts of the ball (it has the highest priority but the cup's, so its values are the
contact's): friction 0.35 (a celluloid ball on painted wood; assumed), torsional 1 mm and
rolling 0.05 mm; ``solref`` (20 ms, damping ratio 0.07), a lightly damped contact whose
restitution, measured with MuJoCo at the 0.5 ms step for normal impacts of 0.3–2.4 m/s,
is 0.79–0.83 (a ping-pong ball on a solid table is about 0.87; on a plywood board on a
tripod, a little less). The low damping ratio needs a longer time constant: the contact
is a spring of natural frequency 1/(20 ms × 0.07) = 714 rad/s, 0.36 rad per physics step,
so the 0.5 ms step resolves it; the ball sinks 0.02 mm under its weight.

Air (``air=True``): MuJoCo's ellipsoid fluid model on the ball with the drag of a
sphere (C_D = 0.47, so MuJoCo's blunt coefficient is C_D / 2) and a Magnus lift of
C_L ≈ 0.2 at a spin ratio of 1; it slows a 1.2 m/s ball by about 10 % of its driving
force. The option is the model's, so the arm's links feel the same air through MuJoCo's
inertia-box model, a negligible force (about 0.1 N on the largest link at 2 m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Strict

from jtservo.rcs.config import to_ns
from jtservo.settings import (
    Allowed,
    Int,
    Real,
    SettingsBase,
    Text,
    parse_toml,
    read_toml,
    settings,
)
from jtservo.sim.mjcf import GRIPPER_CONAFFINITY, GRIPPER_CONTYPE, SCENE_CONAFFINITY, SCENE_CONTYPE
from jtservo.sim.scenes import InvalidSceneError, _finite, _pair, _positive
from jtservo.spatial import quat_from_matrix
from jtservo.workcell import workcell

Array = NDArray[np.float64]

#: The work cell's nominal objects (``jtservo/workcell/data/workcell.toml``), which the
#: controller reads too; this module builds them in MuJoCo.
_CELL = workcell()
#: The board's side (2 ft square), m, and its thickness (1/2 in plywood), m.
BOARD_SIZE = _CELL.board.size_m
BOARD_THICKNESS = _CELL.board.thickness_m
#: A regulation ping-pong ball: 40 mm, 2.7 g, a thin shell (I = 2/3 m r²).
BALL_RADIUS = _CELL.ball.radius_m
BALL_MASS = _CELL.ball.mass_kg
BALL_INERTIA = 2.0 / 3.0 * BALL_MASS * BALL_RADIUS**2
#: Released balls start this far below the top rail (centre at :data:`RELEASE_V`), m.
RELEASE_GAP = _CELL.ball.release_gap_m
RELEASE_V = _CELL.release_v_m
#: Pins: defaults of random layouts.
DEFAULT_PIN_RADIUS = _CELL.pins.radius_m
DEFAULT_PIN_COUNT = _CELL.pins.count
DEFAULT_PIN_HEIGHT = _CELL.pins.height_m
#: Free space kept by random layouts between two pins, and between a pin and a side
#: rail: the ball's diameter and a gap, so the ball passes through every gap.
PIN_CLEARANCE = 2.0 * BALL_RADIUS + _CELL.pins.gap_m
#: Random layouts keep pins out of the release strip at the top and this close to the
#: bottom edge, m.
RELEASE_STRIP = _CELL.pins.release_strip_m
BOTTOM_MARGIN = _CELL.pins.bottom_margin_m
#: Rails along the sides and the top (the bottom is open), m.
RAIL_WIDTH = _CELL.board.rail_width_m
RAIL_HEIGHT = _CELL.board.rail_height_m
TOP_RAIL_HEIGHT = _CELL.board.top_rail_height_m
#: The default tilt (a 1.0 s roll from rest to the bottom edge with no pins), deg.
DEFAULT_TILT_DEG = _CELL.board.tilt_deg
#: Gravity of the bare spec, m/s² (the K-1607 data file's).
GRAVITY = 9.80665
#: The 8 oz measuring cup.
CUP_INNER_DIAMETER = _CELL.cup.inner_diameter_m
CUP_DEPTH = _CELL.cup.depth_m
CUP_WALL = _CELL.cup.wall_m
CUP_MASS = _CELL.cup.mass_kg

#: Names of what the scene adds.
BOARD_BODY = "board"
BOARD_SITE = "board"
BOARD_CAMERA = "board_camera"
BALL = "ball"
CHUTE = "chute"
TRIPOD = "tripod"
FLOOR = "floor"
CUP = "cup"
CUP_BORE = "cup_bore"
#: Collision bits of the ball, and of geoms that touch the ball only (tripod, floor).
BALL_CONTYPE = 4
BALL_CONAFFINITY = SCENE_CONTYPE | GRIPPER_CONTYPE
BALL_ONLY_CONTYPE, BALL_ONLY_CONAFFINITY = 0, BALL_CONTYPE
#: Ball contact: sliding, torsional (m) and rolling (m) friction, and solref (s, ratio).
BALL_FRICTION = 0.35
BALL_SPIN_ROLL = (0.001, 0.00005)
BALL_SOLREF = (0.02, 0.07)
#: Air at 20 °C: density kg/m³, dynamic viscosity Pa·s; the ball's MuJoCo fluid
#: coefficients (blunt drag, slender drag, angular drag, Kutta lift, Magnus lift).
AIR_DENSITY = 1.204
AIR_VISCOSITY = 1.81e-5
BALL_FLUID_COEFS = (0.235, 0.0, 0.0, 0.0, 0.075)
#: The cup's contact: a thin plastic cup in a gripper gives back less than the board
#: (damping ratio 0.2: restitution 0.55–0.58 measured for 0.3–2 m/s; assumed).
CUP_SOLREF = (0.02, 0.2)
_SPIN_ROLL_SCENE = (0.005, 0.0001)
_BOX, _CYL, _CAPSULE, _SPHERE, _PLANE = (
    mujoco.mjtGeom.mjGEOM_BOX,
    mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_CAPSULE,
    mujoco.mjtGeom.mjGEOM_SPHERE,
    mujoco.mjtGeom.mjGEOM_PLANE,
)


def _in_range(field: str, value: object, lo: float, hi: float, unit: str) -> float:
    x = _finite(field, value)
    if not (lo <= x <= hi):
        raise InvalidSceneError(field, f"{x} {unit}".rstrip(), f"{lo} to {hi} {unit}".rstrip())
    return x


def _interval(field: str, value: Any, lo: float, hi: float, unit: str) -> tuple[float, float]:
    a, b = _pair(field, value, False, unit)
    a = _in_range(f"{field}[0]", a, lo, hi, unit)
    b = _in_range(f"{field}[1]", b, lo, hi, unit)
    if a > b:
        raise InvalidSceneError(field, f"({a}, {b}) {unit}", "low ≤ high")
    return a, b


def _triple(field: str, value: Any, unit: str) -> tuple[float, float, float]:
    try:
        a, b, c = value
    except (TypeError, ValueError):
        raise InvalidSceneError(field, f"{value!r}", f"three numbers, {unit}") from None
    return _finite(f"{field}[0]", a), _finite(f"{field}[1]", b), _finite(f"{field}[2]", c)


def _check_solref(field: str, solref: tuple[float, float], spec: mujoco.MjSpec) -> None:
    dt = float(spec.option.timestep)
    if solref[0] < 2.0 * dt:
        raise InvalidSceneError(
            f"{field}[0]", f"{solref[0]} s with a {dt} s physics step", f"at least {2.0 * dt} s"
        )


# --------------------------------------------------------------------------- pins


@settings
class _Pin(SettingsBase):
    """A layout file's ``[[pin]]``: its centre in board coordinates, m (within the largest
    board of the work cell, 2 m; :class:`PinLayout` checks it is on this one)."""

    error = InvalidSceneError
    u: Annotated[float, Real(-1.0, 1.0, "m")]
    v: Annotated[float, Real(0.0, 2.0, "m")]


@settings
class _PinFile(SettingsBase):
    """A pin layout file: keys, types and ranges."""

    error = InvalidSceneError
    radius_m: Annotated[float, Real(1e-4, 0.05, "m")]
    name: Annotated[str | None, Strict(), Allowed("a string")] = None
    description: Text = ""
    pin: tuple[_Pin, ...] = ()


def _pin_file(table: dict[str, Any], source: str) -> tuple[Array, float, str]:
    """(positions, radius, name) of a parsed layout file, checked by :class:`_PinFile`.

    Unknown keys are named at the table that holds them (``pin file``, ``pin[2]``), as a
    pin's missing coordinate is (``pin[2]``).
    """
    try:
        layout = _PinFile.from_table(table)
    except InvalidSceneError as exc:
        pin, dot, key = exc.field.partition("].")
        if dot and exc.problem in ("unknown key", "missing"):
            raise InvalidSceneError(
                f"{pin}]", f"{exc.problem} {key!r}", "a table with u and v only, m"
            ) from None
        if exc.problem == "unknown key":
            known = {f.name for f in fields(_PinFile)}
            bad = sorted(k for k in table if k not in known)
            raise InvalidSceneError("pin file", f"unknown keys {bad}", exc.allowed) from None
        raise
    uv = np.array([(p.u, p.v) for p in layout.pin], dtype=np.float64).reshape(-1, 2)
    name = layout.name if layout.name is not None else Path(source).stem if source else "layout"
    return uv, layout.radius_m, name


@dataclass(frozen=True, eq=False)
class PinLayout:
    """Pins on the board: their centres in board coordinates and one radius.

    Checked when built: every pin lies wholly on the board (``|u| + r ≤ 0.3048``,
    ``r ≤ v ≤ 0.6096 − r``) and no two overlap.

    Attributes:
        positions: pin centres (N, 2), (u, v) m, board frame; read-only.
        radius: pin radius, m, 0 < r ≤ 0.05.
        name: a label (the file's ``name``, or how the layout was made).

    Raises:
        InvalidSceneError: a pin is off the board or overlaps another (``field`` names it).
    """

    positions: Array
    radius: float = DEFAULT_PIN_RADIUS
    name: str = ""

    def __post_init__(self) -> None:
        put = object.__setattr__
        r = _in_range("radius_m", self.radius, 1e-4, 0.05, "m")
        allowed = "an (N, 2) array of pin centres (u, v), m"
        try:
            p = np.array(self.positions, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidSceneError("positions", f"{self.positions!r}", allowed) from None
        if p.size == 0:
            p = p.reshape(0, 2)
        if p.ndim != 2 or p.shape[1] != 2:
            raise InvalidSceneError("positions", f"shape {p.shape}", allowed)
        half = 0.5 * BOARD_SIZE
        for i, (u, v) in enumerate(p):
            if not (math.isfinite(u) and math.isfinite(v)):
                raise InvalidSceneError(f"pin[{i}]", f"({u}, {v})", "finite (u, v), m")
            if abs(u) + r > half + 1e-12:
                raise InvalidSceneError(
                    f"pin[{i}].u", f"{u} m, off the board", f"|u| ≤ {half - r:.4f} m"
                )
            if not (r - 1e-12 <= v <= BOARD_SIZE - r + 1e-12):
                raise InvalidSceneError(
                    f"pin[{i}].v", f"{v} m, off the board", f"{r:.4f} to {BOARD_SIZE - r:.4f} m"
                )
        for j in range(1, len(p)):
            d = np.linalg.norm(p[:j] - p[j], axis=1)
            i = int(np.argmin(d))
            if d[i] < 2.0 * r - 1e-12:
                raise InvalidSceneError(
                    f"pin[{j}]",
                    f"overlaps pin[{i}] (centres {d[i]:.4f} m apart)",
                    f"centres at least 2 × radius = {2.0 * r:.4f} m apart",
                )
        p.setflags(write=False)
        put(self, "positions", p)
        put(self, "radius", r)
        put(self, "name", str(self.name))

    def __len__(self) -> int:
        return len(self.positions)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PinLayout):
            return NotImplemented
        return self.radius == other.radius and np.array_equal(self.positions, other.positions)

    def __hash__(self) -> int:
        return hash((self.radius, self.positions.tobytes()))

    @classmethod
    def empty(cls) -> PinLayout:
        """A board with no pins."""
        return cls(np.zeros((0, 2)), name="empty")

    @classmethod
    def fig7(cls) -> PinLayout:
        """The packaged layout in the spirit of the seed's Figure 7 (``data/fig7_pins.toml``)."""
        text = resources.files("jtservo.sim").joinpath("data/fig7_pins.toml").read_text()
        return cls.from_toml(text, "fig7_pins.toml")

    @classmethod
    def load(cls, path: str | Path) -> PinLayout:
        """Reads a layout file: ``radius_m = ..`` and one ``[[pin]] u = .., v = ..`` per pin.

        Raises:
            InvalidSceneError: missing or unreadable file, not TOML, an unknown key, or a
                bad pin (``field`` names it, e.g. ``pin[3].v``).
        """
        try:
            source, table = read_toml(path, None, InvalidSceneError)
        except InvalidSceneError as exc:
            raise InvalidSceneError("pin file", f"{path}: {exc.problem}", exc.allowed) from None
        return cls(*_pin_file(table, source))

    @classmethod
    def from_toml(cls, text: str, source: str = "") -> PinLayout:
        """Parses the text of a layout file (see :meth:`load`)."""
        try:
            table = parse_toml(text, source, InvalidSceneError)
        except InvalidSceneError as exc:
            raise InvalidSceneError(
                "pin file", f"'{source}' is {exc.problem}", exc.allowed
            ) from None
        return cls(*_pin_file(table, source))

    def to_toml(self) -> str:
        """The layout as the text of a layout file (:meth:`from_toml` reads it back)."""
        lines = [f'name = "{self.name}"', f"radius_m = {self.radius!r}", ""]
        for u, v in self.positions:
            lines += ["[[pin]]", f"u = {float(u)!r}", f"v = {float(v)!r}", ""]
        return "\n".join(lines)

    @classmethod
    def random(
        cls,
        seed: int | np.random.Generator,
        n: int = DEFAULT_PIN_COUNT,
        radius: float = DEFAULT_PIN_RADIUS,
        *,
        clearance: float = PIN_CLEARANCE,
        release_strip: float = RELEASE_STRIP,
        bottom_margin: float = BOTTOM_MARGIN,
        max_tries: int = 20000,
    ) -> PinLayout:
        """``n`` pins at uniformly random places, the same for the same seed.

        Each pin keeps ``clearance`` of free space to every other pin and to the side
        rails, stays out of the release strip (the top ``release_strip`` of the board)
        and at least ``bottom_margin`` from the bottom edge (pin centres, m).

        Raises:
            InvalidSceneError: a setting is out of range, or ``n`` pins do not fit.
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 0 <= n <= 500:
            raise InvalidSceneError("n", f"{n!r}", "an integer, 0 to 500")
        r = _in_range("radius", radius, 1e-4, 0.05, "m")
        gap = _in_range("clearance", clearance, 0.0, 0.3, "m")
        top = BOARD_SIZE - _in_range("release_strip", release_strip, 0.0, BOARD_SIZE, "m")
        bottom = max(r, _in_range("bottom_margin", bottom_margin, 0.0, BOARD_SIZE, "m"))
        u_max = 0.5 * BOARD_SIZE - r - gap
        if u_max < 0.0 or top < bottom:
            raise InvalidSceneError("radius", f"{r} m", "pins that leave room on the board")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        pts = np.empty((int(n), 2))
        k, tries = 0, 0
        while k < n:
            if tries >= max_tries:
                raise InvalidSceneError(
                    "n", f"{n} pins do not fit ({k} placed in {max_tries} tries)", "fewer pins"
                )
            tries += 1
            c = np.array([rng.uniform(-u_max, u_max), rng.uniform(bottom, top)])
            if k and np.min(np.linalg.norm(pts[:k] - c, axis=1)) < 2.0 * r + gap:
                continue
            pts[k] = c
            k += 1
        label = f"random(seed={seed})" if not isinstance(seed, np.random.Generator) else "random"
        return cls(pts, r, label)


# --------------------------------------------------------------------------- cup


def add_cup(
    spec: mujoco.MjSpec,
    body: mujoco.MjsBody,
    pos: ArrayLike = (0.0, 0.0, 0.0),
    quat: ArrayLike = (1.0, 0.0, 0.0, 0.0),
    *,
    inner_diameter: float = CUP_INNER_DIAMETER,
    depth: float = CUP_DEPTH,
    wall: float = CUP_WALL,
    segments: int = 24,
    mass: float = CUP_MASS,
    solref: tuple[float, float] = CUP_SOLREF,
    name: str = CUP,
) -> mujoco.MjsBody:
    """Attaches an open cylindrical cup to ``body`` (the gripper, or the world for a fixed cup).

    The cup is a base disk and a ring of ``segments`` wall boxes whose inner faces are
    tangent to the bore (a regular polygon whose flats are ``inner_diameter`` apart; the
    handle is left out). Its frame (``pos``, ``quat`` in ``body``'s frame) has its origin
    at the centre of the inside of the base and +z along the axis, out of the mouth. It
    carries a site ``name`` there and an invisible cylinder site ``{name}_bore`` filling
    the bore (radius inner_diameter/2, height ``depth``), which the catch judge reads
    (:func:`jtservo.experiments.catch_judge.ball_in_cup`).

    Args:
        spec: the spec being built (its step bounds ``solref``).
        body: the parent body.
        pos: cup frame origin in ``body``'s frame, m.
        quat: cup frame orientation in ``body``'s frame (w, x, y, z).
        inner_diameter: bore diameter, m.
        depth: bore depth from the base to the rim, m.
        wall: wall and base thickness, m.
        segments: number of wall boxes, 8 to 128.
        mass: total mass, kg, spread over the geoms by volume.
        solref: contact (time constant s, damping ratio); the cup's contacts use it.
        name: body and site name.

    Returns:
        The cup's body.

    Raises:
        InvalidSceneError: a setting is out of range (``field`` names it).
    """
    r = 0.5 * _in_range("inner_diameter", inner_diameter, 0.045, 0.3, "m")
    h = _in_range("depth", depth, 0.01, 0.3, "m")
    t = _in_range("wall", wall, 0.0005, 0.02, "m")
    if isinstance(segments, bool) or not isinstance(segments, int) or not 8 <= segments <= 128:
        raise InvalidSceneError("segments", f"{segments!r}", "an integer, 8 to 128")
    m = _positive("mass", mass, "kg")
    ref = _pair("solref", solref, True, "")
    _check_solref("solref", ref, spec)
    p = np.asarray(pos, dtype=np.float64)
    q = np.asarray(quat, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise InvalidSceneError("pos", f"{pos!r}", "three finite numbers, m")
    if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise InvalidSceneError("quat", f"{quat!r}", "a non-zero quaternion (w, x, y, z)")
    cup = body.add_body(name=name, pos=p, quat=q / np.linalg.norm(q))
    half_w = (r + t) * math.tan(math.pi / segments)  # outer corners of the boxes meet
    v_wall = 2.0 * half_w * t * h
    v_base = math.pi * (r + t) ** 2 * t
    rho = m / (segments * v_wall + v_base)
    contact: dict[str, Any] = {
        "contype": GRIPPER_CONTYPE,
        "conaffinity": GRIPPER_CONAFFINITY,
        "priority": 3,  # above the ball: a cup contact is the cup's
        "solref": list(ref),
        "friction": [BALL_FRICTION, *BALL_SPIN_ROLL],
        "rgba": [0.85, 0.88, 0.92, 1.0],
    }
    cup.add_geom(
        name=f"{name}_base",
        type=_CYL,
        size=[r + t, 0.5 * t, 0.0],
        pos=[0.0, 0.0, -0.5 * t],
        mass=rho * v_base,
        **contact,
    )
    for k in range(segments):
        a = 2.0 * math.pi * k / segments
        cup.add_geom(
            name=f"{name}_wall{k}",
            type=_BOX,
            size=[0.5 * t, half_w, 0.5 * h],
            pos=[(r + 0.5 * t) * math.cos(a), (r + 0.5 * t) * math.sin(a), 0.5 * h],
            quat=[math.cos(0.5 * a), 0.0, 0.0, math.sin(0.5 * a)],
            mass=rho * v_wall,
            **contact,
        )
    cup.add_site(name=name, pos=[0.0, 0.0, 0.0], size=[0.005, 0.0, 0.0])
    cup.add_site(
        name=f"{name}_bore",
        type=_CYL,
        size=[r, 0.5 * h, 0.0],
        pos=[0.0, 0.0, 0.5 * h],
        group=5,  # hidden: a volume for the catch judge, not a shape to see
        rgba=[0.0, 0.0, 0.0, 0.0],
    )
    return cup


# --------------------------------------------------------------------------- board


@dataclass(frozen=True)
class BallRelease:
    """Where and how :meth:`BoardScene.release` started the ball (board frame).

    Attributes:
        u: across, m.
        v: up the slope, m (:data:`RELEASE_V` for releases).
        velocity: (u̇, v̇) m/s; v̇ ≤ 0 is down the slope.
    """

    u: float
    v: float
    velocity: tuple[float, float]


@settings
class BallRolls(SettingsBase):
    """A schedule of releases: the ball is started from the top of the board at
    ``first_s`` and every ``every_s`` after it, each release random as
    :meth:`BoardScene.release` makes it, from ``seed``.

    Raises:
        InvalidSceneError: a time or the seed out of range.
    """

    error = InvalidSceneError
    first_s: Annotated[float, Real(0.0, 3600.0, "s")] = 0.5
    every_s: Annotated[float, Real(0.5, 3600.0, "s")] = 3.0
    seed: Annotated[int, Int(0, 2**63 - 1)] = 0

    def release_s(self, k: int) -> float:
        """When release ``k`` (0, 1, …) is due, s."""
        return self.first_s + k * self.every_s


class BallReleaser:
    """Releases the ball down the board on a :class:`BallRolls` schedule: the plant's
    side of the schedule, the same in lockstep and in real time.

    Args:
        board: the board scene the plant was built with.
        rolls: the schedule.

    Attributes:
        released: how many balls were released so far.
    """

    def __init__(self, board: BoardScene, rolls: BallRolls) -> None:
        self.board, self.rolls = board, rolls
        self.rng = np.random.default_rng(rolls.seed)
        self.released = 0

    def at(self, t_ns: int, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """At a controller tick (the run's clock, ns), before its physics step: releases
        the ball if the next release is due."""
        if t_ns >= to_ns(self.rolls.release_s(self.released)):
            self.board.release(model, data, self.rng)
            self.released += 1


@dataclass(frozen=True)
class BallPlacement:
    """A state of the ball on the board (:meth:`BoardScene.ball_placement`), world frame.

    Attributes:
        position: the centre (3,), m.
        velocity: (3,), m/s.
        angular_velocity: (3,), rad/s.
    """

    position: Array
    velocity: Array
    angular_velocity: Array


@dataclass(frozen=True)
class Roll:
    """How a ball left the board in :meth:`BoardScene.roll`.

    Attributes:
        outcome: ``"exit"`` (crossed the bottom edge), ``"stuck"`` (came to rest on the
            board), ``"lost"`` (left the board another way) or ``"timeout"``.
        time: from the start of the roll to the exit (or to the end), s.
        exit_u: ``u`` where the ball's centre crossed the bottom edge, m (NaN otherwise).
        exit_velocity: the ball's (u̇, v̇, ṅ) as it crossed, m/s (NaN otherwise).
    """

    outcome: str
    time: float
    exit_u: float
    exit_velocity: tuple[float, float, float]


def _unit(x: Array) -> Array:
    return x / np.linalg.norm(x)


@dataclass(frozen=True)
class BoardScene:
    """The seed's pinned board on a tripod, with the ball, a chute and a camera.

    The board (2 ft square, :data:`BOARD_SIZE`) tilts about its bottom edge, which is
    horizontal, and rises away from the arm. Its bottom edge centre is 0.95 m out and
    0.55 m up: 0.23 m beyond and 0.035 m above the arm's ready tool point (about
    (0.72, 0, 0.51) m), so the cup waits just off the edge, near the ready pose, and
    the tool point reaches the whole edge (±0.30 m across) at that height within the
    joint limits (checked by position-only inverse kinematics, not by a catch).

    * Rails (:data:`RAIL_WIDTH`, :data:`RAIL_HEIGHT`) run outside the sides and the top,
      so the ball leaves by the bottom edge only (the seed does not say how its board
      kept the ball on; this keeps each trial a catch or a miss).
    * Pins stand normal to the board, :attr:`pin_height` tall.
    * The ball (:data:`BALL`, a free body) starts at rest at the top centre after a reset
      (and rolls from there); :meth:`release` starts a random roll from the top,
      :meth:`place_ball` puts it anywhere on the board.
    * The chute (approximate: the seed's is "not shown in the figures") is a straight
      open channel, 70 mm wide with 40 mm walls and a stop at its upper end, from
      :attr:`chute_inlet`, outside the left rail (as seen from the arm), 0.2 m in front
      of the bottom edge and about 0.72 m high, to :attr:`chute_outlet`, over the
      board's left column below the release strip; a ball tipped in (the cup pours
      from the chute's outer side, :mod:`jtservo.primitive.pour`) rolls down it and
      drops onto the board. It hides the left 4 cm of
      the board from the camera between about v = 0.2 and 0.35 m; its floor stays more
      than a ball above the board, so a ball rolling under it passes.
    * The camera (:data:`BOARD_CAMERA`) is fixed at :attr:`camera_distance` along the
      board normal above the board's centre, with the board frame's axes: it looks along
      −n, image right is +u and image up is +v. Its pose is :meth:`camera_pose`.
    * The tripod (three legs to the floor) and the floor touch the ball only.

    Attributes:
        tilt_deg: slope of the board, degrees, 1 to 45 (default: a 1.0 s roll, no pins).
        edge_centre: centre of the bottom edge, world (x, y, z) m.
        yaw_deg: heading of the slope (the direction the board rises) from world +x, deg.
        pins: the pin layout (default: :meth:`PinLayout.fig7`).
        pin_height: pin height, m, more than the ball's radius and at most 0.1 m.
        rails: whether to add the side and top rails.
        chute: whether to add the chute.
        chute_inlet: upper end of the chute's floor centreline, board (u, v, n) m.
        chute_outlet: lower end, board (u, v, n) m; the chute must fall at least 3°.
        floor_z: height of the floor (ball only), m, or None for none. The default is
            the foot of the arm's pedestal.
        air: whether the ball feels air drag (see the module docstring).
        ball_friction: sliding friction of the ball's contacts, 0.05 to 2.
        ball_solref: the ball's contact (time constant s, damping ratio).
        camera_distance: camera height above the board centre along n, m, 0.3 to 5.
        camera_fovy: the camera's vertical field of view, degrees, 10 to 120.
        release_u_range: where releases start across the top, (low, high) u m.
        release_speed_range: release speed down the slope, (low, high) m/s, 0 to 1.
        release_lateral_speed: largest release speed across, m/s, 0 to 1 (uniform in ±).

    Raises:
        InvalidSceneError: a setting is out of range (``field`` names it).
    """

    tilt_deg: float = DEFAULT_TILT_DEG
    edge_centre: tuple[float, float, float] = _CELL.board.edge_centre_m
    yaw_deg: float = 0.0
    pins: PinLayout = field(default_factory=PinLayout.fig7)
    pin_height: float = DEFAULT_PIN_HEIGHT
    rails: bool = True
    chute: bool = True
    chute_inlet: tuple[float, float, float] = _CELL.chute.inlet_m
    chute_outlet: tuple[float, float, float] = _CELL.chute.outlet_m
    floor_z: float | None = -0.77
    air: bool = True
    ball_friction: float = BALL_FRICTION
    ball_solref: tuple[float, float] = BALL_SOLREF
    camera_distance: float = _CELL.board.camera_distance_m
    camera_fovy: float = _CELL.board.camera_fovy_deg
    release_u_range: tuple[float, float] = (-0.25, 0.25)
    release_speed_range: tuple[float, float] = (0.0, 0.10)
    release_lateral_speed: float = 0.05

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "tilt_deg", _in_range("tilt_deg", self.tilt_deg, 1.0, 45.0, "deg"))
        put(self, "edge_centre", _triple("edge_centre", self.edge_centre, "m"))
        put(self, "yaw_deg", _in_range("yaw_deg", self.yaw_deg, -180.0, 180.0, "deg"))
        if not isinstance(self.pins, PinLayout):
            raise InvalidSceneError("pins", f"{type(self.pins).__name__}", "a PinLayout")
        put(
            self,
            "pin_height",
            _in_range("pin_height", self.pin_height, BALL_RADIUS + 1e-3, 0.1, "m"),
        )
        for name in ("rails", "chute", "air"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidSceneError(name, repr(getattr(self, name)), "True or False")
        put(self, "chute_inlet", _triple("chute_inlet", self.chute_inlet, "m"))
        put(self, "chute_outlet", _triple("chute_outlet", self.chute_outlet, "m"))
        if self.floor_z is not None:
            floor = _finite("floor_z", self.floor_z)
            if floor >= self.edge_centre[2] - 0.1:
                raise InvalidSceneError(
                    "floor_z",
                    f"{floor} m",
                    f"below the board's edge − 0.1 m ({self.edge_centre[2] - 0.1} m)",
                )
            put(self, "floor_z", floor)
        put(self, "ball_friction", _in_range("ball_friction", self.ball_friction, 0.05, 2.0, ""))
        put(self, "ball_solref", _pair("ball_solref", self.ball_solref, True, ""))
        if self.ball_solref[1] > 10.0:
            raise InvalidSceneError("ball_solref[1]", f"{self.ball_solref[1]}", "0 to 10")
        dist = _in_range("camera_distance", self.camera_distance, 0.3, 5.0, "m")
        put(self, "camera_distance", dist)
        put(self, "camera_fovy", _in_range("camera_fovy", self.camera_fovy, 10.0, 120.0, "deg"))
        u_lim = 0.5 * BOARD_SIZE - BALL_RADIUS
        put(
            self,
            "release_u_range",
            _interval("release_u_range", self.release_u_range, -u_lim, u_lim, "m"),
        )
        put(
            self,
            "release_speed_range",
            _interval("release_speed_range", self.release_speed_range, 0.0, 1.0, "m/s"),
        )
        lateral = _in_range("release_lateral_speed", self.release_lateral_speed, 0.0, 1.0, "m/s")
        put(self, "release_lateral_speed", lateral)
        if self.chute:
            slope = self.chute_slope_deg
            if slope < 3.0:
                raise InvalidSceneError(
                    "chute_inlet",
                    f"the chute falls {slope:.1f}° to its outlet at this tilt",
                    "an inlet high enough for a fall of at least 3°",
                )

    # ----------------------------------------------------------------- geometry

    @cached_property
    def rotation(self) -> Array:
        """R_world_board (3, 3), read-only: columns are u, v, n in the world frame (made
        once: the judge maps the ball into the board frame at every tick)."""
        th, psi = math.radians(self.tilt_deg), math.radians(self.yaw_deg)
        c, s = math.cos(psi), math.sin(psi)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        # At zero yaw: u = −y, v = (cos θ, 0, sin θ) (rising away from the arm) and
        # n = u × v = (−sin θ, 0, cos θ).
        B = np.array(
            [
                [0.0, math.cos(th), -math.sin(th)],
                [-1.0, 0.0, 0.0],
                [0.0, math.sin(th), math.cos(th)],
            ]
        )
        R = Rz @ B
        R.flags.writeable = False
        return R

    @cached_property
    def origin(self) -> Array:
        """The board frame's origin (bottom edge centre, on the surface), world (3,), m,
        read-only."""
        o = np.array(self.edge_centre)
        o.flags.writeable = False
        return o

    def to_world(self, uvn: ArrayLike) -> Array:
        """Board (u, v, n) (…, 3) m to world (…, 3) m."""
        return np.asarray(uvn, dtype=np.float64) @ self.rotation.T + self.origin

    def to_board(self, p: ArrayLike) -> Array:
        """World (…, 3) m to board (u, v, n) (…, 3) m."""
        return (np.asarray(p, dtype=np.float64) - self.origin) @ self.rotation

    @property
    def corners(self) -> Array:
        """The playing surface's corners, world (4, 3) m: bottom-left, bottom-right,
        top-right, top-left as seen from the arm (u = ∓0.3048, v = 0 or 0.6096)."""
        h = 0.5 * BOARD_SIZE
        uv = [(-h, 0.0, 0.0), (h, 0.0, 0.0), (h, BOARD_SIZE, 0.0), (-h, BOARD_SIZE, 0.0)]
        return self.to_world(uv)

    @property
    def chute_slope_deg(self) -> float:
        """How steeply the chute falls from its inlet to its outlet, degrees (world)."""
        d = self.to_world(self.chute_outlet) - self.to_world(self.chute_inlet)
        return math.degrees(math.asin(-d[2] / float(np.linalg.norm(d))))

    @property
    def chute_mouth(self) -> Array:
        """Where to drop the ball into the chute, world (3,) m: over the channel's centre,
        60 mm along it from the stop and a ball's radius (and 2 mm) above its floor."""
        a, b = self.to_world(self.chute_inlet), self.to_world(self.chute_outlet)
        return a + 0.06 * _unit(b - a) + np.array([0.0, 0.0, BALL_RADIUS + 0.002])

    def camera_pose(self) -> tuple[Array, Array]:
        """The camera's position (3,) m and R_world_camera (3, 3) (MuJoCo's camera
        frame: x image right, y image up, looking along −z)."""
        p = self.to_world((0.0, 0.5 * BOARD_SIZE, self.camera_distance))
        return p, self.rotation

    def scene(self) -> BoardScene:
        """The callable to pass as ``Plant(scene=...)`` (this object itself)."""
        return self

    def bare_spec(self, timestep: float = 0.0005) -> mujoco.MjSpec:
        """An MjSpec with this scene alone (no arm), with the plant's options: the
        step, gravity (:data:`GRAVITY`) and the implicit-fast integrator."""
        step = _in_range("timestep", timestep, 1e-5, 0.005, "s")
        spec = mujoco.MjSpec()
        spec.modelname = "board"
        spec.option.timestep = step
        spec.option.gravity = np.array([0.0, 0.0, -GRAVITY])
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        self(spec)
        return spec

    # ----------------------------------------------------------------- building

    def __call__(self, spec: mujoco.MjSpec) -> None:
        """Adds the board, rails, pins, chute, camera, tripod, floor and ball to ``spec``.

        Raises:
            InvalidSceneError: ``ball_solref``'s time constant is under twice the step.
        """
        _check_solref("ball_solref", self.ball_solref, spec)
        scene = {
            "contype": SCENE_CONTYPE,
            "conaffinity": SCENE_CONAFFINITY,
            "priority": 1,
            "friction": [0.3, *_SPIN_ROLL_SCENE],
            "solref": [0.002, 1.0],  # the table's stiff contact for the gripper
        }
        R = self.rotation
        board = spec.worldbody.add_body(name=BOARD_BODY, pos=self.origin, quat=quat_from_matrix(R))
        L, h, t = BOARD_SIZE, 0.5 * BOARD_SIZE, BOARD_THICKNESS
        board.add_geom(
            name=BOARD_BODY,
            type=_BOX,
            size=[h, 0.5 * L, 0.5 * t],
            pos=[0.0, 0.5 * L, -0.5 * t],
            rgba=[0.16, 0.36, 0.26, 1.0],  # matte green paint: the white ball stands out
            **scene,
        )
        board.add_site(name=BOARD_SITE, pos=[0.0, 0.0, 0.0], size=[0.01, 0.0, 0.0])
        rail = {"type": _BOX, "rgba": [0.55, 0.42, 0.3, 1.0], **scene}
        if self.rails:
            w = RAIL_WIDTH
            for side, sign in (("left", -1.0), ("right", 1.0)):
                board.add_geom(
                    name=f"rail_{side}",
                    # from the board's underside to RAIL_HEIGHT above its surface
                    size=[0.5 * w, 0.5 * (L + w), 0.5 * (RAIL_HEIGHT + t)],
                    pos=[sign * (h + 0.5 * w), 0.5 * (L + w), 0.5 * (RAIL_HEIGHT - t)],
                    **rail,
                )
            board.add_geom(
                name="rail_top",
                size=[h + w, 0.5 * w, 0.5 * (TOP_RAIL_HEIGHT + t)],
                pos=[0.0, L + 0.5 * w, 0.5 * (TOP_RAIL_HEIGHT - t)],
                **rail,
            )
        r_pin, hp = self.pins.radius, self.pin_height
        for i, (u, v) in enumerate(self.pins.positions):
            board.add_geom(
                name=f"pin{i}",
                type=_CYL,
                size=[r_pin, 0.5 * hp, 0.0],
                pos=[float(u), float(v), 0.5 * hp],
                rgba=[0.72, 0.6, 0.35, 1.0],
                **scene,
            )
        if self.chute:
            self._add_chute(board, scene)
        # The camera and a light over the board: the board frame's axes (see the class).
        board.add_camera(
            name=BOARD_CAMERA,
            pos=[0.0, 0.5 * L, self.camera_distance],
            quat=[1.0, 0.0, 0.0, 0.0],
            fovy=self.camera_fovy,
        )
        board.add_light(
            name="board_light",
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            pos=[0.0, 0.5 * L, 1.5],
            dir=[0.0, 0.0, -1.0],
            diffuse=[0.6, 0.6, 0.6],
            castshadow=False,  # a shadow would move with the ball and blur its centroid
        )
        self._add_tripod(spec)
        if self.floor_z is not None:
            spec.worldbody.add_geom(
                name=FLOOR,
                type=_PLANE,
                size=[3.0, 3.0, 0.1],
                pos=[0.0, 0.0, self.floor_z],
                rgba=[0.45, 0.45, 0.47, 1.0],
                contype=BALL_ONLY_CONTYPE,
                conaffinity=BALL_ONLY_CONAFFINITY,
            )
        self._add_ball(spec)

    def _add_chute(self, board: mujoco.MjsBody, contact: dict[str, Any]) -> None:
        a, b = np.array(self.chute_inlet), np.array(self.chute_outlet)
        length = float(np.linalg.norm(b - a))
        x = _unit(b - a)
        up = self.rotation.T @ np.array([0.0, 0.0, 1.0])  # world up, board frame
        z = _unit(up - (up @ x) * x)  # the floor is level across the channel
        Rc = np.column_stack((x, np.cross(z, x), z))
        chute = board.add_body(name=CHUTE, pos=a, quat=quat_from_matrix(Rc))
        width, wall_h, tw = _CELL.chute.width_m, _CELL.chute.wall_height_m, _CELL.chute.wall_m
        style = {"type": _BOX, "rgba": [0.7, 0.7, 0.72, 1.0], **contact}
        chute.add_geom(
            name=f"{CHUTE}_floor",
            size=[0.5 * (length + tw), 0.5 * width + tw, 0.5 * tw],
            pos=[0.5 * (length - tw), 0.0, -0.5 * tw],
            **style,
        )
        for side, sign in (("left", 1.0), ("right", -1.0)):
            chute.add_geom(
                name=f"{CHUTE}_{side}",
                size=[0.5 * (length + tw), 0.5 * tw, 0.5 * wall_h],
                pos=[0.5 * (length - tw), sign * 0.5 * (width + tw), 0.5 * wall_h],
                **style,
            )
        chute.add_geom(
            name=f"{CHUTE}_stop",
            size=[0.5 * tw, 0.5 * width, 0.5 * wall_h],
            pos=[-0.5 * tw, 0.0, 0.5 * wall_h],
            **style,
        )

    def _add_tripod(self, spec: mujoco.MjSpec) -> None:
        # A head under the board's centre and three legs to the floor, one pointing up the
        # slope and two toward the arm's sides, so none stands in the catching space.
        head_r = 0.025
        hub = self.to_world((0.0, 0.5 * BOARD_SIZE, -BOARD_THICKNESS - 0.08))
        # The head's round top ends at the board's underside (not through the surface).
        top = self.to_world((0.0, 0.5 * BOARD_SIZE, -BOARD_THICKNESS - head_r))
        floor = self.floor_z if self.floor_z is not None else min(hub[2] - 1.0, -0.77)
        tripod = spec.worldbody.add_body(name=TRIPOD)
        style = {
            "rgba": [0.2, 0.2, 0.22, 1.0],
            "contype": BALL_ONLY_CONTYPE,
            "conaffinity": BALL_ONLY_CONAFFINITY,
        }
        tripod.add_geom(
            name=f"{TRIPOD}_head",
            type=_CAPSULE,
            fromto=np.concatenate((hub, top)),
            size=[head_r, 0.0, 0.0],
            **style,
        )
        psi = math.radians(self.yaw_deg)
        spread = 0.45
        for k, a in enumerate((0.0, 2.0 * math.pi / 3.0, -2.0 * math.pi / 3.0)):
            foot = hub + spread * np.array([math.cos(psi + a), math.sin(psi + a), 0.0])
            foot[2] = floor
            tripod.add_geom(
                name=f"{TRIPOD}_leg{k}",
                type=_CAPSULE,
                fromto=np.concatenate((hub, foot)),
                size=[0.012, 0.0, 0.0],
                **style,
            )

    def _add_ball(self, spec: mujoco.MjSpec) -> None:
        ball = spec.worldbody.add_body(name=BALL, pos=self.to_world((0.0, RELEASE_V, BALL_RADIUS)))
        ball.add_freejoint(name=BALL)
        ball.explicitinertial = True
        ball.mass = BALL_MASS
        ball.ipos = [0.0, 0.0, 0.0]
        ball.inertia = [BALL_INERTIA] * 3  # a thin shell: 2/3 m r²
        geom = ball.add_geom(
            name=BALL,
            type=_SPHERE,
            size=[BALL_RADIUS, 0.0, 0.0],
            mass=0.0,  # the body's explicit inertia is the ball's
            rgba=[0.97, 0.97, 0.95, 1.0],
            contype=BALL_CONTYPE,
            conaffinity=BALL_CONAFFINITY,
            condim=6,  # sliding, spin and rolling friction
            priority=2,  # above the scene's: its contacts are the ball's
            friction=[self.ball_friction, *BALL_SPIN_ROLL],
            solref=list(self.ball_solref),
        )
        if self.air:
            spec.option.density = AIR_DENSITY
            spec.option.viscosity = AIR_VISCOSITY
            geom.fluid_ellipsoid = 1.0
            geom.fluid_coefs = list(BALL_FLUID_COEFS)

    # ----------------------------------------------------------------- the ball

    @staticmethod
    def _ball_adr(model: mujoco.MjModel) -> tuple[int, int]:
        j = model.joint(BALL)
        return int(j.qposadr[0]), int(j.dofadr[0])

    def ball_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> tuple[Array, Array]:
        """The ball's centre (u, v, n) m and velocity (u̇, v̇, ṅ) m/s, board frame."""
        qa, da = self._ball_adr(model)
        R = self.rotation
        return self.to_board(data.qpos[qa : qa + 3]), R.T @ data.qvel[da : da + 3]

    def place_ball(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        u: float,
        v: float,
        velocity: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """Puts the ball on the board at (u, v) m, rolling without slip at (u̇, v̇) m/s.

        Only the ball's state changes (not the time nor the arm); then ``mj_forward``.
        """
        self.put_ball(model, data, self.ball_placement(u, v, velocity))

    def ball_placement(
        self, u: float, v: float, velocity: tuple[float, float] = (0.0, 0.0)
    ) -> BallPlacement:
        """The ball's state that :meth:`place_ball` sets, to set it again and again with
        :meth:`put_ball` (a ball held at the top is put back every tick)."""
        R = self.rotation
        n = R[:, 2]
        vel = R @ np.array([float(velocity[0]), float(velocity[1]), 0.0])
        # Rolling: the contact point is still, v + ω × (−r n) = 0, so ω = n × v / r (the
        # free joint's angular velocity is in the body frame, here the world's).
        omega = np.cross(n, vel) / BALL_RADIUS
        return BallPlacement(self.to_world((float(u), float(v), BALL_RADIUS)), vel, omega)

    def put_ball(self, model: mujoco.MjModel, data: mujoco.MjData, at: BallPlacement) -> None:
        """Sets the ball's state to ``at`` (from :meth:`ball_placement`); then
        ``mj_forward``."""
        qa, da = self._ball_adr(model)
        data.qpos[qa : qa + 3] = at.position
        data.qpos[qa + 3 : qa + 7] = [1.0, 0.0, 0.0, 0.0]
        data.qvel[da : da + 3] = at.velocity
        data.qvel[da + 3 : da + 6] = at.angular_velocity
        mujoco.mj_forward(model, data)

    def release(
        self, model: mujoco.MjModel, data: mujoco.MjData, seed: int | np.random.Generator
    ) -> BallRelease:
        """Starts a roll from the top: ``u`` uniform in :attr:`release_u_range`, a speed
        down the slope uniform in :attr:`release_speed_range` and one across uniform in
        ±:attr:`release_lateral_speed`, all from ``seed`` (the same seed, the same release).
        """
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        u = float(rng.uniform(*self.release_u_range))
        down = float(rng.uniform(*self.release_speed_range))
        across = float(rng.uniform(-self.release_lateral_speed, self.release_lateral_speed))
        self.place_ball(model, data, u, RELEASE_V, (across, -down))
        return BallRelease(u, RELEASE_V, (across, -down))

    def roll(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        t_max: float = 6.0,
        stall_s: float = 1.0,
    ) -> Roll:
        """Steps a board-only model (:meth:`bare_spec`) until the ball leaves the board.

        The exit is where the ball's centre crosses the bottom edge (v = 0), interpolated
        between steps. "stuck": slower than 5 mm/s for ``stall_s`` s; "lost": the centre
        past a side or the top edge (a board without rails), or 5 cm through the board;
        "timeout": none of these within ``t_max`` s.
        """
        qa, da = self._ball_adr(model)
        R, o = self.rotation, self.origin
        t0 = float(data.time)
        prev = (data.qpos[qa : qa + 3] - o) @ R
        slow_since: float | None = None
        h = 0.5 * BOARD_SIZE
        while data.time - t0 < t_max:
            mujoco.mj_step(model, data)
            p = (data.qpos[qa : qa + 3] - o) @ R
            t = float(data.time) - t0
            if p[1] < 0.0 <= prev[1]:
                f = prev[1] / (prev[1] - p[1])
                u = float(prev[0] + f * (p[0] - prev[0]))
                vel = R.T @ data.qvel[da : da + 3]
                t_cross = float(t - (1.0 - f) * float(model.opt.timestep))
                return Roll("exit", t_cross, u, (float(vel[0]), float(vel[1]), float(vel[2])))
            if abs(p[0]) > h or p[1] > BOARD_SIZE or p[2] < -0.05:
                return Roll("lost", t, math.nan, (math.nan,) * 3)
            if np.linalg.norm(data.qvel[da : da + 3]) < 0.005:
                slow_since = t if slow_since is None else slow_since
                if t - slow_since >= stall_s:
                    return Roll("stuck", t, math.nan, (math.nan,) * 3)
            else:
                slow_since = None
            prev = p
        return Roll("timeout", float(data.time) - t0, math.nan, (math.nan,) * 3)
