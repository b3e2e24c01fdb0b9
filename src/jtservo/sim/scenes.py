"""Scenes for the simulated arm: things the gripper touches (seed §4.1, Figures 4 and 5).

A scene is a :data:`~jtservo.sim.plant.Scene`: a callable that adds bodies to the arm's
MjSpec before it is compiled, ``Plant(arm, scene=TableScene())``. Scene geoms use the
collision bits of :mod:`jtservo.sim.mjcf` (contype 1, conaffinity 2): they touch the
gripper, never the arm's links nor one another.

:class:`TableScene` is the seed's contact experiment: a rigid table under the tool and,
on it, a six-axis force/torque sensor plate that the gripper presses on. The sensor's
thickness raises the contact surface above the table top, as in the seed (its "expected
force includes the effect of the additional position error introduced by the thickness of
the force sensor").

Sensor convention (checked in ``tests/test_scene_table.py``): MuJoCo's ``force`` and
``torque`` sensors report the wrench that the parent body exerts on the sensor's body,
in the sensor site's frame, about the site. Here the parent is the table, the body is the
sensor plate, and the site (:data:`FT_SITE`) sits at the centre of the plate's top face
with the world's axes. The plate carries no mass (a tared sensor), so the table holds up
exactly what the tool pushes down, and

* ``ft_force`` = the force on the *tool* from the sensor = minus the force the tool
  applies to the sensor, world axes: pressing down with 40 N reads ``(0, 0, +40)`` N;
* ``ft_torque`` = the moment about the plate's top centre of that same force taken at
  the contact point: a push ``F_z`` down at ``(dx, dy)`` from the centre reads
  ``(dy·F_z, −dx·F_z, 0)`` N·m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.sim.exceptions import SimulationError
from jtservo.sim.mjcf import SCENE_CONAFFINITY, SCENE_CONTYPE
from jtservo.workcell import workcell

GRIPPER_GEOM = "gripper"  # the gripper's collision geom and body (jtservo.sim.mjcf)

Array = NDArray[np.float64]

#: Names of what :class:`TableScene` adds to the spec.
TABLE_BODY = "table"
FT_BODY = "ft_sensor"
FT_SITE = "ft_sensor"
FT_FORCE = "ft_force"
FT_TORQUE = "ft_torque"
#: Thickness of the table top (a slab), m. It is rigid and fixed to the world, so only
#: its top face matters.
TABLE_SLAB = 0.05
#: The contact experiment's table (``jtservo/workcell/data/workcell.toml``).
_TABLE = workcell().table
#: Torsional and rolling friction of the scene's contacts (MuJoCo's defaults).
_SPIN_ROLL_FRICTION = (0.005, 0.0001)


class InvalidSceneError(InvalidInputError, SimulationError):
    """A scene setting is out of range; ``field`` names it."""


def _finite(field: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidSceneError(field, f"{value!r} is not a number", "a finite number") from None
    if not math.isfinite(x):
        raise InvalidSceneError(field, f"{x}", "a finite number")
    return x


def _positive(field: str, value: object, unit: str) -> float:
    x = _finite(field, value)
    if x <= 0.0:
        raise InvalidSceneError(field, f"{x} {unit}", f"a finite number > 0 {unit}")
    return x


def _pair(field: str, value: Any, positive: bool, unit: str) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise InvalidSceneError(field, f"{value!r}", f"a pair of numbers, {unit}") from None
    if positive:
        return _positive(f"{field}[0]", a, unit), _positive(f"{field}[1]", b, unit)
    return _finite(f"{field}[0]", a), _finite(f"{field}[1]", b)


@dataclass(frozen=True)
class TableScene:
    """A rigid table with a force/torque sensor plate on it, under the tool.

    The default table top is at 0.39 m, so the sensor's top face (:attr:`surface_z`,
    0.415 m) is 0.10 m below the tool at the arm's ready pose (tool at about
    (0.722, 0, 0.515) m, pointing down): a straight-down move from the ready pose meets the
    sensor after 0.10 m, as the seed's "start above the table" motion does. The sensor
    plate is centred under the ready pose's tool point.

    Contacts are stiff: ``solref`` (time constant, damping ratio) 2 ms, critically
    damped, gives well under a millimetre of penetration at the seed's forces, and the
    friction coefficient 0.3 is a dry metal-on-metal value. The scene's geoms have
    priority over the gripper's, so their friction and ``solref`` are the contact's.

    Attributes:
        top_z: height of the table top, m (world frame).
        centre_xy: centre of the table and of the sensor plate, (x, y) m.
        size_xy: table top size, (x, y) m.
        sensor_thickness: thickness of the sensor plate, m; the contact surface is this
            much above the table top.
        sensor_size_xy: sensor plate size, (x, y) m, no larger than the table.
        friction: sliding friction coefficient of the contact, ≥ 0.
        solref: contact (time constant s, damping ratio); the time constant must be at
            least twice the physics step (MuJoCo's limit), checked when built.
        friction_solref: the friction's own (time constant s, damping ratio) in the
            gripper's contacts (MuJoCo's solreffriction, elliptic cone): soft enough that
            a slide does not chatter (see the comment in ``__call__``).

    Raises:
        InvalidSceneError: a setting is out of range (``field`` names it).
    """

    top_z: float = _TABLE.top_z_m
    centre_xy: tuple[float, float] = _TABLE.centre_xy_m
    size_xy: tuple[float, float] = _TABLE.size_xy_m
    sensor_thickness: float = _TABLE.sensor_thickness_m
    sensor_size_xy: tuple[float, float] = _TABLE.sensor_size_xy_m
    friction: float = 0.3
    solref: tuple[float, float] = (0.002, 1.0)
    friction_solref: tuple[float, float] = (0.1, 1.0)

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "top_z", _finite("top_z", self.top_z))
        put(self, "centre_xy", _pair("centre_xy", self.centre_xy, False, "m"))
        put(self, "size_xy", _pair("size_xy", self.size_xy, True, "m"))
        put(self, "sensor_thickness", _positive("sensor_thickness", self.sensor_thickness, "m"))
        sensor = _pair("sensor_size_xy", self.sensor_size_xy, True, "m")
        for k in range(2):
            if sensor[k] > self.size_xy[k]:
                raise InvalidSceneError(
                    f"sensor_size_xy[{k}]",
                    f"{sensor[k]} m, wider than the table ({self.size_xy[k]} m)",
                    "no more than size_xy",
                )
        put(self, "sensor_size_xy", sensor)
        friction = _finite("friction", self.friction)
        if not (0.0 <= friction <= 10.0):
            raise InvalidSceneError("friction", f"{friction}", "0 to 10")
        put(self, "friction", friction)
        t, zeta = _pair("solref", self.solref, True, "")
        put(self, "solref", (t, zeta))
        put(self, "friction_solref", _pair("friction_solref", self.friction_solref, True, ""))

    @property
    def surface_z(self) -> float:
        """Height of the sensor plate's top face, where the tool stops, m."""
        return self.top_z + self.sensor_thickness

    @property
    def sensor_position(self) -> Array:
        """The sensor site (centre of the plate's top face) in the world frame (3,), m."""
        return np.array([self.centre_xy[0], self.centre_xy[1], self.surface_z])

    def scene(self) -> TableScene:
        """The callable to pass as ``Plant(scene=...)`` (this object itself)."""
        return self

    def __call__(self, spec: mujoco.MjSpec) -> None:
        """Adds the table, the sensor plate, its site and its two sensors to ``spec``.

        Raises:
            InvalidSceneError: ``solref``'s time constant is under twice the spec's step.
        """
        dt = float(spec.option.timestep)
        if self.solref[0] < 2.0 * dt:
            raise InvalidSceneError(
                "solref[0]",
                f"{self.solref[0]} s with a {dt} s physics step",
                f"at least 2 × timestep = {2.0 * dt} s",
            )
        friction = [self.friction, *_SPIN_ROLL_FRICTION]
        contact = {
            "contype": SCENE_CONTYPE,
            "conaffinity": SCENE_CONAFFINITY,
            "priority": 1,
            "friction": friction,
            "solref": list(self.solref),
        }
        cx, cy = self.centre_xy
        table = spec.worldbody.add_body(name=TABLE_BODY, pos=[cx, cy, self.top_z])
        table.add_geom(
            name=TABLE_BODY,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * self.size_xy[0], 0.5 * self.size_xy[1], 0.5 * TABLE_SLAB],
            pos=[0.0, 0.0, -0.5 * TABLE_SLAB],
            rgba=[0.55, 0.42, 0.3, 1.0],
            **contact,
        )
        # The sensor plate: its own body (no joint: fixed to the table), so the force and
        # torque sensors see the table's reaction on it. Its frame is the top-face centre.
        t = self.sensor_thickness
        plate = table.add_body(name=FT_BODY, pos=[0.0, 0.0, t])
        plate.add_geom(
            name=FT_BODY,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * self.sensor_size_xy[0], 0.5 * self.sensor_size_xy[1], 0.5 * t],
            pos=[0.0, 0.0, -0.5 * t],
            rgba=[0.6, 0.62, 0.66, 1.0],
            mass=0.0,  # a tared sensor: its reading is the tool's push alone
            **contact,
        )
        plate.add_site(name=FT_SITE, pos=[0.0, 0.0, 0.0], size=[0.01, 0.0, 0.0])
        # Sliding the gripper on the plate: with MuJoCo's default (pyramidal) cone, and
        # with an elliptic cone whose friction is as stiff as the normal contact, the
        # sliding contact opens and closes at ~285 Hz and its force swings 0–190 N
        # (benchmarks/sliding_contact.py shows it without the arm). An elliptic cone
        # with softer friction dynamics (solreffriction) slides steadily, so the
        # gripper's contacts with the table and plate are explicit pairs that set it.
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        for geom, body in ((TABLE_BODY, TABLE_BODY), (FT_BODY, FT_BODY)):
            pair = spec.add_pair()
            pair.geomname1, pair.geomname2 = GRIPPER_GEOM, geom
            pair.condim = 3
            pair.friction = [self.friction, self.friction, *_SPIN_ROLL_FRICTION, 0.0001]
            pair.solref = list(self.solref)
            pair.solreffriction = list(self.friction_solref)
            exclude = spec.add_exclude()
            exclude.bodyname1, exclude.bodyname2 = body, GRIPPER_GEOM
        for name, kind in (
            (FT_FORCE, mujoco.mjtSensor.mjSENS_FORCE),
            (FT_TORQUE, mujoco.mjtSensor.mjSENS_TORQUE),
        ):
            spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=FT_SITE)


def has_force_sensor(scene: object) -> bool:
    """True if a scene has the force/torque sensor (the table's)."""
    return isinstance(scene, TableScene)
