"""``--viewer``: the arm live in MuJoCo's viewer, under a real X server (Xvfb), with a
screenshot of its window; and the refusals where it cannot show."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jtservo.cli import EXIT_BAD_INPUT, main

XVFB = shutil.which("Xvfb")


@pytest.fixture
def display():
    """An Xvfb display of its own (skipped where Xvfb is not installed: apt xvfb)."""
    if XVFB is None:
        pytest.skip("no Xvfb here (Debian: apt-get install xvfb)")
    for n in range(91, 120):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            break
    server = subprocess.Popen(
        [XVFB, f":{n}", "-screen", "0", "800x600x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 10.0
    while not Path(f"/tmp/.X11-unix/X{n}").exists():
        if time.monotonic() > deadline or server.poll() is not None:
            server.kill()
            pytest.fail("Xvfb did not start")
        time.sleep(0.05)
    try:
        yield f":{n}"
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.mark.slow
def test_the_viewer_shows_the_arm_at_real_time(display, tmp_path):
    from PIL import ImageGrab

    env = os.environ | {"DISPLAY": display, "MUJOCO_GL": "glfw"}
    t0 = time.monotonic()
    run = subprocess.Popen(
        [sys.executable, "-m", "jtservo", "move", "--offset", "0", "0", "0.05", "--viewer",
         "--json", "--out", str(tmp_path / "out")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    blank = ImageGrab.grab(xdisplay=display)
    colours, shot = _shots(display, run)
    wall = time.monotonic() - t0
    out, err = run.communicate()
    assert run.returncode == 0, err[-2000:]
    from PIL import Image

    Image.fromarray(shot).save(tmp_path / "viewer.png")
    # An empty X screen is one colour; MuJoCo's scene (the arm, its shading, the floor's
    # checker, the sky) hundreds.
    assert len(np.unique(np.asarray(blank.convert("RGB")).reshape(-1, 3), axis=0)) <= 2
    assert colours > 200, colours
    # Paced: the 2 s motion took at least its simulated time on the wall clock.
    import json

    (step,) = json.loads(out)["steps"]
    assert wall >= step["t_end_s"] - step["t_start_s"]


def _shots(display: str, run: subprocess.Popen[str]) -> tuple[int, np.ndarray]:
    """The screenshot of the most colours taken while ``run`` runs."""
    from PIL import ImageGrab

    best: tuple[int, np.ndarray] = (0, np.zeros((1, 1, 3), np.uint8))
    while run.poll() is None:
        try:
            shot = np.asarray(ImageGrab.grab(xdisplay=display).convert("RGB"))
        except OSError:  # a grab while a window maps or unmaps: the next one
            time.sleep(0.1)
            continue
        colours = len(np.unique(shot.reshape(-1, 3), axis=0))
        if colours > best[0]:
            best = (colours, shot)
        time.sleep(0.25)
    return best


@pytest.mark.slow
def test_the_viewer_shows_a_real_time_run_from_the_plants_process(display, tmp_path):
    env = os.environ | {"DISPLAY": display, "MUJOCO_GL": "glfw"}
    run = subprocess.Popen(
        [sys.executable, "-m", "jtservo", "run", "--realtime", "--duration", "3", "--viewer",
         "--json", "--out", str(tmp_path / "out")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    colours, _ = _shots(display, run)
    _, err = run.communicate()
    assert run.returncode == 0, err[-2000:]
    assert colours > 200, colours


def test_the_viewer_is_refused_where_it_cannot_show(capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = str(tmp_path / "o")
    assert main(["move", "--offset", "0", "0", "0.05", "--viewer", "--out", out]) == EXIT_BAD_INPUT
    assert "--viewer: no display" in capsys.readouterr().err
    monkeypatch.setenv("DISPLAY", ":0")
    argv = ["move", "--offset", "0", "0", "0.05", "--connect", "tcp/127.0.0.1:9", "--viewer"]
    assert main([*argv, "--credentials", str(tmp_path / "c.toml")]) == EXIT_BAD_INPUT
    assert "--viewer: not with --connect" in capsys.readouterr().err
    assert not (tmp_path / "o" / "run.mcap").exists()
