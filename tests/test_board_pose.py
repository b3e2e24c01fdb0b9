"""The taught board pose (seed §4.2): the rigid fit, its file, and a simulated teach."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jtservo.experiments.teach import (
    DEFAULT_MARKS,
    HandSettings,
    InvalidTeachError,
    _critical_damping,
    check_marks,
    grip_rotation,
    teach_board,
)
from jtservo.robot import k1607
from jtservo.sensory.board_pose import GRIPPER_TIP_RADIUS, BoardPose, BoardPoseError
from jtservo.sim.board import BoardScene
from jtservo.spatial import quat_to_matrix

SETTINGS = settings(max_examples=60, deadline=None)
MARKS = np.array(DEFAULT_MARKS)
finite = st.floats(-1.0, 1.0, allow_nan=False)


def _rotation(q: tuple[float, float, float, float]) -> np.ndarray:
    v = np.array(q)
    assume(np.linalg.norm(v) > 0.1)
    return quat_to_matrix(v / np.linalg.norm(v))


def _surface(R: np.ndarray, o: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return np.column_stack((uv, np.zeros(len(uv)))) @ R.T + o


@pytest.fixture(scope="module")
def truth() -> BoardScene:
    return BoardScene()


@pytest.fixture()
def pose(truth: BoardScene) -> BoardPose:
    pts = _surface(truth.rotation, truth.origin, MARKS)
    return BoardPose.from_points(pts, MARKS, source="exact test points")


# --------------------------------------------------------------------------- the fit


@SETTINGS
@given(
    st.tuples(finite, finite, finite, finite),
    st.tuples(finite, finite, finite),
    st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(0.0, 0.6)), min_size=3, max_size=5),
)
def test_from_points_recovers_an_exact_pose(q, origin, marks) -> None:
    R, o, uv = _rotation(q), np.array(origin), np.array(marks)
    c = uv - uv.mean(axis=0)
    assume(np.linalg.svd(c, compute_uv=False)[1] / math.sqrt(len(uv)) > 0.03)
    pose = BoardPose.from_points(_surface(R, o, uv), uv, up=None)
    np.testing.assert_allclose(pose.R_world_board, R, atol=1e-9)
    np.testing.assert_allclose(pose.origin, o, atol=1e-9)
    assert pose.residual < 1e-9
    # to_board inverts to_world, and the marks land on the surface (n = 0).
    uvn = pose.to_board(pose.points)
    np.testing.assert_allclose(uvn[:, :2], uv, atol=1e-9)
    np.testing.assert_allclose(pose.to_world(uvn), pose.points, atol=1e-12)


@SETTINGS
@given(
    st.tuples(finite, finite, finite, finite),
    st.lists(st.tuples(finite, finite, st.floats(0.3, 1.0)), min_size=3, max_size=3),
)
def test_the_round_tip_correction_is_exact(q, tilts) -> None:
    """Tool points r (d + n) above the touches, for any tool axes facing the board."""
    R, o = _rotation(q), np.array([0.9, 0.1, 0.5])
    n = R[:, 2]
    d = []
    for a, b, down in tilts:  # an axis with a component `down` into the board
        t = np.array([a, b, 0.0]) @ R.T
        t -= (t @ n) * n
        v = t - down * n
        d.append(v / np.linalg.norm(v))
    D = np.array(d)
    s = _surface(R, o, MARKS)
    p = s + GRIPPER_TIP_RADIUS * (D + n)
    pose = BoardPose.from_points(p, MARKS, tool_axes=D, up=None)
    np.testing.assert_allclose(pose.R_world_board, R, atol=1e-9)
    np.testing.assert_allclose(pose.origin, o, atol=1e-9)
    np.testing.assert_allclose(pose.points, s, atol=1e-9)


def test_a_vertical_tool_on_a_tilted_board_sits_r_one_minus_cos_above_it(truth) -> None:
    """The module docstring's numbers: 0.82 mm above, 8.0 mm down the slope."""
    d = np.array([0.0, 0.0, -1.0])
    p = truth.to_world((0.0, 0.1, 0.0)) + GRIPPER_TIP_RADIUS * (d + truth.rotation[:, 2])
    _, v, h = truth.to_board(p)
    th = math.radians(truth.tilt_deg)
    assert h == pytest.approx(GRIPPER_TIP_RADIUS * (1.0 - math.cos(th)), abs=1e-12)
    assert 0.1 - v == pytest.approx(GRIPPER_TIP_RADIUS * math.sin(th), abs=1e-12)
    assert 1e3 * h == pytest.approx(0.82, abs=0.01)


def test_surface_offset_moves_the_origin_along_n(truth) -> None:
    n = truth.rotation[:, 2]
    pts = _surface(truth.rotation, truth.origin, MARKS) + 0.025 * n
    pose = BoardPose.from_points(pts, MARKS, surface_offset=0.025)
    np.testing.assert_allclose(pose.origin, truth.origin, atol=1e-12)


