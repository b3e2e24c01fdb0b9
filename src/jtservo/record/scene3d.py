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
  fixed object of the MuJoCo scene (board, rails, pins, table, sensor plate, chute,
  tripod) as cubes, cylinders and spheres in its own colour; ``/scene/moving`` the
  objects that move (the ball, the cup on the gripper) at :data:`MARKER_PERIOD_S`.
- ``/markers``: the Ball World Model's estimate (an orange sphere, at each valid
  estimate) and the servo's Cartesian goal (a green sphere, at :data:`MARKER_PERIOD_S`).
- ``/camera/camera_info`` (``sensor_msgs/CameraInfo``) with the first image pair: the
  pinhole of :mod:`jtservo.sensory.pinhole` (square pixels, the principal point at the
  centre, no distortion).

Quaternions here are ROS's (x, y, z, w).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from jtservo.robot.spec import NJ, ArmSpec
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


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _xyzw(R: Array) -> dict[str, float]:
    w, x, y, z = quat_from_matrix(R)
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def _xyz(p: Array) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def transform(t_ns: int, parent: str, child: str, R: Array, p: Array) -> dict[str, Any]:
    """A ``geometry_msgs/TransformStamped``: ``child``'s pose in ``parent``."""
    return {
        "header": {"stamp": _stamp(t_ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {"translation": _xyz(p), "rotation": _xyzw(R)},
    }


def link_transforms(spec: ArmSpec, q: Array, t_ns: int) -> list[dict[str, Any]]:
    """``base`` → ``link1`` → … → ``link7`` at joint angles ``q`` (7,) rad: each link in
    its parent, the joint's placement then its rotation about z."""
    out = []
    parent = "base"
    for i in range(NJ):
        R0, p = spec.joint_placement(i)
        c, s = math.cos(float(q[i])), math.sin(float(q[i]))
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(transform(t_ns, parent, f"link{i + 1}", R0 @ Rz, p))
        parent = f"link{i + 1}"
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
    board = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "board")
    if board >= 0:
        R = data.xmat[board].reshape(3, 3)
        out.append(transform(t_ns, "world", "board", R, data.xpos[board]))
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "board_camera")
    if cam >= 0:
        R = data.cam_xmat[cam].reshape(3, 3) @ _OPTICAL
        out.append(transform(t_ns, "world", "camera", R, data.cam_xpos[cam]))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ft_sensor")
    if site >= 0:
        R = data.site_xmat[site].reshape(3, 3)
        out.append(transform(t_ns, "world", "ft_sensor", R, data.site_xpos[site]))
    return out


def tf_message(transforms: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A ``tf2_msgs/TFMessage``."""
    return {"transforms": list(transforms)}


def _body_name(model: mujoco.MjModel, body: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}"


def scene_geoms(model: mujoco.MjModel) -> tuple[list[int], list[int]]:
    """(the fixed geoms, the moving ones) of the scene: every geom MuJoCo draws but the
    arm's own (:data:`ARM_BODIES`, drawn from the URDF) and the floor plane."""
    fixed: list[int] = []
    moving: list[int] = []
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        kind = int(model.geom_type[g])
        if _body_name(model, body) in ARM_BODIES or kind not in _SHAPES:
            continue
        if model.geom_rgba[g][3] == 0.0:  # invisible (a collision helper)
            continue
        (fixed if int(model.body_weldid[body]) == 0 else moving).append(g)
    return fixed, moving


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
    t_ns: int, ns: str, mid: int, kind: int, p: Array, R: Array, scale: Array, rgba: Any
) -> dict[str, Any]:
    return {
        "header": {"stamp": _stamp(t_ns), "frame_id": "world"},
        "ns": ns,
        "id": int(mid),
        "type": kind,
        "action": _ADD,
        "pose": {"position": _xyz(p), "orientation": _xyzw(R)},
        "scale": _xyz(scale),
        "color": {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": 1.0},
        "frame_locked": False,
    }


def geom_markers(
    model: mujoco.MjModel, data: mujoco.MjData, geoms: Iterable[int], t_ns: int
) -> dict[str, Any]:
    """A ``visualization_msgs/MarkerArray`` of MuJoCo geoms at their poses in ``data``
    (its kinematics computed), each in the namespace of its body, id the geom's."""
    markers = []
    for g in geoms:
        kind, scale = _SHAPES[int(model.geom_type[g])](model.geom_size[g])
        R = data.geom_xmat[g].reshape(3, 3)
        ns = _body_name(model, int(model.geom_bodyid[g]))
        markers.append(_marker(t_ns, ns, g, kind, data.geom_xpos[g], R, scale, model.geom_rgba[g]))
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
    f = 0.5 * height / math.tan(math.radians(0.5 * fovy_deg))
    cx, cy = 0.5 * width, 0.5 * height
    return {
        "header": {"stamp": _stamp(t_ns), "frame_id": frame},
        "height": int(height),
        "width": int(width),
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
