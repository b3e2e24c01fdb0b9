"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .command import Mode, ServoCommand
from .exceptions import InvalidCommandError, InvalidGainsError, NonFiniteTorqueError, ServoError
from .gains import FREE_SPACE, TABLE, Gains, joint_gains_from_cartesian
from .law import JacobianTransposeServo, ServoOutput, WorldModel, world_model
from .leadlag import LeadLag
from .params import ServoParams

__all__ = [
    "FREE_SPACE",
    "TABLE",
    "Gains",
    "InvalidCommandError",
    "InvalidGainsError",
    "JacobianTransposeServo",
    "LeadLag",
    "Mode",
    "NonFiniteTorqueError",
    "ServoCommand",
    "ServoError",
    "ServoOutput",
    "ServoParams",
    "WorldModel",
    "joint_gains_from_cartesian",
    "world_model",
]
