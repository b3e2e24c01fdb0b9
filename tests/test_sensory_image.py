"""The ball-catching image processing: differencing, threshold, histograms, centroid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jtservo.sensory import InvalidVisionError
from jtservo.sensory.image import (
    Centroid,
    centroid,
    connected_to,
    cumulative,
    difference,
    histograms,
    locate,
    median,
    polygon_mask,
    threshold,
    to_gray,
)

SHAPE = (120, 160)  # (H, W)
BOARD, BALL = 60, 230


def disc(
    centre: tuple[float, float],
    radius: float,
    shape: tuple[int, int] = SHAPE,
    fg: int = BALL,
    bg: int = BOARD,
    s: int = 8,
) -> np.ndarray:
    """A uniform disc at image point ``centre`` (x, y) px on a uniform background,
    anti-aliased with s × s samples a pixel (sample centres symmetric in each pixel)."""
    h, w = shape
    img = np.full(shape, float(bg))
    c0, c1 = max(0, int(centre[0] - radius) - 1), min(w, int(centre[0] + radius) + 2)
    r0, r1 = max(0, int(centre[1] - radius) - 1), min(h, int(centre[1] + radius) + 2)
    off = (np.arange(s) + 0.5) / s
    xs = (np.arange(c0, c1)[:, None] + off).ravel()
    ys = (np.arange(r0, r1)[:, None] + off).ravel()
    inside = (xs[None, :] - centre[0]) ** 2 + (ys[:, None] - centre[1]) ** 2 <= radius**2
    cover = inside.reshape(r1 - r0, s, c1 - c0, s).mean(axis=(1, 3))
    img[r0:r1, c0:c1] += cover * (fg - bg)
    return np.rint(img).astype(np.uint8)


def empty(shape: tuple[int, int] = SHAPE, bg: int = BOARD) -> np.ndarray:
    return np.full(shape, bg, dtype=np.uint8)


# ----------------------------------------------------------------------------- basics


def test_to_gray_is_rec601_luma_in_fixed_point() -> None:
    rgb = np.array([[[255, 255, 255], [0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255]]])
    g = to_gray(rgb.astype(np.uint8))
    assert g.dtype == np.uint8 and g.shape == (1, 5)
    assert g.tolist() == [[255, 0, 77, 149, 29]]
    rgba = np.dstack((rgb, np.full((1, 5), 7))).astype(np.uint8)
    assert np.array_equal(to_gray(rgba), g)  # alpha is ignored


def test_difference_is_absolute_and_never_wraps() -> None:
    a = np.array([[0, 255, 10]], dtype=np.uint8)
    b = np.array([[255, 0, 12]], dtype=np.uint8)
    d = difference(a, b)
    assert d.dtype == np.uint8
    assert d.tolist() == [[255, 255, 2]]
    assert np.array_equal(d, difference(b, a))


def test_threshold_is_strictly_above_the_level() -> None:
    d = np.array([[14, 15, 16]], dtype=np.uint8)
    assert threshold(d, 15).tolist() == [[False, False, True]]


def test_histograms_count_columns_and_rows_and_cumulate() -> None:
    mask = np.zeros((4, 6), dtype=bool)
    mask[1, 2] = mask[2, 2] = mask[2, 5] = True
    hx, hy = histograms(mask)
    assert hx.tolist() == [0, 0, 2, 0, 0, 1]
    assert hy.tolist() == [0, 1, 2, 0]
    assert cumulative(hx).tolist() == [0, 0, 2, 2, 2, 3]
    x, y = centroid(hx, hy)
    # Pixel [r, c] has its centre at (c + 0.5, r + 0.5).
    assert x == pytest.approx((2.5 + 2.5 + 5.5) / 3)
    assert y == pytest.approx((1.5 + 2.5 + 2.5) / 3)


def test_median_from_the_cumulative_histogram() -> None:
    assert median([0, 0, 4, 0]) == pytest.approx(2.5)  # one full bin: its middle
    assert median([1, 1]) == pytest.approx(1.0)
    assert median([0, 3, 0, 0, 0, 3, 0]) == pytest.approx(3.5)  # two blobs: between
    assert median([2, 0, 0, 1]) == pytest.approx(0.75)
    with pytest.raises(InvalidVisionError) as err:
        median([0, 0])
    assert err.value.field == "h"


def test_centroid_of_nothing_raises() -> None:
    with pytest.raises(InvalidVisionError) as err:
        centroid(np.zeros(5, dtype=np.int64), np.zeros(4, dtype=np.int64))
    assert err.value.field == "hx"
    with pytest.raises(InvalidVisionError) as err:
        centroid([1, 0], [0, 0])
    assert err.value.field == "hy"


# ----------------------------------------------------------------------------- the ball


def test_single_disc_centroid_is_its_centre() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        c = rng.uniform(20.0, 100.0, 2)
        got = locate(empty(), disc((c[0], c[1]), 10.0), 40)
        assert got.valid
        # The digitization error of a thresholded 20 px disc: under 0.1 px.
        assert abs(got.x_px - c[0]) < 0.1 and abs(got.y_px - c[1]) < 0.1


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ((40.3, 50.7), (90.7, 70.3)),  # apart
        ((60.3, 55.2), (64.7, 57.8)),  # overlapping: two crescents
        ((30.85, 80.1), (31.15, 79.9)),  # a third of a pixel apart
    ],
)
def test_two_discs_give_the_midpoint(a: tuple[float, float], b: tuple[float, float]) -> None:
    """Centres chosen with their midpoint on a pixel edge or centre, so that the
    digitization is symmetric too: then the midpoint is exact."""
    got = locate(disc(a, 10.0), disc(b, 10.0), 40, min_pixels=1)
    assert got.valid
    mid = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]))
    assert got.x_px == pytest.approx(mid[0], abs=0.05)
    assert got.y_px == pytest.approx(mid[1], abs=0.05)
    assert got.median_x_px == pytest.approx(mid[0], abs=0.05)
    assert got.median_y_px == pytest.approx(mid[1], abs=0.05)


def test_two_discs_at_the_same_sub_pixel_phase() -> None:
    a, b = (40.3, 50.7), (70.3, 57.7)
    got = locate(disc(a, 10.0), disc(b, 10.0), 40)
    one_a = locate(empty(), disc(a, 10.0), 40)
    one_b = locate(empty(), disc(b, 10.0), 40)
    # The pair's centroid is the mean of the two discs' (equal pixel patterns) ...
    assert got.x_px == pytest.approx(0.5 * (one_a.x_px + one_b.x_px), abs=1e-9)
    assert got.y_px == pytest.approx(0.5 * (one_a.y_px + one_b.y_px), abs=1e-9)
    # ... so the midpoint within one disc's digitization error.
    assert got.x_px == pytest.approx(55.3, abs=0.1)
    assert got.y_px == pytest.approx(54.2, abs=0.1)


def test_overlapping_discs_keep_the_midpoint_where_a_signed_cut_would_not() -> None:
    a, b = (60.0, 60.0), (66.0, 60.0)
    got = locate(disc(a, 12.0), disc(b, 12.0), 40)
    assert got.x_px == pytest.approx(63.0, abs=0.05)
    # One crescent alone (b brighter than a) lies well off the midpoint.
    one = (disc(b, 12.0).astype(int) - disc(a, 12.0).astype(int)) > 40
    x, _ = centroid(*histograms(one))
    assert x > 63.0 + 5.0


def test_no_motion_no_ball() -> None:
    img = disc((50.0, 50.0), 10.0)
    got = locate(img, img.copy(), 15)
    assert isinstance(got, Centroid)
    assert got.pixels == 0 and not got.valid
    assert math.isnan(got.x_px) and math.isnan(got.y_px) and math.isnan(got.median_x_px)
    # A blob below min_pixels is no ball either (its centroid is still reported).
    few = locate(empty(), disc((50.0, 50.0), 1.2), 15, min_pixels=12)
    assert 0 < few.pixels < 12 and not few.valid
    assert few.x_px == pytest.approx(50.0, abs=0.5)


def test_roi_keeps_a_blob_outside_the_board_out() -> None:
    a, b = (50.3, 40.6), (62.3, 44.6)
    cup = disc((140.0, 110.0), 8.0)  # e.g. the cup at the bottom edge, moving
    img_a = disc(a, 8.0)
    img_b = np.maximum(disc(b, 8.0), cup)  # the second image also has the cup
    board = polygon_mask(SHAPE[1], SHAPE[0], [(5, 5), (120, 5), (120, 95), (5, 95)])
    got = locate(img_a, img_b, 40, roi=board)
    assert got.valid
    assert got.x_px == pytest.approx(56.3, abs=0.05)
    assert got.y_px == pytest.approx(42.6, abs=0.05)
    # Without the region of interest the cup pulls the centroid off, and the median
    # check flags it.
    stray = locate(img_a, img_b, 40)
    assert abs(stray.x_px - 56.3) > 5.0
    assert not stray.valid
    assert locate(img_a, img_b, 40, max_skew_px=None).valid


def test_a_blob_cut_by_the_region_keeps_its_far_end_and_says_it_is_cut() -> None:
    # A ball moving down the image (y grows) into a region that stops at row 56.
    a, b = (80.0, 46.0), (80.0, 54.0)
    roi = polygon_mask(SHAPE[1], SHAPE[0], [(0, 0), (160, 0), (160, 56), (0, 56)])
    up = -np.broadcast_to((np.arange(SHAPE[0]) + 0.5)[:, None], SHAPE).astype(float)
    edge = roi & (up < -54.0)  # the region's last two rows
    whole = locate(disc(a, 8.0), disc(b, 8.0), 40, rank=up, edge=edge)
    cut = locate(disc(a, 8.0), disc(b, 8.0), 40, roi=roi, rank=up, edge=edge)
    assert whole.y_px == pytest.approx(50.0, abs=0.1) and whole.clipped  # (no region)
    assert cut.clipped and cut.y_px < 48.0  # the centroid rides up, away from the cut
    # The far end is the first disc's top either way, the centre one radius and half
    # the travel below it.
    assert cut.far_y_px == whole.far_y_px == pytest.approx(46.0 - 8.0 + 0.5, abs=0.5)
    clear = locate(disc((80.0, 26.0), 8.0), disc((80.0, 34.0), 8.0), 40, roi=roi, edge=edge)
    assert not clear.clipped and math.isnan(clear.far_y_px)  # no rank map: no far end


def _cut_region() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A region that stops at row 100 (its last two rows the edge band), the rank up
    the image, and the column index as the map across: (roi, rank, edge, across)."""
    roi = polygon_mask(SHAPE[1], SHAPE[0], [(0, 0), (160, 0), (160, 100), (0, 100)])
    up = -np.broadcast_to((np.arange(SHAPE[0]) + 0.5)[:, None], SHAPE).astype(float)
    edge = roi & (up < -98.0)
    across = np.broadcast_to((np.arange(SHAPE[1]) + 0.5)[None, :], SHAPE).astype(float)
    return roi, up, edge, np.ascontiguousarray(across)


