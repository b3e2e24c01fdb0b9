"""The seed's ball-catching scene (§4.2, Figures 6–8): board, pins, ball, cup, chute, camera."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.experiments.catch_judge import ball_in_cup
from jtservo.robot import k1607
from jtservo.robot.spec import NJ
from jtservo.sim.board import (
    BALL,
    BALL_INERTIA,
    BALL_MASS,
    BALL_RADIUS,
    BOARD_CAMERA,
    BOARD_SIZE,
    BOTTOM_MARGIN,
    CUP_DEPTH,
    CUP_INNER_DIAMETER,
    DEFAULT_PIN_COUNT,
    GRAVITY,
    PIN_CLEARANCE,
    RELEASE_STRIP,
    RELEASE_V,
    BoardScene,
    PinLayout,
    add_cup,
)
from jtservo.sim.plant import Plant
from jtservo.sim.scenes import InvalidSceneError

HALF = 0.5 * BOARD_SIZE
EMPTY = BoardScene(pins=PinLayout.empty())


def _model(scene: BoardScene) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = scene.bare_spec().compile()
    return model, mujoco.MjData(model)


def _free_gaps(layout: PinLayout) -> tuple[float, float]:
    """Smallest free space between two pins, and between a pin and a side, m."""
    p, r = layout.positions, layout.radius
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    d[np.diag_indices(len(p))] = np.inf
    return float(d.min() - 2.0 * r), float((HALF - np.abs(p[:, 0]) - r).min())


# ----------------------------------------------------------------------------- building


def test_scene_compiles_alone_with_its_parts() -> None:
    scene = BoardScene()
    model, data = _model(scene)
    names = {model.geom(i).name for i in range(model.ngeom)}
    assert {"board", "rail_left", "rail_right", "rail_top", "ball", "floor"} <= names
    assert {"chute_floor", "chute_left", "chute_right", "chute_stop"} <= names
    assert sum(n.startswith("pin") for n in names) == len(scene.pins) == DEFAULT_PIN_COUNT
    assert model.camera(BOARD_CAMERA).id >= 0
    # The board frame: origin at the bottom-edge centre, v up the slope at the tilt.
    mujoco.mj_forward(model, data)
    site = model.site("board").id
    np.testing.assert_allclose(data.site_xpos[site], scene.edge_centre, atol=1e-12)
    R = data.site_xmat[site].reshape(3, 3)
    np.testing.assert_allclose(R, scene.rotation, atol=1e-9)
    assert math.degrees(math.asin(R[2, 1])) == pytest.approx(scene.tilt_deg)
    assert R[0, 1] > 0.0  # rises away from the arm
    np.testing.assert_allclose(R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # u: arm's right
    assert abs(scene.corners[0, 2] - scene.corners[1, 2]) < 1e-12  # bottom edge level


def test_scene_compiles_with_the_arm_and_the_ball_rolls() -> None:
    plant = Plant(k1607.spec(), scene=BoardScene())
    model = plant.model
    assert model.nu == NJ
    assert int(model.joint(BALL).qposadr[0]) == NJ  # the arm's joints stay first
    ball = model.body(BALL).id
    start = plant.data.xpos[ball].copy()
    q0 = plant.q
    plant.step(400)  # 0.2 s
    assert plant.q.shape == (NJ,)
    assert np.linalg.norm(plant.data.xpos[ball] - start) > 0.01  # rolling down
    assert np.abs(plant.q - q0).max() < 0.5  # the unpowered arm sags but nothing blew up
    # The ready tool point is just short of the board's bottom edge, a little below it.
    tool = k1607.nominal(with_gripper=True).pose(k1607.spec().ready_q)[0]
    edge = BoardScene().origin
    assert 0.1 < edge[0] - tool[0] < 0.3 and 0.0 < edge[2] - tool[2] < 0.1


def test_ball_is_a_regulation_ping_pong_ball() -> None:
    model, _ = _model(EMPTY)
    body = model.body(BALL)
    assert body.mass[0] == pytest.approx(0.0027)
    assert 2.0 * model.geom(BALL).size[0] == pytest.approx(0.040)
    # A thin shell: I = 2/3 m r², not the solid ball's 2/5.
    np.testing.assert_allclose(body.inertia, [BALL_INERTIA] * 3)
    assert BALL_INERTIA == pytest.approx(2.0 / 3.0 * BALL_MASS * BALL_RADIUS**2)
    assert model.jnt_type[model.joint(BALL).id] == mujoco.mjtJoint.mjJNT_FREE


def test_no_pin_roll_takes_about_one_second() -> None:
    """About 15 vision updates at 66.7 ms (the seed's rate) with no pins."""
    model, data = _model(EMPTY)
    EMPTY.place_ball(model, data, 0.0, RELEASE_V)
    roll = EMPTY.roll(model, data)
    assert roll.outcome == "exit"
    assert roll.time == pytest.approx(1.0, abs=0.1)
    assert roll.exit_u == pytest.approx(0.0, abs=1e-6)
    # A hollow ball rolling without slip: a = (3/5)·g·sinθ; the air and the rolling
    # friction slow it a little (a solid ball's 5/7 would be 8 % faster).
    a = 0.6 * GRAVITY * math.sin(math.radians(EMPTY.tilt_deg))
    ideal = math.sqrt(2.0 * RELEASE_V / a)
    assert ideal < roll.time < 1.03 * ideal
    assert -roll.exit_velocity[1] == pytest.approx(a * ideal, rel=0.04)


# ----------------------------------------------------------------------------- pins


def test_fig7_layout_is_on_the_board_with_passable_gaps() -> None:
    layout = PinLayout.fig7()
    assert len(layout) == DEFAULT_PIN_COUNT and layout.name == "fig7"
    p, r = layout.positions, layout.radius
    assert np.all(np.abs(p[:, 0]) + r <= HALF)
    assert np.all(p[:, 1] >= BOTTOM_MARGIN) and np.all(p[:, 1] <= BOARD_SIZE - RELEASE_STRIP)
    pin_gap, side_gap = _free_gaps(layout)
    assert pin_gap >= PIN_CLEARANCE and side_gap >= PIN_CLEARANCE
    # The model's pins are the layout's, standing on the board.
    scene = BoardScene(pins=layout)
    model, data = _model(scene)
    mujoco.mj_forward(model, data)
    for i, (u, v) in enumerate(p):
        g = model.geom(f"pin{i}")
        assert g.size[0] == pytest.approx(r)
        np.testing.assert_allclose(
            data.geom_xpos[g.id], scene.to_world((u, v, 0.5 * scene.pin_height)), atol=1e-12
        )


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5, 6, 7])
def test_random_layouts_keep_their_rules(seed: int) -> None:
    layout = PinLayout.random(seed)
    assert len(layout) == DEFAULT_PIN_COUNT
    p, r = layout.positions, layout.radius
    assert np.all(np.abs(p[:, 0]) + r <= HALF)
    assert np.all(p[:, 1] >= BOTTOM_MARGIN)
    assert np.all(p[:, 1] <= BOARD_SIZE - RELEASE_STRIP)  # the release strip is clear
    pin_gap, side_gap = _free_gaps(layout)
    assert pin_gap >= PIN_CLEARANCE - 1e-12 and side_gap >= PIN_CLEARANCE - 1e-12


