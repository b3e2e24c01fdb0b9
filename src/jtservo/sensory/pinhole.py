"""The ideal pinhole camera of MuJoCo's renderer: projection, depth and rays.

Pixel convention (used by every sensory module): continuous image coordinates (x, y) in
pixels, x along a row to the right and y down the columns, with the origin at the
top-left corner of the image; pixel ``[r, c]`` of an (H, W) image covers
[c, c + 1) × [r, r + 1) and has its centre at (c + 0.5, r + 0.5). Images are stored row
0 = top. (``mujoco.Renderer.render`` already flips OpenGL's bottom-up read-out, so its
images are upright as returned; ``tests/test_sim_camera.py`` checks the projection
against it.)

The camera frame is MuJoCo's: x image right, y image up, looking along −z. A point at
camera coordinates (X, Y, Z), Z < 0, is seen at

    x = W/2 + f X / (−Z),   y = H/2 − f Y / (−Z),   f = (H/2) / tan(fovy/2),

the principal point at the image centre, square pixels, and fovy the vertical field of
view (MuJoCo's ``cam_fovy``; the horizontal one follows from the aspect W/H).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import rotation_matrix
from jtservo.sensory.exceptions import InvalidVisionError

Array = NDArray[np.float64]

#: Largest image side accepted, pixels.
MAX_SIDE = 8192


def _side(field: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidVisionError(field, f"{value!r}", f"an integer, 1 to {MAX_SIDE} px")
    if not 1 <= int(value) <= MAX_SIDE:
        raise InvalidVisionError(field, f"{value} px", f"1 to {MAX_SIDE} px")
    return int(value)


def _points(field: str, value: ArrayLike, n: int) -> Array:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidVisionError(field, f"{value!r}", f"a real array (..., {n})") from None
    if a.ndim == 0 or a.shape[-1] != n:
        raise InvalidVisionError(field, f"shape {a.shape}", f"shape (..., {n})")
    return a


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """An ideal pinhole camera with MuJoCo's conventions (see the module docstring).

    Attributes:
        width: image width W, pixels, 1 to 8192.
        height: image height H, pixels, 1 to 8192.
        fovy_deg: vertical field of view, degrees, 1 to 179.
        p_world_cam: the camera centre, world (3,) m; read-only.
        R_world_cam: camera axes in the world (3, 3): columns x (image right), y (image
            up), z (backward; the camera looks along −z); read-only.

    Raises:
        InvalidVisionError: a setting is out of range (``field`` names it).
    """

    width: int
    height: int
    fovy_deg: float
    p_world_cam: Array
    R_world_cam: Array

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "width", _side("width", self.width))
        put(self, "height", _side("height", self.height))
        fovy = self.fovy_deg
        if isinstance(fovy, bool) or not isinstance(fovy, int | float | np.floating):
            raise InvalidVisionError("fovy_deg", f"{fovy!r}", "a number, 1 to 179 deg")
        if not (math.isfinite(fovy) and 1.0 <= fovy <= 179.0):
            raise InvalidVisionError("fovy_deg", f"{fovy} deg", "1 to 179 deg")
        put(self, "fovy_deg", float(fovy))
        p = _points("p_world_cam", self.p_world_cam, 3)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise InvalidVisionError("p_world_cam", f"{self.p_world_cam!r}", "3 finite numbers, m")
        R = rotation_matrix("R_world_cam", self.R_world_cam, InvalidVisionError)
        p, R = p.copy(), R.copy()
        p.setflags(write=False)
        R.setflags(write=False)
        put(self, "p_world_cam", p)
        put(self, "R_world_cam", R)

    @property
    def focal_px(self) -> float:
        """The focal length f, pixels: (H/2) / tan(fovy/2)."""
        return 0.5 * self.height / math.tan(math.radians(0.5 * self.fovy_deg))

    @property
    def principal_point(self) -> tuple[float, float]:
        """Where the optical axis meets the image, (W/2, H/2) px."""
        return 0.5 * self.width, 0.5 * self.height

    def to_camera(self, p_world: ArrayLike) -> Array:
        """World points (..., 3) m to camera coordinates (..., 3) m."""
        p = _points("p_world", p_world, 3)
        return (p - self.p_world_cam) @ self.R_world_cam

    def depth(self, p_world: ArrayLike) -> Array:
        """Distance in front of the camera along its axis (−Z), (...,) m; ≤ 0 behind it."""
        return -self.to_camera(p_world)[..., 2]

    def project(self, p_world: ArrayLike) -> Array:
        """Image coordinates (..., 2) px of world points (..., 3) m.

        Points on or behind the camera's plane (depth ≤ 0) give NaN; points outside the
        image are projected all the same (compare with ``width`` and ``height``).
        """
        pc = self.to_camera(p_world)
        z = -pc[..., 2]
        ok = z > 0.0
        f, (cx, cy) = self.focal_px, self.principal_point
        zs = np.where(ok, z, 1.0)  # no division by zero for the points that become NaN
        x = np.where(ok, cx + f * pc[..., 0] / zs, np.nan)
        y = np.where(ok, cy - f * pc[..., 1] / zs, np.nan)
        return np.stack((x, y), axis=-1)

    def ray(self, px: ArrayLike) -> Array:
        """Unit directions (..., 3), world, from the camera centre through image points
        (..., 2) px."""
        q = _points("px", px, 2)
        f, (cx, cy) = self.focal_px, self.principal_point
        d = np.stack(((q[..., 0] - cx) / f, -(q[..., 1] - cy) / f, -np.ones(q.shape[:-1])), axis=-1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return d @ self.R_world_cam.T

    def projected_radius(self, p_world: ArrayLike, radius: float) -> Array:
        """The image size of a sphere, (...,) px: the radius of the disc with the area of
        its image.

        A sphere of radius r at distance D, seen at angle θ from the optical axis,
        subtends a cone of half-angle α = asin(r/D); its image is an ellipse with semi-
        axes f sinα cosα / (cos²θ − sin²α) (radial) and f sinα / √(cos²θ − sin²α)
        (tangential), both f tanα on the axis. NaN where the sphere reaches the
        camera's plane (its image is not bounded).

        Raises:
            InvalidVisionError: ``radius`` is not a finite number > 0.
        """
        if not (isinstance(radius, int | float | np.floating) and 0.0 < radius < math.inf):
            raise InvalidVisionError("radius", f"{radius!r}", "a finite number > 0, m")
        pc = self.to_camera(p_world)
        dist = np.linalg.norm(pc, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            sin_a = radius / dist
            cos_t = -pc[..., 2] / dist
            den = cos_t**2 - sin_a**2
            ok = (dist > radius) & (cos_t > 0.0) & (den > 0.0)
            den = np.where(ok, den, 1.0)
            sin_a = np.where(ok, sin_a, 0.0)
            a = sin_a * np.sqrt(1.0 - sin_a**2) / den
            b = sin_a / np.sqrt(den)
            return np.where(ok, self.focal_px * np.sqrt(a * b), np.nan)
