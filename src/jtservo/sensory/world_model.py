"""World modelling of the ball (seed §4.2): filtered centroids mapped to the board and
the world, and the seed's linear prediction.

The image centroid goes through the camera's calibration (image → board plane at the
ball centre's height) and the taught board pose (board → world). The filter is a gate:
a sample that would mean a ball faster than ``max_speed_m_s`` since the last accepted
one, or that jumps back up the board, is an outlier (a pin's shadow, the cup, a blob
split by a pin) and is dropped, so P_n and P_{n−1} are always two plausible positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import finite_array
from jtservo.sensory.exceptions import InvalidVisionError

Array = NDArray[np.float64]


def predict(p_n: ArrayLike, p_prev: ArrayLike, w: float = 1.0) -> Array:
    """The seed's estimate of the current ball position (§4.2).

    P_est = P_n + w (P_n − P_{n−1}): with w = 1, a constant-velocity extrapolation over
    one update period (67 ms of the 103 ms latency).

    Args:
        p_n: the most recent sample (..., 3) m.
        p_prev: the previous sample (..., 3) m.
        w: the prediction factor, ≥ 0.
    """
    a = np.asarray(p_n, dtype=np.float64)
    a = finite_array("p_n", a, a.shape)
    b = finite_array("p_prev", p_prev, a.shape)
    if not (math.isfinite(w) and w >= 0.0):
        raise InvalidVisionError("w", f"{w!r}", "a finite number ≥ 0")
    return a + w * (a - b)  # seed §4.2, P_est = P_n + w(P_n − P_{n−1})


@dataclass(frozen=True)
class BallSample:
    """One accepted ball position.

    Attributes:
        t: sample time (the image pair's mid time), s.
        uv: board (u, v) of the ball centre, m.
        index: the image pair's number.
    """

    t: float
    uv: tuple[float, float]
    index: int


class BallTracker:
    """Keeps the last two accepted samples of the rolling ball.

    Args:
        max_speed_m_s: samples implying a faster ball are dropped.
        max_gap_s: a gap longer than this starts a new track (the ball came back).
        max_climb_m: how far up the slope a sample may be from the last (a ball bounces
            back off a pin, but not far), m.
    """

    def __init__(
        self, max_speed_m_s: float = 4.0, max_gap_s: float = 0.5, max_climb_m: float = 0.06
    ) -> None:
        self.max_speed = max_speed_m_s
        self.max_gap = max_gap_s
        self.max_climb = max_climb_m
        self.last: BallSample | None = None
        self.prev: BallSample | None = None
        self.count = 0
        self.rejected = 0

    def update(self, sample: BallSample | None) -> bool:
        """Offers a sample (None: no ball this update); True if it was accepted."""
        if sample is None:
            return False
        last = self.last
        if last is not None and sample.t - last.t > self.max_gap:
            self.last, self.prev, self.count, last = None, None, 0, None
        if last is not None:
            dt = sample.t - last.t
            d = np.subtract(sample.uv, last.uv)
            if dt <= 0.0 or float(np.hypot(*d)) > self.max_speed * dt or d[1] > self.max_climb:
                self.rejected += 1
                return False
        self.prev, self.last = last, sample
        self.count += 1
        return True


class CutBlobCentre:
    """Where the centre of a blob cut by the region's bottom edge is, up the slope.

    The region of interest stops above the board's edge (``roi_bottom_m``), so a ball
    near it loses the lower part of its blob and the centroid rides up the slope: by
    about +8 mm with the ball's centre 40 mm above the edge, +22 at 10 mm (both image
    pairs of the fast camera; up to +40 at the seed's timing, the two exposures further
    apart). The blob's far end up the slope (the first exposure's top) is not cut, and
    it lies a steady distance above the centre: the ball's radius on the image and half
    its travel between the exposures, which changes little over the last few
    centimetres. So a cut blob's centre is its far end less the median distance
    measured on the last ``keep`` uncut blobs of the same roll (within ``max_age_s``).

    A blob joined with the cup's (the rendered camera sees the cup rise into the region
    across its bottom edge, and the ball runs into it there) has a centroid that is
    neither's, across as well: :meth:`from_cap` places it from its far cap (the set
    pixels just below the far end, the first exposure's top) across and from its far
    end up the slope, less their distances from the centre on the last uncut blobs.

    Args:
        keep: uncut blobs whose far-end distance is kept, ≥ 1.
        max_age_s: an uncut blob older than this says nothing of the present roll, s.
    """

    def __init__(self, keep: int = 3, max_age_s: float = 0.5) -> None:
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise InvalidVisionError("keep", f"{keep!r}", "an integer ≥ 1")
        if not (math.isfinite(max_age_s) and max_age_s > 0.0):
            raise InvalidVisionError("max_age_s", f"{max_age_s!r}", "a finite number > 0 s")
        self.keep = keep
        self.max_age_s = max_age_s
        # (t s, far end − centre in v m, far cap − centre in u m)
        self._seen: list[tuple[float, float, float]] = []

    def centre_v(
        self, t: float, v_centroid: float, v_far: float, cut: bool, u_cap_offset: float = math.nan
    ) -> float:
        """The blob's centre v at sample time ``t`` (s) from its centroid's and far end's
        v (m) and whether it is cut; a cut blob with no recent uncut one keeps its
        centroid (nothing better is known). An uncut blob's ``u_cap_offset`` (its far
        cap's u less its centroid's, m) is kept for :meth:`from_cap`."""
        if not cut:
            self._seen = [*self._seen, (t, v_far - v_centroid, u_cap_offset)][-self.keep :]
            return v_centroid
        recent = [d for ts, d, _ in self._seen if t - ts <= self.max_age_s]
        if not recent:
            return v_centroid
        return v_far - float(np.median(recent))

    def from_cap(self, t: float, u_cap: float, v_far: float) -> tuple[float, float] | None:
        """The centre (u, v) m at sample time ``t`` (s) of a blob joined with another
        from its far cap's u and far end's v (m), or None without a recent uncut blob
        to measure their distances from the centre on."""
        recent = [(d, e) for ts, d, e in self._seen if t - ts <= self.max_age_s]
        recent = [(d, e) for d, e in recent if math.isfinite(e)]
        if not recent:
            return None
        dv, du = np.median(np.array(recent), axis=0)
        return u_cap - float(du), v_far - float(dv)
