"""The arm: its data, and the controller's world model of it (kinematics and dynamics)."""

from jtservo.robot import k1607
from jtservo.robot.exceptions import ArmDataError
from jtservo.robot.model import ArmModel, nullspace_projector_of
from jtservo.robot.spec import ArmSpec, RigidBodyInertia, load

__all__ = [
    "ArmDataError",
    "ArmModel",
    "ArmSpec",
    "RigidBodyInertia",
    "k1607",
    "load",
    "nullspace_projector_of",
]