def test_errors_against_the_truth(pose, truth) -> None:
    e = pose.errors(truth.origin, truth.rotation)
    assert e["origin_error_mm"] < 1e-9 and e["angle_error_deg"] < 1e-6
    assert pose.tilt_deg == pytest.approx(truth.tilt_deg, abs=1e-9)


@pytest.mark.parametrize(
    ("points", "marks", "field", "words"),
    [
        (
            [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]],
            [[0, 0], [0.1, 0], [0.2, 0.0]],
            "marks_uv",
            "collinear",
        ),
        (
            [[0, 0, 0], [0.1, 0, 0], [0.2, 0.001, 0]],
            [[0, 0], [0.1, 0], [0.2, 0.1]],
            "points_world",
            "collinear",
        ),
        (
            [[0, 0, 0], [np.nan, 0, 0], [0.2, 0.1, 0]],
            [[0, 0], [0.1, 0], [0.2, 0.1]],
            "points_world[1]",
            "finite",
        ),
        (
            [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]],
            [[0, 0], [0.1, 0], [0, np.inf]],
            "marks_uv[2]",
            "finite",
        ),
        ([[0, 0, 0], [0.1, 0, 0]], [[0, 0], [0.1, 0]], "points_world", "shape"),
        ([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 0], [0.1, 0]], "marks_uv", "shape"),
        ([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 0], [0.1, 0], [0, 0.2]], "marks_uv[", "apart"),
        # Swapped mirror order: spacings agree, the normal points down.
        (
            [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]],
            [[0, 0], [0, 0.1], [0.1, 0]],
            "points_world",
            "mirror",
        ),
    ],
)
def test_from_points_rejects_bad_points_naming_the_field(points, marks, field, words) -> None:
    with pytest.raises(BoardPoseError) as info:
        BoardPose.from_points(points, marks)
    assert info.value.field.startswith(field)
    assert words in str(info.value)
    assert isinstance(info.value, ValueError)  # an InvalidInputError


def test_from_points_rejects_a_tip_that_does_not_face_the_board(truth) -> None:
    pts = _surface(truth.rotation, truth.origin, MARKS)
    up = np.tile(truth.rotation[:, 2], (3, 1))
    with pytest.raises(BoardPoseError) as info:
        BoardPose.from_points(pts, MARKS, tool_axes=up)
    assert info.value.field.startswith("tool_axes[")
    with pytest.raises(BoardPoseError, match="tool_axes"):
        BoardPose.from_points(pts, MARKS, tool_axes=2.0 * up)


def test_the_dataclass_checks_its_rotation(pose) -> None:
    with pytest.raises(BoardPoseError, match="R_world_board"):
        BoardPose(pose.origin, 1.01 * pose.R_world_board, pose.points, pose.marks)
    with pytest.raises(BoardPoseError, match="R_world_board"):
        BoardPose(pose.origin, -pose.R_world_board, pose.points, pose.marks)
    assert not pose.origin.flags.writeable


# --------------------------------------------------------------------------- the file


def test_toml_round_trip(pose, tmp_path: Path) -> None:
    back = BoardPose.from_toml(pose.to_toml())
    for name in ("origin", "R_world_board", "points", "marks"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pose, name))
    assert back.residual == pose.residual and back.source == pose.source
    path = pose.write(tmp_path / "pose.toml", "# a header\n")
    again = BoardPose.load(path)
    np.testing.assert_array_equal(again.R_world_board, pose.R_world_board)
    assert path.read_text().startswith("# a header\n")


def _without(text: str, key: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.startswith(key))


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda t: _without(t, "origin_m"), "origin_m"),
        (lambda t: _without(t, "residual_m"), "residual_m"),
        (lambda t: t.replace("origin_m = [", "origin_m = [[", 1), "(file)"),
        (lambda t: "extra_key = 1\n" + t, "extra_key"),
        (lambda t: t.replace("origin_m = [", "origin_m = [1.0, ", 1), "origin_m"),
        (lambda t: t.replace("    [", "    [2.0, 0.0, 0.0],  # ", 1), "R_world_board"),
        (lambda t: t.replace("world_m = [", 'world_m = ["a", ', 1), "point[0].world_m"),
        (lambda t: t.replace("mark_uv_m", "mark_uv", 1), "point[0].mark_uv_m"),
    ],
)
def test_load_errors_name_the_key(pose, tmp_path: Path, edit, key) -> None:
    path = tmp_path / "board_pose.toml"
    path.write_text(edit(pose.to_toml()))
    with pytest.raises(BoardPoseError) as info:
        BoardPose.load(path)
    assert info.value.key == key
    assert info.value.field == f"board_pose.toml: {key}"