def test_random_layouts_are_reproducible_from_a_seed() -> None:
    a, b = PinLayout.random(42), PinLayout.random(42)
    assert a == b and hash(a) == hash(b)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a != PinLayout.random(43)
    assert not a.positions.flags.writeable
    dense = PinLayout.random(7, n=30, radius=0.003, clearance=0.042)
    assert len(dense) == 30 and dense == PinLayout.random(7, n=30, radius=0.003, clearance=0.042)


def test_too_many_pins_is_refused() -> None:
    with pytest.raises(InvalidSceneError) as exc:
        PinLayout.random(0, n=200)
    assert exc.value.field == "n"


def test_layout_files_round_trip(tmp_path: Path) -> None:
    layout = PinLayout.random(3, n=5)
    path = tmp_path / "five.toml"
    path.write_text(layout.to_toml(), encoding="utf-8")
    back = PinLayout.load(path)
    assert back == layout and back.name == layout.name


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("radius_m = 0.005\n[[pin]]\nu = 0.0\nv = 0.2\n[[pin]]\nu = 0.0\nv = 0.607\n", "pin[1].v"),
        ("radius_m = 0.005\n[[pin]]\nu = 0.31\nv = 0.2\n", "pin[0].u"),
        ("radius_m = 0.005\n[[pin]]\nu = 0.0\nv = 0.2\n[[pin]]\nu = 0.005\nv = 0.2\n", "pin[1]"),
        ("radius_m = 0.005\n[[pin]]\nu = 'left'\nv = 0.2\n", "pin[0].u"),
        ("radius_m = 0.005\n[[pin]]\nu = 0.0\n", "pin[0]"),
        ("radius_m = 0.005\n[[pin]]\nu = 0.0\nv = 0.2\nw = 1\n", "pin[0]"),
        ("radius_m = -1\n", "radius_m"),
        ("[[pin]]\nu = 0.0\nv = 0.2\n", "radius_m"),
        ("radius_m = 0.005\npins = 3\n", "pin file"),
        ("radius_m = = 0.005\n", "pin file"),
    ],
)
def test_bad_layout_files_are_rejected_naming_the_field(
    tmp_path: Path, text: str, field: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InvalidSceneError) as exc:
        PinLayout.load(path)
    assert exc.value.field == field
    assert isinstance(exc.value, InvalidInputError)


