"""Unit quaternions in the order (w, x, y, z), as 4-element float arrays.

This is the one place the order is fixed. Rotation matrices act on column vectors:
``R_world_tool @ p_tool = p_world``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import finite_array
from jtservo.exceptions import InvalidInputError


class InvalidQuaternionError(InvalidInputError):
    """A quaternion is zero, non-finite, or too far from unit norm."""


#: How far from unit norm a quaternion given by a user may be before it is refused.
UNIT_NORM_TOLERANCE = 1e-3

Vec = NDArray[np.float64]


def _floats(q: Vec) -> Vec | list[float]:
    """A float64 array's values as Python floats (the same doubles: the arithmetic on
    them gives the same bits, at a third of the cost of NumPy scalars'), else ``q``."""
    if type(q) is np.ndarray and q.dtype == np.float64:
        return q.tolist()
    return q


def unit_quaternion(field: str, value: ArrayLike) -> Vec:
    """Checks a user quaternion (w, x, y, z) and returns it normalised.

    Raises:
        InvalidInputError: non-finite, wrong shape, or norm farther than
            ``UNIT_NORM_TOLERANCE`` from 1.
    """
    try:
        q = finite_array(field, value, (4,))
    except InvalidInputError as exc:
        raise InvalidQuaternionError(field, exc.problem, "4 finite numbers (w, x, y, z)") from None
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > UNIT_NORM_TOLERANCE:
        raise InvalidQuaternionError(
            field,
            f"norm {norm:.6g}",
            f"unit quaternion (w, x, y, z), |norm − 1| <= {UNIT_NORM_TOLERANCE}",
        )
    return q / norm


def quat_mul(a: Vec, b: Vec) -> Vec:
    """Hamilton product a ⊗ b; the rotation b is applied first."""
    aw, ax, ay, az = _floats(a)
    bw, bx, by, bz = _floats(b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: Vec) -> Vec:
    """Conjugate, which is the inverse for a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_rotvec(q: Vec) -> Vec:
    """Rotation vector (axis × angle, rad) of the shortest rotation that ``q`` represents.

    q and −q are the same rotation; the hemisphere w >= 0 gives the angle in [0, π].
    """
    w, v = q[0], q[1:]
    if w < 0.0:
        w, v = -w, -v
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v  # first-order: angle ≈ 2 s, axis v / s
    return (2.0 * np.arctan2(s, w) / s) * v


def quat_from_rotvec(r: Vec) -> Vec:
    """Unit quaternion of the rotation vector ``r`` (axis × angle, rad)."""
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]]) / np.sqrt(
            1.0 + 0.25 * angle * angle
        )
    half = 0.5 * angle
    return np.concatenate(([np.cos(half)], (np.sin(half) / angle) * np.asarray(r)))


def quat_to_matrix(q: Vec) -> NDArray[np.float64]:
    """3×3 rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = _floats(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(R: NDArray[np.float64]) -> Vec:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    c = pin.Quaternion(np.asarray(R, dtype=np.float64)).coeffs()  # Eigen order: x, y, z, w
    q = np.array([c[3], c[0], c[1], c[2]])
    return q if q[0] >= 0.0 else -q
