"""``jtservo.bench.run_bench``: a tiny run without the peer has every key, positive times,
and the seed's Table 1 beside the terms; asking for a missing peer names the install."""

from __future__ import annotations

import json
import math
import sys

import pytest

from jtservo import bench
from jtservo.exceptions import InvalidInputError, JtservoError

TABLE_1_TERMS = {
    "job_assignment_planning": 1.4,
    "execution": 3.5,
    "joint_feedback": 0.5,
    "gravity": 2.1,
    "nullspace": 17.6,
    "jacobian": 4.7,
    "forward_kinematics": 3.2,
}


@pytest.fixture(scope="module")
def result() -> dict:
    return bench.run_bench(samples=40, peer=False, warmup=5, blocks=2, pool=8)


def test_tiny_run_has_the_cycle_and_every_term(result):
    assert result["peer"] is False
    assert "not requested" in result["peer_skipped"]
    assert "peer_cycle_median_us" not in result
    assert 0.0 < result["cycle_median_us"] <= result["cycle_p99_us"]
    assert result["cycle_iterations"] == 40
    assert len(result["cycle_block_medians_us"]) == 2
    assert all(x > 0 for x in result["cycle_block_medians_us"])
    assert set(TABLE_1_TERMS) <= set(result["terms"])
    for t in result["terms"].values():
        assert t["label"]
        assert 0.0 < t["median_us"] <= t["p99_us"]
    assert all(us > 0 for us in result["cycle_breakdown_median_us"].values())
    assert result["timer_overhead_median_us"] > 0
    assert result["targets"]["speedup_met"] is None
    assert isinstance(result["targets"]["cycle_median_met"], bool)
    assert result["versions"]["cpu_count"]
    assert "roboticstoolbox" not in result["versions"]
    json.dumps(result)  # JSON-ready


def test_terms_sit_beside_seed_table_1(result):
    for key, t in result["terms"].items():
        if key in TABLE_1_TERMS:
            assert t["seed_ms"] == pytest.approx(TABLE_1_TERMS[key])
            ratio = t["seed_ms"] * 1e3 / t["median_us"]
            assert t["seed_over_measured"] == pytest.approx(ratio)
        else:
            assert t["seed_ms"] is None and t["seed_over_measured"] is None


def test_report_renders_without_the_peer(result):
    text = bench.format_report(result)
    assert "full cycle" in text and "against seed Table 1" in text
    assert "peer comparison skipped" in text and "rtb peer cycle" not in text


def test_progress_counts_the_stages():
    seen: list[tuple[float, float]] = []
    bench.run_bench(
        samples=5,
        peer=False,
        progress=lambda d, n: seen.append((d, n)),
        warmup=0,
        blocks=1,
        pool=2,
    )
    assert seen[0] == (0, 4) and seen[-1] == (4, 4)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)


def test_missing_peer_named_with_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "roboticstoolbox", None)  # import now fails
    assert not bench.peer_available()
    with pytest.raises(JtservoError, match=r"pip install -e '\.\[bench\]'"):
        bench.run_bench(samples=5, peer=True)


def test_auto_peer_skips_when_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "roboticstoolbox", None)
    r = bench.run_bench(samples=5, peer=None, warmup=0, blocks=1, pool=2)
    assert r["peer"] is False and "pip install" in r["peer_skipped"]
    assert math.isfinite(r["cycle_median_us"])


@pytest.mark.parametrize("kwargs", [{"samples": 0}, {"samples": 2.5}, {"pool": 0}, {"warmup": -1}])
def test_bad_counts_are_refused(kwargs):
    args = {"samples": 5, "peer": False} | kwargs
    with pytest.raises(InvalidInputError):
        bench.run_bench(**args)
