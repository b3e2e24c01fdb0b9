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
