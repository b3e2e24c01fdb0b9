"""The command line: the demo runs, bad input exits 2 with a one-line error and no traceback."""

from __future__ import annotations

import json

import pytest

from jtservo.cli import EXIT_BAD_INPUT, main


@pytest.mark.slow
def test_demo_json_sets_the_paper_beside_this_run(capsys, tmp_path):
    assert main(["demo", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["quantity"]: r for r in out["comparison"]}
    assert rows["around-the-loop time (ms)"]["this_run"] == 15.0
    assert abs(rows["steady contact force (N)"]["this_run"] - 41.1) < 0.05 * 41.1
    assert rows["around the loop, 1 ms period (ms)"]["this_run"] <= 2.0
    for f in out["figures"]:
        assert (tmp_path / f.split("/")[-1]).read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--out", "/dev/null/x"],
        ["timing", "--duration", "1000"],
        ["run", "--duration", "-1"],
    ],
)
def test_bad_input_exits_2_without_traceback(argv, capsys):
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:")
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv", [["timing", "--duration", "nan"], ["run", "--duration", "abc"], ["nope"]]
)
def test_unparseable_input_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == EXIT_BAD_INPUT
    assert "Traceback" not in capsys.readouterr().err


def test_timing_json_reports_the_seed_loop_from_the_trace(capsys, tmp_path):
    assert main(["timing", "--json", "--duration", "0.3", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["around_the_loop_ms"] == 15.0
    assert out["processes"]["nullspace"] == pytest.approx(17.6)
    assert out["config"]["processors"]["board2"] == ["joint_feedback", "execution"]
    assert all((tmp_path / f.split("/")[-1]).is_file() for f in out["figures"])


def _bad_config(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("make_config", "names"),
    [
        (lambda tmp: "no-such-preset", "config"),
        (lambda tmp: _bad_config(tmp, "processes = [oops"), "TOML"),
        (
            lambda tmp: _bad_config(
                tmp,
                "[processes]\nwarp_drive = { free = true, exec_s = 0.001 }\n"
                '[[processors]]\nname = "b"\nprocesses = ["warp_drive"]\n',
            ),
            "unknown process 'warp_drive'",
        ),
    ],
)
def test_timing_with_a_bad_config_exits_2_and_names_it(make_config, names, capsys, tmp_path):
    assert main(["timing", "--config", make_config(tmp_path), "--no-figures"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:") and names in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_run_rejects_a_duration_out_of_range(capsys):
    assert main(["run", "--duration", "0"]) == EXIT_BAD_INPUT
    assert "--duration" in capsys.readouterr().err


@pytest.mark.slow
def test_contact_json_reports_the_seed_experiment(capsys, tmp_path):
    assert main(["contact", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "steady_force_n",
        "expected_force_n",
        "ratio",
        "peak_impact_force_n",
        "impact_speed_m_s",
        "contact_delay_s",
        "figure",
    ):
        assert key in out
    assert abs(out["ratio"] - 1.0) < 0.05  # seed: "very close to the theoretical value"
    assert out["expected_force_n"] == pytest.approx(300.0 * out["final_error_m"])
    assert out["final_error_m"] == pytest.approx(0.137, abs=0.002)
    assert out["peak_impact_force_n"] > out["steady_force_n"]  # the impact spike
    assert 0.0 < out["impact_speed_m_s"] < 0.1
    png = tmp_path / "fig5_contact_forces.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_contact_rejects_a_slide_out_of_range(capsys):
    assert main(["contact", "--slide", "2"]) == EXIT_BAD_INPUT
    assert "--slide" in capsys.readouterr().err