def test_missing_layout_file_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(InvalidSceneError, match="does not exist") as exc:
        PinLayout.load(tmp_path / "nope.toml")
    assert exc.value.field == "pin file"


def test_pins_scatter_the_exit() -> None:
    """The same release on different layouts leaves at different places (the benchmark
    measures the spread: ``benchmarks/board_exits.py``)."""
    exits = []
    for seed in range(4):
        scene = BoardScene(pins=PinLayout.random(seed), chute=False)
        model, data = _model(scene)
        scene.place_ball(model, data, 0.0, RELEASE_V, (0.0, -0.05))
        roll = scene.roll(model, data)
        assert roll.outcome == "exit"
        exits.append(roll.exit_u)
    assert np.ptp(exits) > 0.05


# ----------------------------------------------------------------------------- releases


def test_releases_are_reproducible_and_within_their_ranges() -> None:
    scene = BoardScene()
    model, data = _model(scene)
    seen = set()
    for seed in range(40):
        rel = scene.release(model, data, seed)
        assert scene.release(model, data, seed) == rel
        lo, hi = scene.release_u_range
        assert lo <= rel.u <= hi and rel.v == RELEASE_V
        across, down = rel.velocity[0], -rel.velocity[1]
        assert scene.release_speed_range[0] <= down <= scene.release_speed_range[1]
        assert abs(across) <= scene.release_lateral_speed
        p, v = scene.ball_state(model, data)
        np.testing.assert_allclose(p, [rel.u, RELEASE_V, BALL_RADIUS], atol=1e-12)
        np.testing.assert_allclose(v, [across, -down, 0.0], atol=1e-12)
        seen.add(round(rel.u, 9))
    assert len(seen) == 40
    # A generator continues its stream; the same stream gives the same releases.
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    assert [scene.release(model, data, g1) for _ in range(3)] == [
        scene.release(model, data, g2) for _ in range(3)
    ]


def test_a_released_ball_rolls_off_the_bottom_edge() -> None:
    scene = BoardScene()
    model, data = _model(scene)
    scene.release(model, data, 11)
    roll = scene.roll(model, data)
    assert roll.outcome == "exit"
    assert abs(roll.exit_u) < HALF and roll.exit_velocity[1] < 0.0
    assert 0.5 < roll.time < 6.0


def test_a_ball_can_leave_a_board_without_rails_by_its_side() -> None:
    scene = BoardScene(pins=PinLayout.empty(), rails=False, chute=False)
    model, data = _model(scene)
    scene.place_ball(model, data, 0.25, 0.4, (0.6, 0.0))
    assert scene.roll(model, data).outcome == "lost"


