"""The foundation's closed-loop results, run through the Servo processes with the seed's
timing: 15 ms around the loop, Jacobian, gravity and projector every ~25 ms.

The thresholds are the foundation's (tests/test_closed_loop.py). The settling times are
longer, because the delay takes damping out of the loop: the 10 cm, 20° step is given
6 s instead of 4 s (measured: 3.1 mm left after 4 s, against 0.7 mm with the
single-rate loop).
"""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.robot import k1607
from jtservo.servo import FREE_SPACE, Gains, ServoCommand
from jtservo.sim import Plant
from jtservo.spatial import quat_conj, quat_from_rotvec, quat_mul, quat_to_rotvec
from jtservo.system import LockstepSystem, SystemConfig

pytestmark = pytest.mark.slow
SPEC = k1607.spec()
MODEL = k1607.nominal(with_gripper=True)


def _system(q0: np.ndarray | None = None) -> tuple[Plant, LockstepSystem]:
    plant = Plant(SPEC)
    if q0 is not None:
        plant.reset(q0)  # before the controller engages its brakes there
    return plant, LockstepSystem(SystemConfig.load("seed"), plant)


def _released(system: LockstepSystem) -> int:
    """Index of the first controller tick with the brakes off."""
    braked = system.log.arrays()["braked"]
    return int(np.argmin(braked))


def test_step_with_the_seeds_largest_gains_reaches_the_goal():
    plant, system = _system()
    p0, quat0 = MODEL.fk(plant.q)
    step = 0.10 * np.array([1.0, 1.0, -1.0]) / np.sqrt(3.0)
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    p_goal = p0 + step
    quat_goal = quat_mul(quat_from_rotvec(np.deg2rad(20.0) * axis), quat0)
    system.command(ServoCommand.cartesian(p_goal, quat_goal, FREE_SPACE))
    system.run(6.0)
    _, quat = MODEL.fk(plant.q)
    angle = np.linalg.norm(quat_to_rotvec(quat_mul(quat_goal, quat_conj(quat))))
    assert np.linalg.norm(plant.tool_position - p_goal) < 0.002
    assert np.rad2deg(angle) < 0.5
    assert system.summary()["around_the_loop_ms"] == 15.0
    tau = system.log.arrays()["tau"]
    assert np.isfinite(tau).all()
    assert (np.abs(tau) <= SPEC.limits.torque + 1e-9).all()


@pytest.mark.parametrize("q1", [0.3, -0.3])
def test_nullspace_term_centres_joint_1_while_the_tool_stays(q1):
    q0 = SPEC.ready_q.copy()
    q0[0] = q1
    plant, system = _system(q0)
    p, quat = MODEL.fk(q0)
    system.command(ServoCommand.cartesian(p, quat, FREE_SPACE))
    system.run(5.0)
    log = system.log.arrays()
    i = _released(system)
    assert i > 0  # it started on the brakes, which let the tool sag ~2 mm
    # Once the servo has taken the sag back (1 s), the tool stays near its goal while
    # joint 1 swings through the null space. The foundation's bound is 1 mm; with the
    # seed's timing, joint 1's stick-slip as it stops kicks the tool to 1.02 mm
    # (q1 = 0.3; 0.80 mm with the 1 ms config), so this run allows 1.25 mm.
    held = log["t"] > log["t"][i] + 1.0
    assert abs(plant.q[0]) < 0.6 * abs(q1)  # joint 1 moved well toward the centre
    assert abs(log["q"][held][0, 0] - q1) < 0.3 * abs(q1)  # ...mostly after that point
    err = np.linalg.norm(log["tool"][held] - p, axis=1)
    assert err.max() < 0.00125
    assert np.median(err) < 0.001


def test_augmented_law_moves_the_elbow_and_holds_the_tool():
    """eq. (8): a 15° elbow-angle step is tracked while the tool pose goal stays."""
    q0 = SPEC.ready_q.copy()
    q0[2] = 0.3  # elbow out of the vertical plane
    plant, system = _system(q0)
    p, quat = MODEL.fk(q0)
    psi_goal = MODEL.elbow_angle(q0) - np.deg2rad(15.0)
    G = Gains.diagonal([4000] * 3 + [700] * 3 + [400], [200] * 3 + [30] * 3 + [60])
    system.command(ServoCommand.elbow(p, quat, psi_goal, G))
    system.run(5.0)
    assert abs(np.rad2deg(MODEL.elbow_angle(plant.q) - psi_goal)) < 1.0
    assert np.linalg.norm(plant.tool_position - p) < 0.002
    assert np.linalg.norm(system.log.arrays()["tool"] - p, axis=1).max() < 0.015
