"""The law closing the loop around the simulated K-1607 (lockstep, 5 ms servo, 0.5 ms physics)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jtservo.robot import k1607
from jtservo.robot.model import ArmModel
from jtservo.servo import FREE_SPACE, JacobianTransposeServo, ServoCommand, ServoParams
from jtservo.servo.terms import JointLimitSprings
from jtservo.sim import ClosedLoop, Plant, SimulationError
from jtservo.spatial import quat_conj, quat_from_rotvec, quat_mul, quat_to_rotvec

SPEC = k1607.spec()


def make_loop(real=SPEC, params: ServoParams | None = None) -> tuple[Plant, ClosedLoop]:
    plant = Plant(real)
    servo = JacobianTransposeServo(
        k1607.nominal(with_gripper=True), params or ServoParams.load(SPEC)
    )
    return plant, ClosedLoop(plant, servo)


def test_period_must_be_a_multiple_of_the_physics_step():
    plant = Plant(SPEC)
    servo = JacobianTransposeServo(k1607.nominal(with_gripper=True), ServoParams.load(SPEC))
    with pytest.raises(SimulationError, match="integer multiple"):
        ClosedLoop(plant, servo, period=0.00525)


def test_float_mode_holds_still_on_the_nominal_plant():
    plant, loop = make_loop()
    p0 = plant.tool_position
    loop.set_command(ServoCommand.float_mode())
    worst = 0.0
    for _ in range(10):
        loop.run(0.5)
        worst = max(worst, float(np.linalg.norm(plant.tool_position - p0)))
    assert worst < 0.003


def test_float_mode_drifts_slowly_on_the_perturbed_plant():
    """The controller's gravity model is 2 % off in mass and 2 mm in CG: it creeps, never falls."""
    real = SPEC.perturbed(seed=0, mass_fraction=0.02, com_offset=0.002)
    plant, loop = make_loop(real)
    p0 = plant.tool_position
    loop.set_command(ServoCommand.float_mode())
    drift = []
    for _ in range(10):
        loop.run(0.5)
        drift.append(float(np.linalg.norm(plant.tool_position - p0)))
    assert drift[-1] > 1e-5  # it is not held by the truth
    assert drift[-1] < 0.01  # under 1 cm in 5 s
    assert np.linalg.norm(plant.qd) < 0.01  # and not accelerating away


