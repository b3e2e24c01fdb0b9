"""The camera calibration: a homography from the image to the ball's plane on the board.

The ball rolls on the board, so its centre stays on the plane n = BALL_RADIUS of the
board frame, and a pinhole camera maps that plane to the image by a homography. The
calibration images the ball at known board points (:func:`calibrate`), finds it as
the Image Processing does (:func:`jtservo.sensory.image.locate`), and fits the
homography from the centroids to the points (:func:`fit_homography`, normalized DLT).
:class:`CameraCalibration` holds it with its provenance and reads and writes its file
(``data/camera_calibration.toml``, made by ``python -m jtservo.sim.camera``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.image import DEFAULT_LEVEL, DEFAULT_MIN_PIXELS, Gray, Mask, locate
from jtservo.settings import Int, Real, SettingsBase, Text, Vector, parse_toml, read_toml, settings

Array = NDArray[np.float64]

#: The packaged calibration, in this package.
PACKAGED_FILE = "data/camera_calibration.toml"
#: (package, resource) of the packaged calibration, for :func:`jtservo.settings.read_toml`.
PACKAGED = ("jtservo.sensory", PACKAGED_FILE)
#: |det H| / ‖H‖³ below this is a singular homography (it maps the plane onto a line).
SINGULAR_TOLERANCE = 1e-12


def _xy(field: str, value: ArrayLike) -> Array:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidVisionError(field, f"{value!r}", "a real array (..., 2)") from None
    if a.ndim == 0 or a.shape[-1] != 2:
        raise InvalidVisionError(field, f"shape {a.shape}", "shape (..., 2)")
    return a


@dataclass(frozen=True, eq=False)
class Homography:
    """A plane-to-plane projective map: (x', y', 1) ∝ H (x, y, 1).

    Attributes:
        H: the matrix (3, 3), finite and non-singular, scaled so that H[2, 2] = 1 (or
            ‖H‖ = 1 when H[2, 2] is 0); read-only.

    Raises:
        InvalidVisionError: H is not a finite, non-singular (3, 3) matrix.
    """

    H: Array

    def __post_init__(self) -> None:
        try:
            H = np.array(self.H, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidVisionError("H", f"{self.H!r}", "a real (3, 3) matrix") from None
        if H.shape != (3, 3):
            raise InvalidVisionError("H", f"shape {H.shape}", "shape (3, 3)")
        if not np.isfinite(H).all():
            raise InvalidVisionError("H", "contains NaN or Inf", "finite entries")
        norm = float(np.linalg.norm(H))
        if norm == 0.0 or abs(float(np.linalg.det(H))) < SINGULAR_TOLERANCE * norm**3:
            raise InvalidVisionError(
                "H", "singular", f"|det H| ≥ {SINGULAR_TOLERANCE} ‖H‖³ (an invertible map)"
            )
        # A homography is defined up to scale: one scale makes files comparable.
        H /= H[2, 2] if abs(H[2, 2]) > 1e-9 * norm else norm
        H.setflags(write=False)
        object.__setattr__(self, "H", H)

    def apply(self, pts: ArrayLike) -> Array:
        """Maps points (..., 2); points sent to infinity give Inf or NaN."""
        p = _xy("pts", pts)
        H = self.H
        with np.errstate(divide="ignore", invalid="ignore"):
            w = p[..., 0] * H[2, 0] + p[..., 1] * H[2, 1] + H[2, 2]
            x = (p[..., 0] * H[0, 0] + p[..., 1] * H[0, 1] + H[0, 2]) / w
            y = (p[..., 0] * H[1, 0] + p[..., 1] * H[1, 1] + H[1, 2]) / w
        return np.stack((x, y), axis=-1)

    def inverse(self) -> Homography:
        """The inverse map."""
        return Homography(np.array(np.linalg.inv(self.H), dtype=np.float64))


def _normalizer(p: Array, field: str) -> Array:
    # Hartley: centroid to the origin, mean distance √2, so the DLT's matrix is well
    # conditioned whatever the units (px against m here).
    c = p.mean(axis=0)
    d = p - c
    s = np.linalg.svd(d, compute_uv=False)
    if s[0] == 0.0 or s[1] < 1e-9 * s[0]:
        raise InvalidVisionError(
            field, "the points are collinear or coincide", "points spanning a plane"
        )
    k = math.sqrt(2.0) / float(np.mean(np.linalg.norm(d, axis=1)))
    return np.array([[k, 0.0, -k * c[0]], [0.0, k, -k * c[1]], [0.0, 0.0, 1.0]])


def fit_homography(src: ArrayLike, dst: ArrayLike) -> Homography:
    """The homography taking ``src`` to ``dst`` by least squares (normalized DLT, SVD).

    Args:
        src: points (N, 2), N ≥ 4.
        dst: their images (N, 2).

    Raises:
        InvalidVisionError: fewer than 4 points, non-finite ones, different counts, or
            a degenerate set (collinear, or too few in general position for one map).
    """
    p, q = _xy("src", src), _xy("dst", dst)
    for name, a in (("src", p), ("dst", q)):
        if a.ndim != 2 or a.shape[0] < 4:
            raise InvalidVisionError(name, f"shape {a.shape}", "(N, 2) points, N ≥ 4")
        if not np.isfinite(a).all():
            raise InvalidVisionError(name, "contains NaN or Inf", "finite points")
    if p.shape != q.shape:
        raise InvalidVisionError("dst", f"shape {q.shape}", f"the shape of src, {p.shape}")
    Ts, Td = _normalizer(p, "src"), _normalizer(q, "dst")
    a = p @ Ts[:2, :2].T + Ts[:2, 2]
    b = q @ Td[:2, :2].T + Td[:2, 2]
    n = len(a)
    one, zero = np.ones(n), np.zeros(n)
    x, y, u, v = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    # Rows of A h = 0 from u (h₃ᵀ x) = h₁ᵀ x and v (h₃ᵀ x) = h₂ᵀ x, x = (x, y, 1).
    rx = np.column_stack((x, y, one, zero, zero, zero, -u * x, -u * y, -u))
    ry = np.column_stack((zero, zero, zero, x, y, one, -v * x, -v * y, -v))
    _, s, Vt = np.linalg.svd(np.vstack((rx, ry)))
    # The solution is unique (up to scale) when the null space is one-dimensional: the
    # 8th singular value must stand clear of zero.
    if s[7] < 1e-9 * s[0]:
        raise InvalidVisionError(
            "src",
            "degenerate (three or more of four points collinear)",
            "points in general position",
        )
    Hn = Vt[-1].reshape(3, 3)
    return Homography(np.linalg.inv(Td) @ Hn @ Ts)


def default_grid(n_u: int = 5, n_v: int = 5) -> Array:
    """A grid of calibration points, board (u, v) (n_u · n_v, 2) m: u in ±0.25, v in
    0.05 to 0.56 (the playing area less a ball's radius and a margin), row by row."""
    for name, k in (("n_u", n_u), ("n_v", n_v)):
        if isinstance(k, bool) or not isinstance(k, int) or not 2 <= k <= 50:
            raise InvalidVisionError(name, f"{k!r}", "an integer, 2 to 50")
    u, v = np.meshgrid(np.linspace(-0.25, 0.25, n_u), np.linspace(0.05, 0.56, n_v))
    return np.column_stack((u.ravel(), v.ravel()))


#: The default calibration grid: 5 × 5 points (:func:`default_grid`).
DEFAULT_GRID = default_grid()


_ROW = Annotated[tuple[float, ...], Vector(3, -1e6, 1e6)]


@settings
class CalibrationFile(SettingsBase):
    """A calibration file's keys and their allowed values (:meth:`CameraCalibration.
    to_toml` writes one; the packaged ``data/camera_calibration.toml`` is an example).

    Raises:
        InvalidVisionError: an unknown, missing or out-of-range key, or a singular
            ``image_to_board`` (``field`` names the key, after the file when read from
            one).
    """

    error = InvalidVisionError

    source: Text
    width_px: Annotated[int, Int(1, 8192)]
    height_px: Annotated[int, Int(1, 8192)]
    points: Annotated[int, Int(4, 10**6)]
    rms_residual_px: Annotated[float, Real(0.0, 1e6, "px")]
    image_to_board: tuple[_ROW, _ROW, _ROW]

    def __post_init__(self) -> None:
        self.homography()

    def homography(self) -> Homography:
        """``image_to_board`` as a :class:`Homography`."""
        try:
            return Homography(np.array(self.image_to_board, dtype=np.float64))
        except InvalidVisionError as exc:
            raise InvalidVisionError("image_to_board", exc.problem, exc.allowed) from None


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """The image → board-plane map of a fixed camera, with its provenance.

    Board coordinates are (u, v) m of the ball's *centre*, on the plane n = BALL_RADIUS
    of the board frame (so ``scene.to_world((u, v, BALL_RADIUS))`` is the ball in the
    world); image coordinates follow :mod:`jtservo.sensory.pinhole`.

    Attributes:
        homography: image (x, y) px → board (u, v) m.
        width, height: the image size it was made at, pixels.
        rms_px: RMS distance between the measured centroids and the grid points mapped
            into the image, px.
        points: the number of calibration points.
        source: how it was made.

    Raises:
        InvalidVisionError: a field out of range (``field`` names it).
    """

    homography: Homography
    width: int
    height: int
    rms_px: float
    points: int
    source: str = ""
    _inverse: Homography = field(init=False, repr=False)

    def __post_init__(self) -> None:
        put = object.__setattr__
        if not isinstance(self.homography, Homography):
            raise InvalidVisionError("homography", type(self.homography).__name__, "a Homography")
        f = self._file(str(self.source))  # the file's checks, with its key names
        put(self, "width", f.width_px)
        put(self, "height", f.height_px)
        put(self, "rms_px", f.rms_residual_px)
        put(self, "points", f.points)
        put(self, "source", f.source)
        put(self, "_inverse", self.homography.inverse())

    def _file(self, source: str) -> CalibrationFile:
        H = self.homography.H
        return CalibrationFile(
            source=source,
            width_px=self.width,
            height_px=self.height,
            points=self.points,
            rms_residual_px=self.rms_px,
            image_to_board=(
                tuple(map(float, H[0])),
                tuple(map(float, H[1])),
                tuple(map(float, H[2])),
            ),
        )

    def image_to_board(self, px: ArrayLike) -> Array:
        """Image points (..., 2) px to board (u, v) (..., 2) m of the ball's centre."""
        return self.homography.apply(px)

    def board_to_image(self, uv: ArrayLike) -> Array:
        """Board (u, v) (..., 2) m of the ball's centre to image points (..., 2) px."""
        return self._inverse.apply(uv)

    # ----------------------------------------------------------------- files

    def to_toml(self, header: str = "") -> str:
        """The text of a calibration file (:meth:`from_toml` reads it back).

        Args:
            header: comment lines to put first (each gets a ``# ``).
        """
        lines = [f"# {x}".rstrip() for x in header.splitlines()]
        if lines:
            lines.append("")
        src = self.source.replace("\\", "\\\\").replace('"', '\\"')
        lines += [
            f'source = "{src}"',
            f"width_px = {self.width}",
            f"height_px = {self.height}",
            f"points = {self.points}",
            f"rms_residual_px = {self.rms_px!r}",
            "# Image (x, y, 1) px (x right, y down, origin at the image's top-left corner)",
            "# to board (u, v, 1) m of the ball centre (plane n = BALL_RADIUS), up to scale.",
            "image_to_board = [",
            *(f"  [{', '.join(repr(float(h)) for h in row)}]," for row in self.homography.H),
            "]",
            "",
        ]
        return "\n".join(lines)

    def save(self, path: str | Path, header: str = "") -> None:
        """Writes :meth:`to_toml` to ``path``."""
        Path(path).write_text(self.to_toml(header), encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path | None = None) -> CameraCalibration:
        """Reads a calibration file (the packaged one when ``path`` is None).

        Raises:
            InvalidVisionError: a missing or unreadable file, or not TOML (``field``
                ``"calibration_file"``), or a bad key (see :meth:`from_table`).
        """
        try:
            source, table = read_toml(path, PACKAGED, InvalidVisionError)
        except InvalidVisionError as exc:  # named as the vision settings name the file
            where = "the packaged file" if path is None else f"'{path}'"
            raise InvalidVisionError(
                "calibration_file", f"{where}: {exc.problem}", exc.allowed
            ) from None
        return cls.from_table(table, source)

    @classmethod
    def packaged(cls) -> CameraCalibration:
        """The packaged calibration of the default scene's camera (240 × 240, rendered)."""
        return cls.load(None)

    @classmethod
    def from_toml(cls, text: str, source: str = "") -> CameraCalibration:
        """Parses the text of a calibration file (``source`` names it in errors).

        Raises:
            InvalidVisionError: not TOML (``field`` "calibration_file"), or a bad key
                (see :meth:`from_table`).
        """
        try:
            table = parse_toml(text, source or "calibration", InvalidVisionError)
        except InvalidVisionError as exc:
            where = f"'{source}' " if source else ""
            raise InvalidVisionError(
                "calibration_file", f"{where}is {exc.problem}", exc.allowed
            ) from None
        return cls.from_table(table, source)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "") -> CameraCalibration:
        """The calibration of a parsed calibration file (:class:`CalibrationFile`).

        Raises:
            InvalidVisionError: an unknown or a missing key, a wrong type, a value out of
                range or a singular matrix (``field`` names the key, e.g.
                ``image_to_board[1][2]``, after ``"<source>: "`` when given).
        """
        if "source" not in table:  # (the loader would take the file's name for it)
            raise InvalidVisionError(
                f"{source}: source" if source else "source", "missing", "a string"
            )
        f = CalibrationFile.from_table(table, source)
        return cls(f.homography(), f.width_px, f.height_px, f.rms_residual_px, f.points, f.source)


