"""Config files that cannot make a working system are refused before anything runs:
one line naming the key and what is allowed, exit 2, the earlier record untouched.
(The cases of the robustness campaign: wrongly typed tables, trigger graphs that never
fire, age limits no feedback can meet, names that would be paths, files that never end.)"""

from __future__ import annotations

from pathlib import Path

import pytest

from jtservo.cli import EXIT_BAD_INPUT, main

ROOT = Path(__file__).resolve().parents[1]
SEED = (ROOT / "src/jtservo/system/data/seed.toml").read_text()


def _top(line: str) -> str:
    return SEED.replace("servo_period_s = 0.005\n", f"servo_period_s = 0.005\n{line}\n")


def _process(name: str, entry: str) -> str:
    lines = [ln for ln in SEED.splitlines() if ln.startswith(f"{name} = ")]
    assert len(lines) == 1
    return SEED.replace(lines[0], f"{name} = {entry}")


CASES = {
    "execution is not a table": (_top('execution = "fast"'), ["execution", "a table"]),
    "interface is not a table": (_top("interface = 5"), ["interface", "a table"]),
    "primitive is a list": (_top("primitive = [1, 2]"), ["primitive", "a table"]),
    "processes is a list": (
        SEED.replace("[processes]", "processes = [{x = 1}]\n[old]"),
        ["processes"],
    ),
    "on_new is a list": (
        _process("joint_feedback", '{ on_new = ["rrc_feedback"], exec_s = 0.0005 }'),
        ["joint_feedback.on_new"],
    ),
    "a cycle of triggers": (
        _process("joint_feedback", '{ on_new = "torque", exec_s = 0.0005 }'),
        ["on_new", "cycle"],
    ),
    "a trigger nobody writes": (
        _process("joint_feedback", '{ on_new = "ball_state", exec_s = 0.0005 }'),
        ["processes.joint_feedback.on_new", "no configured process writes 'ball_state'"],
    ),
    "an execution time of 1e9 s": (
        _process("execution", '{ on_new = "joint_feedback", exec_s = 1e9 }'),
        ["processes.execution.exec_s", "10.0 s"],
    ),
    "a processor name with a slash": (
        SEED.replace('name = "board1"', 'name = "a/b"'),
        ["processors[0].name"],
    ),
    "a processor name that climbs out": (
        SEED.replace('name = "board1"', 'name = "../../escape_board1"'),
        ["processors[0].name"],
    ),
    "a feedback age no feedback meets": (
        SEED.replace("[processes]", "[execution]\nmax_feedback_age_s = 0.0\n\n[processes]"),
        ["execution.max_feedback_age_s", "servo period"],
    ),
    "an unknown execution key": (
        SEED.replace("[processes]", "[execution]\nfraction_of_coulomb = 1e300\n\n[processes]"),
        ["execution.fraction_of_coulomb", "unknown key"],
    ),
}


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    """A folder holding an earlier run's record."""
    out = tmp_path_factory.mktemp("earlier")
    assert main(["run", "--duration", "0.2", "--out", str(out), "--json"]) == 0
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_a_config_that_cannot_run_is_refused_in_one_line(case, earlier, tmp_path, capsys):
    text, needles = CASES[case]
    path = tmp_path / "config.toml"
    path.write_text(text)
    before = (earlier / "run.mcap").read_bytes()
    capsys.readouterr()
    argv = ["run", "--config", str(path), "--duration", "0.2", "--out", str(earlier)]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:") and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
    assert (earlier / "run.mcap").read_bytes() == before
    assert not list(earlier.glob("*.partial"))


def test_a_file_that_never_ends_is_refused(tmp_path, capsys):
    assert main(["run", "/dev/zero", "--out", str(tmp_path)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "/dev/zero" in err and "KiB" in err and len(err.strip().splitlines()) == 1


def test_an_out_whose_record_is_a_folder_is_refused(tmp_path, capsys):
    (tmp_path / "run.mcap").mkdir()
    code = main(["move", "--offset", "0", "0", "0.05", "--out", str(tmp_path)])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "--out" in err and "not a file" in err and "Traceback" not in err
    assert list(p.name for p in tmp_path.iterdir()) == ["run.mcap"]  # nothing else made


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--offset", "0", "0", "-5"], ["--offset", "below the floor"]),
        (["--joints-deg", "0", "0", "0", "0", "0", "0", "0"], ["--joints-deg", "base axis"]),
        (["--joints-deg", "200", "0", "0", "0", "0", "0", "0"], ["--joints-deg", "200.0°"]),
        (["--to", "0.6", "0", "0.04"], ["--to", "z = 0.04 m", "z ≥ 0.05 m"]),
    ],
)
def test_a_bad_move_names_the_option_typed(args, needles, tmp_path, capsys):
    assert main(["move", *args, "--out", str(tmp_path)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
    assert "--to" not in err or "--to" in args  # never an option that was not typed
    assert "--duration" not in err


def test_a_goal_on_a_bound_is_within_it(tmp_path):
    assert main(["move", "--to", "0.6", "0", "0.05", "--out", str(tmp_path), "--json"]) == 0


def test_a_hold_that_never_held_fails():
    from jtservo.cli import _check_held
    from jtservo.exceptions import RunFailedError

    _check_held({"around_the_loop_ms": 15.0, "braked_at_end": False})  # held: fine
    with pytest.raises(RunFailedError, match="sat on its brakes"):
        _check_held({"around_the_loop_ms": None, "execution_fault": "stale joint feedback"})
    with pytest.raises(RunFailedError, match=r"ended the hold on its brakes.*watchdog"):
        _check_held(
            {"around_the_loop_ms": 15.0, "braked_at_end": True,
             "controller": {"hold_reason": "watchdog: no new torque for 100 ms"}}
        )  # fmt: skip
    # A host too slow for the CPU plan: the first switch abandoned, the arm never moved.
    with pytest.raises(
        RunFailedError, match=r"power-up.*abandoned 1 mode switch.*starved of CPU: jacobian \(3 "
    ):
        _check_held(
            {"around_the_loop_ms": None, "controller": {"hold_reason": "power-up"},
             "abandoned_switches": 1, "starved": {"jacobian": "3 runs, 1400 releases missed"}}
        )  # fmt: skip


def test_a_servo_file_for_another_period_is_refused(tmp_path, capsys):
    servo = (ROOT / "src/jtservo/servo/data/servo.toml").read_text()
    (tmp_path / "servo.toml").write_text(servo.replace("period_s = 0.005", "period_s = 0.004"))
    config = tmp_path / "config.toml"
    config.write_text(
        SEED.replace(
            "[processes]", f'[execution]\nservo_file = "{tmp_path / "servo.toml"}"\n\n[processes]'
        )
    )
    argv = ["run", "--config", str(config), "--duration", "0.2", "--out", str(tmp_path / "o")]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "period_s" in err and "0.004" in err and "0.005" in err and "\n" not in err.strip()
