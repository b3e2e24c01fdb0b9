"""The controller's world model: kinematics, Jacobians, projector, elbow, and the plant."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import jtservo
from jtservo.exceptions import NonFiniteError, ShapeError
from jtservo.robot import ArmModel, k1607
from jtservo.sim.mjcf import arm_spec
from jtservo.spatial import quat_to_matrix

H = 1e-6  # central-difference step, rad
N_CONFIGS = 20


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return k1607.nominal()


def _random_q(rng: np.random.Generator, model: ArmModel, min_sigma: float = 0.0) -> np.ndarray:
    """A configuration within the joint limits whose smallest singular value > min_sigma."""
    while True:
        q = rng.uniform(0.95 * model.lower, 0.95 * model.upper)
        if np.linalg.svd(model.jacobian(q), compute_uv=False).min() > min_sigma:
            return q


def _configs(seed: int, n: int, min_sigma: float = 0.0) -> list[np.ndarray]:
    m = k1607.nominal()
    rng = np.random.default_rng(seed)
    return [_random_q(rng, m, min_sigma) for _ in range(n)]


RANDOM_Q = _configs(seed=20240601, n=N_CONFIGS)
NONSINGULAR_Q = _configs(seed=777, n=N_CONFIGS, min_sigma=0.05)


def _e(i: int) -> np.ndarray:
    e = np.zeros(7)
    e[i] = 1.0
    return e


# -- Jacobians against finite differences of fk --------------------------------------------


def _fd_jacobian(model: ArmModel, q: np.ndarray, frame: str) -> np.ndarray:
    """Central differences of fk: world axes (dR Rᵀ = [ω]×) or tool axes (Rᵀ dR = [ω]×)."""
    _, R = model.pose(q)
    J_fd = np.empty((6, 7))
    for i in range(7):
        p_plus, R_plus = model.pose(q + H * _e(i))
        p_minus, R_minus = model.pose(q - H * _e(i))
        if frame == "world":
            J_fd[:3, i] = (p_plus - p_minus) / (2 * H)
            J_fd[3:, i] = (pin.log3(R_plus @ R.T) - pin.log3(R_minus @ R.T)) / (2 * H)
        else:
            J_fd[:3, i] = R.T @ (p_plus - p_minus) / (2 * H)
            J_fd[3:, i] = (pin.log3(R.T @ R_plus) - pin.log3(R.T @ R_minus)) / (2 * H)
    return J_fd


@pytest.mark.parametrize("q", RANDOM_Q)
def test_world_jacobian_matches_finite_differences(model: ArmModel, q: np.ndarray) -> None:
    J = model.jacobian(q)
    assert J.shape == (6, 7)
    np.testing.assert_allclose(J, _fd_jacobian(model, q, "world"), rtol=0.0, atol=1e-6)


@pytest.mark.parametrize("q", RANDOM_Q)
def test_tool_jacobian_matches_finite_differences(model: ArmModel, q: np.ndarray) -> None:
    J = model.jacobian_tool(q)
    assert J.shape == (6, 7)
    np.testing.assert_allclose(J, _fd_jacobian(model, q, "tool"), rtol=0.0, atol=1e-6)


@pytest.mark.parametrize("q", RANDOM_Q[:5])
def test_tool_and_world_jacobians_are_related_by_rotation(model: ArmModel, q: np.ndarray) -> None:
    _, R = model.pose(q)
    J_w = model.jacobian(q)
    J_t = model.jacobian_tool(q)
    np.testing.assert_allclose(J_t[:3], R.T @ J_w[:3], atol=1e-12)
    np.testing.assert_allclose(J_t[3:], R.T @ J_w[3:], atol=1e-12)


def test_jacobian_columns_at_zero_have_the_joint_axes(model: ArmModel) -> None:
    # At q = 0, roll joints 1, 3, 5, 7 turn about world +Z, pitch joints 2, 4, 6 about
    # world −Y (the spec: "−Y along joint 2's axis"); rotations become ω columns.
    J = model.jacobian(np.zeros(7))
    for i in (0, 2, 4, 6):
        np.testing.assert_allclose(J[3:, i], [0.0, 0.0, 1.0], atol=1e-12)
    for i in (1, 3, 5):
        np.testing.assert_allclose(np.abs(J[3:, i]), [0.0, 1.0, 0.0], atol=1e-12)


# -- fk ------------------------------------------------------------------------------------


@pytest.mark.parametrize("q", RANDOM_Q[:10])
def test_fk_quaternion_is_unit_and_matches_pose(model: ArmModel, q: np.ndarray) -> None:
    p, quat = model.fk(q)
    p_pose, R = model.pose(q)
    assert quat.shape == (4,)
    assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-12)
    assert quat[0] >= 0.0
    np.testing.assert_allclose(p, p_pose, atol=0.0)
    np.testing.assert_allclose(quat_to_matrix(quat), R, atol=1e-12)
    # cartesian(), the servo's hot path, gives the same pose and the same Jacobian.
    p_c, R_c, J_c = model.cartesian(q)
    np.testing.assert_allclose(p_c, p, atol=0.0)
    np.testing.assert_allclose(R_c, R, atol=0.0)
    np.testing.assert_allclose(J_c, model.jacobian(q), atol=0.0)


def test_fk_tool_point_is_tool_length_along_z7(model: ArmModel) -> None:
    q = RANDOM_Q[0]
    p, R = model.pose(q)
    _, _, wrist = model.elbow_points(q)  # origin of frame 6 = origin of frame 7 (a6 = d7 = 0)
    s = model.spec
    # Frame 7's origin is a(6) = 3.125 in along x6 from frame 6's: check the tool point
    # lies tool_length along z7 from a point at distance |a7| from the wrist.
    frame7 = p - s.tool_length * R[:, 2]
    assert np.linalg.norm(frame7 - wrist) == pytest.approx(abs(s.a[6]), abs=1e-12)


# -- null-space projector ------------------------------------------------------------------


@pytest.mark.parametrize("q", NONSINGULAR_Q)
def test_projector_is_an_orthogonal_projector_onto_null_space(
    model: ArmModel, q: np.ndarray
) -> None:
    J = model.jacobian(q)
    P = model.nullspace_projector(q)
    assert P.shape == (7, 7)
    np.testing.assert_allclose(P @ P, P, atol=1e-10)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    np.testing.assert_allclose(J @ P, 0.0, atol=1e-10)
    # Rank 1 for a full-rank 6×7 Jacobian.
    assert np.trace(P) == pytest.approx(1.0, abs=1e-9)
    # The same with J passed in.
    np.testing.assert_allclose(model.nullspace_projector(q, J=J), P, atol=0.0)


@pytest.mark.parametrize("q", NONSINGULAR_Q)
def test_projector_equals_closed_form_away_from_singularity(model: ArmModel, q: np.ndarray) -> None:
    J = model.jacobian(q)
    P_direct = np.eye(7) - J.T @ np.linalg.solve(J @ J.T, J)
    np.testing.assert_allclose(model.nullspace_projector(q), P_direct, atol=1e-9)


@pytest.mark.parametrize(
    "q",
    # Straight up; and q2..q6 = 0 with base and tool turned (axes 3, 5 and 7 aligned).
    [np.zeros(7), np.array([0.7, 0.5, 0.0, 0.0, 0.0, 0.0, -0.4])],
    ids=["zeros", "wrist_roll_axes_aligned"],
)
def test_projector_at_singularity_is_finite_projector(model: ArmModel, q: np.ndarray) -> None:
    J = model.jacobian(q)
    sigma = np.linalg.svd(J, compute_uv=False)
    assert sigma.min() < 1e-10 * sigma.max()  # really singular
    P = model.nullspace_projector(q)
    assert np.isfinite(P).all()
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    np.testing.assert_allclose(P @ P, P, atol=1e-10)
    # It includes the lost direction: rank 2 (null space of a rank-5 J).
    assert np.trace(P) == pytest.approx(2.0, abs=1e-9)
    np.testing.assert_allclose(J @ P, 0.0, atol=1e-9)


# -- elbow angle ---------------------------------------------------------------------------


def _elbow_reference(model: ArmModel, q: np.ndarray) -> tuple[float, float]:
    """ψ from the geometric definition, independently of the model's formula; and the size
    of the in-plane components (zero where ψ is undefined)."""
    s, e, w = model.elbow_points(q)
    u = (w - s) / np.linalg.norm(w - s)
    z = np.array([0.0, 0.0, 1.0])
    p_perp = (e - s) - u * (u @ (e - s))
    z_perp = z - u * (u @ z)
    psi = np.arctan2(u @ np.cross(z_perp, p_perp), z_perp @ p_perp)
    return float(psi), float(np.linalg.norm(p_perp) * np.linalg.norm(z_perp))


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


ELBOW_Q = [q for q in RANDOM_Q if _elbow_reference(k1607.nominal(), q)[1] > 0.05]


def test_enough_elbow_configurations() -> None:
    assert len(ELBOW_Q) >= 10


@pytest.mark.parametrize("q", ELBOW_Q)
def test_elbow_angle_matches_geometric_definition(model: ArmModel, q: np.ndarray) -> None:
    psi, _ = model.elbow(q)
    assert -np.pi < psi <= np.pi
    psi_ref, _ = _elbow_reference(model, q)
    assert _wrap(psi - psi_ref) == pytest.approx(0.0, abs=1e-12)
    assert model.elbow_angle(q) == psi
    # Forward Kinematics' ψ alone, after the servo's kinematics pass: the same bits.
    model.cartesian(np.asarray(q, dtype=float))
    assert model.elbow_angle_after_cartesian() == model.elbow_after_cartesian()[0] == psi


@pytest.mark.parametrize("q", ELBOW_Q)
def test_elbow_row_matches_finite_differences(model: ArmModel, q: np.ndarray) -> None:
    _, row = model.elbow(q)
    assert row.shape == (7,)
    fd = np.array(
        [
            _wrap(model.elbow_angle(q + H * _e(i)) - model.elbow_angle(q - H * _e(i))) / (2 * H)
            for i in range(7)
        ]
    )
    np.testing.assert_allclose(row, fd, rtol=0.0, atol=1e-6)
    # Joint 1 turns the whole arm about the vertical: it cannot change ψ, which is
    # measured from the vertical plane through shoulder and wrist.
    assert row[0] == pytest.approx(0.0, abs=1e-9)
    # Joint 7 does not move any of the three points.
    assert row[6] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("q", ELBOW_Q[:5])
def test_augmented_jacobian_stacks_elbow_row(model: ArmModel, q: np.ndarray) -> None:
    Ja = model.augmented_jacobian(q)
    assert Ja.shape == (7, 7)
    np.testing.assert_allclose(Ja[:6], model.jacobian(q), atol=0.0)
    np.testing.assert_allclose(Ja[6], model.elbow(q)[1], atol=0.0)


@pytest.mark.parametrize("q", ELBOW_Q[:8])
def test_self_motion_changes_elbow_not_tool(model: ArmModel, q: np.ndarray) -> None:
    J = model.jacobian(q)
    if np.linalg.svd(J, compute_uv=False).min() < 0.02:
        pytest.skip("near a singularity")
    n = np.linalg.svd(J)[2][-1]  # unit null vector of J: the self-motion direction
    np.testing.assert_allclose(J @ n, 0.0, atol=1e-12)
    eps = 1e-4
    p0, R0 = model.pose(q)
    p1, R1 = model.pose(q + eps * n)
    # The tool does not move to first order: the change is O(eps²), not O(eps).
    assert np.linalg.norm(p1 - p0) < 50 * eps**2
    assert np.linalg.norm(pin.log3(R1 @ R0.T)) < 50 * eps**2
    # ... while the elbow swings: self-motion is the elbow's rotation about the s–w line.
    d_psi = 0.5 * _wrap(model.elbow_angle(q + eps * n) - model.elbow_angle(q - eps * n))
    rate = model.elbow(q)[1] @ n
    assert abs(rate) > 0.05
    assert d_psi == pytest.approx(eps * rate, rel=1e-5)
    # So the augmented Jacobian is invertible here: the elbow row fills J's null space.
    assert np.linalg.svd(model.augmented_jacobian(q), compute_uv=False).min() > 1e-3


def test_elbow_plane_is_vertical_at_ready_pose(model: ArmModel) -> None:
    q = k1607.spec().ready_q
    s, e, w = model.elbow_points(q)
    # Joint 1, 3, 5 at zero: the three points lie in the vertical XZ plane.
    np.testing.assert_allclose([s[1], e[1], w[1]], 0.0, atol=1e-12)
    psi = model.elbow_angle(q)
    assert min(abs(psi), abs(abs(psi) - np.pi)) < 1e-9
    assert _elbow_reference(model, q)[1] > 0.05  # and ψ is well defined there


def test_elbow_is_flagged_degenerate_when_arm_is_vertical_straight() -> None:
    # Shoulder–wrist line vertical, in-plane size zero -> ψ undefined, row zero. Build
    # an arm with no link offsets so that q = 0 is exactly collinear and vertical.
    import dataclasses

    s = k1607.spec()
    straight = ArmModel(dataclasses.replace(s, a=np.zeros(7)))
    psi, row = straight.elbow(np.zeros(7))
    assert psi == 0.0
    assert straight.elbow_angle_after_cartesian() == 0.0
    np.testing.assert_array_equal(row, 0.0)


# -- the plant against the controller's model ----------------------------------------------


@pytest.fixture(scope="module")
def plant_nominal() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = arm_spec(k1607.spec()).compile()
    return m, mujoco.MjData(m)


def _mj_at(m: mujoco.MjModel, d: mujoco.MjData, q: np.ndarray) -> None:
    d.qpos[:] = q
    d.qvel[:] = 0.0
    d.ctrl[:] = 0.0
    mujoco.mj_forward(m, d)


@pytest.mark.parametrize("q", RANDOM_Q[:10])
def test_unperturbed_plant_matches_model(plant_nominal, q: np.ndarray) -> None:
    m, d = plant_nominal
    ctrl = k1607.nominal(with_gripper=True)
    _mj_at(m, d, q)
    np.testing.assert_allclose(d.qfrc_bias, ctrl.gravity(q), rtol=0.0, atol=1e-8)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    np.testing.assert_allclose(M - np.diag(m.dof_armature), ctrl.mass_matrix(q), atol=1e-8)
    p, R = ctrl.pose(q)
    site = m.site("tool").id
    np.testing.assert_allclose(d.site_xpos[site], p, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), R, atol=1e-9)


def test_plant_armature_is_the_data_files(plant_nominal) -> None:
    m, _ = plant_nominal
    np.testing.assert_allclose(m.dof_armature, k1607.spec().drive.armature, atol=0.0)


def test_mass_matrix_is_symmetric_positive_definite(model: ArmModel) -> None:
    for q in RANDOM_Q[:5]:
        M = model.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=0.0)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_perturbed_plant_gravity_differs_from_controller() -> None:
    m = arm_spec(k1607.spec().perturbed(seed=1)).compile()
    d = mujoco.MjData(m)
    ctrl = k1607.nominal(with_gripper=True)
    for q in (k1607.spec().ready_q, RANDOM_Q[1]):
        _mj_at(m, d, q)
        assert np.abs(d.qfrc_bias - ctrl.gravity(q)).max() > 0.1


# -- bad input -----------------------------------------------------------------------------


def test_gravity_rejects_nan(model: ArmModel) -> None:
    with pytest.raises(NonFiniteError) as info:
        model.gravity([np.nan] * 7)
    assert isinstance(info.value, jtservo.InvalidInputError)
    assert info.value.field == "q"
    assert str(info.value).startswith("q:")


def test_gravity_rejects_wrong_shape(model: ArmModel) -> None:
    with pytest.raises(ShapeError) as info:
        model.gravity(np.zeros(6))
    assert isinstance(info.value, jtservo.InvalidInputError)
    assert info.value.field == "q"
    assert str(info.value).startswith("q:")
    assert "(6,)" in str(info.value)


@pytest.mark.parametrize(
    "method",
    ["fk", "pose", "jacobian", "jacobian_tool", "mass_matrix", "elbow", "nullspace_projector"],
)
def test_every_entry_point_checks_q(model: ArmModel, method: str) -> None:
    with pytest.raises(jtservo.InvalidInputError, match=r"^q:"):
        getattr(model, method)([0.0, 0.0, np.inf, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ShapeError, match=r"^q:"):
        getattr(model, method)(np.zeros((7, 1)))


def test_hot_path_outputs_are_not_overwritten_by_the_next_call(model: ArmModel) -> None:
    """A world model computed earlier must stay valid while newer ones are computed."""
    q = k1607.spec().ready_q
    p, R, J = model.cartesian(q)
    g = model.gravity_unchecked(q)
    kept = [a.copy() for a in (p, R, J, g)]
    model.cartesian(q + 0.3)
    model.gravity_unchecked(q + 0.3)
    model.pose(q - 0.2)
    for now, before in zip((p, R, J, g), kept, strict=True):
        np.testing.assert_array_equal(now, before)


# -- the URDF -------------------------------------------------------------------------


def test_the_urdf_read_back_by_pinocchio_is_the_model():
    """The generated URDF, parsed by Pinocchio's own URDF reader, against the
    controller's model with the gripper: the tool's pose and every link frame, the
    gravity torque (URDF holds no g: the data's is set) and the mass matrix, at random
    joint angles within the limits; and the limits themselves."""
    from jtservo.robot.urdf import urdf

    spec = k1607.spec()
    ref = k1607.nominal(with_gripper=True)
    model = pin.buildModelFromXML(urdf(spec))
    model.gravity = pin.Motion(np.array([0.0, 0.0, -spec.gravity, 0.0, 0.0, 0.0]))
    data = model.createData()
    assert [model.names[i] for i in range(1, model.njoints)] == [f"joint{i}" for i in range(1, 8)]
    assert np.array_equal(model.lowerPositionLimit, spec.limits.lower)
    assert np.array_equal(model.upperPositionLimit, spec.limits.upper)
    assert np.array_equal(model.effortLimit, spec.limits.torque)
    assert np.array_equal(model.velocityLimit, spec.limits.velocity)
    tool = model.getFrameId("tool")
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(spec.limits.lower, spec.limits.upper)
        pin.framesForwardKinematics(model, data, q)
        p, R = ref.pose(q)
        assert np.abs(data.oMf[tool].translation - p).max() < 1e-9
        assert np.abs(data.oMf[tool].rotation - R).max() < 1e-9
        for j in range(1, 8):  # each link frame: the controller model's joint frames
            pin.forwardKinematics(ref.model, ref.data, q)
            assert np.abs(data.oMi[j].homogeneous - ref.data.oMi[j].homogeneous).max() < 1e-9
        assert np.abs(pin.computeGeneralizedGravity(model, data, q) - ref.gravity(q)).max() < 1e-9
        assert np.abs(pin.crba(model, data, q) - ref.mass_matrix(q)).max() < 1e-9


def test_the_urdf_without_the_gripper_is_the_bare_arm():
    from jtservo.robot.urdf import urdf

    spec = k1607.spec()
    model = pin.buildModelFromXML(urdf(spec, with_gripper=False))
    model.gravity = pin.Motion(np.array([0.0, 0.0, -spec.gravity, 0.0, 0.0, 0.0]))
    q = spec.ready_q
    bare = k1607.nominal().gravity(q)
    assert np.abs(pin.computeGeneralizedGravity(model, model.createData(), q) - bare).max() < 1e-9
