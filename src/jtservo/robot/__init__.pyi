"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from . import k1607
from .exceptions import ArmDataError
from .model import ArmModel, nullspace_projector_of
from .spec import ArmSpec, RigidBodyInertia, load

__all__ = [
    "ArmDataError",
    "ArmModel",
    "ArmSpec",
    "RigidBodyInertia",
    "k1607",
    "load",
    "nullspace_projector_of",
]
