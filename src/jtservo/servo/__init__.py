"""The Servo Level: Cartesian error, the terms of seed eqs. (1)–(8), and the composed law."""

from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.exceptions import (
    InvalidCommandError,
    InvalidGainsError,
    NonFiniteTorqueError,
    ServoError,
)
from jtservo.servo.gains import FREE_SPACE, TABLE, Gains, joint_gains_from_cartesian
from jtservo.servo.law import JacobianTransposeServo, ServoOutput, WorldModel, world_model
from jtservo.servo.leadlag import LeadLag
from jtservo.servo.params import ServoParams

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
