"""The seed's table and force/torque sensor scene (§4.1, Figures 4 and 5), and the
gripper's contact geometry."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.robot import k1607
from jtservo.robot.spec import ArmSpec
from jtservo.sim.exceptions import SimulationError
from jtservo.sim.plant import Plant
from jtservo.sim.scenes import (
    FT_BODY,
    FT_FORCE,
    FT_TORQUE,
    TABLE_BODY,
    InvalidSceneError,
    TableScene,
)

F_Z = 40.0  # N, the push down in the statics tests
SCENE = TableScene()
ARM = k1607.nominal(with_gripper=True)


def _frictionless(spec: ArmSpec) -> ArmSpec:
    """The arm without joint dry friction, so statics are determinate."""
    zero = np.zeros(7)
    return dataclasses.replace(
        spec, drive=dataclasses.replace(spec.drive, stiction=zero, coulomb=zero)
    )


def _rot_err(R: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """Small-angle rotation from R to R_d, world frame."""
    return 0.5 * np.cross(R.T, R_d.T).sum(axis=0)


def _tool_down(R: np.ndarray) -> np.ndarray:
    """The rotation nearest R whose z axis points straight down."""
    z = np.array([0.0, 0.0, -1.0])
    x = R[:, 0] - (R[:, 0] @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def _ik(q: np.ndarray, p_d: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """Damped least squares on the controller model, from q."""
    q = q.copy()
    for _ in range(200):
        p, R = ARM.pose(q)
        e = np.concatenate((p_d - p, _rot_err(R, R_d)))
        if np.linalg.norm(e) < 1e-11:
            break
        J = ARM.jacobian(q)
        q += J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
    return q


READY_P, READY_R = ARM.pose(k1607.spec().ready_q)
DOWN_R = _tool_down(READY_R)


def _press(plant: Plant, p_d: np.ndarray, force_z: float, seconds: float = 1.0) -> None:
    """From the pose with the tool vertical at p_d, pushes down with force_z at the tool.

    τ = g(q) + Jᵀ W with W = (0, 0, −F_z) plus damping and an orientation spring: at rest
    the tool applies exactly (0, 0, −F_z) whatever the orientation error.
    """
    plant.reset(_ik(k1607.spec().ready_q, p_d, DOWN_R))
    W = np.zeros(6)
    for _ in range(round(seconds / plant.timestep)):
        q = plant.q
        _, R = ARM.pose(q)
        J = ARM.jacobian(q)
        v = J @ plant.qd
        W[:3] = (0.0, 0.0, -force_z)
        W[:3] -= 50.0 * v[:3]
        W[3:] = 200.0 * _rot_err(R, DOWN_R) - 10.0 * v[3:]
        plant.set_torque(ARM.gravity(q) + J.T @ W)
        plant.step()


def _gripper_sensor_normal_force(plant: Plant) -> tuple[float, int]:
    """Sum of mj_contactForce normal components over the gripper–sensor contacts."""
    m, d = plant.model, plant.data
    pair = {m.geom("gripper").id, m.geom(FT_BODY).id}
    total, n = 0.0, 0
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if {int(c.geom1), int(c.geom2)} == pair and c.efc_address >= 0:
            mujoco.mj_contactForce(m, d, i, f6)
            total += f6[0]
            n += 1
    return total, n


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant(_frictionless(k1607.spec()), scene=SCENE)


# -- the scene and its collisions -----------------------------------------------------------


def test_default_surface_is_a_tenth_of_a_metre_below_the_ready_tool() -> None:
    assert SCENE.surface_z == pytest.approx(SCENE.top_z + SCENE.sensor_thickness)
    assert READY_P[2] - SCENE.surface_z == pytest.approx(0.10, abs=0.005)
    half = 0.5 * np.array(SCENE.sensor_size_xy)
    assert np.all(np.abs(READY_P[:2] - SCENE.centre_xy) < half)


def test_scene_compiles_with_its_bodies_sensors_and_no_contact_at_ready(plant: Plant) -> None:
    m = plant.model
    for body in (TABLE_BODY, FT_BODY):
        assert m.body(body).weldid[0] == 0  # fixed to the world
    assert m.sensor(FT_FORCE).dim[0] == 3 and m.sensor(FT_TORQUE).dim[0] == 3
    plant.reset(k1607.spec().ready_q)
    assert plant.data.ncon == 0
    np.testing.assert_array_equal(plant.sensor(FT_FORCE), 0.0)
    np.testing.assert_array_equal(plant.sensor(FT_TORQUE), 0.0)


def test_only_the_gripper_can_touch_the_scene(plant: Plant) -> None:
    m = plant.model
    gripper = m.geom("gripper").id
    scene = {m.geom(TABLE_BODY).id, m.geom(FT_BODY).id}

    def collides(a: int, b: int) -> bool:
        return bool(
            (m.geom_contype[a] & m.geom_conaffinity[b])
            or (m.geom_contype[b] & m.geom_conaffinity[a])
        )

    for g in range(m.ngeom):
        for s in scene:
            if g != s:
                assert collides(g, s) == (g == gripper), m.geom(g).name
    # Through random poses, every contact found is the gripper's against the scene.
    rng = np.random.default_rng(3)
    d = mujoco.MjData(m)
    seen = 0
    for _ in range(200):
        d.qpos[:7] = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1])
        mujoco.mj_forward(m, d)
        for i in range(d.ncon):
            c = d.contact[i]
            assert gripper in (c.geom1, c.geom2) and {c.geom1, c.geom2} - {gripper} <= scene
            seen += 1
    assert seen > 0  # some poses did put the gripper into the table


# -- statics --------------------------------------------------------------------------------


@pytest.mark.parametrize("friction", [False, True], ids=["frictionless", "with_joint_friction"])
def test_press_reads_the_push_on_the_sensor(plant: Plant, friction: bool) -> None:
    if friction:
        plant = Plant(k1607.spec(), scene=SCENE)
    p_d = np.array([READY_P[0], READY_P[1], SCENE.surface_z + 0.001])  # 1 mm above
    _press(plant, p_d, F_Z)
    force, torque = plant.sensor(FT_FORCE), plant.sensor(FT_TORQUE)
    # The sensor reads the force on the tool: +F_z up, within 3 % (it is 0.1 %).
    assert force[2] == pytest.approx(F_Z, rel=0.03)
    assert np.hypot(force[0], force[1]) < 0.01 * F_Z
    # ... and that is the sum of the contact normal forces, and the table's reaction.
    normal, n = _gripper_sensor_normal_force(plant)
    assert n >= 1
    assert normal == pytest.approx(force[2], rel=1e-9)
    np.testing.assert_allclose(plant.contact_force("gripper"), force, atol=1e-9)
    np.testing.assert_allclose(plant.contact_force(FT_BODY), -force, atol=1e-9)
    # The tool rests on the surface: a stiff table (penetration < 2 mm at 40 N).
    tool = plant.tool_position
    assert -0.002 < SCENE.surface_z - tool[2] < 0.002
    np.testing.assert_allclose(tool[:2], p_d[:2], atol=0.002)
    # Contact is at the tool point (the gripper's lowest point), so the torque about the
    # plate's centre is r × F with r the tool's offset in the plate's plane.
    dx, dy = tool[:2] - SCENE.centre_xy
    np.testing.assert_allclose(torque[:2], [dy * force[2], -dx * force[2]], atol=0.02)


def test_off_centre_press_gives_the_moment_about_the_plate_centre(plant: Plant) -> None:
    offset = np.array([0.05, -0.10])
    p_d = np.array([*(READY_P[:2] + offset), SCENE.surface_z + 0.001])
    _press(plant, p_d, F_Z, seconds=0.6)
    force, torque = plant.sensor(FT_FORCE), plant.sensor(FT_TORQUE)
    assert force[2] == pytest.approx(F_Z, rel=0.03)
    dx, dy = plant.tool_position[:2] - SCENE.centre_xy
    assert dy < -0.09  # the test pushes well off the centre
    # The moment of the whole force (normal and the small friction force) at the tool
    # point, about the plate's top centre.
    np.testing.assert_allclose(torque, np.cross([dx, dy, 0.0], force), atol=0.01)


def test_above_the_surface_the_sensor_reads_nothing(plant: Plant) -> None:
    p_d = np.array([READY_P[0], READY_P[1], SCENE.surface_z + 0.02])
    _press(plant, p_d, 0.0, seconds=0.2)  # gravity compensated, no push
    assert plant.tool_position[2] > SCENE.surface_z + 0.01
    assert plant.data.ncon == 0
    np.testing.assert_allclose(plant.sensor(FT_FORCE), 0.0, atol=1e-9)
    np.testing.assert_allclose(plant.sensor(FT_TORQUE), 0.0, atol=1e-9)
    np.testing.assert_array_equal(plant.contact_force("gripper"), 0.0)


def test_unknown_sensor_or_geom_raises(plant: Plant) -> None:
    with pytest.raises(SimulationError, match="no_such"):
        plant.sensor("no_such")
    with pytest.raises(SimulationError, match="no_such"):
        plant.contact_force("no_such")


# -- settings checks ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("settings", "field"),
    [
        ({"sensor_thickness": -0.01}, "sensor_thickness"),
        ({"sensor_thickness": 0.0}, "sensor_thickness"),
        ({"top_z": math.nan}, "top_z"),
        ({"top_z": "high"}, "top_z"),
        ({"centre_xy": (0.7, math.inf)}, "centre_xy[1]"),
        ({"centre_xy": (0.7,)}, "centre_xy"),
        ({"size_xy": (0.0, 1.0)}, "size_xy[0]"),
        ({"sensor_size_xy": (0.6, 2.0)}, "sensor_size_xy[1]"),
        ({"friction": -0.1}, "friction"),
        ({"friction": math.nan}, "friction"),
        ({"solref": (0.002, -1.0)}, "solref[1]"),
    ],
)
def test_bad_settings_raise_naming_the_field(settings: dict[str, object], field: str) -> None:
    with pytest.raises(InvalidSceneError) as info:
        TableScene(**settings)  # type: ignore[arg-type]
    assert info.value.field == field
    assert field in str(info.value)
    assert isinstance(info.value, InvalidInputError) and isinstance(info.value, SimulationError)


def test_contact_time_constant_under_two_steps_is_refused() -> None:
    with pytest.raises(InvalidSceneError) as info:
        Plant(k1607.spec(), timestep=0.002, scene=TableScene(solref=(0.002, 1.0)))
    assert info.value.field == "solref[0]"


def test_settings_are_frozen_and_normalised() -> None:
    s = TableScene(centre_xy=[0.7, 0], size_xy=np.array([1.0, 1.0]))  # type: ignore[arg-type]
    assert s.centre_xy == (0.7, 0.0) and type(s.centre_xy[0]) is float
    assert s.scene() is s
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.top_z = 0.0  # type: ignore[misc]