def calibrate(
    grab: Callable[[tuple[float, float] | None], Gray],
    grid_uv: ArrayLike | None = None,
    level: int = DEFAULT_LEVEL,
    roi: Mask | None = None,
    *,
    min_pixels: int = DEFAULT_MIN_PIXELS,
    source: str = "",
) -> CameraCalibration:
    """Calibrates a camera with the ball placed at known board points.

    Images the empty board once and the ball at each grid point; in each difference
    (ball against empty) the thresholded set is the ball itself, so its centroid is the
    ball's image. The homography is fitted from the centroids to the points.

    Args:
        grab: the camera image (uint8 (H, W)) with the ball's centre at board (u, v) m,
            or with no ball in view for None.
        grid_uv: board points (N, 2) m, N ≥ 4, not collinear (default
            :data:`DEFAULT_GRID`).
        level: threshold on the difference (:func:`jtservo.sensory.image.locate`).
        roi: pixels that may count, bool (H, W), or None.
        min_pixels: fewest pixels to accept a ball.
        source: a description, kept in the result.

    Raises:
        InvalidVisionError: a grid point whose ball is not found (``field``
            ``grid_uv[i]``), images of differing sizes, or a degenerate grid.
    """
    grid = _xy("grid_uv", DEFAULT_GRID if grid_uv is None else grid_uv)
    if grid.ndim != 2 or len(grid) < 4 or not np.isfinite(grid).all():
        raise InvalidVisionError("grid_uv", f"shape {grid.shape}", "(N, 2) finite points, N ≥ 4")
    empty = grab(None)
    found = np.empty_like(grid)
    for i, (u, v) in enumerate(grid):
        image = grab((float(u), float(v)))
        if not isinstance(image, np.ndarray) or image.shape != getattr(empty, "shape", None):
            raise InvalidVisionError(
                f"grid_uv[{i}]", "grab returned an image of another size", "images of one size"
            )
        c = locate(empty, image, level, roi, min_pixels)
        if not c.valid:
            raise InvalidVisionError(
                f"grid_uv[{i}]",
                f"no ball found at (u, v) = ({u:.4f}, {v:.4f}) m ({c.pixels} px set)",
                "points where the camera sees the whole ball",
            )
        found[i] = (c.x_px, c.y_px)
    homography = fit_homography(found, grid)
    back = homography.inverse().apply(grid)
    rms = float(np.sqrt(np.mean(np.sum((back - found) ** 2, axis=1))))
    height, width = empty.shape
    return CameraCalibration(homography, int(width), int(height), rms, len(grid), source)