def _step_goal(model: ArmModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p0, quat0 = model.fk(q)
    step = 0.10 * np.array([1.0, 1.0, -1.0]) / np.sqrt(3.0)
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    return p0 + step, quat_mul(quat_from_rotvec(np.deg2rad(20.0) * axis), quat0)


@pytest.mark.slow
def test_step_with_the_seeds_largest_gains_reaches_the_goal():
    """10 cm and 20° with Kp = diag(4000×3, 700×3), Kv = diag(200×3, 30×3)."""
    plant, loop = make_loop()
    p_goal, quat_goal = _step_goal(loop.model, plant.q)
    loop.set_command(ServoCommand.cartesian(p_goal, quat_goal, FREE_SPACE))
    loop.run(4.0)
    _, quat = loop.model.fk(plant.q)
    angle = np.linalg.norm(quat_to_rotvec(quat_mul(quat_goal, quat_conj(quat))))
    assert np.linalg.norm(plant.tool_position - p_goal) < 0.002
    assert np.rad2deg(angle) < 0.5
    tr = loop.trace.arrays()
    assert np.isfinite(tr["tau"]).all()
    assert (np.abs(tr["tau"]) <= SPEC.limits.torque + 1e-9).all()


@pytest.mark.slow
def test_toward_the_elbow_singularity_torques_stay_finite_and_bounded():
    """A goal beyond reach along the shoulder→wrist line straightens the elbow (q4 → 0)."""
    plant, loop = make_loop()
    s, _, w = loop.model.elbow_points(plant.q)
    p_goal = s + 1.6 * (w - s) + np.array([0.0, 0.0, 0.0])
    _, quat = loop.model.fk(plant.q)
    loop.set_command(ServoCommand.cartesian(p_goal, quat, FREE_SPACE))
    centering = loop.servo.params.centering
    q4_min = np.inf
    for _ in range(600):
        tau0 = centering(plant.q, plant.qd)
        out = loop.step()
        # The projector stays a projector through the singularity: ‖P τ‖ <= ‖τ‖.
        assert np.linalg.norm(out.tau_ns) <= np.linalg.norm(tau0) * (1 + 1e-9) + 1e-12
        q4_min = min(q4_min, abs(float(plant.q[3])))
    tr = loop.trace.arrays()
    assert q4_min < 0.15  # it really went into the singular region |q4| < 0.6
    assert np.isfinite(tr["tau"]).all()
    assert (np.abs(tr["tau"]) <= SPEC.limits.torque + 1e-9).all()


def _joint7_limit_run(params: ServoParams) -> tuple[float, float, np.ndarray]:
    plant, loop = make_loop(params=params)
    q0 = SPEC.ready_q.copy()
    q0[6] = np.deg2rad(150.0)
    plant.reset(q0)
    q_goal = q0.copy()
    q_goal[6] = np.deg2rad(175.0)  # 5° beyond the 170° limit
    p_goal, quat_goal = loop.model.fk(q_goal)
    loop.set_command(ServoCommand.cartesian(p_goal, quat_goal, FREE_SPACE))
    q7 = []
    for _ in range(400):
        loop.step()
        q7.append(plant.q[6])
    out = loop.last
    assert out is not None
    return float(np.max(q7)), float(q7[-1]), out.tau_jl


@pytest.mark.slow
def test_a_goal_beyond_a_joint_limit_stalls_on_the_spring_not_the_stop():
    params = ServoParams.load(SPEC)
    upper = np.deg2rad(170.0)
    q7_max, q7_end, tau_jl = _joint7_limit_run(params)
    assert q7_max < upper - np.deg2rad(1.0)  # never reached the hard stop
    assert q7_end > params.joint_limits.l1[6]  # it did enter the spring region
    assert tau_jl[6] < 0.0  # and the spring is what holds it
    # Without the springs the same goal drives the joint into the hard stop.
    no_springs = dataclasses.replace(
        params,
        joint_limits=JointLimitSprings(params.joint_limits.l1, params.joint_limits.l2, np.zeros(7)),
    )
    q7_max_free, _, _ = _joint7_limit_run(no_springs)
    assert q7_max_free > upper - np.deg2rad(0.5)


@pytest.mark.slow
@pytest.mark.parametrize("q1", [0.3, -0.3])
def test_nullspace_term_centres_joint_1_while_the_tool_stays(q1):
    plant, loop = make_loop()
    q0 = SPEC.ready_q.copy()
    q0[0] = q1
    plant.reset(q0)
    p, quat = loop.model.fk(q0)
    loop.set_command(ServoCommand.cartesian(p, quat, FREE_SPACE))
    p0 = plant.tool_position
    worst = 0.0
    for _ in range(1000):
        loop.step()
        worst = max(worst, float(np.linalg.norm(plant.tool_position - p0)))
    assert abs(plant.q[0]) < 0.6 * abs(q1)  # joint 1 moved well toward the centre
    assert worst < 0.001  # the tool moved less than 1 mm throughout


@pytest.mark.slow
def test_augmented_law_moves_the_elbow_and_holds_the_tool():
    """eq. (8): a 15° elbow-angle step is tracked while the tool pose goal stays."""
    from jtservo.servo import Gains

    plant, loop = make_loop()
    q0 = SPEC.ready_q.copy()
    q0[2] = 0.3  # elbow out of the vertical plane
    plant.reset(q0)
    p, quat = loop.model.fk(q0)
    psi_goal = loop.model.elbow_angle(q0) - np.deg2rad(15.0)
    G = Gains.diagonal([4000] * 3 + [700] * 3 + [400], [200] * 3 + [30] * 3 + [60])
    loop.set_command(ServoCommand.elbow(p, quat, psi_goal, G))
    p0 = plant.tool_position
    loop.run(4.0)
    assert abs(np.rad2deg(loop.model.elbow_angle(plant.q) - psi_goal)) < 1.0
    assert np.linalg.norm(plant.tool_position - p0) < 0.002
    assert np.linalg.norm(loop.trace.arrays()["tool"] - p0, axis=1).max() < 0.015


@pytest.mark.slow
def test_lag_compensation_on_the_velocity_feedback_keeps_the_step_stable():
    params = dataclasses.replace(ServoParams.load(SPEC), leadlag=(0.0, 0.004))
    plant, loop = make_loop(params=params)
    p, quat = loop.model.fk(plant.q)
    goal = p + np.array([0.05, 0.05, -0.05])
    loop.set_command(ServoCommand.cartesian(goal, quat, FREE_SPACE))
    loop.run(4.0)
    assert np.linalg.norm(plant.tool_position - goal) < 0.002
    assert np.abs(plant.qd).max() < 0.01
