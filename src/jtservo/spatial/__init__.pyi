"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .quaternion import (
    InvalidQuaternionError,
    quat_conj,
    quat_from_matrix,
    quat_from_rotvec,
    quat_mul,
    quat_to_matrix,
    quat_to_rotvec,
    unit_quaternion,
)

__all__ = [
    "InvalidQuaternionError",
    "quat_conj",
    "quat_from_matrix",
    "quat_from_rotvec",
    "quat_mul",
    "quat_to_matrix",
    "quat_to_rotvec",
    "unit_quaternion",
]
