"""The composed servo law: frame variants agree where they must, bad input never moves."""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError, NonFiniteError, ShapeError
from jtservo.robot import k1607
from jtservo.servo import (
    FREE_SPACE,
    Gains,
    InvalidGainsError,
    JacobianTransposeServo,
    Mode,
    ServoCommand,
    ServoParams,
)
from jtservo.servo.cartesian_error import world_error
from jtservo.spatial import InvalidQuaternionError, quat_from_rotvec, quat_mul

SPEC = k1607.spec()
ISOTROPIC = Gains.diagonal([3000] * 3 + [500] * 3, [150] * 3 + [25] * 3)


@pytest.fixture(scope="module")
def servo() -> JacobianTransposeServo:
    return JacobianTransposeServo(k1607.nominal(with_gripper=True), ServoParams.load(SPEC))


def _goal(servo: JacobianTransposeServo, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, quat = servo.model.fk(q)
    return p + np.array([0.03, -0.02, 0.04]), quat_mul(quat_from_rotvec([0.1, -0.05, 0.2]), quat)


def test_world_law_is_jacobian_transpose_of_cartesian_pd(servo):
    """eq. (3): τ_task = Jᵀ{Kp(x_d − x) + Kv(ẋ_d − J q̇)}."""
    rng = np.random.default_rng(3)
    q = SPEC.ready_q + rng.uniform(-0.2, 0.2, 7)
    qd = rng.uniform(-0.3, 0.3, 7)
    p_d, quat_d = _goal(servo, q)
    v_d = rng.uniform(-0.1, 0.1, 6)
    cmd = ServoCommand.cartesian(p_d, quat_d, FREE_SPACE, velocity=v_d)
    out = servo.cycle(q, qd, cmd)
    p, R, J = servo.model.cartesian(q)
    e = world_error(cmd.p_desired, cmd.R_desired, p, R)
    expected = J.T @ (FREE_SPACE.Kp @ e + FREE_SPACE.Kv @ (v_d - J @ qd))
    np.testing.assert_allclose(out.tau_task, expected, atol=1e-9)
    np.testing.assert_allclose(out.tau_gravity, servo.model.gravity(q), atol=1e-12)
    raw = out.tau_task + out.tau_gravity + out.tau_fric + out.tau_jl + out.tau_ns
    np.testing.assert_allclose(out.tau, np.clip(raw, -SPEC.limits.torque, SPEC.limits.torque))


def test_tool_and_object_frames_match_world_for_isotropic_gains(servo):
    """With gains isotropic per block, the frame the error is taken in cannot matter."""
    q = SPEC.ready_q + 0.1
    qd = np.linspace(-0.2, 0.2, 7)
    p_d, quat_d = _goal(servo, q)
    world = servo.cycle(q, qd, ServoCommand.cartesian(p_d, quat_d, ISOTROPIC))
    tool = servo.cycle(q, qd, ServoCommand.cartesian(p_d, quat_d, ISOTROPIC, frame="tool"))
    np.testing.assert_allclose(tool.tau_task, world.tau_task, atol=1e-8)
    # An object frame: goal given in object coordinates.
    quat_o = quat_from_rotvec([0.3, -0.2, 0.9])
    p_o = np.array([0.5, 0.2, -0.1])
    from jtservo.spatial import quat_conj, quat_to_matrix

    R_o = quat_to_matrix(quat_o)
    p_d_obj = R_o.T @ (p_d - p_o)
    quat_d_obj = quat_mul(quat_conj(quat_o), quat_d)
    obj = servo.cycle(
        q,
        qd,
        ServoCommand.cartesian(
            p_d_obj,
            quat_d_obj,
            ISOTROPIC,
            velocity=np.zeros(6),
            frame="object",
            object_pose=(p_o, quat_o),
        ),
    )
    np.testing.assert_allclose(obj.tau_task, world.tau_task, atol=1e-8)


def test_object_frame_gains_act_along_object_axes(servo):
    """A stiffness only along object x pulls only along the object's x axis."""
    q = SPEC.ready_q
    p, quat = servo.model.fk(q)
    quat_o = quat_from_rotvec([0.0, 0.0, np.pi / 4])  # object x = world (1, 1, 0)/√2
    K = Gains.diagonal([1000, 0, 0, 0, 0, 0], [0] * 6)
    from jtservo.spatial import quat_conj, quat_to_matrix

    R_o = quat_to_matrix(quat_o)
    p_obj = R_o.T @ (p - np.zeros(3))
    goal_obj = p_obj + np.array([0.01, 0.02, 0.03])
    cmd = ServoCommand.cartesian(
        goal_obj,
        quat_mul(quat_conj(quat_o), quat),
        K,
        frame="object",
        object_pose=(np.zeros(3), quat_o),
    )
    out = servo.cycle(q, np.zeros(7), cmd)
    J = servo.model.jacobian(q)
    F_world = np.linalg.lstsq(J.T, out.tau_task, rcond=None)[0]
    np.testing.assert_allclose(F_world[:3], 10.0 * R_o[:, 0], atol=1e-6)  # 1000 N/m × 1 cm
    np.testing.assert_allclose(F_world[3:], 0.0, atol=1e-6)


def test_joint_mode_with_cartesian_gains_uses_jt_kp_j(servo):
    q = SPEC.ready_q
    q_d = q + 0.02
    out = servo.cycle(q, np.zeros(7), ServoCommand.joint(q_d, FREE_SPACE))
    J = servo.model.jacobian(q)
    np.testing.assert_allclose(out.tau_task, J.T @ FREE_SPACE.Kp @ J @ (q_d - q), atol=1e-8)


def test_elbow_mode_pulls_the_elbow_angle(servo):
    """eq. (8): a pure elbow-angle error gives a torque along the elbow row only."""
    q = SPEC.ready_q
    p, quat = servo.model.fk(q)
    psi = servo.model.elbow_angle(q)
    G = Gains.diagonal([4000] * 3 + [700] * 3 + [50], [200] * 3 + [30] * 3 + [10])
    out = servo.cycle(q, np.zeros(7), ServoCommand.elbow(p, quat, psi + 0.1, G))
    _, row = servo.model.elbow(q)
    np.testing.assert_allclose(out.tau_task, 50 * 0.1 * row, atol=1e-8)
    assert out.error.shape == (7,)


def test_float_mode_is_gravity_only(servo):
    q = SPEC.ready_q
    out = servo.cycle(q, np.ones(7), ServoCommand.float_mode())
    np.testing.assert_allclose(out.tau, servo.model.gravity(q))


def test_torque_saturates_at_the_limits(servo):
    q = SPEC.ready_q
    p, quat = servo.model.fk(q)
    huge = Gains.diagonal([1e6] * 3 + [1e5] * 3, [0] * 6)
    out = servo.cycle(q, np.zeros(7), ServoCommand.cartesian(p + 0.3, quat, huge))
    assert out.saturated.any()
    assert (np.abs(out.tau) <= SPEC.limits.torque + 1e-12).all()


def test_gains_may_change_every_cycle(servo):
    q = SPEC.ready_q
    p, quat = servo.model.fk(q)
    taus = [
        servo.cycle(
            q,
            np.zeros(7),
            ServoCommand.cartesian(
                p + [0.01, 0, 0], quat, Gains.diagonal([k] * 3 + [100] * 3, [10] * 6)
            ),
        ).tau_task
        for k in (100.0, 200.0, 400.0)
    ]
    np.testing.assert_allclose(taus[1], 2 * taus[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(taus[2], 4 * taus[0], rtol=1e-9, atol=1e-12)


# -- bad input: a named error, and no torque ----------------------------------------------


def test_nan_in_q_is_rejected(servo):
    cmd = ServoCommand.float_mode()
    q = SPEC.ready_q.copy()
    q[3] = np.nan
    with pytest.raises(NonFiniteError, match="q"):
        servo.cycle(q, np.zeros(7), cmd)
    with pytest.raises(NonFiniteError, match="qd"):
        servo.cycle(SPEC.ready_q, [0, 0, np.inf, 0, 0, 0, 0], cmd)


@pytest.mark.parametrize(
    "Kp",
    [
        np.diag([1.0] * 6) + np.triu(np.ones((6, 6)), 1),  # not symmetric
        np.diag([1.0, 1, 1, 1, 1, -1]),  # indefinite
        np.full((6, 6), np.nan),
    ],
    ids=["non-symmetric", "indefinite", "nan"],
)
def test_bad_gains_are_rejected(Kp):
    with pytest.raises(InvalidGainsError, match="Kp"):
        Gains(Kp, np.eye(6))


def test_zero_quaternion_is_rejected():
    with pytest.raises(InvalidQuaternionError, match="quaternion"):
        ServoCommand.cartesian([0.5, 0, 0.5], [0, 0, 0, 0], FREE_SPACE)


@pytest.mark.parametrize(
    "build",
    [
        lambda: ServoCommand.cartesian([0.5, 0.0], [1, 0, 0, 0], FREE_SPACE),
        lambda: ServoCommand.cartesian([0.5, 0, 0.5], [1, 0, 0, 0], FREE_SPACE, velocity=[0] * 5),
        lambda: ServoCommand.joint(np.zeros(6), FREE_SPACE),
        lambda: Gains(np.eye(5), np.eye(5)),
        lambda: ServoCommand(Mode.ELBOW, FREE_SPACE),  # 6×6 gains for a 7-D law
    ],
)
def test_wrong_shapes_are_rejected(build):
    with pytest.raises(InvalidInputError):
        build()


def test_wrong_shape_q(servo):
    with pytest.raises(ShapeError, match="q"):
        servo.cycle(np.zeros(6), np.zeros(7), ServoCommand.float_mode())


def test_bad_input_sends_no_torque():
    """A rejected cycle leaves the plant's torque command untouched."""
    from jtservo.sim import ClosedLoop, Plant

    plant = Plant(SPEC)
    servo = JacobianTransposeServo(k1607.nominal(with_gripper=True), ServoParams.load(SPEC))
    loop = ClosedLoop(plant, servo)
    loop.step()
    before = plant.data.ctrl.copy()
    plant.data.qpos[2] = np.nan  # a corrupted sensor reading
    with pytest.raises(NonFiniteError):
        loop.step()
    np.testing.assert_array_equal(plant.data.ctrl, before)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
def test_an_overflowing_torque_is_refused_not_saturated(servo):
    """Finite but absurd gains overflow to Inf: that must raise, not be clipped to a limit."""
    from jtservo.servo import NonFiniteTorqueError

    p, quat = servo.model.fk(SPEC.ready_q)
    absurd = Gains.diagonal([1e308] * 6, [1e308] * 6)
    cmd = ServoCommand.cartesian(p + [5.0, 5.0, 5.0], quat, absurd)
    tau_task = servo.model.jacobian(SPEC.ready_q).T @ (absurd.Kp @ np.r_[5.0, 5.0, 5.0, 0, 0, 0])
    assert not np.isfinite(tau_task).all()  # the case really overflows
    with pytest.raises(NonFiniteTorqueError):
        servo.cycle(SPEC.ready_q, np.zeros(7), cmd)


def test_torque_limit_override_is_checked_and_stored_as_an_array():
    from jtservo.servo import InvalidCommandError

    params = ServoParams.load(SPEC, torque_limit=[100.0] * 7)
    assert isinstance(params.torque_limit, np.ndarray)
    law = JacobianTransposeServo(k1607.nominal(), params)
    p, quat = law.model.fk(SPEC.ready_q)
    out = law.cycle(SPEC.ready_q, np.zeros(7), ServoCommand.cartesian(p + 0.3, quat, FREE_SPACE))
    assert np.abs(out.tau).max() <= 100.0
    with pytest.raises(InvalidCommandError, match="torque_limit"):
        ServoParams.load(SPEC, torque_limit=[100.0] * 6)


def test_elbow_mode_refuses_a_world_model_without_the_elbow(servo):
    from jtservo.servo import ServoError, world_model

    q = SPEC.ready_q
    p, quat = servo.model.fk(q)
    G = Gains.diagonal([4000] * 3 + [700] * 3 + [50], [200] * 3 + [30] * 3 + [10])
    cmd = ServoCommand.elbow(p, quat, 0.0, G)
    with pytest.raises(ServoError, match="elbow"):
        servo.execute(q, np.zeros(7), world_model(servo.model, q), cmd)


def test_float_mode_saturates_too():
    params = ServoParams.load(SPEC, torque_limit=[50.0] * 7)
    law = JacobianTransposeServo(k1607.nominal(with_gripper=True), params)
    out = law.cycle(SPEC.ready_q, np.zeros(7), ServoCommand.float_mode())
    g = law.model.gravity(SPEC.ready_q)
    assert np.abs(g).max() > 50.0  # the case really saturates
    np.testing.assert_allclose(out.tau, np.clip(g, -50.0, 50.0))
    np.testing.assert_array_equal(out.saturated, np.abs(g) > 50.0)
