"""`jtservo catch`: its JSON report, and bad input refused with exit 2 and one line."""

from __future__ import annotations

import json

import pytest

from jtservo.cli import EXIT_BAD_INPUT, main


def test_catch_json_holds_the_report(capsys, tmp_path) -> None:
    code = main(["catch", "--trials", "1", "--workers", "1", "--json", "--out", str(tmp_path)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "catch_rate",
        "trials",
        "ci95",
        "misses",
        "strategy",
        "vision_period_ms",
        "vision_latency_ms",
        "real_time_factor",
    ):
        assert key in out
    assert out["strategy"] == "estimate"
    assert out["vision_period_ms"] == pytest.approx(66.7)
    assert out["vision_latency_ms"] == pytest.approx(103.0)
    assert set(out["misses"]) == {"late", "overshoot", "bounced out", "other"}
    assert out["trials"] + out["no_exit"] == 1
    lo, hi = out["ci95"]
    assert 0.0 <= lo <= out["catch_rate"] <= hi <= 1.0
    assert out["real_time_factor"] > 0.0
    assert (tmp_path / "catch_outcomes.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["catch", "--trials", "0"], "--trials"),
        (["catch", "--layout", "/no/such/pins.toml"], "--layout"),
        (["catch", "--vision", "/no/such/vision.toml"], "--vision"),
        (["catch", "--vision-latency-ms", "10"], "latency_s"),
        (["catch", "--vision-period-ms", "nan"], "--vision-period-ms"),
        (["catch", "--trials", "3", "--plot-trial", "5"], "--plot-trial"),
        (["catch", "--config", "no-such-preset"], "config"),
    ],
)
def test_catch_bad_input_exits_2_with_one_line(argv, needle, capsys) -> None:
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert needle in err
    assert "Traceback" not in err


def test_catch_bad_layout_file_exits_2(capsys, tmp_path) -> None:
    bad = tmp_path / "pins.toml"
    bad.write_text("radius = -1\n")
    code = main(["catch", "--trials", "1", "--workers", "1", "--layout", str(bad)])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_catch_dump_reports_the_balls_back_in_play(capsys, tmp_path) -> None:
    code = main(
        ["catch", "--trials", "1", "--workers", "1", "--dump", "--json", "--out", str(tmp_path)]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert isinstance(out["back_in_play"], int)
    assert out["back_in_play"] == sum(bool(r["dumped"]) for r in out["results"])
    assert out["back_in_play"] <= out["caught"]
    if out["caught"]:  # a miss has nothing to dump
        # The pour puts the caught ball back onto the board, the arm home first.
        assert out["back_in_play"] == out["caught"] == out["back_before_ball"]
