"""The work cell's objects as typed values, read from ``data/workcell.toml``.

The simulator builds these objects and the controller reasons about them, so neither
keeps its own copy of a size: :func:`workcell` is the one source. Lengths m, masses kg,
angles deg; the chute's points are in the board frame (u across, v up the slope, n out
of the playing surface, origin at the bottom edge's centre).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated

from jtservo.settings import Int, Real, SettingsBase, Vector, settings
from jtservo.workcell.exceptions import WorkcellError


@settings
class Board(SettingsBase):
    """The pinned board, its rails and the camera above it."""

    error = WorkcellError
    size_m: Annotated[float, Real(0.1, 2.0, "m")]
    thickness_m: Annotated[float, Real(0.001, 0.1, "m")]
    rail_width_m: Annotated[float, Real(0.001, 0.1, "m")]
    rail_height_m: Annotated[float, Real(0.001, 0.2, "m")]
    top_rail_height_m: Annotated[float, Real(0.001, 0.3, "m")]
    tilt_deg: Annotated[float, Real(1.0, 45.0, "deg")]
    edge_centre_m: Annotated[tuple[float, float, float], Vector(3, -3.0, 3.0, "m")]
    camera_distance_m: Annotated[float, Real(0.3, 5.0, "m")]
    camera_fovy_deg: Annotated[float, Real(10.0, 120.0, "deg")]


@settings
class Ball(SettingsBase):
    """The ping-pong ball."""

    error = WorkcellError
    radius_m: Annotated[float, Real(0.005, 0.1, "m")]
    mass_kg: Annotated[float, Real(1e-4, 1.0, "kg")]
    release_gap_m: Annotated[float, Real(0.0, 0.1, "m")]


@settings
class Pins(SettingsBase):
    """Random pin layouts' defaults."""

    error = WorkcellError
    radius_m: Annotated[float, Real(1e-4, 0.05, "m")]
    count: Annotated[int, Int(0, 500)]
    height_m: Annotated[float, Real(0.001, 0.1, "m")]
    gap_m: Annotated[float, Real(0.0, 0.3, "m")]
    release_strip_m: Annotated[float, Real(0.0, 1.0, "m")]
    bottom_margin_m: Annotated[float, Real(0.0, 1.0, "m")]


@settings
class Cup(SettingsBase):
    """The measuring cup the gripper holds."""

    error = WorkcellError
    inner_diameter_m: Annotated[float, Real(0.045, 0.3, "m")]
    depth_m: Annotated[float, Real(0.01, 0.3, "m")]
    wall_m: Annotated[float, Real(0.0005, 0.02, "m")]
    mass_kg: Annotated[float, Real(1e-3, 2.0, "kg")]
    gap_m: Annotated[float, Real(0.0, 0.05, "m")]


@settings
class Chute(SettingsBase):
    """The channel that brings the ball back onto the board."""

    error = WorkcellError
    inlet_m: Annotated[tuple[float, float, float], Vector(3, -2.0, 2.0, "m")]
    outlet_m: Annotated[tuple[float, float, float], Vector(3, -2.0, 2.0, "m")]
    width_m: Annotated[float, Real(0.045, 0.3, "m")]
    wall_height_m: Annotated[float, Real(0.005, 0.2, "m")]
    wall_m: Annotated[float, Real(0.001, 0.05, "m")]


@settings
class Table(SettingsBase):
    """The contact experiment's table and force/torque sensor plate."""

    error = WorkcellError
    top_z_m: Annotated[float, Real(-2.0, 3.0, "m")]
    centre_xy_m: Annotated[tuple[float, float], Vector(2, -3.0, 3.0, "m")]
    size_xy_m: Annotated[tuple[float, float], Vector(2, 0.01, 5.0, "m")]
    sensor_thickness_m: Annotated[float, Real(0.001, 0.2, "m")]
    sensor_size_xy_m: Annotated[tuple[float, float], Vector(2, 0.01, 5.0, "m")]


@settings
class Workcell(SettingsBase):
    """Everything around the arm (see ``data/workcell.toml``)."""

    error = WorkcellError
    packaged = ("jtservo.workcell", "data/workcell.toml")
    board: Board
    ball: Ball
    pins: Pins
    cup: Cup
    chute: Chute
    table: Table

    @property
    def release_v_m(self) -> float:
        """Where a released ball's centre starts up the board (v), m."""
        return self.board.size_m - self.ball.radius_m - self.ball.release_gap_m


@functools.cache
def workcell(path: str | Path | None = None) -> Workcell:
    """The work cell (the packaged file, or ``path``), read once.

    Raises:
        WorkcellError: the file is unreadable or a value is out of range.
    """
    return Workcell.load(path)
