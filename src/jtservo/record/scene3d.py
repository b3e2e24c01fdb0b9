"""What a run record holds for a 3D view (Foxglove's 3D panel, RViz): the arm's
description, its frames, the scene around it and the board camera's intrinsics.

- ``/robot_description`` (``std_msgs/String``, latched, the record's first message): the
  URDF of :mod:`jtservo.robot.urdf`.
- ``/tf_static`` (``tf2_msgs/TFMessage``, latched, at each segment's start): ``world`` →
  ``base`` (the same frame: jtservo's world is the K-1607 base frame), ``link7`` →
  ``gripper`` and ``tool``, and the scene's frames from the simulated work cell:
  ``world`` → ``board`` (the board's body: u across, v up the slope, n out of it),
  ``camera`` (the board camera, in ROS's optical convention: z forward, x right, y down)
  and ``ft_sensor`` (the table's sensor site, world axes).
- ``/tf`` (at :data:`TF_PERIOD_S` of simulated time): ``base`` → ``link1`` → … →
  ``link7`` at the simulated arm's joint angles (what ``robot_state_publisher`` would
  publish from ``/truth/joint_states``).
- ``/scene`` (``visualization_msgs/MarkerArray``, latched, at each segment's start): every
  object of the MuJoCo scene (board, rails, pins, table, sensor plate, chute, tripod) as
  cubes, cylinders and spheres in its own colour, and the cup in the gripper's frame
  (frame-locked: it moves with ``/tf``); ``/scene/moving`` the free objects (the ball)
  at :data:`MARKER_PERIOD_S`.
- ``/markers``: the Ball World Model's estimate (an orange sphere, at each valid
  estimate) and the servo's Cartesian goal (a green sphere, at :data:`MARKER_PERIOD_S`).
- ``/camera/camera_info`` (``sensor_msgs/CameraInfo``) with the first image pair: the
  pinhole of :mod:`jtservo.sensory.pinhole` (square pixels, the principal point at the
  centre, no distortion).

Quaternions here are ROS's (x, y, z, w).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from jtservo.record.writer import header, pose_stamped
from jtservo.robot.spec import NJ, ArmSpec
from jtservo.sensory.pinhole import PinholeCamera
from jtservo.sim.board import BOARD_BODY, BOARD_CAMERA
from jtservo.sim.scenes import FT_SITE
from jtservo.spatial import quat_from_matrix

Array = NDArray[np.float64]

#: How often the arm's frames go on ``/tf``, simulated s (50 Hz: a smooth view).
TF_PERIOD_S = 0.02
#: How often the moving objects and the goal go on ``/scene/moving`` and ``/markers``, s.
MARKER_PERIOD_S = 0.05
#: Bodies of the MuJoCo model that the URDF draws (not scene markers).
ARM_BODIES = frozenset({*(f"link{i}" for i in range(1, NJ + 1)), "gripper"})
#: MuJoCo's camera frame (looks along −z, y up) to ROS's optical frame (z forward, y down).
_OPTICAL = np.diag([1.0, -1.0, -1.0])
# visualization_msgs/Marker types and the add action.
_CUBE, _SPHERE, _CYLINDER, _ADD = 1, 2, 3, 0


def _xyz(p: Array) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def transform(t_ns: int, parent: str, child: str, R: Array, p: Array) -> dict[str, Any]:
    """A ``geometry_msgs/TransformStamped``: ``child``'s pose in ``parent``."""
    stamped = pose_stamped(t_ns, parent, p, quat_from_matrix(R))
    pose = stamped["pose"]
    return {
        "header": stamped["header"],
        "child_frame_id": child,
        "transform": {"translation": pose["position"], "rotation": pose["orientation"]},
    }


#: The arm's link chain on ``/tf``: (parent, child) frames.
LINK_FRAMES = tuple(("base" if i == 0 else f"link{i}", f"link{i + 1}") for i in range(NJ))


def link_poses(spec: ArmSpec, q: Array) -> Array:
    """Each link's pose in its parent (:data:`LINK_FRAMES`) at joint angles ``q`` (7,)
    rad, (7, 7): translation m, then the rotation's quaternion (x, y, z, w). Link i is
    joint i's placement (a rotation α about x, the offset) then q_i about z, so its
    quaternion is (cos α/2, sin α/2, 0, 0) ⊗ (cos q/2, 0, 0, sin q/2)."""
    half_a = 0.5 * np.asarray(spec.alpha, dtype=float)
    half_q = 0.5 * np.asarray(q, dtype=float)
    ca, sa, cq, sq = np.cos(half_a), np.sin(half_a), np.cos(half_q), np.sin(half_q)
    out = np.empty((NJ, 7))
    out[:, :3] = [spec.joint_placement(i)[1] for i in range(NJ)]
    out[:, 3] = sa * cq  # x
    out[:, 4] = -sa * sq  # y
    out[:, 5] = ca * sq  # z
    out[:, 6] = ca * cq  # w
    return out