def test_connected_to_takes_the_blobs_that_touch_the_seeds() -> None:
    m = np.zeros((8, 8), bool)
    m[0:3, 0:2] = True  # a blob touching the seed
    m[3, 2] = True  # joined to it diagonally (8-connected)
    m[6:8, 6:8] = True  # another blob
    seeds = np.zeros_like(m)
    seeds[0, 0] = True
    got = connected_to(m, seeds)
    assert got.sum() == 7 and got[3, 2] and not got[6:, 6:].any()
    assert not connected_to(m, np.zeros_like(m)).any()


def test_the_cup_entering_across_the_bottom_is_left_out() -> None:
    """The cup rising into the region across its bottom edge and moving: its blob joins
    the mask; with ``drop_entering`` the ball clear of it is located as if it were not
    there, and the cup's pixels are counted as dropped."""
    roi, up, edge, _ = _cut_region()
    a, b = (50.3, 40.6), (52.3, 48.6)
    img_a = np.maximum(disc(a, 6.0), disc((110.0, 112.0), 20.0))
    img_b = np.maximum(disc(b, 6.0), disc((118.0, 110.0), 20.0))
    alone = locate(disc(a, 6.0), disc(b, 6.0), 40, roi, rank=up, edge=edge)
    mixed = locate(img_a, img_b, 40, roi, rank=up, edge=edge)
    assert mixed.clipped and abs(mixed.x_px - alone.x_px) > 5.0  # pulled toward the cup
    got = locate(img_a, img_b, 40, roi, rank=up, edge=edge, drop_entering=True)
    assert got.valid and not got.clipped and got.dropped > 0
    assert (got.x_px, got.y_px, got.pixels) == (alone.x_px, alone.y_px, alone.pixels)
    # Nothing clear of the edge band (the ball itself cut): every pixel counts.
    low = locate(disc((80.0, 94.0), 6.0), disc((80.0, 102.0), 6.0), 40, roi, rank=up, edge=edge)
    low_drop = locate(
        disc((80.0, 94.0), 6.0),
        disc((80.0, 102.0), 6.0),
        40,
        roi,
        rank=up,
        edge=edge,
        drop_entering=True,
    )
    assert low_drop == low and low.clipped and low_drop.dropped == 0


