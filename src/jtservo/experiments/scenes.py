"""The scenes an experiment or a command can run the arm in, by name.

``none`` (the arm alone), ``table`` (the contact experiment's table and force/torque
sensor, its top 0.1 m under the ready pose's tool point) and ``board`` (the catching
board with its camera, pins and ball, and the cup on the gripper; a system in it runs
the vision).
"""

from __future__ import annotations

from jtservo.exceptions import InvalidInputError
from jtservo.robot import k1607
from jtservo.sensory.settings import VisionSettings
from jtservo.sim.board import BallRolls, BoardScene
from jtservo.sim.catching import CatchScene
from jtservo.sim.plant import Scene
from jtservo.sim.scenes import TableScene
from jtservo.system import SystemConfig
from jtservo.workcell.scenes import SceneName

__all__ = ["SceneName", "config_for", "ready_table", "rolls_for", "scene_named"]


def ready_table(clearance_m: float = 0.1, sensor_thickness_m: float = 0.025) -> TableScene:
    """The table with its sensor plate's top ``clearance_m`` under the ready pose's tool
    point, centred there."""
    p, _ = k1607.nominal(with_gripper=True).pose(k1607.spec().ready_q)
    surface_z = float(p[2]) - clearance_m
    return TableScene(
        top_z=surface_z - sensor_thickness_m,
        centre_xy=(float(p[0]), float(p[1])),
        sensor_thickness=sensor_thickness_m,
    )


def scene_named(name: str) -> Scene | None:
    """The scene for a name (:class:`SceneName`); None for "none".

    Raises:
        InvalidInputError: an unknown name.
    """
    if name == SceneName.NONE:
        return None
    if name == SceneName.TABLE:
        return ready_table()
    if name == SceneName.BOARD:
        return CatchScene(BoardScene())
    raise InvalidInputError("scene", f"'{name}'", ", ".join(SceneName))


def config_for(config: SystemConfig, scene: str) -> SystemConfig:
    """The config a run in ``scene`` needs: on the board, the vision runs (the packaged
    vision settings, unless the config has its own)."""
    if scene == SceneName.BOARD and config.vision is None:
        return config.with_vision(VisionSettings.load())
    return config


def rolls_for(scene: str) -> BallRolls | None:
    """The balls a run in ``scene`` rolls: on the board, one every 3 s from 0.5 s."""
    return BallRolls() if scene == SceneName.BOARD else None
