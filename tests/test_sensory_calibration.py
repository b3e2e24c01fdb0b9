"""Homographies, the camera calibration and its file, and the pinhole model (no GL)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from jtservo.sensory import InvalidVisionError, SensoryError
from jtservo.sensory.calibration import (
    DEFAULT_GRID,
    CameraCalibration,
    Homography,
    calibrate,
    default_grid,
    fit_homography,
)
from jtservo.sensory.pinhole import PinholeCamera
from jtservo.sim.board import BALL_RADIUS, BOARD_SIZE, BoardScene
from jtservo.sim.camera import RasterCamera

H_TRUE = np.array([[2.0e-3, 1.0e-4, -0.3], [-5.0e-5, -2.1e-3, 0.62], [2.0e-5, -3.0e-5, 1.0]])


@pytest.fixture(scope="module")
def scene() -> BoardScene:
    return BoardScene()


@pytest.fixture(scope="module")
def pinhole(scene: BoardScene) -> PinholeCamera:
    p, R = scene.camera_pose()
    return PinholeCamera(240, 240, scene.camera_fovy, p, R)


def _on_ball_plane(scene: BoardScene, uv: np.ndarray) -> np.ndarray:
    return scene.to_world(np.column_stack((uv, np.full(len(uv), BALL_RADIUS))))


# ----------------------------------------------------------------------------- homography


def test_fit_recovers_a_known_homography() -> None:
    rng = np.random.default_rng(0)
    src = rng.uniform(0.0, 240.0, (30, 2))
    dst = Homography(H_TRUE).apply(src)
    H = fit_homography(src, dst)
    assert np.allclose(H.H, Homography(H_TRUE).H, rtol=1e-8, atol=1e-12)
    assert np.allclose(H.apply(src), dst, atol=1e-10)
    # Exactly four points in general position fix it too.
    four = np.array([(10.0, 10.0), (230.0, 20.0), (220.0, 225.0), (15.0, 200.0)])
    assert np.allclose(
        fit_homography(four, Homography(H_TRUE).apply(four)).H, Homography(H_TRUE).H, atol=1e-9
    )


def test_fit_averages_noise() -> None:
    rng = np.random.default_rng(1)
    src = rng.uniform(0.0, 240.0, (100, 2))
    dst = Homography(H_TRUE).apply(src)
    noisy = fit_homography(src + rng.normal(0.0, 0.1, src.shape), dst)
    err = np.linalg.norm(noisy.apply(src) - dst, axis=1)
    assert err.max() < 1e-3  # m, for 0.1 px of noise at ~2 mm/px


def test_apply_inverse_round_trip_and_scale() -> None:
    H = Homography(5.0 * H_TRUE)  # any scale: stored with H[2, 2] = 1
    assert H.H[2, 2] == 1.0
    pts = np.array([[[0.0, 0.0], [120.0, 60.0]], [[239.0, 5.0], [7.0, 233.0]]])
    assert np.allclose(H.inverse().apply(H.apply(pts)), pts, atol=1e-9)
    assert H.apply(pts).shape == (2, 2, 2)


@pytest.mark.parametrize(
    ("src", "field"),
    [
        ([(0, 0), (1, 0), (0, 1)], "src"),  # three points
        ([(0, 0), (1, 1), (2, 2), (3, 3), (4, 4)], "src"),  # collinear
        ([(0, 0), (1, 0), (2, 0), (0, 1)], "src"),  # three of four collinear
        ([(0, 0), (1, 0), (1, 1), (np.nan, 1)], "src"),
    ],
)
def test_degenerate_fits_raise(src: list[tuple[float, float]], field: str) -> None:
    dst = np.asarray(src, dtype=float) * 2.0 + 1.0
    with pytest.raises(InvalidVisionError) as err:
        fit_homography(src, np.nan_to_num(dst))
    assert err.value.field == field


def test_singular_and_bad_matrices_raise() -> None:
    for H, field in (
        (np.zeros((3, 3)), "H"),
        ([[1, 0, 0], [2, 0, 0], [0, 0, 1]], "H"),
        (np.eye(2), "H"),
        ([[1, 0, 0], [0, math.inf, 0], [0, 0, 1]], "H"),
    ):
        with pytest.raises(InvalidVisionError) as err:
            Homography(np.asarray(H, dtype=float))
        assert err.value.field == field
    with pytest.raises(InvalidVisionError) as err:
        fit_homography([(0, 0), (1, 0), (1, 1), (0, 1)], [(0, 0), (1, 0)])
    assert err.value.field == "dst"


def test_default_grid_covers_the_board_inside_the_rails() -> None:
    g = default_grid()
    assert g.shape == (25, 2) and np.array_equal(g, DEFAULT_GRID)
    assert g[:, 0].min() == -0.25 and g[:, 0].max() == 0.25
    assert g[:, 1].min() == 0.05 and g[:, 1].max() == 0.56
    assert (np.abs(g[:, 0]) + BALL_RADIUS < 0.5 * BOARD_SIZE).all()
    assert (g[:, 1] + BALL_RADIUS < BOARD_SIZE).all()
    with pytest.raises(InvalidVisionError) as err:
        default_grid(1, 5)
    assert err.value.field == "n_u"


# ----------------------------------------------------------------------------- pinhole


def test_pinhole_projects_the_board_camera_axis_to_the_image_centre(
    scene: BoardScene, pinhole: PinholeCamera
) -> None:
    centre = scene.to_world((0.0, 0.5 * BOARD_SIZE, 0.0))
    assert np.allclose(pinhole.project(centre), (120.0, 120.0))
    assert pinhole.depth(centre) == pytest.approx(scene.camera_distance)
    # +u is image right, +v image up (y smaller).
    right = pinhole.project(scene.to_world((0.1, 0.5 * BOARD_SIZE, 0.0)))
    up = pinhole.project(scene.to_world((0.0, 0.5 * BOARD_SIZE + 0.1, 0.0)))
    assert right[0] > 120.0 and right[1] == pytest.approx(120.0)
    assert up[1] < 120.0 and up[0] == pytest.approx(120.0)
    # The top edge of a 240 px image is fovy/2 up from the axis.
    f = pinhole.focal_px
    assert f == pytest.approx(120.0 / math.tan(math.radians(22.5)))
    assert np.isnan(pinhole.project(pinhole.p_world_cam + pinhole.R_world_cam[:, 2])).all()


def test_pinhole_ray_inverts_project(pinhole: PinholeCamera) -> None:
    px = np.array([[0.0, 0.0], [239.5, 10.25], [120.0, 120.0], [33.3, 200.1]])
    d = pinhole.ray(px)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.allclose(pinhole.project(pinhole.p_world_cam + 0.7 * d), px, atol=1e-9)


def test_projected_radius_on_and_off_the_axis(pinhole: PinholeCamera) -> None:
    f = pinhole.focal_px
    on_axis = pinhole.p_world_cam - 0.88 * pinhole.R_world_cam[:, 2]
    expect = f * math.tan(math.asin(BALL_RADIUS / 0.88))
    assert float(pinhole.projected_radius(on_axis, BALL_RADIUS)) == pytest.approx(expect)
    # Off the axis the image is larger (stretched radially): up to 1/cos^1.5.
    off = on_axis + 0.3 * pinhole.R_world_cam[:, 0]
    assert float(pinhole.projected_radius(off, BALL_RADIUS)) > expect
    with pytest.raises(InvalidVisionError) as err:
        pinhole.projected_radius(on_axis, -1.0)
    assert err.value.field == "radius"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"width": 0}, "width"),
        ({"height": 2.5}, "height"),
        ({"fovy_deg": 180.0}, "fovy_deg"),
        ({"fovy_deg": math.nan}, "fovy_deg"),
        ({"p_world_cam": (0.0, 1.0)}, "p_world_cam"),
        ({"R_world_cam": np.diag([1.0, 1.0, -1.0])}, "R_world_cam"),
        ({"R_world_cam": np.eye(2)}, "R_world_cam"),
    ],
)
def test_pinhole_settings_are_checked(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {
        "width": 240,
        "height": 240,
        "fovy_deg": 45.0,
        "p_world_cam": np.zeros(3),
        "R_world_cam": np.eye(3),
    }
    args.update(kwargs)
    with pytest.raises(InvalidVisionError) as err:
        PinholeCamera(**args)  # type: ignore[arg-type]
    assert err.value.field == field
    assert isinstance(err.value, SensoryError) and isinstance(err.value, ValueError)


# ----------------------------------------------------------------------------- calibration


def test_calibrate_with_the_raster_camera_recovers_the_pinhole(
    scene: BoardScene, pinhole: PinholeCamera
) -> None:
    cam = RasterCamera(pinhole)

    def grab(uv: tuple[float, float] | None) -> np.ndarray:
        return cam.grab(None if uv is None else scene.to_world((uv[0], uv[1], BALL_RADIUS)))

    cal = calibrate(grab, source="raster")
    assert (cal.width, cal.height, cal.points, cal.source) == (240, 240, 25, "raster")
    assert cal.rms_px < 0.1
    rng = np.random.default_rng(2)
    uv = np.column_stack((rng.uniform(-0.28, 0.28, 200), rng.uniform(0.02, 0.59, 200)))
    back = cal.image_to_board(pinhole.project(_on_ball_plane(scene, uv)))
    assert np.abs(back - uv).max() < 0.5e-3  # m


def test_calibrate_names_a_grid_point_without_a_ball(
    scene: BoardScene, pinhole: PinholeCamera
) -> None:
    cam = RasterCamera(pinhole)

    def grab(uv: tuple[float, float] | None) -> np.ndarray:
        if uv is None or uv[1] > 0.5:  # the top row is not seen
            return cam.grab(None)
        return cam.grab(scene.to_world((uv[0], uv[1], BALL_RADIUS)))

    with pytest.raises(InvalidVisionError) as err:
        calibrate(grab)
    assert err.value.field == "grid_uv[20]"


def test_packaged_calibration_maps_the_image_to_the_world(
    scene: BoardScene, pinhole: PinholeCamera
) -> None:
    """A world point on the ball's plane, through the ideal pinhole into the image, back
    through the packaged (rendered) calibration to the board and the world."""
    cal = CameraCalibration.packaged()
    assert (cal.width, cal.height, cal.points) == (240, 240, 25)
    assert cal.rms_px < 0.3
    rng = np.random.default_rng(3)
    uv = np.column_stack((rng.uniform(-0.28, 0.28, 300), rng.uniform(0.02, 0.59, 300)))
    p = _on_ball_plane(scene, uv)
    uv_back = cal.image_to_board(pinhole.project(p))
    p_back = _on_ball_plane(scene, uv_back)
    assert np.linalg.norm(p_back - p, axis=1).max() < 2e-3  # m
    # And the board's corners are in view, inside the image.
    h = 0.5 * BOARD_SIZE
    corners = cal.board_to_image([(-h, 0.0), (h, 0.0), (h, BOARD_SIZE), (-h, BOARD_SIZE)])
    assert ((corners > 0.0) & (corners < 240.0)).all()


def test_board_image_board_round_trip() -> None:
    cal = CameraCalibration.packaged()
    uv = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 7), np.linspace(0.0, 0.6, 5)), axis=-1)
    assert np.allclose(cal.image_to_board(cal.board_to_image(uv)), uv, atol=1e-12)


# ----------------------------------------------------------------------------- the file


def _text() -> str:
    return CameraCalibration.packaged().to_toml("a header\nof two lines")


def test_file_round_trip(tmp_path: Path) -> None:
    cal = CameraCalibration.packaged()
    text = _text()
    assert text.startswith("# a header\n# of two lines\n")
    back = CameraCalibration.from_toml(text)
    assert np.array_equal(back.homography.H, cal.homography.H)
    assert (back.width, back.height, back.points, back.rms_px, back.source) == (
        cal.width,
        cal.height,
        cal.points,
        cal.rms_px,
        cal.source,
    )
    path = tmp_path / "cal.toml"
    cal.save(path)
    assert np.array_equal(CameraCalibration.load(path).homography.H, cal.homography.H)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda t: t.replace("width_px = 240\n", ""), "width_px"),
        (lambda t: t.replace("points = 25\n", ""), "points"),
        (lambda t: t.replace("width_px = 240", "width_px = 24.5"), "width_px"),
        (lambda t: t.replace("points = 25", "points = 3"), "points"),
        (lambda t: t.replace("rms_residual_px = ", "rms_residual_px = nan #"), "rms_residual_px"),
        (lambda t: t.replace("source = ", "source = 3 #"), "source"),
        (lambda t: t + "colour = 1\n", "colour"),
        (
            lambda t: t.replace("image_to_board = [", "image_to_board = [[1.0, 2.0],"),
            "image_to_board",
        ),
        (
            lambda t: t.replace("image_to_board = [\n  [", "image_to_board = [\n  [1.0, "),
            "image_to_board[0]",
        ),
        (lambda t: t.replace("source =", "source"), "calibration_file"),
    ],
)
def test_bad_files_name_the_key(edit: object, field: str) -> None:
    with pytest.raises(InvalidVisionError) as err:
        CameraCalibration.from_toml(edit(_text()))  # type: ignore[operator]
    assert err.value.field == field


def test_nan_and_singular_matrices_in_the_file() -> None:
    text = _text()
    lines = text.splitlines()
    i = next(k for k, x in enumerate(lines) if x.startswith("image_to_board"))
    nan_row = lines.copy()
    nan_row[i + 2] = "  [0.0, nan, 1.0],"
    with pytest.raises(InvalidVisionError) as err:
        CameraCalibration.from_toml("\n".join(nan_row))
    assert err.value.field == "image_to_board[1][1]"
    singular = lines[: i + 1] + ["  [1.0, 0.0, 0.0],", "  [2.0, 0.0, 0.0],", "  [0.0, 0.0, 1.0],"]
    singular += lines[i + 4 :]
    with pytest.raises(InvalidVisionError) as err:
        CameraCalibration.from_toml("\n".join(singular))
    assert err.value.field == "image_to_board"
    assert "singular" in err.value.problem


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InvalidVisionError) as err:
        CameraCalibration.load(tmp_path / "none.toml")
    assert err.value.field == "calibration_file"