def test_a_non_rotation_in_the_file_is_refused(pose) -> None:
    text = pose.to_toml()
    R = pose.R_world_board
    row = "    [" + ", ".join(repr(float(x)) for x in R[0]) + "],"
    bad = "    [" + ", ".join(repr(float(1.1 * x)) for x in R[0]) + "],"
    assert row in text
    with pytest.raises(BoardPoseError) as info:
        BoardPose.from_toml(text.replace(row, bad), "f.toml")
    assert info.value.key == "R_world_board" and "not a rotation" in str(info.value)


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(BoardPoseError) as info:
        BoardPose.load(tmp_path / "nope.toml")
    assert info.value.key == "(file)" and "does not exist" in str(info.value)


def test_the_packaged_file_agrees_with_the_default_board(truth) -> None:
    pose = BoardPose.default()
    assert BoardPose.default_path().name == "board_pose.toml"
    e = pose.errors(truth.origin, truth.rotation)
    assert e["origin_error_mm"] < 3.0
    assert e["angle_error_deg"] < 1.0
    assert pose.residual < 0.002
    np.testing.assert_allclose(pose.marks, MARKS)
    assert "teach_board" in pose.source
    assert BoardPose.default_path().read_text().startswith("# The board pose, taught")


# --------------------------------------------------------------------------- teaching


def test_the_hand_is_critically_damped_in_every_mode() -> None:
    rng = np.random.default_rng(3)
    J = rng.normal(size=(6, 7))
    A = rng.normal(size=(7, 7))
    M = A @ A.T + 7 * np.eye(7)
    K = np.array([1500.0, 1500, 1500, 50, 50, 50])
    D = _critical_damping(J, M, K)
    Lam = np.linalg.inv(J @ np.linalg.solve(M, J.T))
    np.testing.assert_allclose(D, D.T, atol=1e-9 * np.abs(D).max())
    # Modes of Λ ẍ + K x = 0: K φ = ω² Λ φ; each has damping 2 ω (ratio 1).
    w, V = np.linalg.eig(np.linalg.solve(Lam, np.diag(K)))
    for k in range(6):
        phi = np.real(V[:, k])
        ratio = (phi @ D @ phi) / (phi @ Lam @ phi) / (2.0 * math.sqrt(np.real(w[k])))
        assert ratio == pytest.approx(1.0, rel=1e-6)


def test_default_marks_are_on_the_board_clear_of_pins_and_in_reach(truth) -> None:
    R = grip_rotation(truth, HandSettings().tool_pitch_deg)
    np.testing.assert_array_equal(check_marks(truth, DEFAULT_MARKS, R), MARKS)


@pytest.mark.parametrize(
    ("mark", "words"),
    [
        ((0.0, 0.15), "pin 14"),  # the brief's first guess: on the pin at (0.02, 0.118)
        ((0.29, 0.05), "not fit on the board"),
        ((0.0, 0.53), "cannot reach"),
    ],
)
def test_bad_marks_are_refused_before_anything_moves(truth, mark, words) -> None:
    R = grip_rotation(truth, HandSettings().tool_pitch_deg)
    with pytest.raises(InvalidTeachError) as info:
        check_marks(truth, [*DEFAULT_MARKS[:2], mark], R)
    assert info.value.field == "marks[2]" and words in str(info.value)


def test_hand_settings_are_checked() -> None:
    with pytest.raises(InvalidTeachError, match="integral_s"):
        HandSettings(integral_s=0.01)
    with pytest.raises(InvalidTeachError, match="hover_m"):
        HandSettings(hover_m=0.05, approach_m=0.04)


@pytest.mark.slow
def test_a_simulated_teach_finds_the_board_and_the_arm_never_falls(truth, tmp_path) -> None:
    res = teach_board(truth, seed=1)
    assert res.origin_error_mm < 2.0
    assert res.angle_error_deg < 0.5
    assert res.pose.residual < 0.0015
    assert all(p.placement_error_mm < 1.0 for p in res.points)
    assert all(p.contact_force_n > 0.1 for p in res.points)  # it rested on the board
    # Float mode held the arm: it never dropped below the ready pose's tool point by
    # more than the brakes' sag, and barely moved when let go in the air.
    p_ready, _ = k1607.nominal(with_gripper=True).pose(k1607.spec().ready_q)
    assert res.tool_z_min_m > p_ready[2] - 0.01
    assert res.tool_sag_max_mm < 10.0
    assert max(p.release_drift_mm for p in res.points) < 5.0
    assert res.sim_s < 40.0
    assert "seed=1" in res.pose.source
    assert res.header().startswith("# The board pose, taught")
    back = BoardPose.load(res.write(tmp_path / "taught.toml"))
    np.testing.assert_array_equal(back.origin, res.pose.origin)
