"""The command line: the demo runs, bad input exits 2 with a one-line error and no traceback."""

from __future__ import annotations

import json

import pytest

from jtservo.cli import EXIT_BAD_INPUT, main


def test_demo_json_reports_a_converging_step(capsys):
    assert main(["demo", "--json", "--duration", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plant"] == "perturbed"
    assert out["final_position_error_mm"] < 5.0
    assert out["servo_cycles"] == 600


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--mass-error", "2"],
        ["demo", "--duration", "1000"],
        ["demo", "--axis", "0", "0", "0"],
    ],
)
def test_bad_input_exits_2_without_traceback(argv, capsys):
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:")
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv", [["demo", "--dx", "nan"], ["demo", "--dx", "abc"], ["nope"]])
def test_unparseable_input_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == EXIT_BAD_INPUT
    assert "Traceback" not in capsys.readouterr().err
