"""The simulated arm live in MuJoCo's own viewer (``--viewer``), paced to real time.

:class:`ArmViewer` opens ``mujoco.viewer.launch_passive`` on a plant's model and data:
the viewer draws in its own thread, and the simulation hands it the state at
:data:`FRAME_S` of simulated time, after waiting for the wall clock to catch up, so a
lockstep run that would go several times faster than real time is shown at real time.
Closing the window does not stop the run: it then goes on at its own speed.

It needs a display (an X server, or Xvfb) and MuJoCo's GLFW backend; without one,
opening it raises :class:`ViewerUnavailableError` with the reason, before the run starts.
"""

from __future__ import annotations

import os
import time
from typing import Any

from jtservo.sim.exceptions import SimulationError

#: How often the viewer is handed the state, simulated s (60 frames a second).
FRAME_S = 1.0 / 60.0
#: The first view: the scene's centre from this many of its extents away, from these
#: angles (the user moves it with the mouse).
VIEW_DISTANCE, VIEW_AZIMUTH_DEG, VIEW_ELEVATION_DEG = 0.7, 150.0, -20.0


class ViewerUnavailableError(SimulationError):
    """MuJoCo's viewer cannot open here (no display, or no GLFW)."""


def check_display() -> None:
    """Raises :class:`ViewerUnavailableError` where no display is set (before a run
    starts, so that a ``--viewer`` run without one moves nothing)."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise ViewerUnavailableError(
            "--viewer: no display (DISPLAY is not set; on a headless host: Xvfb)"
        )


class ArmViewer:
    """A plant's live view (see the module); call it after each controller tick as
    ``viewer(t_s, plant)`` (a :class:`~jtservo.system.LockstepSystem` recorder).

    Args:
        model, data: the plant's MuJoCo model and data (read, never written).
        paced: wait for the wall clock (a lockstep run); False where the wall clock paces
            the plant already (a real-time run's plant process).

    Raises:
        ViewerUnavailableError: no display, or the viewer failed to open.
    """

    def __init__(self, model: Any, data: Any, paced: bool = True) -> None:
        self.paced = paced
        check_display()
        try:
            import mujoco.viewer

            self._handle = mujoco.viewer.launch_passive(
                model, data, show_left_ui=False, show_right_ui=False
            )
        except Exception as exc:  # GLFW's errors are many; say which
            why = f"--viewer: MuJoCo's viewer did not open ({exc})"
            raise ViewerUnavailableError(why) from None
        with self._handle.lock():  # the whole work cell in view, from the front left
            cam = self._handle.cam
            cam.lookat[:] = model.stat.center
            cam.distance = VIEW_DISTANCE * float(model.stat.extent)
            cam.azimuth, cam.elevation = VIEW_AZIMUTH_DEG, VIEW_ELEVATION_DEG
        self._t0: float | None = None  # wall clock at simulated t = 0
        self._next_s = 0.0
        self.frames = 0

    @property
    def open(self) -> bool:
        """The window is still open."""
        return bool(self._handle.is_running())

    def __call__(self, t_s: float, plant: Any) -> None:
        if t_s < self._next_s or not self.open:
            return
        self._next_s = t_s + FRAME_S
        if self.paced:
            now = time.monotonic()
            if self._t0 is None:
                self._t0 = now - t_s
            ahead = self._t0 + t_s - now
            if ahead > 0.0:  # faster than real time: wait for the wall clock
                time.sleep(ahead)
        self._handle.sync()
        self.frames += 1

    def close(self) -> None:
        """Closes the window (safe to call twice)."""
        self._handle.close()