def test_a_fast_balls_second_image_cut_by_the_edge_is_kept() -> None:
    """Two images of a fast ball apart, the second one in the edge band: it is the
    ball's own (below the first, within its columns), not something entering."""
    roi, up, edge, _ = _cut_region()
    a, b = (80.0, 82.0), (82.0, 99.0)
    plain = locate(disc(a, 6.0), disc(b, 6.0), 40, roi, rank=up, edge=edge)
    got = locate(disc(a, 6.0), disc(b, 6.0), 40, roi, rank=up, edge=edge, drop_entering=True)
    assert got == plain and got.clipped and got.dropped == 0


def test_extent_across_is_the_blobs_width_on_the_map() -> None:
    *_, across = _cut_region()
    got = locate(disc((50.0, 40.0), 6.0), disc((60.0, 40.0), 6.0), 40, across=across)
    assert got.extent_across == pytest.approx(10.0 + 2 * 6.0 - 1.0, abs=1.0)
    assert math.isnan(locate(disc((50.0, 40.0), 6.0), disc((60.0, 40.0), 6.0), 40).extent_across)


def test_the_far_cap_is_the_top_of_the_first_image() -> None:
    """The far cap (the set pixels within ``cap`` of the far end on the rank map) of a
    ball moving down and across: centred across on the first image, its width that of
    a disc's cap; a cup's blob joined below it changes neither."""
    roi, up, edge, across = _cut_region()
    a, b = (60.0, 70.0), (64.0, 82.0)
    alone = locate(disc(a, 8.0), disc(b, 8.0), 40, roi, rank=up, edge=edge, across=across, cap=4.0)
    assert alone.cap_x_px == pytest.approx(a[0], abs=0.3)
    assert alone.cap_y_px < a[1] - 4.0 and alone.cap_pixels > 10
    assert alone.cap_extent_across == pytest.approx(2 * math.sqrt(8.0**2 - 4.0**2), abs=2.0)
    cup_a, cup_b = disc((70.0, 116.0), 30.0), disc((76.0, 116.0), 30.0)
    joined = locate(
        np.maximum(disc(a, 8.0), cup_a),
        np.maximum(disc(b, 8.0), cup_b),
        40,
        roi,
        rank=up,
        edge=edge,
        across=across,
        cap=4.0,
    )
    assert joined.clipped and joined.extent_across > 40.0  # one blob, wider than a ball
    assert (joined.cap_x_px, joined.cap_y_px) == (alone.cap_x_px, alone.cap_y_px)
    assert math.isnan(locate(disc(a, 8.0), disc(b, 8.0), 40, rank=up).cap_x_px)  # no cap


