"""Task files (jtservo.primitive.task): loading, resolving relative goals, running them
through the processes, and every malformed file refused with the step and key named."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from jtservo.cli import main
from jtservo.exceptions import InvalidInputError
from jtservo.experiments.task import run_task
from jtservo.primitive.exceptions import TaskFileError
from jtservo.primitive.motion import Dwell, JointMotion, Motion
from jtservo.primitive.task import Task
from jtservo.robot import k1607
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_mul

SPEC = k1607.spec()
MODEL = k1607.nominal(True)
READY_P, READY_R = MODEL.pose(SPEC.ready_q)
READY_QUAT = quat_from_matrix(READY_R)
TILTED = quat_mul(quat_from_rotvec(np.deg2rad(10.0) * np.array([1.0, 0.0, 0.0])), READY_QUAT)
Q_DEG = np.rad2deg(SPEC.ready_q) + [10.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0]
EXAMPLE = Path(__file__).resolve().parents[1] / "configs" / "tasks" / "table_contact.toml"


def _toml_list(values: np.ndarray | list[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


GOOD = f"""
name = "a short square"

[[step]]
type = "move"
offset = [0.03, 0.0, 0.0]
duration_s = 0.8

[[step]]
type = "dwell"
duration_s = 0.3

[[step]]
type = "move"
position = [0.74, 0.04, 0.49]
quaternion = {_toml_list(TILTED)}
duration_s = 0.8
trajectory = "quintic"

[[step]]
type = "move"
offset = [0.0, -0.04, 0.0]
duration_s = 0.5

[[step]]
type = "joint"
q_deg = {_toml_list(Q_DEG)}
duration_s = 0.8
"""


def _write(tmp_path: Path, text: str, name: str = "task.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# -- a good file ----------------------------------------------------------------------------


def test_good_file_loads_and_resolves_offsets_from_the_previous_goal(tmp_path: Path) -> None:
    task = Task.load(_write(tmp_path, GOOD))
    assert task.name == "a short square"
    assert task.source == str(tmp_path / "task.toml")
    assert len(task.steps) == 5
    p0 = READY_P + [0.001, -0.002, 0.003]
    m0, dwell, m1, m2, joint = task.resolve(p0, READY_R)
    assert isinstance(m0, Motion) and isinstance(m1, Motion) and isinstance(m2, Motion)
    np.testing.assert_allclose(m0.p_world_goal, p0 + [0.03, 0.0, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m0.R_world_goal, READY_R, atol=1e-12)  # no quaternion: kept
    assert (m0.duration_s, m0.trajectory, m0.contact) == (0.8, "trapezoid", None)
    assert dwell == Dwell(0.3)
    np.testing.assert_array_equal(m1.p_world_goal, [0.74, 0.04, 0.49])
    np.testing.assert_allclose(m1.quat_world_goal, TILTED, atol=1e-12)
    assert m1.trajectory == "quintic"
    # The offset is from the previous goal (the position step), not from the start.
    np.testing.assert_allclose(m2.p_world_goal, [0.74, 0.0, 0.49], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m2.quat_world_goal, TILTED, atol=1e-12)  # kept from step 2
    assert isinstance(joint, JointMotion)
    np.testing.assert_allclose(joint.q_goal, np.deg2rad(Q_DEG), rtol=0, atol=1e-15)
    assert (joint.gains, joint.trajectory, joint.duration_s) == ("joint_high", "quintic", 0.8)


def test_q_in_radians_and_the_other_keys(tmp_path: Path) -> None:
    text = f"""
[[step]]
type = "joint"
q = {_toml_list(SPEC.ready_q)}
duration_s = 1.5
gains = "joint_high"
trajectory = "trapezoid"

[[step]]
type = "move"
position = [0.7, 0.0, 0.4]
duration_s = 2
contact = "table"
"""
    task = Task.load(_write(tmp_path, text))
    assert task.name == "task"  # no name: the file's stem
    joint, move = task.resolve(READY_P, READY_R)
    assert isinstance(joint, JointMotion) and isinstance(move, Motion)
    np.testing.assert_array_equal(joint.q_goal, SPEC.ready_q)
    assert joint.trajectory == "trapezoid"
    assert move.contact == "table" and move.gains_name == "table" and move.duration_s == 2.0


def test_good_file_runs_through_the_processes(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    done: list[tuple[float, float]] = []
    summary = run_task(path, progress=lambda d, t: done.append((d, t)))
    assert summary["task"] == "a short square"
    assert summary["executor"] == "lockstep" and summary["scene"] == "none"
    steps = summary["steps"]
    assert [s["type"] for s in steps] == ["move", "dwell", "move", "move", "joint"]
    assert [s["motion_id"] for s in steps] == [1, 0, 2, 3, 4]
    for a, b in itertools.pairwise(steps):
        assert b["t_start_s"] == a["t_end_s"]
    assert steps[0]["t_start_s"] == pytest.approx(0.05)
    # Each motion ends within a few mm of its goal (the joint motion within 1°)...
    for s in steps:
        if s["type"] == "move":
            assert s["error_at_end_mm"] < 5.0, s
    assert steps[4]["error_at_end_deg"] < 1.0
    # ...and the goals are the file's: the offsets taken from the previous goal.
    np.testing.assert_array_equal(steps[2]["goal_m"], [0.74, 0.04, 0.49])
    np.testing.assert_allclose(steps[3]["goal_m"], [0.74, 0.0, 0.49], rtol=0, atol=1e-15)
    start = np.array(steps[0]["goal_m"]) - [0.03, 0.0, 0.0]
    assert np.linalg.norm(start - READY_P) < 0.003  # from the pose where the arm was
    total = 0.8 + 0.3 + 0.8 + 0.5 + 0.8
    assert [t for _, t in done] == [pytest.approx(total)] * 5
    assert done[-1][0] == pytest.approx(total)


@pytest.mark.slow
def test_offset_after_a_joint_step_is_from_the_joint_goal(tmp_path: Path) -> None:
    text = f"""