# ----------------------------------------------------------------------------- cup


def _cup_model() -> tuple[BoardScene, mujoco.MjModel, mujoco.MjData]:
    scene = BoardScene(chute=False)
    spec = scene.bare_spec()
    add_cup(spec, spec.worldbody, pos=(0.8, 0.0, 0.3))  # standalone, fixed to the world
    model = spec.compile()
    return scene, model, mujoco.MjData(model)


def test_cup_has_a_three_inch_bore() -> None:
    _, model, data = _cup_model()
    mujoco.mj_forward(model, data)
    walls = [i for i in range(model.ngeom) if model.geom(i).name.startswith("cup_wall")]
    assert len(walls) == 24
    # Distance from the axis to each wall's inner face: the bore's radius.
    inner = [np.hypot(*model.geom_pos[i][:2]) - model.geom_size[i][0] for i in walls]
    np.testing.assert_allclose(2.0 * np.array(inner), CUP_INNER_DIAMETER, atol=1e-12)
    assert CUP_INNER_DIAMETER == pytest.approx(3 * 0.0254)
    bore = model.site("cup_bore")
    assert 2.0 * bore.size[0] == pytest.approx(0.0762)
    assert 2.0 * bore.size[1] == pytest.approx(CUP_DEPTH)
    assert model.body("cup").mass[0] == pytest.approx(0.05)


@pytest.mark.parametrize(("dx", "height"), [(0.0, 0.05), (0.012, 0.10)])
def test_a_ball_dropped_into_a_stationary_cup_settles_inside(dx: float, height: float) -> None:
    _, model, data = _cup_model()
    qa, da = int(model.joint(BALL).qposadr[0]), int(model.joint(BALL).dofadr[0])
    data.qpos[qa : qa + 3] = [0.8 + dx, 0.0, 0.3 + CUP_DEPTH + BALL_RADIUS + height]
    mujoco.mj_forward(model, data)
    assert not ball_in_cup(model, data)
    for _ in range(4000):  # 2 s
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    assert ball_in_cup(model, data)
    assert np.linalg.norm(data.qvel[da : da + 3]) < 5e-3  # at rest, bar contact jitter
    assert data.qpos[qa + 2] == pytest.approx(0.3 + BALL_RADIUS, abs=1e-3)  # on the base


def test_cup_attaches_to_a_body_in_its_frame() -> None:
    spec = BoardScene(chute=False).bare_spec()
    holder = spec.worldbody.add_body(name="holder", pos=[0.5, 0.2, 0.4])
    c = math.sqrt(0.5)
    add_cup(spec, holder, pos=(0.0, 0.0, 0.1), quat=(c, c, 0.0, 0.0))  # axis along −y
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    site = model.site("cup").id
    np.testing.assert_allclose(data.site_xpos[site], [0.5, 0.2, 0.5], atol=1e-12)
    np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3)[:, 2], [0, -1, 0], atol=1e-12)


# ----------------------------------------------------------------------------- chute


def test_the_chute_carries_a_ball_back_onto_the_board() -> None:
    scene = BoardScene()
    assert scene.chute_slope_deg > 3.0
    model, data = _model(scene)
    qa = int(model.joint(BALL).qposadr[0])
    data.qpos[qa : qa + 3] = scene.chute_mouth
    mujoco.mj_forward(model, data)
    on_board_at = None
    for _ in range(6000):  # 3 s
        mujoco.mj_step(model, data)
        p, _ = scene.ball_state(model, data)
        if abs(p[0]) < HALF and 0.0 < p[1] < BOARD_SIZE and abs(p[2] - BALL_RADIUS) < 2e-3:
            on_board_at = (float(data.time), p.copy())
            break
    assert on_board_at is not None, "the ball never reached the board"
    t, p = on_board_at
    assert 0.5 < t < 2.0  # it rolled down the chute first
    assert p[1] > 0.4  # near the top
    roll = scene.roll(model, data)
    assert roll.outcome == "exit"  # and then down the board