def test_a_joined_blob_is_placed_from_its_far_cap() -> None:
    from jtservo.sensory.world_model import CutBlobCentre

    cut = CutBlobCentre(keep=3, max_age_s=0.5)
    assert cut.from_cap(0.0, 0.1, 0.2) is None  # no uncut blob seen yet
    for k, (dv, du) in enumerate(((0.030, -0.004), (0.031, -0.005), (0.029, -0.006))):
        cut.centre_v(0.1 * k, 0.5, 0.5 + dv, False, du)
    got = cut.from_cap(0.25, 0.1, 0.2)
    assert got == pytest.approx((0.1 + 0.005, 0.2 - 0.030))
    assert cut.from_cap(0.9, 0.1, 0.2) is None  # too old to say anything
    seed_style = CutBlobCentre()
    seed_style.centre_v(0.0, 0.5, 0.53, False)  # no cap offset given
    assert seed_style.from_cap(0.1, 0.1, 0.2) is None


@settings(max_examples=40, deadline=None)
@given(
    ax=st.floats(25.0, 135.0),
    ay=st.floats(25.0, 95.0),
    mx=st.integers(60, 200),
    my=st.integers(60, 140),
    radius=st.floats(3.0, 12.0),
    fg=st.integers(120, 255),
)
def test_pair_centroid_is_the_midpoint_property(
    ax: float, ay: float, mx: int, my: int, radius: float, fg: int
) -> None:
    """Any two equal discs whose midpoint lies on the half-pixel lattice (so that the
    pixel grid is point-symmetric about it): the thresholded difference, overlapping or
    not, has its centroid and its median exactly there."""
    m = (0.5 * mx, 0.5 * my)
    b = (2.0 * m[0] - ax, 2.0 * m[1] - ay)
    lo, hi = radius + 1, (SHAPE[1] - radius - 1, SHAPE[0] - radius - 1)
    if not (lo < b[0] < hi[0] and lo < b[1] < hi[1]):
        return  # the second disc would leave the image
    got = locate(disc((ax, ay), radius, fg=fg), disc(b, radius, fg=fg), 30, min_pixels=1)
    if got.pixels == 0:
        assert math.hypot(ax - b[0], ay - b[1]) < 0.5  # (almost) the same place
        return
    assert got.x_px == pytest.approx(m[0], abs=1e-9)
    assert got.y_px == pytest.approx(m[1], abs=1e-9)
    assert got.median_x_px == pytest.approx(m[0], abs=1e-9)
    assert got.median_y_px == pytest.approx(m[1], abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    a=st.tuples(st.floats(30.0, 130.0), st.floats(30.0, 90.0)),
    step=st.tuples(st.integers(-40, 40), st.integers(-30, 30)),
)
def test_pair_centroid_with_whole_pixel_steps_property(
    a: tuple[float, float], step: tuple[int, int]
) -> None:
    """Discs a whole number of pixels apart have the same pixel pattern, so the pair's
    centroid is the first disc's shifted by half the step: the midpoint within a single
    disc's digitization error."""
    b = (a[0] + step[0], a[1] + step[1])
    inside = 12 < b[0] < SHAPE[1] - 12 and 12 < b[1] < SHAPE[0] - 12
    if not inside or math.hypot(*step) < 21:
        return  # off the image, or overlapping (covered by the test above)
    got = locate(disc(a, 10.0), disc(b, 10.0), 40)
    one = locate(empty(), disc(a, 10.0), 40)
    assert got.valid
    assert got.x_px == pytest.approx(one.x_px + 0.5 * step[0], abs=1e-9)
    assert got.y_px == pytest.approx(one.y_px + 0.5 * step[1], abs=1e-9)
    # A thresholded 10 px disc's centroid is off its true centre by up to 0.116 px (the
    # worst of 3000 random centres): the digitization error, not the method's.
    assert got.x_px == pytest.approx(0.5 * (a[0] + b[0]), abs=0.2)
    assert got.y_px == pytest.approx(0.5 * (a[1] + b[1]), abs=0.2)


