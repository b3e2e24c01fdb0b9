"""The seed's gain limit is its loop delay: Kv_rot = 80 fails at 15 ms, holds at 2 ms.

Runs and classifies with ``benchmarks/gain_margin.py`` (imported from its folder), so the
test and the benchmark share one definition of stable.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import gain_margin

#: Measured (benchmarks/gain_margin.py): unstable at seed timing from 40 up, stable with
#: the 1 ms config up to 200; 80 is well inside both.
KV_ROT = 80.0
SEED_KV_ROT = 30.0


@pytest.mark.slow
def test_higher_rotational_damping_needs_the_shorter_loop():
    seed = gain_margin.prepared_config("seed")
    fast = gain_margin.prepared_config("fast")

    own = gain_margin.classify(gain_margin.run_step(seed, SEED_KV_ROT))
    assert own.stable, own

    slow_loop = gain_margin.run_step(seed, KV_ROT)
    verdict = gain_margin.classify(slow_loop)
    assert not verdict.stable, verdict
    assert slow_loop.error is None  # it oscillates at the torque limits; it does not crash
    assert {"decays", "no saturation"} <= set(verdict.failed), verdict

    fast_loop = gain_margin.run_step(fast, KV_ROT)
    assert fast_loop.around_the_loop_ms is not None and fast_loop.around_the_loop_ms < 3.0
    verdict = gain_margin.classify(fast_loop)
    assert verdict.stable, verdict
