"""The taught board pose (seed §4.2): three points on the board surface, fitted and stored.

"The board position is determined by teaching three points on the board surface; the
board position and orientation is then stored in a data file." The Primitive Planning
process and the Ball World Model read it from there (it is the world model's knowledge
of the board). :class:`BoardPose` is that data: the board frame of
:class:`jtservo.sim.board.BoardScene` (origin at the bottom-edge centre on the playing
surface, ``u`` across, ``v`` up the slope, ``n`` out of the surface) as estimated from
the taught points, with the points themselves and the fit's residual.

The fit (:meth:`BoardPose.from_points`) is a rigid one (Kabsch, by SVD): each taught
point is where the gripper touched a known mark (u, v) on the surface, so the points are
the marks, (u, v, 0) in board coordinates, moved by the unknown rotation and origin.

The gripper's contact geometry. The taught point is the tool point, which is not where
the gripper touches the board. The gripper's collision shape is a capsule of radius
r = 0.04 m (:data:`GRIPPER_TIP_RADIUS`) along the tool's z axis d (world, unit, pointing
out of the gripper), ending in a hemisphere whose centre is r behind the tool point, so
the tool point is the capsule's lowest point when it points straight down. On a plane of
normal n the hemisphere touches where its centre is r above the plane::

    c = p − r d        (the hemisphere's centre, from the tool point p)
    s = c − r n        (the contact point on the surface)
    s = p − r (d + n)

With the gripper vertical (d = −z) on a board tilted θ, d + n = n − z has a normal part
(n − z)·n = 1 − cos θ and a tangential part of length sin θ up the slope: the tool point
is r(1 − cos θ) above the surface (0.82 mm at 11.6°) and r sin θ (8.0 mm) down the slope
from the contact point. A height-only correction (``surface_offset`` = r(1 − cos θ))
would leave the 8 mm shift in the fitted origin, so the full correction, with the tool
axes read with the points, is applied when ``tool_axes`` is given. It needs n, which
the fit gives, but no iteration: the hemisphere centres c_i = p_i − r d_i lie on a plane
r above the surface, so fitting the marks to them gives the board's rotation exactly,
and the surface points are s_i = c_i − r n, a common translation of the centres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field

from jtservo._validate import rotation_matrix
from jtservo.exceptions import InvalidInputError
from jtservo.sensory.exceptions import SensoryError
from jtservo.settings import (
    Allowed,
    Real,
    SettingsBase,
    Text,
    Vector,
    parse_toml,
    read_toml,
    settings,
)

Array = NDArray[np.float64]

#: The gripper's collision capsule radius, m (``[gripper] radius_m`` of the K-1607 file).
GRIPPER_TIP_RADIUS = 0.04
#: Largest disagreement allowed between a pair of marks' spacing and the measured one, m.
SPACING_TOLERANCE = 0.01
#: Smallest spread of the points (and of the marks) about their best-fit line, m (RMS):
#: nearly collinear points leave the rotation about that line undetermined.
MIN_SPREAD = 0.02
#: The packaged data file, in :mod:`jtservo.sensory`'s ``data`` folder.
DATA_FILE = "board_pose.toml"


class BoardPoseError(InvalidInputError, SensoryError):
    """A board pose, its taught points or its data file is malformed or inconsistent.

    ``field`` names the input (``marks_uv``, ``points_world[2]``) or the file's key
    (``board_pose.toml: R_world_board``).

    Attributes:
        key: the TOML key at fault, for file errors (``"(file)"`` for the whole file);
            None otherwise.
    """

    def __init__(self, field: str, problem: str, allowed: str, key: str | None = None) -> None:
        self.key = key
        super().__init__(field, problem, allowed)


def _array(field: str, value: ArrayLike, cols: int, unit: str) -> Array:
    allowed = f"an (N, {cols}) array of finite numbers, N ≥ 3, {unit}"
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BoardPoseError(field, f"not numeric: {value!r}", allowed) from None
    if a.ndim != 2 or a.shape[1] != cols or a.shape[0] < 3:
        raise BoardPoseError(field, f"shape {a.shape}", allowed)
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if len(bad):
        i = int(bad[0])
        raise BoardPoseError(f"{field}[{i}]", f"{a[i].tolist()} is not finite", allowed)
    return a


def _spread(x: Array) -> float:
    """RMS distance of the rows of ``x`` from their best-fit line, m."""
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    return float(math.sqrt(float(np.sum(s[1:] ** 2)) / len(x)))


def _kabsch(marks: Array, points: Array) -> tuple[Array, Array, float]:
    """R, o minimising Σ |R m_i + o − p_i|² (proper rotation), and the RMS residual."""
    m0, p0 = marks.mean(axis=0), points.mean(axis=0)
    H = (marks - m0).T @ (points - p0)
    U, _, Vt = np.linalg.svd(H)
    # The marks are planar (n = 0), so H has rank 2 and the third axis comes from the
    # determinant: R = V diag(1, 1, ±1) Uᵀ is the proper rotation, n = u × v.
    sign = 1.0 if np.linalg.det(Vt.T @ U.T) > 0.0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, sign]) @ U.T
    o = p0 - R @ m0
    res = float(np.sqrt(np.mean(np.sum((marks @ R.T + o - points) ** 2, axis=1))))
    return R, o, res


def _readonly(a: Array) -> Array:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class BoardPose:
    """The board frame in the world, as taught.

    Attributes:
        origin: the board frame's origin (bottom-edge centre, on the surface), world
            (3,) m; read-only.
        R_world_board: (3, 3) rotation, columns u, v, n in world axes; read-only.
        points: the taught surface points (N, 3) world m, N ≥ 3: where the gripper
            touched the marks (the tool points corrected for the contact geometry, see
            the module docstring); read-only.
        marks: the marks' board coordinates (N, 2) (u, v) m, one per point; read-only.
        residual: RMS distance of the points from the fitted marks, m.
        source: how the pose was made (free text).

    Raises:
        BoardPoseError: a shape, a non-finite value, or ``R_world_board`` not a rotation.
    """

    origin: Array
    R_world_board: Array
    points: Array
    marks: Array
    residual: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        put = object.__setattr__
        o = np.array(self.origin, dtype=np.float64)
        if o.shape != (3,) or not np.isfinite(o).all():
            raise BoardPoseError("origin", f"{self.origin!r}", "three finite numbers, world m")
        put(self, "origin", _readonly(o))
        R = rotation_matrix("R_world_board", self.R_world_board, BoardPoseError)
        put(self, "R_world_board", _readonly(R))
        p = _array("points", self.points, 3, "world m")
        m = _array("marks", self.marks, 2, "board (u, v) m")
        if len(p) != len(m):
            raise BoardPoseError(
                "marks", f"{len(m)} marks for {len(p)} points", "one mark per point"
            )
        put(self, "points", _readonly(p))
        put(self, "marks", _readonly(m))
        r = float(self.residual)
        if not (math.isfinite(r) and r >= 0.0):
            raise BoardPoseError("residual", f"{self.residual!r}", "a finite number ≥ 0, m")
        put(self, "residual", r)
        put(self, "source", str(self.source))

    # ----------------------------------------------------------------- geometry

    @property
    def normal(self) -> Array:
        """n, the surface normal, world (3,)."""
        return self.R_world_board[:, 2].copy()

    @property
    def tilt_deg(self) -> float:
        """The angle between n and world +z, degrees (the board's slope)."""
        return math.degrees(math.acos(max(-1.0, min(1.0, float(self.R_world_board[2, 2])))))

    def to_world(self, uvn: ArrayLike) -> Array:
        """Board (u, v, n) (…, 3) m to world (…, 3) m."""
        return np.asarray(uvn, dtype=np.float64) @ self.R_world_board.T + self.origin

    def to_board(self, p: ArrayLike) -> Array:
        """World (…, 3) m to board (u, v, n) (…, 3) m."""
        return (np.asarray(p, dtype=np.float64) - self.origin) @ self.R_world_board

    def errors(self, origin: ArrayLike, R_world_board: ArrayLike) -> dict[str, float]:
        """How far this pose is from another (the truth): origin error mm, the angle of
        the rotation between them deg, and the angle between their normals deg."""
        o = np.asarray(origin, dtype=np.float64)
        R = np.asarray(R_world_board, dtype=np.float64)
        dR = self.R_world_board @ R.T
        c = max(-1.0, min(1.0, 0.5 * (float(np.trace(dR)) - 1.0)))
        cn = max(-1.0, min(1.0, float(self.R_world_board[:, 2] @ R[:, 2])))
        return {
            "origin_error_mm": 1e3 * float(np.linalg.norm(self.origin - o)),
            "angle_error_deg": math.degrees(math.acos(c)),
            "normal_error_deg": math.degrees(math.acos(cn)),
        }

    # ----------------------------------------------------------------- the fit

    @classmethod
    def from_points(
        cls,
        points_world: ArrayLike,
        marks_uv: ArrayLike,
        surface_offset: float = 0.0,
        *,
        tool_axes: ArrayLike | None = None,
        tip_radius: float = GRIPPER_TIP_RADIUS,
        spacing_tol: float = SPACING_TOLERANCE,
        up: ArrayLike | None = (0.0, 0.0, 1.0),
        source: str = "",
    ) -> BoardPose:
        """Fits the board frame to taught points at known marks (rigid, least squares).

        Args:
            points_world: the taught points (N, 3) world m, N ≥ 3, in the marks' order.
            marks_uv: where each point touched the board, (N, 2) board (u, v) m.
            surface_offset: a known height of the taught points above the surface along
                n, m (a pointer or spacer of known length), removed after the fit.
            tool_axes: the tool's z axis (N, 3) world, unit, at each point (column 2 of
                R_world_tool, read with the point). When given, each point is corrected
                for the gripper's round tip of radius ``tip_radius``: s = p − r (d + n)
                (see the module docstring). The tip must face the board (d·n < 0).
            tip_radius: the tip's radius r, m, 0 to 0.2.
            spacing_tol: largest allowed disagreement between the distance of any two
                marks and of their points, m (a wrong mark, or points in the wrong order).
            up: a direction n must lean toward (the surface faces it), world; None to
                skip. Three points and three marks fit a mirrored frame as well as the
                true one when the points are given in the wrong order; this catches it.
            source: how the points were taught (stored in the pose).

        Returns:
            The pose, with ``points`` the surface points used and ``residual`` the
            fit's RMS error, m.

        Raises:
            BoardPoseError: shapes, non-finite values, (nearly) collinear points or
                marks, spacings that disagree, a tip that does not face the board, or a
                normal pointing away from ``up``; ``field`` names the input.
        """
        p = _array("points_world", points_world, 3, "world m")
        uv = _array("marks_uv", marks_uv, 2, "board (u, v) m")
        if len(uv) != len(p):
            raise BoardPoseError(
                "marks_uv", f"{len(uv)} marks for {len(p)} points", "one mark per point"
            )
        off = float(surface_offset)
        if not (math.isfinite(off) and abs(off) <= 0.5):
            raise BoardPoseError("surface_offset", f"{surface_offset!r} m", "-0.5 to 0.5 m")
        r = float(tip_radius)
        if not (math.isfinite(r) and 0.0 <= r <= 0.2):
            raise BoardPoseError("tip_radius", f"{tip_radius!r} m", "0 to 0.2 m")
        tol = float(spacing_tol)
        if not (math.isfinite(tol) and tol > 0.0):
            raise BoardPoseError("spacing_tol", f"{spacing_tol!r} m", "a positive length, m")
        d: Array | None = None
        if tool_axes is not None:
            d = _array("tool_axes", tool_axes, 3, "unit vectors, world")
            if d.shape != p.shape:
                raise BoardPoseError("tool_axes", f"shape {d.shape}", f"shape {p.shape}")
            norms = np.linalg.norm(d, axis=1)
            i = int(np.argmax(np.abs(norms - 1.0)))
            if abs(norms[i] - 1.0) > 1e-6:
                raise BoardPoseError(f"tool_axes[{i}]", f"length {norms[i]:.6f}", "unit vectors")
        spread = _spread(uv)
        if spread < MIN_SPREAD:
            raise BoardPoseError(
                "marks_uv",
                f"(nearly) collinear: {1e3 * spread:.2f} mm RMS from their best-fit line",
                f"marks spanning the board, at least {1e3 * MIN_SPREAD:.0f} mm RMS off a line",
            )
        marks = np.column_stack((uv, np.zeros(len(uv))))
        # With the tip's geometry, fit the hemisphere centres c = p − r d: they lie on a
        # plane r above the surface, so the fit's rotation is the board's and its origin
        # is r along n above the board's (s = c − r n, a common translation).
        c = p if d is None else p - r * d
        # The centres, not the raw tool points, must span the plane: tilted tool axes
        # can bring the tool points nearer a line than the touches are.
        spread = _spread(c)
        if spread < MIN_SPREAD:
            raise BoardPoseError(
                "points_world",
                f"(nearly) collinear: {1e3 * spread:.2f} mm RMS from their best-fit line",
                f"points spanning a plane, at least {1e3 * MIN_SPREAD:.0f} mm RMS off a line",
            )
        # Each pair's spacing, marks vs centres (the surface points but for a common
        # shift): a wrong mark or a swapped pair shows here, where the fit's residual
        # would spread it over all the points.
        worst, pair = 0.0, (0, 1)
        for i in range(len(c)):
            for j in range(i + 1, len(c)):
                dm = float(np.linalg.norm(uv[i] - uv[j]))
                dp = float(np.linalg.norm(c[i] - c[j]))
                if abs(dp - dm) > worst:
                    worst, pair = abs(dp - dm), (i, j)
        if worst > tol:
            i, j = pair
            raise BoardPoseError(
                f"marks_uv[{i}], marks_uv[{j}]",
                f"{1e3 * float(np.linalg.norm(uv[i] - uv[j])):.1f} mm apart, but their "
                f"points are {1e3 * float(np.linalg.norm(c[i] - c[j])):.1f} mm apart",
                f"spacings agreeing within {1e3 * tol:.1f} mm (marks in the points' order)",
            )
        R, o, res = _kabsch(marks, c)
        if up is not None:
            up_v = np.asarray(up, dtype=np.float64)
            if float(R[:, 2] @ up_v) <= 0.0:
                raise BoardPoseError(
                    "points_world",
                    "the fitted normal points away from 'up': the points are in the "
                    "mirror order of the marks",
                    "points in the same order as marks_uv (n = u × v toward 'up')",
                )
        s = c
        if d is not None:
            facing = d @ R[:, 2]
            i = int(np.argmax(facing))
            if facing[i] >= 0.0:
                raise BoardPoseError(
                    f"tool_axes[{i}]",
                    f"the tip does not face the board (d·n = {facing[i]:.3f})",
                    "tool axes pointing into the board (d·n < 0)",
                )
            o = o - r * R[:, 2]
            s = c - r * R[:, 2]
        n = R[:, 2]
        o = o - off * n
        s = s - off * n
        return cls(o, R, s, uv, res, source)

    # ----------------------------------------------------------------- the file

    def to_toml(self) -> str:
        """The pose as the text of a board pose file (:meth:`from_toml` reads it back)."""

        def vec(x: ArrayLike) -> str:
            return "[" + ", ".join(repr(float(v)) for v in np.asarray(x)) + "]"

        source = self.source.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
        lines = [
            f'source = "{source}"',
            "# RMS distance of the taught points from the fitted marks, m.",
            f"residual_m = {self.residual!r}",
            "# The board frame's origin (bottom-edge centre, on the surface), world m.",
            f"origin_m = {vec(self.origin)}",
            "# R_world_board, row by row; its columns are u, v, n in world axes.",
            "R_world_board = [",
            *(f"    {vec(row)}," for row in self.R_world_board),
            "]",
            "",
            "# The taught surface points, world m, and the marks they touched, board (u, v) m.",
        ]
        for p, m in zip(self.points, self.marks, strict=True):
            lines += ["[[point]]", f"mark_uv_m = {vec(m)}", f"world_m = {vec(p)}", ""]
        return "\n".join(lines)

    def write(self, path: str | Path, header: str = "") -> Path:
        """Writes :meth:`to_toml` to ``path`` after ``header`` (comment lines); returns it."""
        out = Path(path)
        try:
            out.write_text(header + self.to_toml(), encoding="utf-8")
        except OSError as exc:
            raise BoardPoseError(
                "path", f"cannot write '{out}' ({exc.strerror})", "a writable file"
            ) from None
        return out

    @staticmethod
    def default_path() -> Path:
        """The packaged board pose file (``jtservo/sensory/data/board_pose.toml``)."""
        return Path(str(resources.files("jtservo.sensory").joinpath(f"data/{DATA_FILE}")))

    @classmethod
    def default(cls) -> BoardPose:
        """The packaged board pose (taught on the default :class:`BoardScene`)."""
        return cls.load(cls.default_path())

    @classmethod
    def load(cls, path: str | Path) -> BoardPose:
        """Reads a board pose file.

        Raises:
            BoardPoseError: missing or unreadable file, not TOML, or a bad key (``field``
                is ``"<file name>: <key>"``, ``key`` the key, ``"(file)"`` for the file).
        """
        p = Path(path)
        try:
            _, table = read_toml(p, None, BoardPoseError)
        except BoardPoseError as exc:
            raise BoardPoseError(
                f"{p.name}: (file)", f"'{p}': {exc.problem}", exc.allowed, "(file)"
            ) from None
        return cls.from_table(table, p.name)

    @classmethod
    def from_toml(cls, text: str, source: str = "board pose") -> BoardPose:
        """Parses the text of a board pose file (``source`` names it in errors)."""
        try:
            table = parse_toml(text, source, BoardPoseError)
        except BoardPoseError as exc:
            raise BoardPoseError(exc.field, exc.problem, exc.allowed, "(file)") from None
        return cls.from_table(table, source)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "board pose") -> BoardPose:
        """The pose of a parsed board pose file (:class:`BoardPoseFile`).

        Raises:
            BoardPoseError: an unknown, missing or out-of-range key, or ``R_world_board``
                not a rotation (``field`` ``"<source>: <key>"``, ``key`` the key).
        """
        try:
            f = BoardPoseFile.from_table({"source": "", **table}, source)
        except BoardPoseError as exc:
            key = exc.field.removeprefix(f"{source}: ")
            raise BoardPoseError(exc.field, exc.problem, exc.allowed, key) from None
        world = np.array([pt.world_m for pt in f.point])
        marks = np.array([pt.mark_uv_m for pt in f.point])
        R = np.array(f.R_world_board, dtype=np.float64)
        return cls(np.array(f.origin_m), R, world, marks, f.residual_m, f.source)


