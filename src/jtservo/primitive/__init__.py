"""The Primitive Level of seed §4.1: time profiles, straight-line trajectories, planning.

Planning reads the trapezoid's acceleration fraction from a planning file and the servo
gains from a file keyed by contact-object name; Execution samples a trajectory each cycle.
"""

from jtservo.primitive.exceptions import (
    InvalidMotionError,
    PlanningFileError,
    PrimitiveError,
    UnknownObjectError,
)
from jtservo.primitive.planning import GainsTable, PlanningSettings
from jtservo.primitive.profile import Profile, QuinticProfile, TrapezoidProfile
from jtservo.primitive.trajectory import (
    DOF_NAMES,
    CartesianSample,
    CartesianTrajectory,
    DofPlan,
    JointTrajectory,
)

__all__ = [
    "DOF_NAMES",
    "CartesianSample",
    "CartesianTrajectory",
    "DofPlan",
    "GainsTable",
    "InvalidMotionError",
    "JointTrajectory",
    "PlanningFileError",
    "PlanningSettings",
    "PrimitiveError",
    "Profile",
    "QuinticProfile",
    "TrapezoidProfile",
    "UnknownObjectError",
]