# ----------------------------------------------------------------------------- camera


def _project(
    model: mujoco.MjModel, data: mujoco.MjData, p: np.ndarray, w: int, h: int
) -> np.ndarray:
    """Pixel (column, row) of world point p in the board camera (pinhole)."""
    cam = model.camera(BOARD_CAMERA).id
    R = data.cam_xmat[cam].reshape(3, 3)
    pc = R.T @ (np.asarray(p) - data.cam_xpos[cam])
    f = 0.5 * h / math.tan(math.radians(model.cam_fovy[cam]) / 2.0)
    return np.array([0.5 * w + f * pc[0] / -pc[2], 0.5 * h - f * pc[1] / -pc[2]])


def test_camera_pose_and_the_whole_board_in_view() -> None:
    scene = BoardScene()
    model, data = _model(scene)
    mujoco.mj_forward(model, data)
    cam = model.camera(BOARD_CAMERA).id
    p, R = scene.camera_pose()
    np.testing.assert_allclose(data.cam_xpos[cam], p, atol=1e-12)
    np.testing.assert_allclose(data.cam_xmat[cam].reshape(3, 3), R, atol=1e-9)
    assert R[:, 2] @ scene.rotation[:, 2] == pytest.approx(1.0)  # looks along −n
    w, h = 320, 240
    px = np.array([_project(model, data, c, w, h) for c in scene.corners])
    assert np.all(px[:, 0] > 10) and np.all(px[:, 0] < w - 10)
    assert np.all(px[:, 1] > 10) and np.all(px[:, 1] < h - 10)
    # Image right is +u, image up is +v.
    assert px[1, 0] > px[0, 0] and px[3, 1] < px[0, 1]


_RENDER_CHECK = textwrap.dedent(
    """
    import json, math
    import mujoco, numpy as np
    from jtservo.sim.board import BOARD_CAMERA, BOARD_SIZE, BoardScene, PinLayout

    def project(model, data, p, w, h):
        cam = model.camera(BOARD_CAMERA).id
        R = data.cam_xmat[cam].reshape(3, 3)
        pc = R.T @ (np.asarray(p) - data.cam_xpos[cam])
        f = 0.5 * h / math.tan(math.radians(model.cam_fovy[cam]) / 2.0)
        return int(round(0.5 * w + f * pc[0] / -pc[2])), int(round(0.5 * h - f * pc[1] / -pc[2]))

    out = {}
    # A bare board: every point of a grid over it is seen as the board.
    scene = BoardScene(pins=PinLayout.empty(), chute=False)
    model = scene.bare_spec().compile(); data = mujoco.MjData(model)
    scene.place_ball(model, data, 0.0, -0.5)  # out of the way, below the board
    with mujoco.Renderer(model, 240, 320) as r:
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=BOARD_CAMERA)
        seg = r.render()
    board = model.geom("board").id
    hits = 0; grid = 0
    for u in np.linspace(-0.28, 0.28, 5):
        for v in np.linspace(0.02, BOARD_SIZE - 0.02, 5):
            c, row = project(model, data, scene.to_world((u, v, 0.0)), 320, 240)
            grid += 1
            hits += int(seg[row, c, 0] == board and seg[row, c, 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    out["grid"] = grid; out["board_hits"] = hits
    out["board_fraction"] = float(np.mean(seg[..., 0] == board))
    # The default scene: the ball shows where it is, white on the green board.
    scene = BoardScene()
    model = scene.bare_spec().compile(); data = mujoco.MjData(model)
    scene.place_ball(model, data, 0.1, 0.3)
    with mujoco.Renderer(model, 240, 320) as r:
        r.update_scene(data, camera=BOARD_CAMERA)
        rgb = r.render().astype(float)
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=BOARD_CAMERA)
        seg = r.render()
    c, row = project(model, data, scene.to_world((0.1, 0.3, 0.02)), 320, 240)
    out["ball_seen"] = bool(seg[row, c, 0] == model.geom("ball").id)
    out["ball_pixels"] = int(np.sum(seg[..., 0] == model.geom("ball").id))
    out["ball_brightness"] = float(rgb[row, c].mean())
    out["board_brightness"] = float(rgb[row + 20, c].mean())
    print("RESULT" + json.dumps(out))
    """
)


