"""A URDF of the arm, generated from its data (``robot/data/k1607.toml``).

For the tools that expect one: Foxglove's 3D panel and RViz draw the arm from it and
``/tf``; ``robot_state_publisher`` and MoveIt read it. The run records carry it on
``/robot_description``.

Links: ``base`` (the world frame of jtservo, the K-1607 base frame), ``link1`` …
``link7`` (each in its modified-DH frame i, Craig's convention, so that joint i's
origin is :meth:`~jtservo.robot.spec.ArmSpec.joint_placement`), ``gripper`` (its lumped
mass, fixed to link 7) and ``tool`` (the tool point: the gripper tip, with link 7's
axes). Joints ``joint1`` … ``joint7`` are revolute about their z axes with the data's
position, velocity and torque limits. Inertias are about each link's centre of mass in
link axes, as URDF's ``<inertial>`` takes them. The visuals are simple cylinders along
each link (the spec gives no shapes): enough to see the arm's posture.

A URDF built here, read back by Pinocchio, gives the same forward kinematics and gravity
torque as :class:`~jtservo.robot.model.ArmModel` with the gripper (the tests compare
them at random joint angles).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.model import gripper_inertia
from jtservo.robot.spec import NJ, ArmSpec, RigidBodyInertia

Array = NDArray[np.float64]

#: Radius of the links' cylinders in the visuals, m.
VISUAL_RADIUS_M = 0.055
_GREY = "0.62 0.64 0.68 1"
_DARK = "0.25 0.27 0.30 1"


def _num(x: float) -> str:
    # repr: the shortest text that reads back to the same float (a round trip exact to
    # the last bit, not to a printed precision).
    return repr(float(x))


def _vec(v: Array) -> str:
    return " ".join(_num(x) for x in v)


def _origin(parent: ET.Element, xyz: Array, rpy: Array | None = None) -> None:
    rpy = np.zeros(3) if rpy is None else rpy
    ET.SubElement(parent, "origin", xyz=_vec(xyz), rpy=_vec(rpy))


def _inertial(link: ET.Element, body: RigidBodyInertia) -> None:
    inertial = ET.SubElement(link, "inertial")
    _origin(inertial, body.com)
    ET.SubElement(inertial, "mass", value=_num(body.mass))
    i = body.inertia
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_num(i[0, 0]),
        ixy=_num(i[0, 1]),
        ixz=_num(i[0, 2]),
        iyy=_num(i[1, 1]),
        iyz=_num(i[1, 2]),
        izz=_num(i[2, 2]),
    )


def _cylinder(link: ET.Element, start: Array, end: Array, radius: float, color: str) -> None:
    """A visual cylinder from ``start`` to ``end`` in the link's frame (none if they
    coincide)."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    if length < 1e-6:
        return
    z = axis / length
    # The roll-pitch-yaw that turns z onto the axis (a cylinder is symmetric about z).
    pitch = float(np.arctan2(np.hypot(z[0], z[1]), z[2]))
    yaw = float(np.arctan2(z[1], z[0]))
    visual = ET.SubElement(link, "visual")
    _origin(visual, (start + end) / 2, np.array([0.0, pitch, yaw]))
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "cylinder", radius=_num(radius), length=_num(length))
    material = ET.SubElement(visual, "material", name=f"jtservo_{color.replace(' ', '_')}")
    ET.SubElement(material, "color", rgba=color)


def _fixed(robot: ET.Element, name: str, parent: str, child: str, xyz: Array) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type="fixed")
    _origin(joint, xyz)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)


def urdf(spec: ArmSpec, with_gripper: bool = True) -> str:
    """The arm's URDF (an XML text; see the module).

    Args:
        spec: the arm data.
        with_gripper: include the gripper's mass (as the controller's model with
            ``with_gripper=True``); the ``tool`` link is at the gripper tip either way.
    """
    robot = ET.Element("robot", name=spec.name.replace(" ", "_"))
    ET.SubElement(robot, "link", name="base")
    lim = spec.limits
    parent = "base"
    for i in range(NJ):
        R, p = spec.joint_placement(i)
        name = f"link{i + 1}"
        link = ET.SubElement(robot, "link", name=name)
        _inertial(link, spec.links[i])
        # The visual: from this joint's origin to the next joint's (in this frame).
        if i + 1 < NJ:
            _, p_next = spec.joint_placement(i + 1)
            _cylinder(link, np.zeros(3), p_next, VISUAL_RADIUS_M, _GREY)
        else:
            end = np.array([0.0, 0.0, spec.tool_plate])
            _cylinder(link, np.zeros(3), end, VISUAL_RADIUS_M, _GREY)
        joint = ET.SubElement(robot, "joint", name=f"joint{i + 1}", type="revolute")
        # joint_placement's R is a rotation about x by α(i−1): roll α, pitch 0, yaw 0.
        assert np.allclose(R[:, 0], [1.0, 0.0, 0.0])
        _origin(joint, p, np.array([float(spec.alpha[i]), 0.0, 0.0]))
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=name)
        ET.SubElement(joint, "axis", xyz="0 0 1")
        ET.SubElement(
            joint,
            "limit",
            lower=_num(lim.lower[i]),
            upper=_num(lim.upper[i]),
            effort=_num(lim.torque[i]),
            velocity=_num(lim.velocity[i]),
        )
        parent = name
    g = spec.gripper
    gripper = ET.SubElement(robot, "link", name="gripper")
    if with_gripper:
        _inertial(gripper, gripper_inertia(spec))
    plate = np.array([0.0, 0.0, spec.tool_plate])
    _cylinder(gripper, plate, plate + np.array([0.0, 0.0, g.length]), g.radius, _DARK)
    _fixed(robot, "gripper_mount", "link7", "gripper", np.zeros(3))
    ET.SubElement(robot, "link", name="tool")
    _fixed(robot, "tool_point", "link7", "tool", np.array([0.0, 0.0, spec.tool_length]))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
