"""The stability map (``jtservo bench --stability``): its classifier tells an oscillating
run from a settling one, its search finds the top of the stable range, its scaled loops
are the seed's shortened, and the command writes the figure and the table; bad input
exits 2 with one line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from jtservo.cli import EXIT_BAD_INPUT, main
from jtservo.experiments import stability as st
from jtservo.rcs.exceptions import ConfigError
from jtservo.servo.gains import FREE_SPACE

# -- the classifier ----------------------------------------------------------------------


def _synthetic(amplitude_at_end: float, tau_Nm: float = 10.0) -> st.StepResponse:
    """A 3 s response whose joint 6 oscillates at 8 Hz, its velocity amplitude falling
    linearly from 0.5 rad/s peak-to-peak to ``amplitude_at_end`` × that; every joint's
    torque ``tau_Nm``; the tool 0.1° and 1 mm from its goal."""
    t = np.arange(0.0, 3.0, 0.0025)
    envelope = 1.0 + (amplitude_at_end - 1.0) * t / t[-1]
    q = np.zeros((t.size, 7))
    w = 2 * math.pi * 8.0
    q[:, 5] = 0.25 / w * envelope * np.sin(w * t)  # q̇ amplitude 0.25 rad/s: 0.5 peak-to-peak
    ts = np.arange(0.01, 3.0 + 1e-9, 0.01)
    return st.StepResponse(
        config="synthetic",
        gains=FREE_SPACE,
        t=t,
        q=q,
        tau=np.full((t.size, 7), tau_Nm),
        braked=np.zeros(t.size, dtype=bool),
        torque_limit=np.array([600.0, 900.0, 300.0, 300.0, 80.0, 80.0, 40.0]),
        t_sample=ts,
        orientation_error_deg=np.full(ts.size, 0.1),
        position_error_m=np.full(ts.size, 0.001),
    )


def test_the_classifier_on_synthetic_responses():
    decaying = st.classify(_synthetic(0.1))
    assert decaying.stable, decaying
    sustained = st.classify(_synthetic(1.0))
    assert not sustained.stable and sustained.failed == ("decays",), sustained
    pinned = st.classify(_synthetic(0.1, tau_Nm=40.0))  # joint 7 at its 40 N·m limit
    assert pinned.failed == ("no saturation",), pinned


def test_the_classifier_tells_an_unstable_run_from_a_stable_one():
    seed = st.point_config("seed")
    own = st.run_step(seed, FREE_SPACE)
    verdict = st.classify(own)
    assert own.around_the_loop_ms == pytest.approx(15.0)
    assert verdict.stable, verdict

    huge = st.run_step(seed, st.gains_with("kv_rot", 300.0))  # 10× the seed's Kv_rot
    verdict = st.classify(huge)
    assert not verdict.stable, verdict
    assert huge.error is None  # it oscillates between the torque limits; it does not crash
    assert {"decays", "no saturation"} <= set(verdict.failed), verdict


# -- the search and the configs ----------------------------------------------------------


@pytest.mark.parametrize(
    ("limit", "expected", "censored", "ran"),
    [
        (3.5, 3.0, False, [1, 1.5, 2, 3, 4]),  # up from the seed's value, stops at 4
        (100.0, 8.0, True, [1, 1.5, 2, 3, 4, 8]),  # the top of the grid: a lower bound
        (0.3, 0.25, False, [1, 0.5, 0.25]),  # the seed's value unstable: down
        (0.01, None, False, [1, 0.5, 0.25]),  # even the smallest is unstable
    ],
)
def test_the_search_finds_the_top_of_the_stable_range(monkeypatch, limit, expected, censored, ran):
    calls: list[float] = []
    seed_kv = st.AXES["kv_rot"].seed_value

    def fake_run(config, gains, duration):
        calls.append(float(gains.Kv[5, 5]) / seed_kv)
        return gains

    def fake_classify(gains):
        ok = float(gains.Kv[5, 5]) / seed_kv <= limit
        return st.Verdict(ok, () if ok else ("decays",), *([math.nan] * 10))

    monkeypatch.setattr(st, "run_step", fake_run)
    monkeypatch.setattr(st, "classify", fake_classify)
    monkeypatch.setattr(st, "_run_record", lambda r, a, v, verdict: {
        "value": v, "stable": verdict.stable, "failed": verdict.failed
    })  # fmt: skip
    found, _ = st.sweep_axis(None, "kv_rot", (0.25, 0.5, 1, 1.5, 2, 3, 4, 8))
    assert calls == ran
    assert found["censored"] is censored
    assert found["value"] == (None if expected is None else expected * seed_kv)


def test_a_scaled_seed_is_the_seed_loop_shortened_and_a_bad_scale_is_refused():
    seed, short = st.point_config("seed"), st.point_config("seed*0.4")
    assert short.period_s == pytest.approx(0.4 * seed.period_s)
    assert short.servo.interface().tick_s == pytest.approx(0.001)
    for name, p in seed.rcs.processes.items():
        assert short.rcs.processes[name].exec_s == pytest.approx(0.4 * p.exec_s), name
    assert short.rcs.describe()["processors"] == seed.rcs.describe()["processors"]
    with pytest.raises(ConfigError, match="tick_s"):
        st.point_config("seed*0.3")  # a 0.75 ms tick is no multiple of the 0.5 ms step
    with pytest.raises(ConfigError, match="PRESET"):
        st.point_config("seed/2")


def test_the_lag_lead_rule_scales_with_the_servo_period():
    rule = st.LeadLagRule()
    for point in ("seed", "seed*0.4"):
        cfg = st.point_config(point)
        assert cfg.servo.servo_params().leadlag is None  # off by default
        on = st.with_leadlag(cfg, rule).servo.servo_params().leadlag
        assert on == pytest.approx((0.0, 0.8 * cfg.period_s))
    with pytest.raises(ValueError, match="pole_periods"):
        st.LeadLagRule(0.0, 25.0)


# -- the command -------------------------------------------------------------------------


@pytest.mark.slow
def test_bench_stability_quick_writes_the_figure_the_json_and_the_table(capsys, tmp_path):
    out = tmp_path / "map"
    assert main(["bench", "--stability", "--quick", "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    files = {p.split("/")[-1] for p in doc["files"]}
    assert files == {"stability_map.png", "stability_map.json", "stability_map.md"}
    with Image.open(out / "stability_map.png") as im:
        assert im.size[0] > 400 and im.size[1] > 300
    assert json.loads((out / "stability_map.json").read_text())["benchmark"] == "stability_map"
    table = (out / "stability_map.md").read_text()
    assert "| seed | 15.0 |" in table and "| seed*0.4 | 6.0 |" in table, table
    loops = [p["around_the_loop_ms"] for p in doc["points"]]
    assert loops == pytest.approx([15.0, 6.0])  # measured, not labels
    seed, short = (p["largest"] for p in doc["points"])
    # At 15 ms the seed's own Kv_rot (30) is the largest stable, as gain_margin finds.
    assert seed["off"]["kv_rot"]["value"] == 30.0
    assert short["off"]["kv_rot"]["value"] > seed["off"]["kv_rot"]["value"]
    rule = doc["leadlag_rule"]
    assert (rule["zero_periods"], rule["pole_periods"]) == (0.0, 0.8)


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["--stability", "--lag-pole", "50"], ["--lag-pole", "0 to 20"]),
        (["--stability", "--lag-zero", "nan"], ["--lag-zero", "finite"]),
        (["--quick"], ["--quick", "--stability"]),
        (["--stability", "--peer"], ["--peer", "--stability"]),
        (["--stability", "--out", "/dev/null/x"], ["--out"]),
    ],
)
def test_bad_stability_options_exit_2_with_one_line(argv, needles, capsys, tmp_path):
    assert main(["bench", *argv]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:") and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
