"""The simulated "real" arm: a MuJoCo model generated from an :class:`ArmSpec`.

Built with :class:`mujoco.MjSpec`, so scenes (tables, boards) can add to the same spec
before it is compiled. The plant gets:

* a torque actuator per joint, clamped at the data file's torque limits;
* hard stops at the joint limits;
* armature (rotor inertia), viscous damping and dry friction (frictionloss, set to the
  stiction level; :class:`~jtservo.sim.plant.Plant` lowers it to Coulomb when moving);
* a gripper body on the tool plate, with a ``tool`` site at the tool point.

Collision bits (MuJoCo collides geoms a and b when ``contype_a & conaffinity_b`` or
``contype_b & conaffinity_a`` is non-zero):

* the pedestal and arm links: contype 0, conaffinity 0 — they touch nothing;
* the gripper (:data:`GRIPPER_CONTYPE`, :data:`GRIPPER_CONAFFINITY`) = (2, 1);
* scene geoms (:data:`SCENE_CONTYPE`, :data:`SCENE_CONAFFINITY`) = (1, 2): they touch the
  gripper but not one another. A scene geom left at MuJoCo's default (1, 1) also touches
  the gripper, as before.
"""

from __future__ import annotations

import mujoco
import numpy as np

from jtservo.robot.model import gripper_inertia
from jtservo.robot.spec import NJ, ArmSpec
from jtservo.spatial import quat_from_matrix

#: Stiffer-than-default limit constraint (time constant 5 ms, critically damped), so the
#: hard stops behave like stops rather than springs.
LIMIT_SOLREF = (0.005, 1.0)
ARM_RGBA = (0.75, 0.75, 0.78, 1.0)
#: Collision bits of the gripper geom and of scene geoms (see the module docstring).
GRIPPER_CONTYPE, GRIPPER_CONAFFINITY = 2, 1
SCENE_CONTYPE, SCENE_CONAFFINITY = 1, 2


def arm_spec(arm: ArmSpec, timestep: float = 0.0005) -> mujoco.MjSpec:
    """An MjSpec of the arm on a fixed base at the world origin.

    Args:
        arm: the arm data (nominal or perturbed).
        timestep: physics step, s.
    """
    spec = mujoco.MjSpec()
    spec.modelname = arm.name
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.gravity = np.array([0.0, 0.0, -arm.gravity])
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    world = spec.worldbody
    world.add_light(pos=[0.0, -1.5, 3.0], dir=[0.0, 0.5, -1.0], diffuse=[0.8, 0.8, 0.8])
    world.add_geom(
        name="pedestal",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.12, 0.35, 0.0],
        pos=[0.0, 0.0, -0.42],
        rgba=[0.3, 0.3, 0.35, 1.0],
        contype=0,
        conaffinity=0,
    )
    parent = world
    lim, drv = arm.limits, arm.drive
    for i in range(NJ):
        R, p = arm.joint_placement(i)
        body = parent.add_body(name=f"link{i + 1}", pos=p, quat=quat_from_matrix(R))
        link = arm.links[i]
        body.explicitinertial = True
        body.mass = max(link.mass, 1e-6)
        body.ipos = link.com
        In = link.inertia
        body.fullinertia = [In[0, 0], In[1, 1], In[2, 2], In[0, 1], In[0, 2], In[1, 2]]
        body.add_joint(
            name=f"joint{i + 1}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, 1.0],
            range=[lim.lower[i], lim.upper[i]],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            solref_limit=list(LIMIT_SOLREF),
            armature=drv.armature[i],
            damping=drv.damping[i],
            frictionloss=drv.stiction[i],
        )
        # A visual capsule from this joint to the next joint's origin.
        if i + 1 < NJ:
            _, p_next = arm.joint_placement(i + 1)
        else:
            p_next = np.array([0.0, 0.0, arm.tool_plate])
        if np.linalg.norm(p_next) > 1e-6:
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=np.concatenate((np.zeros(3), p_next)),
                size=[0.06 if i < 4 else 0.045, 0.0, 0.0],
                rgba=list(ARM_RGBA),
                contype=0,
                conaffinity=0,
                group=1,
            )
        parent = body
    _add_gripper(arm, parent)
    for i in range(NJ):
        act = spec.add_actuator(name=f"motor{i + 1}", target=f"joint{i + 1}")
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_motor()
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-lim.torque[i], lim.torque[i]]
    return spec


def _add_gripper(arm: ArmSpec, link7: mujoco.MjsBody) -> None:
    g = arm.gripper
    body = link7.add_body(name="gripper", pos=[0.0, 0.0, 0.0])
    inertia = gripper_inertia(arm)
    body.explicitinertial = True
    body.mass = max(inertia.mass, 1e-6)
    body.ipos = inertia.com
    body.inertia = np.diag(inertia.inertia)
    # Collision geometry: the gripper is what touches the world. A capsule of the
    # gripper's radius over its length, so its lowest point (pointing down) is the tool
    # point and a press onto a flat surface makes one contact there.
    # (A gripper no longer than its diameter is a sphere of half its length.)
    r = min(g.radius, 0.5 * g.length)
    bottom, top = arm.tool_length - r, arm.tool_plate + r
    shape: dict[str, object] = (
        {"type": mujoco.mjtGeom.mjGEOM_CAPSULE, "fromto": [0.0, 0.0, top, 0.0, 0.0, bottom]}
        if bottom - top > 1e-6
        else {"type": mujoco.mjtGeom.mjGEOM_SPHERE, "pos": [0.0, 0.0, bottom]}
    )
    body.add_geom(
        name="gripper",
        **shape,
        size=[r, 0.0, 0.0],
        rgba=[0.2, 0.2, 0.25, 1.0],
        mass=0.0,
        contype=GRIPPER_CONTYPE,
        conaffinity=GRIPPER_CONAFFINITY,
    )
    body.add_site(name="tool", pos=[0.0, 0.0, arm.tool_length], size=[0.01, 0.0, 0.0])


def arm_xml(arm: ArmSpec, timestep: float = 0.0005) -> str:
    """The arm's MJCF as text (for inspection or for the MuJoCo viewer)."""
    spec = arm_spec(arm, timestep)
    spec.compile()
    return spec.to_xml()
