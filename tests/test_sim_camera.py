"""The simulated board camera: MuJoCo's renderer against the pinhole and the fast mode."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is first imported

from collections.abc import Iterator
from dataclasses import dataclass, replace

import mujoco
import numpy as np
import pytest

from jtservo.sensory import InvalidVisionError
from jtservo.sensory.calibration import CameraCalibration
from jtservo.sensory.image import DEFAULT_LEVEL, locate, polygon_mask
from jtservo.sim.board import BALL, BALL_RADIUS, BOARD_SIZE, BoardScene, PinLayout
from jtservo.sim.camera import (
    BallShading,
    RasterCamera,
    RenderedCamera,
    calibrate_scene,
    hide_ball,
    pinhole_of,
)

#: Frames of the same field are one video frame apart: 1/30 s, in 0.5 ms steps.
FRAME_STEPS = 67


@dataclass
class Rig:
    scene: BoardScene
    model: mujoco.MjModel
    data: mujoco.MjData
    camera: RenderedCamera


def _rig(scene: BoardScene, width: int = 240, height: int = 240) -> Rig:
    model = scene.bare_spec().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    try:
        camera = RenderedCamera(model, width=width, height=height)
        camera.grab(data)
    except Exception as exc:  # no GL back end on this machine
        pytest.skip(f"offscreen rendering unavailable: {type(exc).__name__}: {exc}")
    return Rig(scene, model, data, camera)


@pytest.fixture(scope="module")
def clear() -> Iterator[Rig]:
    """The default scene's board and camera, without pins and chute."""
    rig = _rig(replace(BoardScene(), pins=PinLayout.empty(), chute=False))
    yield rig
    rig.camera.close()


@pytest.fixture(scope="module")
def default() -> Iterator[Rig]:
    """The default scene, pins, chute and all."""
    rig = _rig(BoardScene())
    yield rig
    rig.camera.close()


def _ball(rig: Rig) -> np.ndarray:
    return np.array(rig.data.xpos[rig.model.body(BALL).id])


def test_pinhole_from_the_model_is_the_scene_camera(clear: Rig) -> None:
    cam = clear.camera.pinhole(clear.data)
    p, R = clear.scene.camera_pose()
    assert (cam.width, cam.height, cam.fovy_deg) == (240, 240, clear.scene.camera_fovy)
    assert np.allclose(cam.p_world_cam, p) and np.allclose(cam.R_world_cam, R)
    with pytest.raises(InvalidVisionError) as err:
        pinhole_of(clear.model, clear.data, "nope", 240, 240)
    assert err.value.field == "camera"
    with pytest.raises(InvalidVisionError) as err:
        pinhole_of(clear.model, mujoco.MjData(clear.model), "board_camera", 9, 9)
    assert err.value.field == "data"  # before mj_forward


def test_rendered_images_are_upright_grey(clear: Rig) -> None:
    clear.scene.place_ball(clear.model, clear.data, 0.2, 0.5)  # right, near the top
    img = clear.camera.grab(clear.data)
    assert img.dtype == np.uint8 and img.shape == (240, 240)
    hide_ball(clear.scene, clear.model, clear.data)
    c = locate(clear.camera.grab(clear.data), img, DEFAULT_LEVEL)
    assert c.valid and c.x_px > 160 and c.y_px < 80  # row 0 is the top


@pytest.mark.parametrize("size", [(240, 240), (320, 200)])
def test_projection_agrees_with_the_render(clear: Rig, size: tuple[int, int]) -> None:
    """The ball placed over the board: the centroid of the rendered ball (against the
    empty board) is the pinhole's projection of its centre within 0.5 px."""
    w, h = size
    camera = clear.camera if size == (240, 240) else RenderedCamera(clear.model, width=w, height=h)
    try:
        pinhole = camera.pinhole(clear.data)
        hide_ball(clear.scene, clear.model, clear.data)
        empty = camera.grab(clear.data)
        worst = 0.0
        for u in (-0.27, 0.0, 0.27):
            for v in (0.03, 0.3, 0.58):
                clear.scene.place_ball(clear.model, clear.data, u, v)
                c = locate(empty, camera.grab(clear.data), DEFAULT_LEVEL)
                assert c.valid
                e = np.hypot(*(np.array([c.x_px, c.y_px]) - pinhole.project(_ball(clear))))
                worst = max(worst, float(e))
        assert worst < 0.5
    finally:
        if camera is not clear.camera:
            camera.close()


def test_rendered_calibration_reproduces_the_packaged_file(clear: Rig) -> None:
    cal = calibrate_scene(BoardScene())  # the default: rendered 240 x 240
    packaged = CameraCalibration.packaged()
    # (Loose enough for another GL implementation's rasterization.)
    assert cal.rms_px == pytest.approx(packaged.rms_px, abs=0.1)
    grid = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 5), np.linspace(0.0, 0.6, 5)), -1)
    assert np.abs(cal.board_to_image(grid) - packaged.board_to_image(grid)).max() < 0.15  # px


