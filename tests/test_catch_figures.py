"""Catch figures (one trial's paths, a run's outcomes) and the simulation video recorder."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is first imported

from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.figures.catch import catch_paths, catch_summary, exit_point
from jtservo.sim.board import BoardScene, PinLayout
from jtservo.sim.video import MissingDependencyError, VideoRecorder

try:
    import imageio_ffmpeg
except ImportError:  # the video tests skip; the figures do not need it
    imageio_ffmpeg = None

needs_ffmpeg = pytest.mark.skipif(imageio_ffmpeg is None, reason="imageio-ffmpeg not installed")
PNG = b"\x89PNG\r\n\x1a\n"


def synthetic_paths(board: BoardScene, n: int = 400) -> dict[str, np.ndarray]:
    """A ball rolling down the board and off its edge at about t = 1 s, a cup moving
    across under it, and a goal updated every 20 ticks (world m, 2.5 ms ticks)."""
    t = 0.0025 * np.arange(n)
    u = 0.05 + 0.08 * np.sin(2.0 * t)
    v = 0.58 - 0.58 * t**2  # off the edge (v < 0) just after t = 1 s
    n_ = np.where(v < 0.0, -0.5 * 9.8 * np.maximum(t - 1.0, 0.0) ** 2, 0.02)
    ball = board.to_world(np.column_stack([u, v, n_]))
    cup_u = 0.12 * (1.0 - np.exp(-3.0 * t))
    mouth = board.to_world(np.column_stack([cup_u, np.full(n, -0.05), np.full(n, -0.05)]))
    goal = mouth[::20] + np.array([0.0, 0.01, 0.0])
    return {"t": t, "ball": ball, "mouth": mouth, "goal_t": t[::20], "goal": goal}


def report(strategy: str, caught: int, misses: dict[str, int], no_exit: int = 0) -> dict:
    n = caught + sum(misses.values())
    from jtservo.experiments.catch_judge import wilson

    return {
        "strategy": strategy,
        "trials": n,
        "caught": caught,
        "catch_rate": caught / n,
        "ci95": list(wilson(caught, n)),
        "misses": misses,
        "no_exit": no_exit,
    }


# ------------------------------------------------------------------- figures


def test_paths_figure_writes_png(tmp_path: Path) -> None:
    board = BoardScene(pins=PinLayout.random(3, 10))
    out = catch_paths(synthetic_paths(board), board, tmp_path / "paths.png", title="trial 3")
    assert out == tmp_path / "paths.png"
    data = out.read_bytes()
    assert data.startswith(PNG) and len(data) > 20_000


def test_paths_figure_without_goal_or_exit(tmp_path: Path) -> None:
    # A ball stuck on the board (no exit) and no goal log still draws.
    board = BoardScene()
    p = synthetic_paths(board, n=100)
    del p["goal"], p["goal_t"]
    out = catch_paths(p, board, tmp_path / "stuck.png")
    assert out.read_bytes().startswith(PNG)


def test_exit_point_interpolates_the_crossing() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0])
    uv = np.array([[0.0, 0.2], [0.1, 0.1], [0.3, -0.1], [0.4, -0.3]])
    hit = exit_point(t, uv)
    assert hit is not None
    t_exit, at, k = hit
    assert t_exit == pytest.approx(1.5)
    np.testing.assert_allclose(at, [0.2, 0.0])
    assert k == 2
    assert exit_point(t, np.abs(uv)) is None


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"ball": np.zeros((5, 3))}, "paths['ball']"),
        ({"mouth": np.full((400, 3), np.nan)}, "paths['mouth']"),
        ({"t": np.zeros(0), "ball": np.zeros((0, 3)), "mouth": np.zeros((0, 3))}, "paths['t']"),
        ({"goal_t": np.zeros(3)}, "paths['goal_t']"),
    ],
)
def test_paths_figure_rejects_bad_paths(tmp_path: Path, change: dict, field: str) -> None:
    board = BoardScene()
    paths = {**synthetic_paths(board), **change}
    with pytest.raises(InvalidInputError) as err:
        catch_paths(paths, board, tmp_path / "bad.png")
    assert err.value.field == field
    assert not (tmp_path / "bad.png").exists()


def test_summary_figure_one_and_several_reports(tmp_path: Path) -> None:
    one = report("gain-schedule", 41, {"late": 5, "overshoot": 2, "bounced out": 1, "other": 1})
    out = catch_summary(one, tmp_path / "one.png")
    assert out.read_bytes().startswith(PNG)
    two = report("fixed-gain", 30, {"late": 12, "overshoot": 5, "bounced out": 2}, no_exit=2)
    out = catch_summary([one, two], tmp_path / "two.png", title="strategies")
    data = out.read_bytes()
    assert data.startswith(PNG) and len(data) > 10_000


def test_summary_figure_rejects_bad_reports(tmp_path: Path) -> None:
    with pytest.raises(InvalidInputError) as err:
        catch_summary([], tmp_path / "x.png")
    assert err.value.field == "report"
    bad = report("a", 1, {"late": 1})
    del bad["misses"]
    with pytest.raises(InvalidInputError) as err:
        catch_summary([report("b", 2, {}), bad], tmp_path / "x.png")
    assert err.value.field == "report[1].misses"


# ------------------------------------------------------------------- video


@pytest.fixture(scope="module")
def board_model() -> tuple[mujoco.MjModel, mujoco.MjData]:
    # A 2.5 ms physics step: one step is one controller tick.
    model = BoardScene(pins=PinLayout.empty(), chute=False).bare_spec(0.0025).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _recorder(model: mujoco.MjModel, data: mujoco.MjData, path: Path, **kw: Any) -> VideoRecorder:
    try:
        return VideoRecorder(model, data, path, **kw)
    except Exception as exc:  # no GL on this machine: not this module's failure
        if "GL" in type(exc).__name__ or "gl" in str(exc).lower():
            pytest.skip(f"offscreen rendering unavailable: {type(exc).__name__}: {exc}")
        raise


@needs_ffmpeg
def test_video_writes_the_expected_frames(tmp_path: Path, board_model: tuple) -> None:
    model, data = board_model
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)  # the renderer draws the poses mj_forward computes
    path = tmp_path / "roll.mp4"
    # 48 ticks of 2.5 ms (0 to 0.1175 s) at 100 frames/s: frames at 0, 10, …, 110 ms.
    with _recorder(model, data, path, fps=100, width=160, height=120) as rec:
        for _ in range(48):
            rec(data.time, None)
            mujoco.mj_step(model, data)
        assert rec.frames == 12
    assert rec.close() == (path, 12)  # closing again changes nothing
    frames = imageio_ffmpeg.read_frames(str(path))
    meta = next(frames)
    assert tuple(meta["size"]) == (160, 120)
    assert meta["fps"] == pytest.approx(100.0)
    images = [np.frombuffer(f, np.uint8).reshape(120, 160, 3) for f in frames]
    assert len(images) == 12
    assert images[0].std() > 5.0  # a picture, not a blank frame


@needs_ffmpeg
def test_video_repeats_frames_over_a_skip_and_slows_down(
    tmp_path: Path, board_model: tuple
) -> None:
    model, data = board_model
    path = tmp_path / "skip.mp4"
    with _recorder(model, data, path, fps=20, width=32, height=16, slowdown=2.0) as rec:
        rec(0.0, None)  # frame 0
        rec(0.01, None)  # before frame 1 (at 25 ms: 40 frames per simulated second)
        rec(0.1, None)  # frames 1-4 (the last render repeated)
        assert rec.frames == 5
    assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 5


@needs_ffmpeg
def test_video_named_camera_and_no_frames(tmp_path: Path, board_model: tuple) -> None:
    model, data = board_model
    rec = _recorder(model, data, tmp_path / "cam.mp4", camera="board_camera", width=64, height=48)
    frame = rec.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0  # the board camera sees the board
    assert rec.close() == (tmp_path / "cam.mp4", 0)
    assert not (tmp_path / "cam.mp4").exists()
    with pytest.raises(InvalidInputError) as err:
        rec(0.0, None)
    assert err.value.field == "recorder"


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"fps": 0}, "fps"),
        ({"fps": -30}, "fps"),
        ({"fps": float("nan")}, "fps"),
        ({"width": 8}, "width"),
        ({"width": 161}, "width"),
        ({"height": 10_000}, "height"),
        ({"camera": "nope"}, "camera"),
        ({"distance": 0.0}, "distance"),
        ({"elevation": 120.0}, "elevation"),
        ({"lookat": (0.0, 1.0)}, "lookat"),
        ({"slowdown": 0.0}, "slowdown"),
    ],
)
def test_video_rejects_bad_arguments(
    tmp_path: Path, board_model: tuple, kw: dict, field: str
) -> None:
    model, data = board_model
    with pytest.raises(InvalidInputError) as err:
        VideoRecorder(model, data, tmp_path / "x.mp4", **kw)
    assert err.value.field == field


def test_video_rejects_a_missing_folder(tmp_path: Path, board_model: tuple) -> None:
    model, data = board_model
    with pytest.raises(InvalidInputError) as err:
        VideoRecorder(model, data, tmp_path / "no" / "x.mp4")
    assert err.value.field == "path"


def test_video_without_imageio_ffmpeg(
    tmp_path: Path, board_model: tuple, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import raises ImportError
    model, data = board_model
    with pytest.raises(MissingDependencyError, match=r"pip install 'jtservo\[video\]'"):
        VideoRecorder(model, data, tmp_path / "x.mp4", width=32, height=16)
