"""Cartesian servo errors x_d − x in the world, end-effector (tool) or object frame (seed §2).

Every error is a 6-vector [position (m); rotation vector (rad)]. The rotation "difference"
is the error rotation turned into axis × angle on the shortest path (angle in [0, π]):
world frame ʷR_e = ʷR_d · inv(ʷR); tool frame ᵉR_e = inv(ʷR) · ʷR_d. The matrix form
and the quaternion form of the seed are the same rotation; the matrix form with
Pinocchio's log map is the faster one to compute each cycle.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

Array = NDArray[np.float64]


def orientation_error_world(R_world_desired: Array, R_world_tool: Array) -> Array:
    """Rotation vector of ʷR_d · inv(ʷR), world axes, rad (3,)."""
    return pin.log3(R_world_desired @ R_world_tool.T)


def world_error(p_desired: Array, R_desired: Array, p: Array, R: Array) -> Array:
    """World-frame error (6,): [P_d − P; log(R_d Rᵀ)], all in world axes."""
    return np.concatenate((p_desired - p, pin.log3(R_desired @ R.T)))


def tool_error(p_desired: Array, R_desired: Array, p: Array, R: Array) -> Array:
    """End-effector-frame error (6,): [inv(R)(P_d − P); log(inv(R) R_d)], tool axes."""
    Rt = R.T
    return np.concatenate((Rt @ (p_desired - p), pin.log3(Rt @ R_desired)))


def differential_change(R_object_world: Array) -> Array:
    """6×6 differential change matrix from world to object coordinates, tool point.

    It re-expresses a twist or small displacement [d; δ] of the tool point in object
    axes: blockdiag(R, R). (Paul's general form adds a δ × p coupling for a change of
    reference point; here the reference point, the tool point, is the same in both
    frames, so that term vanishes.)
    """
    D = np.zeros((6, 6))
    D[:3, :3] = R_object_world
    D[3:, 3:] = R_object_world
    return D


def to_object_frame(
    R_world_object: Array, p_world_object: Array, p_world_tool: Array, R_world_tool: Array
) -> tuple[Array, Array]:
    """Forward kinematics in the object frame: T_object_tool = inv(T_world_object) T_world_tool."""
    R_ow = R_world_object.T
    return R_ow @ (p_world_tool - p_world_object), R_ow @ R_world_tool
