"""The vision's timing as measured from a run's trace (seed §4.2: a new ball position
every 66.7 ms, 103 ms after the first image's exposure).

The Ball World Model's writes carry the sample time of the image pair behind them (the
mid time of its two exposures), so the trace alone gives both figures, in lockstep
(where they are the configured ones) and in real time (where they are what the host
managed).

The first exposure is taken as the pair's mid time less half a frame interval. An
exposure sees the plant at its last tick and is stamped with that tick's time, so when
the second exposure falls between ticks the mid time moves later by up to half a tick:
a lockstep run on the seed's 5 ms plant tick reads about 1 ms under its configured
latency (103 ms reads 101.8 ms).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jtservo.rcs.clock import NS
from jtservo.rcs.trace import Trace
from jtservo.sensory.settings import VisionSettings


def vision_timing(trace: Trace, vision: VisionSettings, since_s: float = 0.0) -> dict[str, Any]:
    """Image pairs and new ball positions written (updates that saw the ball), the update
    period (median time between two of them, ms) and the latency (first exposure to
    the ball position in common memory, ms: p50, p99, max), after ``since_s``."""
    since = round(since_s * NS)
    pairs = trace.writes("camera_pair")
    ball = trace.writes("ball_state")
    # An update that did not see the ball repeats the last sample's time: only the
    # writes of a new sample measure the vision's delay.
    new = np.ones(len(ball), dtype=bool)
    new[1:] = ball[1:, 2] != ball[:-1, 2]
    ball = ball[new & (ball[:, 0] >= since) & (ball[:, 2] >= 0)]
    out: dict[str, Any] = {
        "camera_pairs": int(np.sum(pairs[:, 0] >= since)),
        "ball_positions": len(ball),
        "update_period_ms": None,
        "latency_p50_ms": None,
        "latency_p99_ms": None,
        "latency_max_ms": None,
    }
    if len(ball) > 1:
        out["update_period_ms"] = float(np.median(np.diff(ball[:, 0]))) / 1e6
    if len(ball):
        # t_sample is the pair's mid time: its first exposure was half a frame earlier.
        first = ball[:, 2] - 0.5 * vision.frame_interval_s * NS
        latency = (ball[:, 0] - first) / 1e6
        out["latency_p50_ms"] = float(np.percentile(latency, 50))
        out["latency_p99_ms"] = float(np.percentile(latency, 99))
        out["latency_max_ms"] = float(latency.max())
    return out
