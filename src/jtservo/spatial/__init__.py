"""Rotations and poses. Quaternions are (w, x, y, z), unit norm."""

from jtservo.spatial.quaternion import (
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