@settings
class PointData(SettingsBase):
    """One ``[[point]]`` of a board pose file: a taught surface point and its mark."""

    error = BoardPoseError
    mark_uv_m: Annotated[tuple[float, ...], Vector(2, -2.0, 2.0, "board m")]
    world_m: Annotated[tuple[float, ...], Vector(3, -10.0, 10.0, "world m")]


_ROW = Annotated[tuple[float, ...], Vector(3)]


@settings
class BoardPoseFile(SettingsBase):
    """A board pose file's keys and their allowed values (:meth:`BoardPose.to_toml`
    writes one; ``source`` may be left out).

    Raises:
        BoardPoseError: an unknown, missing or out-of-range key, fewer than three
            points, or ``R_world_board`` not a rotation (``field`` names the key).
    """

    error = BoardPoseError

    source: Text
    residual_m: Annotated[float, Real(0.0, 1.0, "m")]
    origin_m: Annotated[tuple[float, ...], Vector(3, -10.0, 10.0, "world m")]
    R_world_board: Annotated[
        tuple[_ROW, _ROW, _ROW], Allowed("three rows of three numbers, a rotation")
    ]
    point: Annotated[
        tuple[PointData, ...], Field(min_length=3), Allowed("at least three [[point]] tables")
    ]

    def __post_init__(self) -> None:
        rotation_matrix("R_world_board", self.R_world_board, BoardPoseError)