def _roll_positions(rig: Rig, seed: int) -> list[np.ndarray]:
    """Ball centres 1/30 s apart along a roll from a random release to the bottom edge."""
    mujoco.mj_resetData(rig.model, rig.data)
    mujoco.mj_forward(rig.model, rig.data)
    rig.scene.release(rig.model, rig.data, seed)
    out = [_ball(rig)]
    while rig.scene.to_board(out[-1])[1] > -0.03 and len(out) < 60:
        for _ in range(FRAME_STEPS):
            mujoco.mj_step(rig.model, rig.data)
        out.append(_ball(rig))
    return out


def test_fast_mode_sees_the_roll_as_the_renderer_does(default: Rig) -> None:
    """Pairs of images 1/30 s apart along a roll (a slow start, pins, bounces, the
    exit): the fast mode's centroid (:meth:`RasterCamera.fast`, no GL at all: the
    model's camera and lights, a uniform board) is the rendered camera's within 1 px,
    and they agree on which pairs show a ball."""
    raster = RasterCamera.fast(default.model, default.data)
    cal = CameraCalibration.packaged()
    m, h = 0.005, 0.5 * BOARD_SIZE - 0.005
    corners = [(-h, m), (h, m), (h, BOARD_SIZE - m), (-h, BOARD_SIZE - m)]
    roi = polygon_mask(240, 240, cal.board_to_image(corners))
    qa = int(default.model.joint(BALL).qposadr[0])
    worst, pairs = 0.0, 0
    for seed in (0,):  # 55 frames; more seeds (6 give 258 pairs) agree within 0.52 px
        pos = _roll_positions(default, seed)
        rendered = []
        for p in pos:
            default.data.qpos[qa : qa + 3] = p
            mujoco.mj_forward(default.model, default.data)
            rendered.append(default.camera.grab(default.data))
        fast = [raster.grab(p) for p in pos]
        for k in range(len(pos) - 1):
            a = locate(rendered[k], rendered[k + 1], DEFAULT_LEVEL, roi)
            b = locate(fast[k], fast[k + 1], DEFAULT_LEVEL, roi)
            assert a.valid == b.valid, k
            if a.valid:
                worst = max(worst, float(np.hypot(a.x_px - b.x_px, a.y_px - b.y_px)))
                pairs += 1
    assert pairs > 40
    assert worst < 1.0


def test_matching_measures_the_render_and_restores_the_ball(default: Rig) -> None:
    default.scene.place_ball(default.model, default.data, 0.1, 0.2, (0.0, -0.3))
    before = default.data.qpos.copy(), default.data.qvel.copy()
    raster = RasterCamera.matching(default.camera, default.model, default.data)
    assert np.array_equal(default.data.qpos, before[0])
    assert np.array_equal(default.data.qvel, before[1])
    assert 120 <= raster.board_gray <= 200
    assert raster.ball_gray == 255  # the lit top saturates
    assert raster.background is not None and not raster.background.flags.writeable
    assert isinstance(raster.shading, BallShading)
    # The rendered ball and the raster's agree inside the rim.
    img = default.camera.grab(default.data).astype(int)
    fake = raster.grab(_ball(default)).astype(int)
    c = raster.pinhole.project(_ball(default))
    r = float(raster.pinhole.projected_radius(_ball(default), BALL_RADIUS))
    rows, cols = np.mgrid[0:240, 0:240]
    inner = np.hypot(cols + 0.5 - c[0], rows + 0.5 - c[1]) < r - 1.5
    assert np.abs(img - fake)[inner].max() <= 6


