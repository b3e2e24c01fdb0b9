"""The ball-catching image processing (seed §4.2): difference, threshold, histograms.

"Two images of the same field" are differenced, the absolute difference thresholded,
and the cumulative x and y histograms of the thresholded image give the pixel count
and the centroid of the moving ball. Images are uint8 grey (H, W), row 0 = top; image
coordinates follow :mod:`jtservo.sensory.pinhole` (pixel ``[r, c]`` has its centre at
(c + 0.5, r + 0.5)).

Why the *absolute* difference: between two images of a ball of uniform look on a still
background, |a − b| is non-zero on the symmetric difference of the two discs (plus, for
a shaded ball, where the discs overlap and the shading differs). The point reflection
about the midpoint m of the two centres swaps the discs (p ↦ 2m − p takes disc A onto
disc B, and a radially symmetric shading with it), so the thresholded set is point-
symmetric about m and its centroid is m: the ball's position at the mid time of the two
exposures, even when the discs overlap. A signed difference would need the sign to tell
the two apart, and a one-sided threshold would give one crescent, not the ball.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo.sensory.exceptions import InvalidVisionError

Gray = NDArray[np.uint8]
Mask = NDArray[np.bool_]
Counts = NDArray[np.int64]

#: Threshold on the absolute difference, grey levels: above the renderer's own
#: variations (none: it is deterministic) and well below the ball's contrast with the
#: board (60–140 levels), so the mask is the whole silhouette including the ball's dark
#: limb; higher levels cut the limb unevenly (the ball is lit from one side) and bias
#: the centroid by up to 0.8 px at 50.
DEFAULT_LEVEL = 15
#: Fewest pixels accepted as the ball (a 13 px ball moving 1 px gives about 26).
DEFAULT_MIN_PIXELS = 12
#: Largest distance between the centroid and the median accepted, px (a second blob,
#: such as the cup entering the image, pulls the mean much more than the median).
DEFAULT_MAX_SKEW_PX = 3.0


def _gray(field: str, image: object) -> Gray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
        desc = (
            f"{image.dtype} array of shape {image.shape}"
            if isinstance(image, np.ndarray)
            else type(image).__name__
        )
        raise InvalidVisionError(field, desc, "a uint8 grey image (H, W)")
    return image


def _mask(field: str, mask: object, shape: tuple[int, ...] | None = None) -> Mask:
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.ndim != 2:
        desc = (
            f"{mask.dtype} array of shape {mask.shape}"
            if isinstance(mask, np.ndarray)
            else type(mask).__name__
        )
        raise InvalidVisionError(field, desc, "a bool mask (H, W)")
    if shape is not None and mask.shape != shape:
        raise InvalidVisionError(field, f"shape {mask.shape}", f"the image's shape {shape}")
    return mask


def _rank(field: str, rank: object, shape: tuple[int, ...]) -> NDArray[np.float64]:
    if not isinstance(rank, np.ndarray) or rank.shape != shape or rank.dtype.kind != "f":
        desc = f"{rank.dtype} {rank.shape}" if isinstance(rank, np.ndarray) else repr(rank)
        raise InvalidVisionError(field, desc, f"a float array of shape {shape}")
    return rank


def _counts(field: str, h: ArrayLike) -> Counts:
    a = np.asarray(h)
    if a.ndim != 1 or a.size == 0 or not np.issubdtype(a.dtype, np.integer) or (a < 0).any():
        raise InvalidVisionError(field, f"{a.dtype} array of shape {a.shape}", "counts ≥ 0 (n,)")
    return a.astype(np.int64, copy=False)


def to_gray(rgb: NDArray[np.uint8]) -> Gray:
    """The luma of an RGB (or RGBA) uint8 image (H, W, 3|4): uint8 (H, W).

    Rec. 601 weights in 8-bit fixed point, (77 R + 150 G + 29 B + 128) >> 8, so white
    stays 255.
    """
    if (
        not isinstance(rgb, np.ndarray)
        or rgb.dtype != np.uint8
        or rgb.ndim != 3
        or rgb.shape[2] not in (3, 4)
    ):
        desc = f"{rgb.dtype} {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise InvalidVisionError("rgb", desc, "a uint8 RGB image (H, W, 3) or RGBA (H, W, 4)")
    c = rgb.astype(np.uint16)
    y = (77 * c[..., 0] + 150 * c[..., 1] + 29 * c[..., 2] + 128) >> 8
    return y.astype(np.uint8)


def difference(a: Gray, b: Gray) -> Gray:
    """|a − b| of two grey images of the same size, uint8 (H, W)."""
    a, b = _gray("a", a), _gray("b", b)
    if a.shape != b.shape:
        raise InvalidVisionError("b", f"shape {b.shape}", f"the shape of a, {a.shape}")
    # max − min never wraps around in uint8, unlike a − b.
    return np.maximum(a, b) - np.minimum(a, b)


def _level(level: object) -> int:
    if isinstance(level, bool) or not isinstance(level, int | np.integer) or not 0 <= level <= 254:
        raise InvalidVisionError("level", f"{level!r}", "an integer grey level, 0 to 254")
    return int(level)


def threshold(diff: Gray, level: int) -> Mask:
    """The pixels whose difference is above ``level`` (0 to 254): bool (H, W)."""
    return _gray("diff", diff) > _level(level)


def histograms(mask: Mask) -> tuple[Counts, Counts]:
    """The x and y histograms of a mask: set pixels per column hx (W,) and per row hy (H,)."""
    m = _mask("mask", mask)
    return m.sum(axis=0, dtype=np.int64), m.sum(axis=1, dtype=np.int64)


def cumulative(h: ArrayLike) -> Counts:
    """The cumulative histogram (n,): entry i counts bins 0..i; the last is the total."""
    return np.cumsum(_counts("h", h))


def median(h: ArrayLike) -> float:
    """The median of a histogram from its cumulative histogram, px (image coordinates).

    Each bin i covers [i, i + 1) with its count spread evenly, so the cumulative count
    is piecewise linear; the median is where it reaches half the total (the middle of
    the run where it equals half, as between two separate blobs).

    Raises:
        InvalidVisionError: the histogram is empty (no pixels).
    """
    counts = _counts("h", h)
    F = np.concatenate(([0], np.cumsum(counts)))  # F[k]: pixels left of x = k
    total = int(F[-1])
    if total == 0:
        raise InvalidVisionError("h", "no pixels", "a histogram with at least one count")
    half = 0.5 * total
    lo = int(np.searchsorted(F, half, side="left"))  # first edge with F ≥ half
    if F[lo] == half:
        hi = int(np.searchsorted(F, half, side="right")) - 1  # last edge with F == half
        return 0.5 * (lo + hi)
    k = lo - 1  # F[k] < half < F[k + 1]: inside bin k
    return k + (half - float(F[k])) / float(counts[k])


def centroid(hx: ArrayLike, hy: ArrayLike) -> tuple[float, float]:
    """The centroid (x, y) px of a mask from its x and y histograms (first moments).

    Raises:
        InvalidVisionError: empty histograms, or two that count different totals.
    """
    cx, cy = _counts("hx", hx), _counts("hy", hy)
    n = int(cx.sum())
    if n == 0:
        raise InvalidVisionError("hx", "no pixels", "histograms with at least one count")
    if int(cy.sum()) != n:
        raise InvalidVisionError("hy", f"{int(cy.sum())} pixels", f"the {n} pixels of hx")
    # Pixel i's centre is at i + 0.5.
    x = float(cx @ (np.arange(cx.size) + 0.5)) / n
    y = float(cy @ (np.arange(cy.size) + 0.5)) / n
    return x, y


def polygon_mask(width: int, height: int, polygon_px: ArrayLike) -> Mask:
    """The pixels whose centres lie inside a polygon: bool (height, width).

    Args:
        width, height: the image size, pixels.
        polygon_px: the vertices (N, 2) px, N ≥ 3, in order (either way round); the
            even–odd rule decides the inside of a self-crossing polygon.
    """
    for name, n in (("width", width), ("height", height)):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= n <= 8192:
            raise InvalidVisionError(name, f"{n!r}", "an integer, 1 to 8192 px")
    try:
        P = np.asarray(polygon_px, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidVisionError("polygon_px", f"{polygon_px!r}", "an (N, 2) array, px") from None
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3:
        raise InvalidVisionError("polygon_px", f"shape {P.shape}", "(N, 2) vertices, N ≥ 3")
    if not np.isfinite(P).all():
        raise InvalidVisionError("polygon_px", "contains NaN or Inf", "finite vertices, px")
    x = np.arange(int(width)) + 0.5
    y = (np.arange(int(height)) + 0.5)[:, None]
    inside = np.zeros((int(height), int(width)), dtype=bool)
    for (x0, y0), (x1, y1) in zip(P, np.roll(P, -1, axis=0), strict=True):
        if y0 == y1:
            continue  # a horizontal edge is never crossed by a horizontal ray
        crosses = (y0 > y) != (y1 > y)  # (H, 1): rows whose centre line meets the edge
        x_cut = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < x_cut)  # the ray to the right of the pixel crosses it
    return inside


@dataclass(frozen=True)
class Centroid:
    """Where the moving ball is in an image pair.

    Attributes:
        x_px, y_px: the centroid of the thresholded difference, image coordinates px
            (NaN when no pixel is set).
        pixels: set pixels in the region of interest.
        valid: at least ``min_pixels`` pixels, and the centroid within ``max_skew_px``
            of the median on both axes.
        median_x_px, median_y_px: the medians from the cumulative histograms, px (NaN
            when no pixel is set).
        far_x_px, far_y_px: the centre of the set pixel that ranks highest in the
            ``rank`` map :func:`locate` was given (the blob's far end in that direction),
            px; NaN without a map or a pixel.
        clipped: some set pixel lies in the ``edge`` band :func:`locate` was given (the
            blob runs into the region's boundary there, so part of it is cut away).
        dropped: set pixels left out as something entering the region across the
            ``edge`` band (``drop_entering``), not the ball.
        extent_across: the largest minus the smallest value of the ``across`` map
            :func:`locate` was given over the set pixels (e.g. the blob's width along
            the board's edge, m); NaN without a map or a pixel.
        cap_x_px, cap_y_px, cap_pixels, cap_extent_across: the far cap, the set pixels
            within ``cap`` (on the ``rank`` map) of the far end: its centroid, px, its
            pixel count and its ``extent_across``; NaN (0 pixels) without ``cap``.
    """

    x_px: float
    y_px: float
    pixels: int
    valid: bool
    median_x_px: float = math.nan
    median_y_px: float = math.nan
    far_x_px: float = math.nan
    far_y_px: float = math.nan
    clipped: bool = False
    dropped: int = 0
    extent_across: float = math.nan
    cap_x_px: float = math.nan
    cap_y_px: float = math.nan
    cap_pixels: int = 0
    cap_extent_across: float = math.nan


def _dilate8(m: Mask) -> Mask:
    """``m`` grown by one pixel to its 8 neighbours."""
    out = m.copy()
    out[1:, :] |= m[:-1, :]
    out[:-1, :] |= m[1:, :]
    grown = out.copy()
    grown[:, 1:] |= out[:, :-1]
    grown[:, :-1] |= out[:, 1:]
    return grown


def _drop_entering(mask: Mask, edge: Mask, min_pixels: int) -> tuple[Mask, int]:
    """``mask`` without the blobs that enter it across ``edge`` (see :func:`locate`),
    and how many pixels those were."""
    blobs: list[Mask] = []  # each blob that touches the edge, flooded once
    seeds = mask & edge
    while seeds.any():
        r, c = np.argwhere(seeds)[0]
        seed = np.zeros_like(mask)
        seed[r, c] = True
        blob = connected_to(mask, seed)
        blobs.append(blob)
        seeds &= ~blob
    if not blobs:
        return mask, 0
    clear = mask & ~np.logical_or.reduce(blobs)
    if int(np.count_nonzero(clear)) < min_pixels:
        return mask, 0
    # A blob entering within the columns of the clear pixels, widened by half their
    # width each side, and starting within their height below them, is the ball's own
    # lower part (a fast ball's two images apart, the second one cut by the edge):
    # kept. The cup's image is wider than that, or further down.
    cols = np.nonzero(clear.any(axis=0))[0]
    rows = np.nonzero(clear.any(axis=1))[0]
    half = 0.5 * (cols[-1] - cols[0] + 1)
    lo, hi = cols[0] - half, cols[-1] + half
    below = rows[-1] + (rows[-1] - rows[0] + 1)  # rows grow down the image
    drop = np.zeros_like(mask)
    for blob in blobs:
        bc = np.nonzero(blob.any(axis=0))[0]
        top = int(np.nonzero(blob.any(axis=1))[0][0])
        if bc[0] < lo or bc[-1] > hi or top > below:
            drop |= blob
    return mask & ~drop, int(np.count_nonzero(drop))


def connected_to(mask: Mask, seeds: Mask) -> Mask:
    """The pixels of ``mask`` joined to a pixel of ``mask & seeds`` through set pixels
    (8-connected): the blobs of ``mask`` that touch ``seeds``, bool (H, W)."""
    m = _mask("mask", mask)
    grown = m & _mask("seeds", seeds, m.shape)
    if not grown.any():
        return grown
    rows, cols = np.nonzero(m.any(axis=1))[0], np.nonzero(m.any(axis=0))[0]
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    sub_m, sub = m[box], grown[box]
    while True:  # a blob's geodesic length of steps, on its bounding box only
        nxt = _dilate8(sub) & sub_m
        if np.array_equal(nxt, sub):
            break
        sub = nxt
    out = np.zeros_like(m)
    out[box] = sub
    return out


def locate(
    a: Gray,
    b: Gray,
    level: int = DEFAULT_LEVEL,
    roi: Mask | None = None,
    min_pixels: int = DEFAULT_MIN_PIXELS,
    max_skew_px: float | None = DEFAULT_MAX_SKEW_PX,
    rank: NDArray[np.float64] | None = None,
    edge: Mask | None = None,
    drop_entering: bool = False,
    across: NDArray[np.float64] | None = None,
    cap: float = 0.0,
) -> Centroid:
    """The moving ball's centroid in two images of the same field (seed §4.2).

    Differences, thresholds at ``level``, keeps the region of interest, takes the x and
    y histograms and their first moments; the cumulative histograms give the pixel
    count and the medians, a check on the centroid. The centroid is the ball's image at
    the mid time of the two exposures (see the module docstring).

    Args:
        a, b: the two images, uint8 (H, W).
        level: threshold on |a − b|, 0 to 254.
        roi: pixels that may count, bool (H, W) (e.g. :func:`polygon_mask` of the
            board's playing area); None: all.
        min_pixels: fewest pixels for a valid centroid, ≥ 1.
        max_skew_px: largest |centroid − median| on either axis for a valid centroid,
            px; None: no check.
        rank: a value per pixel, float (H, W) (e.g. the board's ``v`` at each pixel's
            centre): the set pixel ranking highest is the blob's far end (``far_x_px``,
            ``far_y_px``). A blob cut by the region's boundary keeps its far end.
        edge: pixels of a boundary band, bool (H, W): ``clipped`` when a set pixel is in
            it.
        drop_entering: leave out the blobs (8-connected) that touch the ``edge`` band
            when at least ``min_pixels`` set pixels remain apart from them: something
            that moves into the region across that edge (the cup and the arm, from below
            the board's edge) is not the ball while the ball is seen clear of it. With
            nothing clear of them (the ball itself cut by the edge, or run into the
            cup), every set pixel counts, as without.
        across: a value per pixel, float (H, W) (e.g. the board's ``u``): its range
            over the set pixels is ``extent_across``.
        cap: with ``rank``, the depth of the blob's far cap on the rank map (e.g. m
            down the slope from the far end), > 0; 0: no cap.

    Raises:
        InvalidVisionError: malformed images, mask or settings (``field`` names it).
    """
    diff = difference(a, b)
    mask = threshold(diff, level)
    if roi is not None:
        mask &= _mask("roi", roi, diff.shape)
    if (
        isinstance(min_pixels, bool)
        or not isinstance(min_pixels, int | np.integer)
        or min_pixels < 1
    ):
        raise InvalidVisionError("min_pixels", f"{min_pixels!r}", "an integer ≥ 1")
    if max_skew_px is not None and not (
        isinstance(max_skew_px, int | float) and 0.0 <= max_skew_px < math.inf
    ):
        raise InvalidVisionError(
            "max_skew_px", f"{max_skew_px!r}", "a finite number ≥ 0 px, or None"
        )
    ranks = None if rank is None else _rank("rank", rank, diff.shape)
    edges = None if edge is None else _mask("edge", edge, diff.shape)
    acr = None if across is None else _rank("across", across, diff.shape)
    if isinstance(cap, bool) or not isinstance(cap, int | float) or not 0.0 <= cap < math.inf:
        raise InvalidVisionError("cap", f"{cap!r}", "a finite number ≥ 0")
    dropped = 0
    if drop_entering and edges is not None:
        mask, dropped = _drop_entering(mask, edges, int(min_pixels))
    hx, hy = histograms(mask)
    n = int(cumulative(hx)[-1])
    if n == 0:
        return Centroid(math.nan, math.nan, 0, False)
    x, y = centroid(hx, hy)
    mx, my = median(hx), median(hy)
    valid = n >= min_pixels
    if max_skew_px is not None:
        valid = valid and max(abs(x - mx), abs(y - my)) <= max_skew_px
    far_x = far_y = math.nan
    cap_x = cap_y = cap_extent = math.nan
    cap_n = 0
    if ranks is not None:
        ranked = np.where(mask, ranks, -np.inf)
        r, c = np.unravel_index(int(np.argmax(ranked)), mask.shape)
        far_x, far_y = float(c) + 0.5, float(r) + 0.5  # the pixel's centre
        if cap > 0.0:
            in_cap = ranked >= ranks[r, c] - cap
            rows, cols = np.nonzero(in_cap)
            cap_n = int(rows.size)
            cap_x, cap_y = float(cols.mean()) + 0.5, float(rows.mean()) + 0.5
            if acr is not None:
                values = acr[in_cap]
                cap_extent = float(values.max() - values.min())
    clipped = edges is not None and bool((mask & edges).any())
    extent = math.nan
    if acr is not None:
        values = acr[mask]
        extent = float(values.max() - values.min())
    return Centroid(
        x,
        y,
        n,
        bool(valid),
        mx,
        my,
        far_x,
        far_y,
        clipped,
        dropped,
        extent,
        cap_x,
        cap_y,
        cap_n,
        cap_extent,
    )