def test_camera_renders_the_board_and_the_ball() -> None:
    """Rendered offscreen in a child process, so that MuJoCo's GL back end (EGL unless
    MUJOCO_GL says otherwise) is chosen before mujoco is imported."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    try:
        run = subprocess.run(
            [sys.executable, "-c", _RENDER_CHECK],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    except subprocess.TimeoutExpired:
        pytest.skip("offscreen rendering did not finish in 120 s")
    lines = [x for x in run.stdout.splitlines() if x.startswith("RESULT")]
    if run.returncode != 0 or not lines:
        tail = (run.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"offscreen rendering unavailable (MUJOCO_GL={env['MUJOCO_GL']}): {tail}")
    out = json.loads(lines[0][len("RESULT") :])
    assert out["board_hits"] == out["grid"]
    assert out["board_fraction"] > 0.35
    assert out["ball_seen"] and out["ball_pixels"] > 50  # about 12 px across
    assert out["ball_brightness"] > out["board_brightness"] + 80


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"tilt_deg": 0.0}, "tilt_deg"),
        ({"tilt_deg": 60.0}, "tilt_deg"),
        ({"tilt_deg": float("nan")}, "tilt_deg"),
        ({"edge_centre": (0.9, 0.0)}, "edge_centre"),
        ({"edge_centre": (0.9, float("inf"), 0.5)}, "edge_centre[1]"),
        ({"yaw_deg": 270.0}, "yaw_deg"),
        ({"pins": [(0.0, 0.2)]}, "pins"),
        ({"pin_height": 0.015}, "pin_height"),
        ({"rails": 1}, "rails"),
        ({"floor_z": 0.6}, "floor_z"),
        ({"ball_friction": 0.0}, "ball_friction"),
        ({"ball_solref": (0.02, -0.1)}, "ball_solref[1]"),
        ({"camera_distance": 0.1}, "camera_distance"),
        ({"camera_fovy": 170.0}, "camera_fovy"),
        ({"release_u_range": (-0.1, 0.3)}, "release_u_range[1]"),
        ({"release_u_range": (0.1, -0.1)}, "release_u_range"),
        ({"release_speed_range": (-0.1, 0.1)}, "release_speed_range[0]"),
        ({"release_lateral_speed": 2.0}, "release_lateral_speed"),
        ({"tilt_deg": 40.0}, "chute_inlet"),  # the chute would run uphill
    ],
)
def test_bad_scene_settings_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(InvalidSceneError) as exc:
        BoardScene(**kwargs)
    assert exc.value.field == field


def test_a_steep_board_without_its_chute_is_allowed() -> None:
    scene = BoardScene(tilt_deg=40.0, chute=False)
    model, _ = _model(scene)
    assert model.ngeom > 0


def test_contact_time_constant_is_checked_against_the_step() -> None:
    with pytest.raises(InvalidSceneError) as exc:
        BoardScene(ball_solref=(0.0008, 0.07)).bare_spec(timestep=0.0005)
    assert exc.value.field == "ball_solref[0]"
    spec = BoardScene().bare_spec()
    with pytest.raises(InvalidSceneError) as exc:
        add_cup(spec, spec.worldbody, solref=(0.0005, 0.2))
    assert exc.value.field == "solref[0]"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"inner_diameter": 0.03}, "inner_diameter"),
        ({"depth": 0.0}, "depth"),
        ({"segments": 4}, "segments"),
        ({"mass": -1.0}, "mass"),
        ({"pos": (0.0, 0.0)}, "pos"),
        ({"quat": (0.0, 0.0, 0.0, 0.0)}, "quat"),
    ],
)
def test_bad_cup_settings_name_the_field(kwargs: dict, field: str) -> None:
    spec = BoardScene().bare_spec()
    with pytest.raises(InvalidSceneError) as exc:
        add_cup(spec, spec.worldbody, **kwargs)
    assert exc.value.field == field