def test_raster_camera_draws_the_silhouette(clear: Rig) -> None:
    raster = RasterCamera.for_scene(clear.scene)
    empty = raster.grab(None)
    assert empty.dtype == np.uint8 and (empty == raster.board_gray).all()
    p = clear.scene.to_world((0.15, 0.2, BALL_RADIUS))
    img = raster.grab(p)
    ink = (img.astype(float) - raster.board_gray) / (raster.ball_gray - raster.board_gray)
    r = float(raster.pinhole.projected_radius(p, BALL_RADIUS))
    assert ink.sum() == pytest.approx(np.pi * r**2, rel=0.01)
    c = locate(empty, img, DEFAULT_LEVEL)
    assert np.hypot(*(np.array([c.x_px, c.y_px]) - raster.pinhole.project(p))) < 0.15
    # Behind the camera or far outside the view: nothing.
    behind = raster.pinhole.p_world_cam + raster.pinhole.R_world_cam[:, 2]
    assert np.array_equal(raster.grab(behind), empty)
    assert np.array_equal(raster.grab(p + 5.0 * raster.pinhole.R_world_cam[:, 0]), empty)
    # capture() reads the ball from the data.
    clear.scene.place_ball(clear.model, clear.data, 0.15, 0.2)
    assert np.array_equal(raster.capture(clear.model, clear.data), img)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"board_gray": 256}, "board_gray"),
        ({"ball_gray": -1}, "ball_gray"),
        ({"radius": 0.0}, "radius"),
        ({"supersample": 0}, "supersample"),
        ({"background": np.zeros((10, 10), np.uint8)}, "background"),
    ],
)
def test_raster_settings_are_checked(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(InvalidVisionError) as err:
        RasterCamera.for_scene(BoardScene(), **kwargs)
    assert err.value.field == field


def test_rendered_camera_settings_and_close(clear: Rig) -> None:
    with pytest.raises(InvalidVisionError) as err:
        RenderedCamera(clear.model, camera="nope")
    assert err.value.field == "camera"
    with pytest.raises(InvalidVisionError) as err:
        RenderedCamera(clear.model, width=10_000)
    assert err.value.field == "width"
    with RenderedCamera(clear.model, width=64, height=48) as cam:
        assert cam.grab(clear.data).shape == (48, 64)
    with pytest.raises(InvalidVisionError):
        cam.grab(clear.data)


def test_no_ball_shadow_with_the_arm_in_the_scene() -> None:
    """The arm's spot light casts shadows; the camera renders none, so the centroid of
    a pair stays on the ball (with shadows it moved 2–3 px toward them)."""
    from jtservo.robot import k1607
    from jtservo.sim.plant import Plant

    scene = BoardScene()
    plant = Plant(k1607.spec(), scene=scene)
    model, data = plant.model, plant.data
    mujoco.mj_forward(model, data)
    body = model.body(BALL).id
    try:
        camera = RenderedCamera(model)
    except Exception as exc:  # no GL back end on this machine
        pytest.skip(f"offscreen rendering unavailable: {type(exc).__name__}: {exc}")
    with camera:
        pinhole = camera.pinhole(data)
        for u, v in ((0.0, 0.3), (-0.2, 0.1)):
            scene.place_ball(model, data, u, v)
            a, pa = camera.grab(data), np.array(data.xpos[body])
            scene.place_ball(model, data, u + 0.01, v - 0.03)
            b, pb = camera.grab(data), np.array(data.xpos[body])
            c = locate(a, b, DEFAULT_LEVEL)
            mid = pinhole.project(0.5 * (pa + pb))
            assert c.valid and np.hypot(c.x_px - mid[0], c.y_px - mid[1]) < 0.5


@pytest.mark.parametrize(
    ("name", "period_s", "frame_s", "latency_s"),
    [("fast camera", 0.0167, 0.0083, 0.0326), ("seed timing", 0.0667, 0.0333, 0.103)],
)
def test_a_ball_cut_by_the_region_near_the_edge_is_placed_from_its_far_end(
    name: str, period_s: float, frame_s: float, latency_s: float
) -> None:
    """A roll into the region's bottom edge (30 mm above the board's), imaged by the
    fast raster camera: the cut blobs' centroids ride up the slope by 10 mm and more,
    their far ends place the ball within 6 mm (the uncut samples: within 4 mm)."""
    from jtservo.sensory.processes import ImageProcessing, load_calibration
    from jtservo.sensory.settings import VisionSettings
    from jtservo.sensory.world_model import CutBlobCentre

    scene = BoardScene()
    model = scene.bare_spec().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    camera = RasterCamera.fast(model, data)
    vision = VisionSettings(
        update_period_s=period_s, frame_interval_s=frame_s, readout_s=frame_s, latency_s=latency_s
    )
    ip = ImageProcessing(vision)
    ip.setup()
    calib = load_calibration(vision)
    accel = 0.6 * 9.80665 * np.sin(np.radians(scene.tilt_deg))
    worst_centroid, worst_cut, worst_uncut, cuts = 0.0, 0.0, 0.0, 0
    for speed0, u in ((0.6, 0.0), (1.0, 0.2), (1.4, -0.3)):
        cut = CutBlobCentre()
        t, v, speed = 0.0, 0.35, speed0
        while v > -0.01:  # sampled every update period, down past the edge
            half = speed * frame_s / 2  # the two exposures either side of the mid time
            a = camera.grab(scene.to_world((u, v + half, BALL_RADIUS)))
            b = camera.grab(scene.to_world((u, v - half, BALL_RADIUS)))
            c = locate(
                a, b, vision.threshold, ip.roi, vision.min_pixels, rank=ip.v_map, edge=ip.edge
            )
            if c.valid:
                v_c = float(calib.image_to_board(np.array([c.x_px, c.y_px]))[1])
                far = float(calib.image_to_board(np.array([c.far_x_px, c.far_y_px]))[1])
                got = cut.centre_v(t, v_c, far, c.clipped)
                if c.clipped:
                    cuts += 1
                    worst_centroid = max(worst_centroid, abs(v_c - v))
                    worst_cut = max(worst_cut, abs(got - v))
                else:
                    worst_uncut = max(worst_uncut, abs(got - v))
            t += period_s
            v -= speed * period_s + 0.5 * accel * period_s**2
            speed += accel * period_s
    assert cuts >= 3, name
    assert worst_centroid > 0.010, (name, worst_centroid)
    assert worst_cut < 0.006, (name, worst_cut)
    assert worst_uncut < 0.004, (name, worst_uncut)
