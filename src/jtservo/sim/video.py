"""Videos of a simulation: MuJoCo's offscreen renderer into an H.264 MP4.

:class:`VideoRecorder` is a ``(t, plant)`` callable for
:attr:`jtservo.system.LockstepSystem.recorders` (called every controller tick): each
time the simulated time passes the next frame's time it renders the scene and hands the
frame to ffmpeg (through ``imageio-ffmpeg``, which ships its own ffmpeg binary). By
default a free camera gives a 3/4 view of the board, its bottom edge and the cup, from
behind the arm on the chute's side; a named model camera (``board_camera``, say) can be used
instead.

Headless machines: MuJoCo's GL back end is chosen when ``mujoco`` is first imported, so
an environment variable set here would come too late (``jtservo.sim`` imports mujoco).
The renderer is built through :func:`jtservo.sim.camera._egl_if_headless`, which falls
back to EGL when no display is present; or set ``MUJOCO_GL=egl`` before starting Python.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from pathlib import Path
from types import TracebackType
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from jtservo.exceptions import InvalidInputError, JtservoError
from jtservo.sim.camera import _egl_if_headless

#: The default free camera: looking at a point between the board's bottom edge (centre
#: (0.95, 0, 0.55) m) and the cup's start near the arm's ready tool point (about
#: (0.72, 0, 0.51) m), from 1.3 m away on the chute's side (+y), 60° round from behind the
#: arm and 40° down: the whole board, its bottom edge and the cup are in view, and the
#: arm, to the right, does not hide the cup.
DEFAULT_LOOKAT = (0.85, 0.0, 0.5)
DEFAULT_DISTANCE = 1.3
DEFAULT_AZIMUTH = -60.0
DEFAULT_ELEVATION = -40.0
#: The smallest frame side accepted, px (a macroblock of H.264; smaller shows nothing).
MIN_SIZE = 16


class MissingDependencyError(JtservoError, ImportError):
    """An optional package needed for this feature is not installed."""


def _import_imageio_ffmpeg() -> Any:
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise MissingDependencyError(
            "VideoRecorder writes MP4 files with imageio-ffmpeg, which is not installed: "
            "pip install 'jtservo[video]'"
        ) from exc
    return imageio_ffmpeg


def _number(field: str, value: object, lo: float, hi: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidInputError(field, repr(value), f"a number, {lo:g} to {hi:g} {unit}".rstrip())
    x = float(value)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise InvalidInputError(field, f"{x:g} {unit}".rstrip(), f"{lo:g} to {hi:g} {unit}")
    return x


def _size(field: str, value: object, most: int) -> int:
    allowed = (
        f"an even integer, {MIN_SIZE} to {most} px (the model's offscreen buffer, "
        f"model.vis.global_.off{field})"
    )
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidInputError(field, repr(value), allowed)
    n = int(value)
    # Even: H.264 in yuv420p halves the colour resolution in both directions.
    if not (MIN_SIZE <= n <= most) or n % 2:
        raise InvalidInputError(field, f"{n} px", allowed)
    return n


class VideoRecorder:
    """Records a simulation as an H.264 MP4, one rendered frame every 1/``fps`` s.

    Frame ``k`` shows the scene at the first call with ``t ≥ t0 + k / (fps ×
    slowdown)`` s, where ``t0`` is the first call's time: video time runs at simulated
    time (divided by ``slowdown``). Called every controller tick (2.5 ms), the frame is
    at most one tick late; if a call skips several frame times, the frame is repeated
    for each, so the video's clock stays with the simulation's.

    Args:
        model: the model to render (its ``vis.global_.offwidth/offheight`` bound the
            frame size).
        data: the data to render (the plant's; read at each frame, after the controller
            tick and before that tick's physics step).
        path: the MP4 to write (its folder must exist).
        fps: frames per second of the video, 1 to 240.
        width, height: frame size, px: even, 16 up to the model's offscreen buffer.
        camera: a model camera's name, or None for the free camera below.
        lookat: the free camera's target, world (x, y, z) m.
        distance: the free camera's distance from ``lookat``, m, 0.05 to 50.
        azimuth: the free camera's heading, deg, −360 to 360 (MuJoCo's: 0 looks along
            world +x, 90 along +y).
        elevation: the free camera's pitch, deg, −90 to 90 (negative: looking down).
        slowdown: slow motion: one second of simulation lasts ``slowdown`` seconds of
            video, 0.01 to 100 (the ball's 1 s roll is easier to follow at 2–4).
        quality: ffmpeg's quality, 0 (worst) to 10 (best; imageio-ffmpeg's scale).
        shadows: whether lights cast shadows (the arm's spot light does). Off by
            default: with software GL (Mesa llvmpipe, a headless machine without a GPU)
            the shadow pass makes a frame 3–4 times as slow, and the view reads well
            without it.

    Attributes:
        frames: frames written so far.
        path: the MP4's path.

    Raises:
        InvalidInputError: an argument is out of range or an unknown camera (``field``
            names it).
        MissingDependencyError: imageio-ffmpeg is not installed.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        path: str | Path,
        fps: float = 30,
        width: int = 640,
        height: int = 480,
        camera: str | None = None,
        lookat: ArrayLike = DEFAULT_LOOKAT,
        distance: float = DEFAULT_DISTANCE,
        azimuth: float = DEFAULT_AZIMUTH,
        elevation: float = DEFAULT_ELEVATION,
        slowdown: float = 1.0,
        quality: float = 7.0,
        shadows: bool = False,
    ) -> None:
        self.fps = _number("fps", fps, 1.0, 240.0, "frames/s")
        self.width = _size("width", width, int(model.vis.global_.offwidth))
        self.height = _size("height", height, int(model.vis.global_.offheight))
        self.slowdown = _number("slowdown", slowdown, 0.01, 100.0, "")
        self.quality = _number("quality", quality, 0.0, 10.0, "")
        if not isinstance(shadows, bool):
            raise InvalidInputError("shadows", repr(shadows), "True or False")
        out = Path(path)
        if not out.parent.is_dir():
            raise InvalidInputError("path", f"'{out}': no folder '{out.parent}'", "an MP4 path")
        self.path = out
        self.camera = camera
        self._cam: mujoco.MjvCamera | str
        if camera is not None:
            try:
                model.camera(camera)
            except KeyError:
                names = [model.camera(i).name for i in range(model.ncam)]
                raise InvalidInputError("camera", repr(camera), f"None or one of {names}") from None
            self._cam = camera
        else:
            try:
                target = np.asarray(lookat, dtype=np.float64).reshape(3)
            except (TypeError, ValueError):
                raise InvalidInputError("lookat", repr(lookat), "(x, y, z), world m") from None
            if not np.all(np.isfinite(target)):
                raise InvalidInputError("lookat", repr(lookat), "finite (x, y, z), world m")
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = target
            cam.distance = _number("distance", distance, 0.05, 50.0, "m")
            cam.azimuth = _number("azimuth", azimuth, -360.0, 360.0, "deg")
            cam.elevation = _number("elevation", elevation, -90.0, 90.0, "deg")
            self._cam = cam
        self._ffmpeg = _import_imageio_ffmpeg()
        self.model = model
        self.data = data
        with _egl_if_headless():
            self._renderer: mujoco.Renderer | None = mujoco.Renderer(model, self.height, self.width)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._writer: Generator[None, bytes | None, None] | None = None
        self._t0: float | None = None
        self.frames = 0

    # ----------------------------------------------------------------- recording

    def _due(self, t: float) -> int:
        """How many frame times have come by simulated time ``t``, s (frame 0 at t0)."""
        assert self._t0 is not None
        # A little slack (1e-9 of a frame): a frame time that falls on a tick (k/fps =
        # j × 2.5 ms) must count at that tick despite rounding.
        return math.floor((t - self._t0) * self.fps * self.slowdown + 1e-9) + 1

    def __call__(self, t: float, plant: object = None) -> None:
        """Renders and writes the frames due by simulated time ``t`` (s); a recorder.

        Args:
            t: simulated time, s.
            plant: the plant (unused: the recorder renders the ``data`` it was given).

        Raises:
            InvalidInputError: the recorder is closed.
        """
        if self._renderer is None:
            raise InvalidInputError("recorder", "closed", "an open VideoRecorder")
        if self._t0 is None:
            self._t0 = float(t)
        due = self._due(float(t))
        if due <= self.frames:
            return
        frame = self.render()
        if self._writer is None:
            self._writer = self._open()
        # One render for however many frame times went by (repeats keep the clock).
        raw = frame.tobytes()
        for _ in range(due - self.frames):
            self._writer.send(raw)
        self.frames = due

    def render(self) -> np.ndarray:
        """The scene in ``data`` now, as an RGB frame (height, width, 3) uint8, row 0 = top.

        It draws the poses ``data`` holds (from its last ``mj_forward`` or ``mj_step``);
        after ``mj_resetData`` call ``mj_forward`` first.
        """
        if self._renderer is None:
            raise InvalidInputError("recorder", "closed", "an open VideoRecorder")
        self._renderer.update_scene(self.data, camera=self._cam)
        return self._renderer.render()

    def _open(self) -> Generator[None, bytes | None, None]:
        writer: Generator[None, bytes | None, None] = self._ffmpeg.write_frames(
            str(self.path),
            (self.width, self.height),
            fps=self.fps,
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",  # what players expect of H.264
            quality=self.quality,
            macro_block_size=2,  # sizes are even: no rescaling to multiples of 16
            ffmpeg_log_level="error",
        )
        writer.send(None)  # starts ffmpeg
        return writer

    def close(self) -> tuple[Path, int]:
        """Finalises the MP4 and frees the renderer; again, it does nothing more.

        Returns:
            (the MP4's path, frames written). With no frames written no file is made.
        """
        if self._writer is not None:
            self._writer.close()  # waits for ffmpeg to write the file's index
            self._writer = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        return self.path, self.frames

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
