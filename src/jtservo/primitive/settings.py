"""What the Primitive Level's processes need to build themselves: files and thresholds.

Picklable, so a spawned OS process builds its processes from it. The composition root
(:mod:`jtservo.system`) makes one from the system config's ``[primitive]`` table, the
servo's Cartesian-feedback age limit and, when the system runs the vision, the taught
board pose the catch plans with.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from jtservo.primitive.exceptions import InvalidMotionError
from jtservo.robot import k1607
from jtservo.robot.model import ArmModel
from jtservo.sensory.board_pose import BoardPose
from jtservo.settings import Flag, OptionalPath, Real, SettingsBase, settings


@settings
class PrimitiveSettings(SettingsBase):
    """The Primitive Level's settings.

    Attributes:
        gains_file, planning_file, catch_file: the Primitive Level's files (None: the
            packaged ``gains.toml``, ``planning.toml``, ``catch.toml``).
        command_velocity: Primitive Execution sends ẋ_d with x_d (the seed sent only x_d;
            its §4.1 notes the velocity "would not be difficult").
        max_kinematics_age_s: Cartesian feedback older than this is not used as a
            motion's start pose (it is computed from q instead), s.
        catches: the system runs the vision, so catch motions can be planned.
        board_file: the taught board pose a catch plans with (None: the packaged one).
    """

    error = InvalidMotionError
    gains_file: OptionalPath = None
    planning_file: OptionalPath = None
    catch_file: OptionalPath = None
    command_velocity: Flag = True
    max_kinematics_age_s: Annotated[float, Real(0.0, 10.0, "s")] = 0.03
    catches: Flag = False
    board_file: OptionalPath = None

    def model(self) -> ArmModel:
        """The controller's world model: nominal K-1607 data with the gripper."""
        return k1607.nominal(with_gripper=True)

    def board_path(self) -> Path:
        """The taught board pose file a catch plans with."""
        return Path(self.board_file) if self.board_file is not None else BoardPose.default_path()
