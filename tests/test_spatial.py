"""Property tests of the quaternion helpers and the Cartesian orientation errors."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jtservo.exceptions import InvalidInputError
from jtservo.servo.cartesian_error import orientation_error_world, tool_error, world_error
from jtservo.spatial import (
    InvalidQuaternionError,
    quat_conj,
    quat_from_matrix,
    quat_from_rotvec,
    quat_mul,
    quat_to_matrix,
    quat_to_rotvec,
    unit_quaternion,
)

SETTINGS = settings(max_examples=50, deadline=None)
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])

_coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quats(draw: st.DrawFn) -> np.ndarray:
    q = np.array([draw(_coord) for _ in range(4)])
    n = float(np.linalg.norm(q))
    assume(n > 0.1)
    return q / n


@st.composite
def rotvecs(draw: st.DrawFn, max_angle: float = np.pi - 1e-3) -> np.ndarray:
    v = np.array([draw(_coord) for _ in range(3)])
    n = float(np.linalg.norm(v))
    assume(n > 1e-3)
    angle = draw(st.floats(0.0, max_angle))
    return v / n * angle


@st.composite
def positions(draw: st.DrawFn) -> np.ndarray:
    return np.array([draw(st.floats(-2.0, 2.0)) for _ in range(3)])


def _angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)))


def _same_rotation(a: np.ndarray, b: np.ndarray, atol: float = 1e-12) -> bool:
    return bool(np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol))


# -- quaternion algebra --------------------------------------------------------------------


@SETTINGS
@given(unit_quats(), unit_quats(), unit_quats())
def test_quat_mul_is_associative(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
    np.testing.assert_allclose(quat_mul(quat_mul(a, b), c), quat_mul(a, quat_mul(b, c)), atol=1e-14)


@SETTINGS
@given(unit_quats())
def test_identity_and_inverse(a: np.ndarray) -> None:
    np.testing.assert_allclose(quat_mul(IDENTITY, a), a, atol=0.0)
    np.testing.assert_allclose(quat_mul(a, IDENTITY), a, atol=0.0)
    np.testing.assert_allclose(quat_mul(a, quat_conj(a)), IDENTITY, atol=1e-15)
    np.testing.assert_allclose(quat_mul(quat_conj(a), a), IDENTITY, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(quat_mul(a, a)), 1.0, atol=1e-14)


def test_quat_mul_known_product() -> None:
    # i ⊗ j = k (Hamilton), and 90° about x then 90° about y.
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(quat_mul(i, j), k)
    np.testing.assert_array_equal(quat_mul(j, i), -k)


@SETTINGS
@given(unit_quats(), unit_quats())
def test_quat_to_matrix_is_a_homomorphism(a: np.ndarray, b: np.ndarray) -> None:
    Ra, Rb = quat_to_matrix(a), quat_to_matrix(b)
    np.testing.assert_allclose(quat_to_matrix(quat_mul(a, b)), Ra @ Rb, atol=1e-14)
    np.testing.assert_allclose(Ra @ Ra.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(Ra) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(quat_to_matrix(quat_conj(a)), Ra.T, atol=1e-14)


@SETTINGS
@given(unit_quats())
def test_quat_from_matrix_round_trip_up_to_sign(a: np.ndarray) -> None:
    b = quat_from_matrix(quat_to_matrix(a))
    assert b[0] >= 0.0
    assert np.linalg.norm(b) == pytest.approx(1.0, abs=1e-14)
    assert _same_rotation(a, b, atol=1e-12)


def test_quat_order_is_w_first() -> None:
    # 90° about +Z: (w, x, y, z) = (cos 45°, 0, 0, sin 45°).
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    h = np.sqrt(0.5)
    np.testing.assert_allclose(quat_from_matrix(Rz), [h, 0.0, 0.0, h], atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(np.array([h, 0.0, 0.0, h])), Rz, atol=1e-15)
    np.testing.assert_allclose(quat_to_rotvec(np.array([h, 0.0, 0.0, h])), [0, 0, np.pi / 2])


@SETTINGS
@given(rotvecs())
def test_rotvec_round_trip(r: np.ndarray) -> None:
    q = quat_from_rotvec(r)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(quat_to_rotvec(q), r, atol=1e-12)
    # And the rotation is the matrix exponential of r.
    np.testing.assert_allclose(quat_to_matrix(q), pin.exp3(r), atol=1e-13)


@SETTINGS
@given(st.floats(-1e-7, 1e-7), st.floats(-1e-7, 1e-7), st.floats(-1e-7, 1e-7))
def test_rotvec_round_trip_tiny(x: float, y: float, z: float) -> None:
    r = np.array([x, y, z])
    q = quat_from_rotvec(r)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(quat_to_rotvec(q), r, rtol=1e-9, atol=1e-22)


@SETTINGS
@given(unit_quats())
def test_quat_to_rotvec_is_shortest_path_and_sign_blind(a: np.ndarray) -> None:
    r = quat_to_rotvec(a)
    assert np.linalg.norm(r) <= np.pi + 1e-12
    np.testing.assert_allclose(pin.exp3(r), quat_to_matrix(a), atol=1e-12)
    r_neg = quat_to_rotvec(-a)
    if a[0] == 0.0:
        # Exactly half a turn: +π·axis and −π·axis are the same rotation, either will do.
        np.testing.assert_allclose(np.abs(r_neg), np.abs(r), atol=0.0)
    else:
        np.testing.assert_allclose(r_neg, r, atol=0.0)


# -- orientation error ---------------------------------------------------------------------


@SETTINGS
@given(unit_quats())
def test_orientation_error_is_zero_at_goal(a: np.ndarray) -> None:
    R = quat_to_matrix(a)
    np.testing.assert_allclose(orientation_error_world(R, R), 0.0, atol=1e-14)


@SETTINGS
@given(unit_quats(), unit_quats())
def test_orientation_error_equals_quaternion_form(q_d: np.ndarray, q: np.ndarray) -> None:
    R_d, R = quat_to_matrix(q_d), quat_to_matrix(q)
    e = orientation_error_world(R_d, R)
    # Shortest path, whatever the two orientations.
    assert np.linalg.norm(e) <= np.pi + 1e-9
    # The seed's error quaternion q_d ⊗ inv(q); q and −q are the same orientation.
    e_quat = quat_to_rotvec(quat_mul(q_d, quat_conj(q)))
    e_quat_neg = quat_to_rotvec(quat_mul(q_d, quat_conj(-q)))
    assume(np.linalg.norm(e_quat) < np.pi - 1e-3)  # the axis is ambiguous at exactly π
    np.testing.assert_allclose(e_quat_neg, e_quat, atol=1e-15)
    np.testing.assert_allclose(e, e_quat, atol=1e-9)
    # Applying the error to the current orientation reaches the goal.
    np.testing.assert_allclose(pin.exp3(e) @ R, R_d, atol=1e-9)


@SETTINGS
@given(unit_quats(), rotvecs(max_angle=1e-3))
def test_orientation_error_is_the_differential_rotation(q: np.ndarray, delta: np.ndarray) -> None:
    R = quat_to_matrix(q)
    R_d = pin.exp3(delta) @ R
    np.testing.assert_allclose(orientation_error_world(R_d, R), delta, rtol=0.0, atol=1e-13)


@SETTINGS
@given(unit_quats(), rotvecs())
def test_orientation_error_recovers_any_rotation_below_pi(q: np.ndarray, delta: np.ndarray) -> None:
    R = quat_to_matrix(q)
    R_d = pin.exp3(delta) @ R
    np.testing.assert_allclose(orientation_error_world(R_d, R), delta, rtol=0.0, atol=1e-9)


def test_orientation_error_known_value() -> None:
    # Goal 0.3 rad about world X from the identity: the error is (0.3, 0, 0).
    R_d = pin.exp3(np.array([0.3, 0.0, 0.0]))
    np.testing.assert_allclose(orientation_error_world(R_d, np.eye(3)), [0.3, 0, 0], atol=1e-15)
    np.testing.assert_allclose(orientation_error_world(np.eye(3), R_d), [-0.3, 0, 0], atol=1e-15)


@SETTINGS
@given(positions(), unit_quats(), positions(), unit_quats())
def test_tool_error_is_world_error_in_tool_axes(
    p_d: np.ndarray, q_d: np.ndarray, p: np.ndarray, q: np.ndarray
) -> None:
    R_d, R = quat_to_matrix(q_d), quat_to_matrix(q)
    e_w = world_error(p_d, R_d, p, R)
    e_t = tool_error(p_d, R_d, p, R)
    np.testing.assert_allclose(e_w[:3], p_d - p, atol=0.0)
    np.testing.assert_allclose(e_w[3:], orientation_error_world(R_d, R), atol=0.0)
    np.testing.assert_allclose(e_t[:3], R.T @ (p_d - p), atol=1e-15)
    assume(_angle(R_d @ R.T) < np.pi - 1e-3)
    D = np.zeros((6, 6))
    D[:3, :3] = R.T
    D[3:, 3:] = R.T
    np.testing.assert_allclose(e_t, D @ e_w, atol=1e-9)


# -- unit_quaternion -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "value",
    [
        [0.0, 0.0, 0.0, 0.0],
        [np.nan, 0.0, 0.0, 0.0],
        [1.0, 0.0, np.inf, 0.0],
        [1.1, 0.0, 0.0, 0.0],
        [0.5, 0.5, 0.5, 0.5 + 0.01],
        [1.0, 0.0, 0.0],
        [[1.0, 0.0, 0.0, 0.0]],
        "abcd",
    ],
    ids=["zero", "nan", "inf", "norm_1.1", "norm_1.005", "shape_3", "shape_1x4", "text"],
)
def test_unit_quaternion_rejects(value: object) -> None:
    with pytest.raises(InvalidQuaternionError) as info:
        unit_quaternion("goal.orientation", value)
    assert isinstance(info.value, InvalidInputError)
    assert info.value.field == "goal.orientation"
    assert str(info.value).startswith("goal.orientation:")


def test_unit_quaternion_normalises_near_unit_input() -> None:
    q = unit_quaternion("q", [1.0005, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(q, IDENTITY, atol=1e-15)
    q = unit_quaternion("q", (0.5, -0.5, 0.5, -0.5))
    np.testing.assert_allclose(q, [0.5, -0.5, 0.5, -0.5], atol=1e-15)
    assert q.dtype == np.float64


@SETTINGS
@given(
    axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    angle=st.floats(0.0, np.pi),
    base=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    dp=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
)
def test_compiled_world_error_matches_the_reference(axis, angle, base, dp):
    """The servo's compiled error equals world_error, at small angles and right up to π."""
    from jtservo._kernels import world_error as compiled_world_error

    a = np.asarray(axis)
    assume(np.linalg.norm(a) > 1e-3)
    R = pin.exp3(np.asarray(base))
    R_d = pin.exp3(angle * a / np.linalg.norm(a)) @ R
    p = np.array([0.3, -0.2, 0.9])
    p_d = p + np.asarray(dp)
    got = np.empty(6)
    compiled_world_error(p_d, R_d, p, R, got)
    ref = world_error(p_d, R_d, p, R)
    np.testing.assert_allclose(got[:3], ref[:3], atol=1e-12)
    if angle < np.pi - 1e-6:  # at π exactly, +axis·π and −axis·π are the same rotation
        np.testing.assert_allclose(got[3:], ref[3:], atol=1e-9)
    else:
        np.testing.assert_allclose(np.abs(got[3:]), np.abs(ref[3:]), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(got[3:]), angle, atol=1e-9)


@SETTINGS
@given(unit_quats(), unit_quats())
def test_the_matrix_and_product_are_the_same_bits_on_numpy_scalars(
    a: np.ndarray, b: np.ndarray
) -> None:
    # The functions compute on Python floats for speed; the lockstep runs must stay
    # bit for bit what they were on NumPy's float64 scalars (the same IEEE doubles).
    w, x, y, z = (np.float64(v) for v in a)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    assert quat_to_matrix(a).tobytes() == R.tobytes()
    bw, bx, by, bz = (np.float64(v) for v in b)
    ab = np.array(
        [
            w * bw - x * bx - y * by - z * bz,
            w * bx + x * bw + y * bz - z * by,
            w * by - x * bz + y * bw + z * bx,
            w * bz + x * by - y * bx + z * bw,
        ]
    )
    assert quat_mul(a, b).tobytes() == ab.tobytes()
