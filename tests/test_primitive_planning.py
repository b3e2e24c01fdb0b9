"""Planning and gains files of seed §4.1: the packaged values and every malformed case."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.primitive import (
    GainsTable,
    InvalidMotionError,
    PlanningFileError,
    PlanningSettings,
    QuinticProfile,
    TrapezoidProfile,
    UnknownObjectError,
)
from jtservo.servo import FREE_SPACE, TABLE, Gains

SEED_FREE_KP = np.diag([4000.0, 4000.0, 4000.0, 700.0, 700.0, 700.0])
SEED_FREE_KV = np.diag([200.0, 200.0, 200.0, 30.0, 30.0, 30.0])
SEED_TABLE_KP = np.diag([2500.0, 2500.0, 300.0, 500.0, 500.0, 500.0])
SEED_TABLE_KV = np.diag([55.0, 55.0, 20.0, 30.0, 30.0, 30.0])

GOOD_ENTRY = """
[free_space]
Kp = [4000, 4000, 4000, 700, 700, 700]
Kv = [200, 200, 200, 30, 30, 30]
"""


def _write(tmp_path: Path, text: str, name: str = "file.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# -- packaged files ------------------------------------------------------------------------


def test_packaged_planning_settings_are_the_seeds() -> None:
    settings = PlanningSettings.load()
    assert settings.accel_fraction == 0.05  # seed §4.1
    assert settings.default_trajectory == "trapezoid"
    prof = settings.make_profile(4.0)
    assert isinstance(prof, TrapezoidProfile) and prof.accel_fraction == 0.05
    assert isinstance(settings.make_profile(2.0, "quintic"), QuinticProfile)
    with pytest.raises(InvalidMotionError):
        settings.make_profile(2.0, "cubic")


def test_packaged_gains_are_exactly_the_seeds() -> None:
    table = GainsTable.load()
    assert set(table.names) >= {"free_space", "table", "joint_high"}
    free, contact = table.lookup("free_space"), table.lookup("table")
    np.testing.assert_array_equal(free.Kp, SEED_FREE_KP)
    np.testing.assert_array_equal(free.Kv, SEED_FREE_KV)
    np.testing.assert_array_equal(contact.Kp, SEED_TABLE_KP)
    np.testing.assert_array_equal(contact.Kv, SEED_TABLE_KV)
    # ... and agree with the servo's constants of the same seed values
    np.testing.assert_array_equal(free.Kp, FREE_SPACE.Kp)
    np.testing.assert_array_equal(contact.Kv, TABLE.Kv)
    assert table.lookup(None) is free  # no contact object: free space
    assert table.lookup("joint_high").n == 7


def test_unknown_object_lists_the_known_names() -> None:
    table = GainsTable.load()
    with pytest.raises(UnknownObjectError) as info:
        table.lookup("styrofoam_cup")
    assert isinstance(info.value, InvalidInputError)
    assert "styrofoam_cup" in str(info.value)
    for name in table.names:
        assert name in info.value.allowed


def test_full_matrices_accepted(tmp_path: Path) -> None:
    rows = ", ".join(str(list(r)) for r in SEED_TABLE_KP.tolist())
    path = _write(tmp_path, f"[table]\nKp = [{rows}]\nKv = [55, 55, 20, 30, 30, 30]\n")
    gains = GainsTable.load(path).lookup("table")
    np.testing.assert_array_equal(gains.Kp, SEED_TABLE_KP)
    np.testing.assert_array_equal(gains.Kv, SEED_TABLE_KV)


def test_table_is_read_only() -> None:
    table = GainsTable.load()
    with pytest.raises(TypeError):
        table.entries["x"] = FREE_SPACE  # type: ignore[index]
    with pytest.raises(PlanningFileError):
        GainsTable({"x": "not gains"})  # type: ignore[dict-item]
    assert GainsTable({"x": Gains(SEED_FREE_KP, SEED_FREE_KV)}).names == ("x",)


# -- malformed planning files --------------------------------------------------------------


@pytest.mark.parametrize(
    "text,key",
    [
        ("[trapezoid\naccel_fraction = 0.05\n", "(file)"),
        ("", "trapezoid"),
        ("default_trajectory = 'quintic'\n", "trapezoid"),
        ("[trapezoid]\n", "trapezoid.accel_fraction"),
        ("[trapezoid]\naccel_fraction = 0.0\n", "trapezoid.accel_fraction"),
        ("[trapezoid]\naccel_fraction = 0.6\n", "trapezoid.accel_fraction"),
        ("[trapezoid]\naccel_fraction = nan\n", "trapezoid.accel_fraction"),
        ("[trapezoid]\naccel_fraction = '5%'\n", "trapezoid.accel_fraction"),
        ("[trapezoid]\naccel_fraction = 0.05\naccel_percent = 5\n", "trapezoid.accel_percent"),
        ("speed = 1\n[trapezoid]\naccel_fraction = 0.05\n", "speed"),
        ("trapezoid = 0.05\n", "trapezoid"),
        ("[trapezoid]\naccel_fraction = 0.05\n[quintic]\norder = 5\n", "quintic.order"),
        (
            "default_trajectory = 'cubic'\n[trapezoid]\naccel_fraction = 0.05\n",
            "default_trajectory",
        ),
    ],
)
def test_malformed_planning_file(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text, "planning.toml")
    with pytest.raises(PlanningFileError) as info:
        PlanningSettings.load(path)
    assert info.value.key == key
    assert info.value.file == str(path)
    assert str(path) in info.value.field and key in info.value.field


def test_missing_planning_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(PlanningFileError) as info:
        PlanningSettings.load(path)
    assert info.value.field == f"{path}: (file)"


def test_planning_settings_checked_when_built() -> None:
    with pytest.raises(InvalidMotionError):
        PlanningSettings(accel_fraction=0.7)
    with pytest.raises(InvalidMotionError):
        PlanningSettings(default_trajectory="linear")


# -- malformed gains files -----------------------------------------------------------------

K6 = "[1, 1, 1, 1, 1, 1]"


@pytest.mark.parametrize(
    "text,key",
    [
        ("[free_space\n", "(file)"),
        ("", "(file)"),
        ("free_space = 4000\n", "free_space"),
        (f"[table]\nKp = {K6}\n", "table.Kv"),
        (f"[table]\nKv = {K6}\n", "table.Kp"),
        (f"[table]\nKp = {K6}\nKv = {K6}\nKd = {K6}\n", "table.Kd"),
        (f"[table]\nKp = [1, 1, 1, 1, 1]\nKv = {K6}\n", "table.Kp"),
        (f"[table]\nKp = {K6}\nKv = [1, 1, 1, 1, 1, 1, 1]\n", "table.Kv"),
        (f"[table]\nKp = [1, 1, inf, 1, 1, 1]\nKv = {K6}\n", "table.Kp"),
        (f"[table]\nKp = {K6}\nKv = [1, 1, nan, 1, 1, 1]\n", "table.Kv"),
        (f"[table]\nKp = [1, 1, true, 1, 1, 1]\nKv = {K6}\n", "table.Kp"),
        (f"[table]\nKp = {K6}\nKv = 30\n", "table.Kv"),
        (f"[table]\nKp = [1, 1, -300, 1, 1, 1]\nKv = {K6}\n", "table.Kp"),
        (f"[table]\nKp = {K6}\nKv = [1, 1, 1, 1, 1, -1]\n", "table.Kv"),
        (
            "[table]\nKp = [[1, 2, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0],"
            f" [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1]]\nKv = {K6}\n",
            "table.Kp",
        ),
        (f"[table]\nKp = [[1, 0], [0, 1]]\nKv = {K6}\n", "table.Kp"),
        (f"[table]\nKp = [{K6}, {K6}, {K6}, {K6}, {K6}, [1, 1]]\nKv = {K6}\n", "table.Kp"),
        (GOOD_ENTRY + "[bad]\nKp = [1, 1, 1, 1, 1, 1]\nKv = [-1, 1, 1, 1, 1, 1]\n", "bad.Kv"),
    ],
)
def test_malformed_gains_file(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text, "gains.toml")
    with pytest.raises(PlanningFileError) as info:
        GainsTable.load(path)
    assert info.value.key == key
    assert info.value.field == f"{path}: {key}"


def test_missing_gains_file(tmp_path: Path) -> None:
    with pytest.raises(PlanningFileError) as info:
        GainsTable.load(tmp_path / "absent.toml")
    assert info.value.key == "(file)" and "absent.toml" in info.value.field


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "gains.toml"
    path.write_bytes(b"\xff\xfe[free_space]\n")
    with pytest.raises(PlanningFileError) as info:
        GainsTable.load(path)
    assert info.value.key == "(file)"