def static_transforms(
    spec: ArmSpec, model: mujoco.MjModel | None, t_ns: int
) -> list[dict[str, Any]]:
    """The fixed frames (see the module): the arm's, and the scene's from ``model``."""
    eye = np.eye(3)
    out = [
        transform(t_ns, "world", "base", eye, np.zeros(3)),
        transform(t_ns, "link7", "gripper", eye, np.zeros(3)),
        transform(t_ns, "link7", "tool", eye, np.array([0.0, 0.0, spec.tool_length])),
    ]
    if model is None:
        return out
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # fixed bodies' poses do not depend on q
    board = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BOARD_BODY)
    if board >= 0:
        R = data.xmat[board].reshape(3, 3)
        out.append(transform(t_ns, "world", "board", R, data.xpos[board]))
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, BOARD_CAMERA)
    if cam >= 0:
        R = data.cam_xmat[cam].reshape(3, 3) @ _OPTICAL
        out.append(transform(t_ns, "world", "camera", R, data.cam_xpos[cam]))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, FT_SITE)
    if site >= 0:
        R = data.site_xmat[site].reshape(3, 3)
        out.append(transform(t_ns, "world", "ft_sensor", R, data.site_xpos[site]))
    return out


def tf_message(transforms: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A ``tf2_msgs/TFMessage``."""
    return {"transforms": list(transforms)}


def _body_name(model: mujoco.MjModel, body: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}"


def scene_geoms(model: mujoco.MjModel) -> tuple[list[int], list[int], list[int]]:
    """(the fixed geoms, the ones fixed to the arm, the free ones) of the scene: every
    geom MuJoCo draws but the arm's own (:data:`ARM_BODIES`, drawn from the URDF) and the
    floor plane. The cup is fixed to the arm: its markers ride on the arm's frames."""
    fixed: list[int] = []
    on_arm: list[int] = []
    free: list[int] = []
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        kind = int(model.geom_type[g])
        if _body_name(model, body) in ARM_BODIES or kind not in _SHAPES:
            continue
        if model.geom_rgba[g][3] == 0.0:  # invisible (a collision helper)
            continue
        root = int(model.body_weldid[body])
        if root == 0:
            fixed.append(g)
        elif _body_name(model, root) in ARM_BODIES:
            on_arm.append(g)
        else:
            free.append(g)
    return fixed, on_arm, free


def _box(size: Array) -> tuple[int, Array]:
    return _CUBE, 2.0 * size[:3]


def _sphere(size: Array) -> tuple[int, Array]:
    return _SPHERE, np.full(3, 2.0 * size[0])


def _cylinder(size: Array) -> tuple[int, Array]:
    return _CYLINDER, np.array([2.0 * size[0], 2.0 * size[0], 2.0 * size[1]])


def _capsule(size: Array) -> tuple[int, Array]:  # drawn as its cylinder with the caps
    return _CYLINDER, np.array([2.0 * size[0], 2.0 * size[0], 2.0 * (size[1] + size[0])])


_SHAPES = {
    int(mujoco.mjtGeom.mjGEOM_BOX): _box,
    int(mujoco.mjtGeom.mjGEOM_SPHERE): _sphere,
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): _cylinder,
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): _capsule,
}


def _marker(
    t_ns: int,
    ns: str,
    mid: int,
    kind: int,
    p: Array,
    R: Array,
    scale: Array,
    rgba: Any,
    frame: str = "world",
    frame_locked: bool = False,
) -> dict[str, Any]:
    return {
        **pose_stamped(t_ns, frame, p, quat_from_matrix(R)),  # its header and pose
        "ns": ns,
        "id": int(mid),
        "type": kind,
        "action": _ADD,
        "scale": _xyz(scale),
        "color": {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": 1.0},
        "frame_locked": frame_locked,
    }


def geom_markers(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geoms: Iterable[int],
    t_ns: int,
    on_arm: bool = False,
) -> dict[str, Any]:
    """A ``visualization_msgs/MarkerArray`` of MuJoCo geoms at their poses in ``data``
    (its kinematics computed), each in the namespace of its body, id the geom's; with
    ``on_arm``, each in the frame of the arm body it is fixed to (``gripper``, a
    ``/tf_static`` frame), frame-locked, so that it moves with the arm's ``/tf``."""
    markers = []
    for g in geoms:
        kind, scale = _SHAPES[int(model.geom_type[g])](model.geom_size[g])
        R, p = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
        body = int(model.geom_bodyid[g])
        ns = _body_name(model, body)
        frame = "world"
        if on_arm:
            root = int(model.body_weldid[body])
            R_root = data.xmat[root].reshape(3, 3)
            R, p = R_root.T @ R, R_root.T @ (p - data.xpos[root])
            frame = _body_name(model, root)
        rgba = model.geom_rgba[g]
        markers.append(_marker(t_ns, ns, g, kind, p, R, scale, rgba, frame, on_arm))
    return {"markers": markers}


def point_marker(t_ns: int, ns: str, p: Array, diameter_m: float, rgb: Sequence[float]) -> Any:
    """A MarkerArray of one sphere at ``p`` (world, m): an estimate or a goal."""
    scale = np.full(3, diameter_m)
    return {"markers": [_marker(t_ns, ns, 0, _SPHERE, p, np.eye(3), scale, rgb)]}


def camera_info(
    t_ns: int, width: int, height: int, fovy_deg: float, frame: str = "camera"
) -> dict[str, Any]:
    """A ``sensor_msgs/CameraInfo`` of a pinhole of vertical field of view ``fovy_deg``
    (square pixels, the principal point at the image centre, no distortion: the model of
    :mod:`jtservo.sensory.pinhole`)."""
    # Its intrinsics only (the pose is /tf_static's).
    pinhole = PinholeCamera(int(width), int(height), float(fovy_deg), np.zeros(3), np.eye(3))
    f = pinhole.focal_px
    cx, cy = pinhole.principal_point
    return {
        "header": header(t_ns, frame),
        "height": int(height),
        "width": int(width),
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