# ----------------------------------------------------------------------------- polygons


def test_polygon_mask_uses_pixel_centres() -> None:
    m = polygon_mask(6, 5, [(1.0, 1.0), (4.0, 1.0), (4.0, 3.0), (1.0, 3.0)])
    expect = np.zeros((5, 6), dtype=bool)
    expect[1:3, 1:4] = True  # centres 1.5..3.5 across, 1.5..2.5 down
    assert np.array_equal(m, expect)
    # Either way round, the same pixels.
    back = polygon_mask(6, 5, [(1.0, 3.0), (4.0, 3.0), (4.0, 1.0), (1.0, 1.0)])
    assert np.array_equal(back, m)


def test_polygon_mask_area_of_a_tilted_quadrilateral() -> None:
    quad = np.array([(20.3, 10.1), (140.7, 18.9), (130.2, 110.4), (12.5, 100.0)])
    m = polygon_mask(160, 120, quad)
    x, y = quad[:, 0], quad[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert m.sum() == pytest.approx(area, rel=0.01)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: locate(empty().astype(np.int16), empty(), 15), "a"),
        (lambda: locate(empty(), empty((10, 10)), 15), "b"),
        (lambda: locate(empty(), empty(), 255), "level"),
        (lambda: locate(empty(), empty(), 15, roi=np.ones((3, 3), bool)), "roi"),
        (lambda: locate(empty(), empty(), 15, min_pixels=0), "min_pixels"),
        (lambda: locate(empty(), empty(), 15, max_skew_px=-1.0), "max_skew_px"),
        (lambda: locate(empty(), empty(), 15, rank=np.zeros(SHAPE, int)), "rank"),
        (lambda: locate(empty(), empty(), 15, edge=np.ones((3, 3), bool)), "edge"),
        (lambda: locate(empty(), empty(), 15, across=np.zeros(SHAPE, int)), "across"),
        (lambda: locate(empty(), empty(), 15, cap=-1.0), "cap"),
        (lambda: to_gray(np.zeros((4, 4), np.uint8)), "rgb"),
        (lambda: threshold(empty(), True), "level"),
        (lambda: histograms(empty()), "mask"),
        (lambda: polygon_mask(10, 10, [(0, 0), (1, 1)]), "polygon_px"),
        (lambda: polygon_mask(10, 10, [(0, 0), (1, 1), (np.nan, 2)]), "polygon_px"),
        (lambda: polygon_mask(0, 10, [(0, 0), (1, 1), (0, 2)]), "width"),
    ],
)
def test_bad_inputs_name_the_field(call: object, field: str) -> None:
    with pytest.raises(InvalidVisionError) as err:
        call()  # type: ignore[operator]
    assert err.value.field == field
