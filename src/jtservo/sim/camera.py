"""The board camera in simulation: MuJoCo's renderer, and a fast raster stand-in.

:class:`RenderedCamera` renders the scene's ``board_camera`` offscreen (MuJoCo's
``Renderer``; about 20 ms a 240 × 240 frame here). :class:`RasterCamera` is the fast
mode: no GL, the ball's exact silhouette through the same pinhole, anti-aliased by
supersampling, on a uniform board grey (about 0.5 ms a frame; 1 ms shaded). Both give
uint8 grey images (H, W), row 0 = top (:mod:`jtservo.sensory.pinhole`).
:meth:`RasterCamera.matching` makes a raster camera that sees the ball as the renderer
does (its shading under the model's lights, on the rendered empty board).

:func:`calibrate_scene` calibrates either against a scene, and ``python -m
jtservo.sim.camera`` regenerates the packaged calibration
(``jtservo/sensory/data/camera_calibration.toml``) with the rendered camera.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo.sensory.calibration import DEFAULT_GRID, CameraCalibration, calibrate
from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.image import DEFAULT_LEVEL, Gray, Mask, to_gray
from jtservo.sensory.pinhole import PinholeCamera
from jtservo.sensory.settings import VisionSettings
from jtservo.sim.board import BALL, BALL_RADIUS, BOARD_CAMERA, BoardScene, PinLayout

Array = NDArray[np.float64]

#: Grey levels of the default scene's rendered camera at 240 × 240, as
#: :meth:`RasterCamera.matching` measures them: the empty board's median over the middle
#: half of the image (the rendered board is brightest at the centre, about 180, under
#: the lights' highlight and falls to about 110 at the corners), and the ball's
#: brightest face (its lit top saturates).
BOARD_GRAY = 159
BALL_GRAY = 255

#: How far behind the camera :func:`hide_ball` puts the ball, m.
HIDE_DISTANCE = 2.0


class SceneCamera(Protocol):
    """A camera that images the scene in ``data`` (what :func:`calibrate_scene` needs)."""

    def capture(self, model: mujoco.MjModel, data: mujoco.MjData) -> Gray:
        """The grey image (H, W) uint8 of the scene in ``data``."""
        ...


@contextmanager
def _egl_if_headless() -> Iterator[None]:
    # MuJoCo picks its GL back end once, when it is first imported, from MUJOCO_GL; unset,
    # that is GLFW, which needs a display. On a headless Linux machine the renderer is
    # then built on EGL, so that a process which imported mujoco before anyone set
    # MUJOCO_GL=egl (a test run, say) can still render. A MUJOCO_GL set at that import
    # is always obeyed.
    ctx = getattr(sys.modules.get(getattr(mujoco.Renderer, "__module__", "")), "gl_context", None)
    chosen = getattr(ctx, "GLContext", None)
    swap = (
        chosen is not None
        and sys.platform.startswith("linux")
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        and str(getattr(chosen, "__module__", "")).startswith("mujoco.glfw")
        and not getattr(ctx, "_MUJOCO_GL", "x")  # unset when mujoco was imported
    )
    if not swap or ctx is None:
        yield
        return
    from mujoco.egl import GLContext as EglContext

    ctx.GLContext = EglContext  # read by Renderer.__init__ only
    try:
        yield
    finally:
        ctx.GLContext = chosen


def pinhole_of(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    camera: str,
    width: int,
    height: int,
) -> PinholeCamera:
    """The pinhole of a MuJoCo camera as rendered at ``width`` × ``height``.

    Reads ``cam_xpos``, ``cam_xmat`` and ``cam_fovy``, so ``data`` must be after
    ``mj_forward`` (or a step) of ``model``.

    Raises:
        InvalidVisionError: no camera of that name, a camera with a sensor size
            (MuJoCo's intrinsic-matrix cameras), or a ``data`` whose camera pose is
            not yet computed.
    """
    try:
        cid = int(model.camera(camera).id)
    except KeyError:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise InvalidVisionError("camera", repr(camera), f"one of {names}") from None
    if np.any(np.asarray(model.cam_sensorsize[cid]) > 0.0):
        raise InvalidVisionError(
            "camera", f"{camera!r} has a sensor size", "a camera given by fovy only"
        )
    R = np.asarray(data.cam_xmat[cid], dtype=np.float64).reshape(3, 3)
    if not np.any(R):
        raise InvalidVisionError(
            "data", "the camera's pose is all zeros", "data after mujoco.mj_forward"
        )
    return PinholeCamera(width, height, float(model.cam_fovy[cid]), np.array(data.cam_xpos[cid]), R)


class RenderedCamera:
    """A MuJoCo camera rendered offscreen, as grey images.

    Args:
        model: the model (its ``vis.global_.offwidth/offheight`` bound the size).
        camera: the camera's name.
        width, height: image size, pixels.
        shadows: whether lights cast shadows. Off by default: a shadow moves with the
            ball, and the differencing takes it for the ball (with the arm's spot light
            of :func:`jtservo.sim.mjcf.arm_spec`, the centroid moves 2–3 px off the
            ball). The board scene's own light casts none.

    Raises:
        InvalidVisionError: an unknown camera, or a size out of range.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str = BOARD_CAMERA,
        width: int = 240,
        height: int = 240,
        shadows: bool = False,
    ) -> None:
        try:
            model.camera(camera)
        except KeyError:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise InvalidVisionError("camera", repr(camera), f"one of {names}") from None
        for name, n, most in (
            ("width", width, int(model.vis.global_.offwidth)),
            ("height", height, int(model.vis.global_.offheight)),
        ):
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= most:
                raise InvalidVisionError(
                    name, f"{n!r}", f"an integer, 1 to {most} px (the model's offscreen buffer)"
                )
        self.model = model
        self.camera = camera
        self.width = width
        self.height = height
        with _egl_if_headless():
            self._renderer: mujoco.Renderer | None = mujoco.Renderer(model, height, width)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)

    def grab(self, data: mujoco.MjData) -> Gray:
        """The grey image (H, W) uint8 of the scene in ``data`` (after ``mj_forward``),
        row 0 = top (``Renderer.render`` returns it upright)."""
        if self._renderer is None:
            raise InvalidVisionError("camera", "closed", "an open RenderedCamera")
        self._renderer.update_scene(data, camera=self.camera)
        return to_gray(self._renderer.render())

    def capture(self, model: mujoco.MjModel, data: mujoco.MjData) -> Gray:
        """:meth:`grab` (``model`` must be this camera's)."""
        if model is not self.model:
            raise InvalidVisionError("model", "another model", "the model this camera renders")
        return self.grab(data)

    def pinhole(self, data: mujoco.MjData) -> PinholeCamera:
        """The camera's pinhole at its pose in ``data`` (after ``mj_forward``)."""
        return pinhole_of(self.model, data, self.camera, self.width, self.height)

    def close(self) -> None:
        """Frees the renderer (and its GL context); grabbing afterwards raises."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> RenderedCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _gray_level(field: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value <= 255:
        raise InvalidVisionError(field, f"{value!r}", "an integer grey level, 0 to 255")
    return int(value)


#: Rec. 601 luma weights (as :func:`jtservo.sensory.image.to_gray`).
_LUMA = np.array([0.299, 0.587, 0.114])
_SPOT, _DIRECTIONAL, _POINT = (
    int(mujoco.mjtLightType.mjLIGHT_SPOT),
    int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL),
    int(mujoco.mjtLightType.mjLIGHT_POINT),
)


@dataclass(frozen=True, eq=False)
class BallShading:
    """The ball's diffuse shading under a model's lights, as grey levels.

    Per colour channel c, MuJoCo's fixed lighting without the specular term (the ball's
    lit face saturates anyway): 255 · min(1, rgb_c · (A + Σᵢ kᵢ dᵢ max(0, N · Lᵢ))), with
    A the lights' ambient sum, dᵢ a light's diffuse grey, Lᵢ the unit vector from the
    surface toward it and kᵢ its spot and distance attenuation (OpenGL's); then the luma.
    Measured against the renderer at 240 × 240, it is within 2 grey levels of it
    inside the ball's rim.

    Attributes:
        rgb: the ball's colour (3,), 0 to 1.
        ambient: A.
        diffuse: dᵢ (k,).
        directional: whether light i is directional (k,).
        position: light positions, world (k, 3) m (unused for directional ones).
        direction: the directions the lights shine, world unit vectors (k, 3).
        cutoff_cos: cosines of the spot cutoffs (k,); −1 for no cone.
        exponent: spot exponents (k,).
        attenuation: OpenGL constant, linear and quadratic attenuation (k, 3).
    """

    rgb: tuple[float, float, float]
    ambient: float
    diffuse: Array
    directional: NDArray[np.bool_]
    position: Array
    direction: Array
    cutoff_cos: Array
    exponent: Array
    attenuation: Array

    @classmethod
    def from_model(
        cls, model: mujoco.MjModel, data: mujoco.MjData, camera: str = BOARD_CAMERA
    ) -> BallShading:
        """The lights of ``model`` at ``data`` (after ``mj_forward``): the headlight
        (a directional light along ``camera``'s view) and every active light, and the
        ball geom's colour.

        Raises:
            InvalidVisionError: an image-based light (not modelled).
        """
        cam = model.camera(camera).id
        rgb = tuple(float(x) for x in model.geom(BALL).rgba[:3])
        rows: list[tuple[float, bool, Array, Array, float, float, Array]] = []
        ambient = 0.0
        head = model.vis.headlight
        if int(head.active):
            ambient += float(np.mean(head.ambient))
            fwd = -np.asarray(data.cam_xmat[cam]).reshape(3, 3)[:, 2]
            rows.append((float(np.mean(head.diffuse)), True, np.zeros(3), fwd, -1.0, 0.0, _ONE))
        for i in range(model.nlight):
            if not bool(model.light_active[i]):
                continue
            kind = int(model.light_type[i])
            if kind not in (_SPOT, _DIRECTIONAL, _POINT):
                raise InvalidVisionError(
                    f"light[{i}]", "an image-based light", "spot, point or directional lights"
                )
            ambient += float(np.mean(model.light_ambient[i]))
            spot = kind == _SPOT
            rows.append(
                (
                    float(np.mean(model.light_diffuse[i])),
                    kind == _DIRECTIONAL,
                    np.array(data.light_xpos[i]),
                    np.array(data.light_xdir[i]) / np.linalg.norm(data.light_xdir[i]),
                    math.cos(math.radians(float(model.light_cutoff[i]))) if spot else -1.0,
                    float(model.light_exponent[i]) if spot else 0.0,
                    np.array(model.light_attenuation[i], dtype=np.float64),
                )
            )
        cols = list(zip(*rows, strict=True)) if rows else [()] * 7
        return cls(
            (rgb[0], rgb[1], rgb[2]),
            ambient,
            np.array(cols[0], dtype=np.float64).reshape(-1),
            np.array(cols[1], dtype=bool).reshape(-1),
            np.array(cols[2], dtype=np.float64).reshape(-1, 3),
            np.array(cols[3], dtype=np.float64).reshape(-1, 3),
            np.array(cols[4], dtype=np.float64).reshape(-1),
            np.array(cols[5], dtype=np.float64).reshape(-1),
            np.array(cols[6], dtype=np.float64).reshape(-1, 3),
        )

    def _toward(self, centre: Array) -> tuple[Array, Array]:
        # Per light: the unit vector toward it and its attenuation, taken at the ball's
        # centre (the ball is small against the lights' distances).
        to = self.position - centre
        dist = np.linalg.norm(to, axis=1)
        L = np.where(self.directional[:, None], -self.direction, to / dist[:, None])
        a = self.attenuation
        k = np.where(self.directional, 1.0, 1.0 / (a[:, 0] + a[:, 1] * dist + a[:, 2] * dist**2))
        cos_spot = np.sum(-L * self.direction, axis=1)
        spot = np.where(
            cos_spot >= self.cutoff_cos, np.maximum(cos_spot, 0.0) ** self.exponent, 0.0
        )
        return L, k * np.where(self.cutoff_cos > -1.0, spot, 1.0)

    def gray(self, normals: ArrayLike, centre: ArrayLike) -> Array:
        """Grey levels (...,) 0 to 255 of the ball's surface with outward unit normals
        (..., 3), world, for a ball centred at ``centre`` (3,) m."""
        N = np.asarray(normals, dtype=np.float64)
        L, k = self._toward(np.asarray(centre, dtype=np.float64))
        light = self.ambient + np.maximum(N @ L.T, 0.0) @ (k * self.diffuse)
        rgb = np.minimum(1.0, np.asarray(self.rgb)[:, None] * light.reshape(1, -1))
        return np.asarray(255.0 * (_LUMA @ rgb), dtype=np.float64).reshape(N.shape[:-1])

    def brightest(self, centre: ArrayLike) -> float:
        """The grey of the ball's brightest face at ``centre`` (3,) m."""
        # Normals spread evenly over the sphere (a Fibonacci lattice of 2000 points).
        i = np.arange(2000) + 0.5
        z = 1.0 - 2.0 * i / 2000.0
        phi = math.pi * (3.0 - math.sqrt(5.0)) * i
        rho = np.sqrt(1.0 - z**2)
        N = np.column_stack((rho * np.cos(phi), rho * np.sin(phi), z))
        return float(self.gray(N, centre).max())


_ONE = np.array([1.0, 0.0, 0.0])  # OpenGL's attenuation of a light that has none


@dataclass(frozen=True, eq=False)
class RasterCamera:
    """The fast camera: the ball drawn through the pinhole, no GL.

    A sub-pixel sample is the ball's when its ray meets the ball's sphere (the exact
    perspective silhouette, an ellipse off the axis); each pixel takes
    ``supersample``² samples and averages them. The ball's samples have ``ball_gray``,
    or with ``shading`` the grey of the surface point the ray meets; the others have
    ``board_gray``, or with ``background`` that image's pixel. Nothing else moves in
    the board scene, so nothing else matters to the image differencing.

    The plain mode (uniform board and ball) places the differencing centroid within
    1.5 px of the rendered camera's; with the rendered empty frame as background and the
    model's shading (:meth:`matching`) within 0.6 px along a roll, the rendered ball's
    shading being one-sided off the image centre (see ``tests/test_sim_camera.py``).

    Attributes:
        pinhole: the camera.
        board_gray: the board's grey level, 0 to 255 (without a background).
        ball_gray: the ball's grey level, 0 to 255 (without shading).
        radius: the ball's radius, m.
        supersample: samples per pixel side, 1 to 16.
        background: the image without the ball, uint8 (H, W), or None (uniform).
        shading: the ball's shading, or None (uniform).

    Raises:
        InvalidVisionError: a setting is out of range (``field`` names it).
    """

    pinhole: PinholeCamera
    board_gray: int = BOARD_GRAY
    ball_gray: int = BALL_GRAY
    radius: float = BALL_RADIUS
    supersample: int = 4
    background: Gray | None = None
    shading: BallShading | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        if not isinstance(self.pinhole, PinholeCamera):
            raise InvalidVisionError("pinhole", type(self.pinhole).__name__, "a PinholeCamera")
        put(self, "board_gray", _gray_level("board_gray", self.board_gray))
        put(self, "ball_gray", _gray_level("ball_gray", self.ball_gray))
        r = self.radius
        if isinstance(r, bool) or not isinstance(r, int | float) or not 0.0 < r <= 1.0:
            raise InvalidVisionError("radius", f"{r!r}", "a number, 0 to 1 m")
        put(self, "radius", float(r))
        s = self.supersample
        if isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= 16:
            raise InvalidVisionError("supersample", f"{s!r}", "an integer, 1 to 16")
        shape = (self.pinhole.height, self.pinhole.width)
        if self.background is not None:
            bg = self.background
            if not isinstance(bg, np.ndarray) or bg.dtype != np.uint8 or bg.shape != shape:
                desc = f"{bg.dtype} {bg.shape}" if isinstance(bg, np.ndarray) else repr(bg)
                raise InvalidVisionError("background", desc, f"a uint8 image of shape {shape}")
            bg = bg.copy()
            bg.setflags(write=False)
            put(self, "background", bg)
        if self.shading is not None and not isinstance(self.shading, BallShading):
            raise InvalidVisionError("shading", type(self.shading).__name__, "a BallShading")

    @classmethod
    def for_scene(
        cls,
        scene: BoardScene,
        width: int = 240,
        height: int = 240,
        **kwargs: Any,
    ) -> RasterCamera:
        """A plain raster camera at the scene's camera pose and field of view (no model,
        no GL), with the measured :data:`BOARD_GRAY` and :data:`BALL_GRAY` unless given."""
        p, R = scene.camera_pose()
        return cls(PinholeCamera(width, height, scene.camera_fovy, p, R), **kwargs)

    @classmethod
    def fast(
        cls,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        camera: str = BOARD_CAMERA,
        width: int = 240,
        height: int = 240,
        **kwargs: Any,
    ) -> RasterCamera:
        """The fast camera mode with no GL at all: the model's camera and lights (the
        ball shaded as :class:`BallShading` models them) on the measured uniform
        :data:`BOARD_GRAY` board. ``data`` must have been through ``mj_forward``."""
        pinhole = pinhole_of(model, data, camera, width, height)
        shading = BallShading.from_model(model, data, camera)
        look = pinhole.p_world_cam - 0.9 * pinhole.R_world_cam[:, 2]
        kwargs.setdefault("ball_gray", round(shading.brightest(look)))
        kwargs.setdefault("shading", shading)
        return cls(pinhole, **kwargs)

    @classmethod
    def matching(
        cls,
        rendered: RenderedCamera,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        **kwargs: Any,
    ) -> RasterCamera:
        """A raster camera that images the ball as ``rendered`` does.

        Renders one frame with the ball moved out of view (2 m behind the camera; the
        ball's state in ``data`` is put back afterwards, with ``mj_forward``) as the
        background; ``board_gray`` is its median over the middle half of the image.
        The shading is the model's lights and ball colour (:meth:`BallShading.from_model`)
        and ``ball_gray`` its brightest face at the board's centre of view.

        Args:
            rendered: the rendered camera (its model is ``model``).
            model, data: the scene, after ``mj_forward``.
            kwargs: any field, to override what is measured.
        """
        pinhole = rendered.pinhole(data)
        j = model.joint(BALL)
        qa, da = int(j.qposadr[0]), int(j.dofadr[0])
        qpos, qvel = data.qpos[qa : qa + 7].copy(), data.qvel[da : da + 6].copy()
        try:
            data.qpos[qa : qa + 3] = pinhole.p_world_cam + HIDE_DISTANCE * pinhole.R_world_cam[:, 2]
            data.qvel[da : da + 6] = 0.0
            mujoco.mj_forward(model, data)
            empty = rendered.grab(data)
        finally:
            data.qpos[qa : qa + 7], data.qvel[da : da + 6] = qpos, qvel
            mujoco.mj_forward(model, data)
        h, w = empty.shape
        board = round(float(np.median(empty[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4])))
        shading = BallShading.from_model(model, data, rendered.camera)
        # The ball at the middle of the view, at the board's distance.
        look = pinhole.p_world_cam - 0.9 * pinhole.R_world_cam[:, 2]
        kwargs.setdefault("board_gray", board)
        kwargs.setdefault("ball_gray", round(shading.brightest(look)))
        kwargs.setdefault("background", empty)
        kwargs.setdefault("shading", shading)
        return cls(pinhole, **kwargs)

    def grab(self, ball_world: ArrayLike | None = None) -> Gray:
        """The image (H, W) uint8 with the ball's centre at ``ball_world`` (3,) m, or
        none for None (a ball reaching behind the camera's plane is not seen either)."""
        cam = self.pinhole
        if self.background is not None:
            image = self.background.copy()
        else:
            image = np.full((cam.height, cam.width), self.board_gray, dtype=np.uint8)
        if ball_world is None:
            return image
        p = np.asarray(ball_world, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise InvalidVisionError(
                "ball_world", f"{ball_world!r}", "3 finite numbers, m, or None"
            )
        rp = float(cam.projected_radius(p, self.radius))
        if not math.isfinite(rp):
            return image
        c = cam.project(p)
        # The silhouette lies within its semi-major axis of the projected centre (under
        # 1.5 of the mean radius anywhere in a view up to 90° wide).
        half = 1.5 * rp + 2.0
        c0, c1 = max(0, math.floor(c[0] - half)), min(cam.width, math.ceil(c[0] + half))
        r0, r1 = max(0, math.floor(c[1] - half)), min(cam.height, math.ceil(c[1] + half))
        if c0 >= c1 or r0 >= r1:
            return image
        s = self.supersample
        offsets = (np.arange(s) + 0.5) / s
        f, (cx, cy) = cam.focal_px, cam.principal_point
        # Rays d = (X, Y, −1), camera frame, through the samples: X by column, Y by row.
        X = (((np.arange(c0, c1)[:, None] + offsets).ravel() - cx) / f)[None, :]
        Y = (-((np.arange(r0, r1)[:, None] + offsets).ravel() - cy) / f)[:, None]
        # Ray–sphere: |t d − b|² = r² for the centre b (camera frame) where d meets it.
        b = cam.to_camera(p)
        along = X * b[0] + Y * b[1] - b[2]  # d · b
        dd = X**2 + Y**2 + 1.0  # |d|²
        disc = along**2 - dd * (b @ b - self.radius**2)
        hit = (disc >= 0.0) & (along > 0.0)
        # Only the pixels with a sample on the ball change (elsewhere the cover and the
        # ball's share are 0, so the patch is the image as it was): the means and the
        # patch are taken over the pixel box of the hits alone, about half the box.
        box = _hit_box(hit, s)
        if box is None:
            return image
        q0, q1, p0, p1 = box
        on = hit[q0 * s : q1 * s, p0 * s : p1 * s]  # every hit, in the same order
        if self.shading is None:
            value = np.where(on, float(self.ball_gray), 0.0)
        else:
            t = (along[hit] - np.sqrt(disc[hit])) / dd[hit]  # the nearer meeting point
            d = np.column_stack(
                (
                    np.broadcast_to(X, hit.shape)[hit],
                    np.broadcast_to(Y, hit.shape)[hit],
                    -np.ones(t.size),
                )
            )
            normals = (t[:, None] * d - b) / self.radius @ cam.R_world_cam.T  # to the world
            value = np.zeros(on.shape)
            value[on] = self.shading.gray(normals, p)
        shape = (q1 - q0, s, p1 - p0, s)
        cover = on.reshape(shape).mean(axis=(1, 3))
        ball = value.reshape(shape).mean(axis=(1, 3))
        rows, cols = slice(r0 + q0, r0 + q1), slice(c0 + p0, c0 + p1)
        patch = image[rows, cols] * (1.0 - cover) + ball
        image[rows, cols] = np.clip(np.rint(patch), 0, 255).astype(np.uint8)
        return image

    def capture(self, model: mujoco.MjModel, data: mujoco.MjData) -> Gray:
        """:meth:`grab` with the ball where ``data`` has it (body :data:`BALL`)."""
        return self.grab(np.asarray(data.xpos[model.body(BALL).id], dtype=np.float64))


def _hit_box(hit: NDArray[np.bool_], s: int) -> tuple[int, int, int, int] | None:
    """The pixel rows q0:q1 and columns p0:p1 of ``hit`` (samples, ``s`` a pixel side)
    that hold every hit, or None for none.

    A side of one pixel is widened to two where ``hit`` has two: the per-pixel means
    then reduce arrays of the same layout as over the whole box, so that numpy adds each
    pixel's samples in the same order (a side of one lets it merge the two sample axes
    into one, summed pairwise).
    """
    rows = np.flatnonzero(hit.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(hit.any(axis=0))
    n_rows, n_cols = hit.shape[0] // s, hit.shape[1] // s
    q0, q1 = _at_least_two(int(rows[0]) // s, int(rows[-1]) // s + 1, n_rows)
    p0, p1 = _at_least_two(int(cols[0]) // s, int(cols[-1]) // s + 1, n_cols)
    return q0, q1, p0, p1


def _at_least_two(a: int, b: int, n: int) -> tuple[int, int]:
    # [a, b) widened to two of [0, n) when it is one and n allows.
    if b - a == 1 and n >= 2:
        return (a, b + 1) if b < n else (a - 1, b)
    return a, b


def board_camera(
    vision: VisionSettings, model: mujoco.MjModel, data: mujoco.MjData
) -> RenderedCamera | RasterCamera:
    """The board camera the vision settings name: MuJoCo's renderer ("rendered"), or the
    fast raster mode without GL ("raster"), at the vision's image size. ``data`` must
    have been through ``mj_forward``. Either has ``capture(model, data)``."""
    if vision.camera == "rendered":
        return RenderedCamera(model, width=vision.width, height=vision.height)
    return RasterCamera.fast(model, data, width=vision.width, height=vision.height)


def hide_ball(scene: BoardScene, model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Puts the ball, at rest, :data:`HIDE_DISTANCE` behind the scene's camera, where
    no camera of the scene sees it (nor any raster camera); then ``mj_forward``."""
    p, R = scene.camera_pose()
    j = model.joint(BALL)
    qa, da = int(j.qposadr[0]), int(j.dofadr[0])
    data.qpos[qa : qa + 3] = p + HIDE_DISTANCE * R[:, 2]  # +z: behind the camera
    data.qpos[qa + 3 : qa + 7] = [1.0, 0.0, 0.0, 0.0]
    data.qvel[da : da + 6] = 0.0
    mujoco.mj_forward(model, data)


def calibrate_scene(
    scene: BoardScene,
    camera_factory: Callable[[mujoco.MjModel, mujoco.MjData], SceneCamera] | None = None,
    *,
    grid_uv: ArrayLike | None = None,
    level: int = DEFAULT_LEVEL,
    roi: Mask | None = None,
    clear: bool = True,
    source: str = "",
) -> CameraCalibration:
    """Calibrates a camera of ``scene`` by placing the ball at known board points.

    Builds the board alone (:meth:`BoardScene.bare_spec`), images it with the ball
    hidden (:func:`hide_ball`) and with the ball at each grid point
    (:meth:`BoardScene.place_ball`), and runs :func:`jtservo.sensory.calibration.calibrate`.

    Args:
        scene: the scene (its board pose and camera).
        camera_factory: makes the camera from the model and its data (after
            ``mj_forward``); default: a 240 × 240 :class:`RenderedCamera`. It is closed
            afterwards if it has a ``close``.
        grid_uv: board points (N, 2) m (default: the 5 × 5 :data:`DEFAULT_GRID`).
        level: threshold on the difference.
        roi: pixels that may count, or None.
        clear: calibrate on the board without its pins and chute (as one calibrates on
            a clear board), so that no grid point has its ball inside a pin or under
            the chute. The camera and the board's pose are the same either way.
        source: a description for the result (default: one made from the settings).
    """
    if clear:
        scene = replace(scene, pins=PinLayout.empty(), chute=False)
    model = scene.bare_spec().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    camera = camera_factory(model, data) if camera_factory is not None else RenderedCamera(model)

    def grab(uv: tuple[float, float] | None) -> Gray:
        if uv is None:
            hide_ball(scene, model, data)
        else:
            scene.place_ball(model, data, uv[0], uv[1])
        return camera.capture(model, data)

    grid = DEFAULT_GRID if grid_uv is None else grid_uv
    if not source:
        n = len(np.asarray(grid))
        source = (
            f"{type(camera).__name__} of {BOARD_CAMERA}, {n} ball placements, "
            f"level {level}{', clear board' if clear else ''}"
        )
    try:
        return calibrate(grab, grid, level, roi, source=source)
    finally:
        close = getattr(camera, "close", None)
        if callable(close):
            close()


def packaged_calibration_path() -> Path:
    """Where the packaged calibration file lives in the source tree."""
    return Path(str(resources.files("jtservo.sensory").joinpath("data/camera_calibration.toml")))


def main(argv: list[str] | None = None) -> int:
    """Regenerates the packaged camera calibration with the rendered camera."""
    parser = argparse.ArgumentParser(prog="python -m jtservo.sim.camera", description=main.__doc__)
    parser.add_argument("--out", type=Path, default=None, help="file to write (default: packaged)")
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--height", type=int, default=240)
    args = parser.parse_args(argv)
    w, h = args.width, args.height
    cal = calibrate_scene(
        BoardScene(),
        lambda m, d: RenderedCamera(m, BOARD_CAMERA, w, h),
        source=f"rendered {BOARD_CAMERA} {w}x{h}, default BoardScene, clear board, "
        f"{len(DEFAULT_GRID)} ball placements, level {DEFAULT_LEVEL}",
    )
    centre = np.array([0.5 * w, 0.5 * h])
    mm_per_px = 1e3 * float(
        np.linalg.norm(cal.image_to_board(centre + [1.0, 0.0]) - cal.image_to_board(centre))
    )
    header = (
        "Camera calibration of the default BoardScene's board camera (seed §4.2: the\n"
        '"camera calibrations" the catch rate depends on).\n'
        "\n"
        "Made by `python -m jtservo.sim.camera` (jtservo.sim.camera.calibrate_scene):\n"
        f"MuJoCo's offscreen renderer at {w} x {h} px, on the board without its pins and\n"
        "chute (the same camera and board pose); the ball imaged with place_ball at the\n"
        "5 x 5 points of jtservo.sensory.calibration.DEFAULT_GRID (u -0.25..0.25 m,\n"
        "v 0.05..0.56 m) and once hidden behind the camera; each ball-vs-empty\n"
        f"difference thresholded at level {DEFAULT_LEVEL} and its centroid taken; a homography\n"
        "fitted from the centroids to the ball centres by normalized DLT.\n"
        f"RMS residual: {cal.rms_px:.3f} px over {cal.points} points "
        f"({cal.rms_px * mm_per_px:.2f} mm on the board, at {mm_per_px:.2f} mm/px)."
    )
    out = args.out if args.out is not None else packaged_calibration_path()
    cal.save(out, header)
    print(f"wrote {out}: rms {cal.rms_px:.4f} px over {cal.points} points")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
