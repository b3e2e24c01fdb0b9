"""Process configs: the rcs parser and the Servo Level's SystemConfig, checked once."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.primitive.buffers import PROCESSES as PRIMITIVE_PROCESSES
from jtservo.rcs import config as rc
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.process import Free, OnNew, Period
from jtservo.servo import buffers
from jtservo.system import PRESETS, SystemConfig

STEP = 0.0005


def seed_table() -> dict:
    ref = resources.files("jtservo.system").joinpath("data/seed.toml")
    return tomllib.loads(ref.read_text())


def board(table: dict, name: str) -> dict:
    return next(b for b in table["processors"] if b["name"] == name)


def rejected(table: dict) -> ConfigError:
    with pytest.raises(ConfigError) as err:
        SystemConfig.from_table(table)
    assert isinstance(err.value, InvalidInputError)
    assert isinstance(err.value, ValueError)
    return err.value


# -- presets ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["seed", "measured", "fast", "realtime"])
def test_every_preset_loads(name):
    cfg = SystemConfig.load(name)
    assert cfg.name == name
    assert cfg.source == f"preset '{name}'"
    d = cfg.describe()
    every = set(buffers.PROCESSES) | set(PRIMITIVE_PROCESSES)
    assert set(d["processes"]) == every
    assert sorted(p for ps in d["processors"].values() for p in ps) == sorted(every)
    assert d["physics_step_ms"] == pytest.approx(0.5)
    for entry in d["processes"].values():
        assert entry["exec_ms"] > 0
    assert d["servo_period_ms"] == pytest.approx(cfg.period_s * 1e3)


def test_presets_are_the_ones_listed():
    assert set(PRESETS) == {"seed", "measured", "fast", "realtime", "realtime-1khz"}


def test_seed_preset_contents():
    cfg = SystemConfig.load("seed")
    assert cfg.measure is False
    assert cfg.period_s == pytest.approx(0.005)
    p = cfg.rcs.processes
    # RRC Communications runs back to back, paced by the link's replies.
    assert p["rrc_communications"].trigger == Free()
    assert p["joint_feedback"].trigger == OnNew("rrc_feedback")
    assert p["execution"].trigger == OnNew("joint_feedback")
    assert p["nullspace"].trigger == Free()
    exec_ms = {n: s.exec_s * 1e3 for n, s in p.items()}
    assert exec_ms == pytest.approx(
        {
            "rrc_communications": 0.1,
            "joint_feedback": 0.5,
            "execution": 3.5,
            "job_assigner": 1.4,
            "forward_kinematics": 3.2,
            "jacobian": 4.7,
            "jacobian_tool": 4.7,
            "gravity": 2.1,
            "nullspace": 17.6,
            "primitive_planning": 1.0,
            "primitive_execution": 1.0,
        }
    )
    d = cfg.describe()
    assert d["processors"] == {
        "board1": ["rrc_communications"],
        "board2": ["joint_feedback", "execution"],
        "board3": ["job_assigner", "forward_kinematics"],
        "board4": ["jacobian", "jacobian_tool", "gravity", "nullspace"],
        "board5": ["primitive_planning", "primitive_execution"],
    }
    assert d["processes"]["rrc_communications"] == {"free": True, "exec_ms": pytest.approx(0.1)}
    assert d["processes"]["jacobian"] == {"free": True, "exec_ms": pytest.approx(4.7)}
    assert d["processes"]["execution"]["on_new"] == "joint_feedback"
    assert d["processes"]["nullspace"]["free"] is True
    assert d["interface"]["tick_ms"] == pytest.approx(2.5)
    assert cfg.rcs.processor_of("gravity") == "board4"


def test_measured_and_fast_presets_ask_for_measurement():
    assert SystemConfig.load("measured").measure is True
    fast = SystemConfig.load("fast")
    assert fast.measure is True
    assert fast.period_s == pytest.approx(0.001)
    assert fast.rcs.processor_of("forward_kinematics") == "board2"
    assert fast.describe()["interface"]["tick_ms"] == pytest.approx(0.5)


def test_seed_table_round_trips_through_from_table():
    cfg = SystemConfig.from_table(seed_table(), "test")
    assert cfg.describe() == SystemConfig.load("seed").describe()
    assert cfg.source == "test"


def test_a_toml_file_loads(tmp_path):
    text = resources.files("jtservo.system").joinpath("data/seed.toml").read_text()
    path = tmp_path / "mine.toml"
    path.write_text(text.replace('name = "seed"', 'name = "mine"'))
    cfg = SystemConfig.load(path)
    assert cfg.name == "mine" and cfg.source == str(path)
    assert SystemConfig.load(str(path)).name == "mine"


def test_with_exec_times_replaces_and_checks():
    cfg = SystemConfig.load("measured").with_exec_times({"gravity": 0.001})
    assert cfg.measure is False
    assert cfg.rcs.processes["gravity"].exec_s == 0.001
    with pytest.raises(ConfigError) as err:
        cfg.with_exec_times({"bogus": 0.001})
    assert err.value.field == "exec_s"
    with pytest.raises(ConfigError) as err:
        cfg.with_exec_times({"gravity": 0.0})
    assert err.value.field == "exec_s.gravity"


# -- rejected variants of the seed -----------------------------------------------------


def test_unknown_process_is_rejected():
    t = seed_table()
    t["processes"]["bogus"] = {"free": True, "exec_s": 0.001}
    board(t, "board4")["processes"].append("bogus")
    err = rejected(t)
    assert err.field == "processes"
    assert "bogus" in err.problem


@pytest.mark.parametrize("period", [0.00525, 0.0051, 0.0002, 0.0, -0.005, float("nan")])
def test_period_not_a_multiple_of_the_physics_step_is_rejected(period):
    t = seed_table()
    t["processes"]["jacobian"] = {"period_s": period, "exec_s": 0.001}
    assert rejected(t).field == "processes.jacobian.period_s"


def test_phase_not_a_multiple_of_the_physics_step_is_rejected():
    t = seed_table()
    t["processes"]["jacobian"] = {"period_s": 0.005, "phase_s": 0.0003, "exec_s": 0.001}
    assert rejected(t).field == "processes.jacobian.phase_s"


def test_process_on_no_processor_is_rejected():
    t = seed_table()
    board(t, "board4")["processes"].remove("nullspace")
    err = rejected(t)
    assert err.field == "processors"
    assert "nullspace" in err.problem


def test_process_on_two_processors_is_rejected():
    t = seed_table()
    board(t, "board1")["processes"].append("nullspace")
    err = rejected(t)
    assert err.field == "processors.board4"
    assert "nullspace" in err.problem and "board1" in err.problem


def test_processor_listed_on_a_process_it_does_not_configure_is_rejected():
    t = seed_table()
    del t["processes"]["jacobian_tool"]
    err = rejected(t)
    assert err.field == "processors.board4"
    assert "jacobian_tool" in err.problem


def test_missing_process_is_rejected():
    t = seed_table()
    del t["processes"]["jacobian_tool"]
    board(t, "board4")["processes"].remove("jacobian_tool")
    err = rejected(t)
    assert err.field == "processes"
    assert "jacobian_tool" in err.problem


def test_on_new_unknown_buffer_is_rejected():
    t = seed_table()
    t["processes"]["execution"]["on_new"] = "bogus"
    err = rejected(t)
    assert err.field == "processes.execution.on_new"
    assert "bogus" in err.problem


@pytest.mark.parametrize(
    "entry",
    [
        {"free": True, "period_s": 0.005, "exec_s": 0.001},
        {"on_new": "joint_feedback", "period_s": 0.005, "exec_s": 0.001},
        {"on_new": "joint_feedback", "free": True, "exec_s": 0.001},
        {"exec_s": 0.001},
    ],
    ids=["free+period", "on_new+period", "on_new+free", "none"],
)
def test_not_exactly_one_trigger_is_rejected(entry):
    t = seed_table()
    t["processes"]["gravity"] = entry
    assert rejected(t).field == "processes.gravity"


def test_free_must_be_true():
    t = seed_table()
    t["processes"]["gravity"] = {"free": False, "exec_s": 0.001}
    assert rejected(t).field == "processes.gravity.free"


@pytest.mark.parametrize("exec_s", [0, 0.0, -0.001, float("inf"), float("nan"), "fast", None])
def test_non_positive_exec_s_is_rejected(exec_s):
    t = seed_table()
    if exec_s is None:
        del t["processes"]["gravity"]["exec_s"]
    else:
        t["processes"]["gravity"]["exec_s"] = exec_s
    assert rejected(t).field == "processes.gravity.exec_s"


@pytest.mark.parametrize(
    "where, expected",
    [
        ("process", "processes.gravity.priority"),
        ("top", "processers"),
        ("execution", "execution.max_feedback_age"),
        ("interface", "interface.tick"),
    ],
)
def test_unknown_keys_are_rejected(where, expected):
    t = seed_table()
    if where == "process":
        t["processes"]["gravity"]["priority"] = 3
    elif where == "top":
        t["processers"] = []
    elif where == "execution":
        t["execution"] = {"max_feedback_age": 0.02}
    else:
        t["interface"] = {"tick": 0.0025}
    err = rejected(t)
    assert err.field == expected


def test_bad_top_level_exec_s_is_rejected():
    t = seed_table()
    t["exec_s"] = "measure"
    assert rejected(t).field == "exec_s"


@pytest.mark.parametrize("step", [0.0, 0.01, "0.0005"])
def test_bad_physics_step_is_rejected(step):
    t = seed_table()
    t["physics_step_s"] = step
    assert rejected(t).field == "physics_step_s"


@pytest.mark.parametrize("period", [0.0025, 0.006, 0.0075, 0.0, -0.005, "5 ms"])
def test_servo_period_other_than_the_link_exchange_time_is_rejected(period):
    # The link's round trip (1.5 + 2 ms) rounded up to 2.5 ms ticks: 5 ms, nothing else.
    t = seed_table()
    t["servo_period_s"] = period
    assert rejected(t).field == "servo_period_s"


def test_rrc_period_shorter_than_the_link_round_trip_is_rejected():
    t = seed_table()
    t["processes"]["rrc_communications"] = {"period_s": 0.0025, "exec_s": 0.0001}
    err = rejected(t)
    assert err.field == "processes.rrc_communications.period_s"
    assert "round trip" in err.allowed
    # At the round trip or above, a periodic RRC is accepted.
    t["processes"]["rrc_communications"]["period_s"] = 0.005
    cfg = SystemConfig.from_table(t)
    assert cfg.rcs.processes["rrc_communications"].trigger == Period(0.005, 0.0)


def test_slower_link_needs_a_longer_period_and_reply_timeout():
    t = seed_table()
    t["interface"] = {"command_transfer_s": 0.003, "feedback_transfer_s": 0.0025}
    assert rejected(t).field == "servo_period_s"  # 5.5 ms round trip: three ticks
    t["servo_period_s"] = 0.0075
    t["execution"] = {"reply_timeout_s": 0.005}
    assert rejected(t).field == "execution.reply_timeout_s"  # 5 ms < 5.5 ms round trip
    t["execution"] = {"reply_timeout_s": 0.006}
    cfg = SystemConfig.from_table(t)
    assert cfg.period_s == pytest.approx(0.0075)
    assert cfg.describe()["interface"]["command_transfer_ms"] == pytest.approx(3.0)


def test_reply_timeout_not_above_the_round_trip_is_rejected():
    t = seed_table()
    t["execution"] = {"reply_timeout_s": 0.0035}
    assert rejected(t).field == "execution.reply_timeout_s"


def test_negative_setting_is_rejected():
    t = seed_table()
    t["execution"] = {"max_feedback_age_s": -1.0}
    assert rejected(t).field == "execution.max_feedback_age_s"


def test_repeated_processor_names_are_rejected():
    t = seed_table()
    b = board(t, "board4")
    t["processors"].append({"name": "board1", "processes": [b["processes"].pop()]})
    assert rejected(t).field == "processors"


def test_empty_processor_is_rejected():
    t = seed_table()
    t["processors"].append({"name": "board6", "processes": []})
    assert rejected(t).field == "processors[5].processes"


def test_nothing_is_mutated_by_a_rejection():
    t = seed_table()
    t["processes"]["bogus"] = {"free": True, "exec_s": 0.001}
    before = copy.deepcopy(t)
    rejected(t)
    assert t == before


def test_missing_file_is_rejected(tmp_path):
    with pytest.raises(ConfigError) as err:
        SystemConfig.load(tmp_path / "nope.toml")
    assert err.value.field == "config"
    with pytest.raises(ConfigError) as err:
        SystemConfig.load("no-such-preset")
    assert err.value.field == "config"


def test_a_directory_is_rejected(tmp_path):
    with pytest.raises(ConfigError) as err:
        SystemConfig.load(tmp_path)
    assert err.value.field == "config"


def test_invalid_toml_is_rejected(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\n[processes\nrrc = {')
    with pytest.raises(ConfigError) as err:
        SystemConfig.load(path)
    assert err.value.field == "config"
    assert "TOML" in err.value.problem


def test_a_file_with_a_bad_entry_names_the_entry(tmp_path):
    text = resources.files("jtservo.system").joinpath("data/seed.toml").read_text()
    path = tmp_path / "bad_period.toml"
    path.write_text("servo_period_s = 0.00525\n" + text.replace("servo_period_s", "#"))
    with pytest.raises(ConfigError) as err:
        SystemConfig.load(path)
    assert err.value.field == f"{path}: servo_period_s"


# -- the rcs parser on its own -----------------------------------------------------------

KNOWN = ("a", "b", "c")
BUFS = ("buf",)


def small() -> dict:
    return {
        "processes": {
            "a": {"period_s": 0.002, "phase_s": 0.001, "exec_s": 0.0005},
            "b": {"on_new": "buf", "exec_s": 0.0001},
            "c": {"free": True, "exec_s": 0.003},
        },
        "processors": [
            {"name": "p1", "processes": ["a"]},
            {"name": "p2", "processes": ["b", "c"]},
        ],
    }


def test_parse_builds_triggers_and_allocation():
    cfg = rc.parse(small(), KNOWN, BUFS, STEP)
    assert cfg.step_s == STEP
    assert cfg.processes["a"] == rc.ProcessSpec("a", Period(0.002, 0.001), 0.0005)
    assert cfg.processes["b"].trigger == OnNew("buf")
    assert cfg.processes["c"].trigger == Free()
    assert cfg.processors == (
        rc.ProcessorSpec("p1", ("a",)),
        rc.ProcessorSpec("p2", ("b", "c")),
    )
    assert cfg.processor_of("c") == "p2"
    with pytest.raises(ConfigError):
        cfg.processor_of("zzz")
    d = cfg.describe()
    assert d["processors"] == {"p1": ["a"], "p2": ["b", "c"]}
    assert d["processes"]["a"] == {
        "period_ms": pytest.approx(2.0),
        "phase_ms": pytest.approx(1.0),
        "exec_ms": pytest.approx(0.5),
    }
    assert d["processes"]["b"] == {"on_new": "buf", "exec_ms": pytest.approx(0.1)}
    assert d["processes"]["c"] == {"free": True, "exec_ms": pytest.approx(3.0)}


def test_parse_does_not_require_every_known_process():
    t = small()
    del t["processes"]["c"]
    t["processors"][1]["processes"] = ["b"]
    assert set(rc.parse(t, KNOWN, BUFS, STEP).processes) == {"a", "b"}


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda t: t.pop("processes"), "processes"),
        (lambda t: t.update(processes={}), "processes"),
        (lambda t: t.pop("processors"), "processors"),
        (lambda t: t.update(processors={"name": "p1"}), "processors"),
        (lambda t: t["processes"].update(d={"free": True, "exec_s": 0.001}), "processes"),
        (lambda t: t["processes"].update(a=0.002), "processes.a"),
        (lambda t: t["processes"]["a"].update(period_s=0.0021), "processes.a.period_s"),
        (lambda t: t["processes"]["b"].update(on_new="other"), "processes.b.on_new"),
        (lambda t: t["processors"][0].update(processes=["a", "b"]), "processors.p2"),
        (lambda t: t["processors"][1].update(processes=["c"]), "processors"),
        (lambda t: t["processors"][1].update(processes="b"), "processors[1].processes"),
        (lambda t: t["processors"][1].pop("name"), "processors[1].name"),
    ],
    ids=[
        "no-processes",
        "empty-processes",
        "no-processors",
        "processors-not-a-list",
        "unknown-process",
        "entry-not-a-table",
        "period",
        "on_new",
        "two-processors",
        "no-processor",
        "members-not-a-list",
        "no-name",
    ],
)
def test_parse_rejects(mutate, field):
    t = small()
    mutate(t)
    with pytest.raises(ConfigError) as err:
        rc.parse(t, KNOWN, BUFS, STEP)
    assert err.value.field == field


def test_multiple_of_accepts_float_multiples():
    assert rc.multiple_of("x", 0.0035, 0.0005) == 0.0035
    assert rc.multiple_of("x", 0.3, 0.0005) == 0.3
    assert rc.multiple_of("x", 0.0, 0.0005, allow_zero=True) == 0.0
    with pytest.raises(ConfigError):
        rc.multiple_of("x", 0.0, 0.0005)
    assert rc.to_ns(0.0035) == 3_500_000
    assert rc.to_ns(0.3) == 300_000_000
