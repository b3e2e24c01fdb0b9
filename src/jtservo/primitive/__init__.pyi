"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .exceptions import InvalidMotionError, PlanningFileError, PrimitiveError, UnknownObjectError
from .planning import GainsTable, PlanningSettings
from .profile import Profile, QuinticProfile, TrapezoidProfile
from .trajectory import DOF_NAMES, CartesianSample, CartesianTrajectory, DofPlan, JointTrajectory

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