[[step]]
type = "joint"
q_deg = {_toml_list(np.rad2deg(SPEC.ready_q) + [10.0, 0, 0, 0, 0, 0, 0])}
duration_s = 0.6

[[step]]
type = "move"
offset = [0.0, 0.0, 0.02]
duration_s = 0.4
"""
    summary = run_task(_write(tmp_path, text))
    q_goal = SPEC.ready_q + np.deg2rad([10.0, 0, 0, 0, 0, 0, 0])
    p_joint, _ = MODEL.pose(q_goal)
    np.testing.assert_allclose(summary["steps"][1]["goal_m"], p_joint + [0, 0, 0.02], atol=1e-6)


def test_packaged_example_loads() -> None:
    if not EXAMPLE.is_file():
        pytest.skip(f"{EXAMPLE} is not there (yet)")
    task = Task.load(EXAMPLE)
    assert task.steps
    steps = task.resolve(READY_P, READY_R)
    assert len(steps) == len(task.steps)
    assert all(isinstance(s, (Motion, JointMotion, Dwell)) for s in steps)


# -- bad files ------------------------------------------------------------------------------

MOVE = 'type = "move"\noffset = [0.0, 0.0, -0.05]\nduration_s = 1.0\n'


@pytest.mark.parametrize(
    "text,field,words",
    [
        ("[[step]\ntype = 'dwell'\n", "task file", ["not TOML"]),
        ('name = "nothing to do"\n', "step", ["no [[step]]"]),
        ("step = []\n", "step", ["no [[step]]"]),
        ("step = 3\n", "step", ["no [[step]]"]),
        ("speed = 1\n[[step]]\n" + MOVE, "task", ["speed"]),
        (
            "[[step]]\ntype = 'dwell'\nduration_s = 1.0\n[[step]]\ntype = 'spin'\n",
            "step[1].type",
            ["spin", "move, joint or dwell"],
        ),
        ("[[step]]\nduration_s = 1.0\n", "step[0].type", ["None"]),
        ("[[step]]\n" + MOVE + "speed = 2.0\n", "step[0]", ["unknown keys", "speed"]),
        ("[[step]]\ntype = 'dwell'\nduration_s = 1.0\ncontact = 'table'\n", "step[0]", ["contact"]),
        ("[[step]]\n" + MOVE + "position = [0.7, 0.0, 0.4]\n", "step[0]", ["position", "offset"]),
        ("[[step]]\ntype = 'move'\nduration_s = 1.0\n", "step[0]", ["position", "offset"]),
        ("[[step]]\ntype = 'joint'\nduration_s = 1.0\n", "step[0]", ["q", "q_deg"]),
        (
            "[[step]]\ntype = 'move'\noffset = [0.0, 0.0, 0.1]\nduration_s = -1.0\n",
            "step[0].duration_s",
            ["-1.0"],
        ),
        ("[[step]]\ntype = 'dwell'\nduration_s = 0\n", "step[0].duration_s", []),
        ("[[step]]\ntype = 'dwell'\n", "step[0].duration_s", []),
        ("[[step]]\ntype = 'dwell'\nduration_s = 1e6\n", "step[0].duration_s", []),
        ("[[step]]\ntype = 'dwell'\nduration_s = '2 s'\n", "step[0].duration_s", ["'2 s'"]),
        ("[[step]]\ntype = 'dwell'\nduration_s = inf\n", "step[0].duration_s", []),
        (
            "[[step]]\ntype = 'move'\nposition = [nan, 0.0, 0.5]\nduration_s = 1.0\n",
            "step[0].position",
            ["NaN"],
        ),
        (
            "[[step]]\ntype = 'move'\nposition = [0.7, 0.5]\nduration_s = 1.0\n",
            "step[0].position",
            ["shape"],
        ),
        (
            "[[step]]\n" + MOVE + "quaternion = [0.5, 0.0, 0.0, 0.0]\n",
            "step[0].quaternion",
            ["norm 0.5"],
        ),
        ("[[step]]\n" + MOVE + "quaternion = [1.0, 0.0, 0.0]\n", "step[0].quaternion", []),
        (
            "[[step]]\n" + MOVE + "trajectory = 'cubic'\n",
            "step[0].trajectory",
            ["cubic", "trapezoid or quintic"],
        ),
        ("[[step]]\n" + MOVE + "contact = ''\n", "step[0].contact", []),
        (
            "[[step]]\ntype = 'joint'\nq = [0, 0, 0, 0, 0, 0, 0]\ntrajectory = 'linear'\n"
            "duration_s = 1.0\n",
            "step[0].trajectory",
            ["linear"],
        ),
        ("[[step]]\ntype = 'joint'\nq = [0, 0, 0, 0, 0, 0, 0]\n", "step[0].duration_s", []),
        (
            "[[step]]\ntype = 'dwell'\nduration_s = 1.0\n[[step]]\n" + MOVE.replace("1.0", "0.0"),
            "step[1].duration_s",
            [],
        ),
    ],
)
def test_bad_file_names_the_step_and_key(
    tmp_path: Path, text: str, field: str, words: list[str]
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(TaskFileError) as info:
        Task.load(path)
    exc = info.value
    assert isinstance(exc, InvalidInputError)
    assert exc.field == field
    for w in words:
        assert w in str(exc)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(TaskFileError) as info:
        Task.load(path)
    assert info.value.field == "task file" and str(path) in str(info.value)


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(TaskFileError) as info:
        Task.load(path)
    assert info.value.field == "task file"


def test_a_step_that_is_not_a_table() -> None:
    with pytest.raises(TaskFileError) as info:
        Task.from_table({"step": [{"type": "dwell", "duration_s": 1.0}, 5]})
    assert info.value.field == "step[1]"


@pytest.mark.parametrize("value", ['["move"]', "{ kind = 'move' }"])
def test_step_type_that_is_not_a_string(tmp_path: Path, value: str) -> None:
    path = _write(tmp_path, f"[[step]]\ntype = {value}\nduration_s = 1.0\n")
    with pytest.raises(TaskFileError) as info:
        Task.load(path)
    assert info.value.field == "step[0].type"


@pytest.mark.parametrize(
    "step,key",
    [
        ("type = 'move'\noffset = [nan, 0.0, 0.0]\nduration_s = 1.0\n", "offset"),
        ("type = 'move'\noffset = [0.0, 0.1]\nduration_s = 1.0\n", "offset"),
        ("type = 'joint'\nq_deg = [0, -30, 0, -50, 0, -100]\nduration_s = 1.0\n", "q_deg"),
    ],
)
def test_value_errors_name_the_key_of_the_file(tmp_path: Path, step: str, key: str) -> None:
    with pytest.raises(TaskFileError) as info:
        Task.load(_write(tmp_path, "[[step]]\n" + step))
    assert info.value.field == f"step[0].{key}"


# -- the command line -----------------------------------------------------------------------


def _cli_error(capsys: pytest.CaptureFixture[str], path: Path) -> str:
    code = main(["run", str(path)])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jtservo: error:")
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    "text,words",
    [
        ("[[step]]\n" + MOVE + "speed = 2.0\n", ["step[0]", "speed"]),
        ("[[step]]\n" + MOVE + "quaternion = [0.5, 0.0, 0.0, 0.0]\n", ["step[0].quaternion"]),
        ("[[step\n", ["task file", "not TOML"]),
        (
            "[[step]]\ntype = 'move'\nposition = [nan, 0.0, 0.5]\nduration_s = 1.0\n",
            ["step[0].position"],
        ),
    ],
)
def test_cli_bad_task_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, words: list[str]
) -> None:
    line = _cli_error(capsys, _write(tmp_path, text))
    for w in words:
        assert w in line


def test_cli_missing_task_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = _cli_error(capsys, tmp_path / "nope.toml")
    assert "does not exist" in line


@pytest.mark.parametrize(
    "step",
    [
        "type = 'move'\nposition = [2.5, 0.0, 0.5]\nduration_s = 2.0\n",  # beyond the reach
        "type = 'move'\noffset = [0.0, 0.0, -0.49]\nduration_s = 2.0\n",  # below the floor
        "type = 'move'\nposition = [0.1, 0.0, 0.5]\nduration_s = 2.0\n",  # the base column
        "type = 'joint'\nq_deg = [0, -30, 0, -50, 0, -100, 175]\nduration_s = 2.0\n",
    ],
)
def test_cli_unreachable_goal_in_a_task_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], step: str
) -> None:
    path = _write(tmp_path, "[[step]]\ntype = 'dwell'\nduration_s = 0.5\n[[step]]\n" + step)
    Task.load(path)  # a well-formed file: it is the arm that cannot get there
    line = _cli_error(capsys, path)
    assert "allowed:" in line
