"""The hardened real-time loop (issue 18, part 2): the config's priorities and CPUs are
checked when loaded, each child asks the OS for SCHED_FIFO, its CPU, locked memory and
the garbage collector out of the cycle, a refusal is said once and the run goes on,
and the realtime-1khz preset runs, holds and reports what it got.

The OS calls are replaced in the tests that refuse them (the pytest process itself is
never put under SCHED_FIFO); the one real run asserts behaviour, not tight timings.
"""

from __future__ import annotations

import gc
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from jtservo.cli import EXIT_BAD_INPUT, main
from jtservo.experiments.timing import ready_hold
from jtservo.rcs import hardening
from jtservo.rcs.config import CPUS, parse
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.hardening import (
    ENV,
    Applied,
    CycleGc,
    Hardening,
    Refusal,
    harden,
    refusal_line,
)
from jtservo.rcs.process import CyclicProcess, Io
from jtservo.rcs.realtime import AwaitPace, RealtimeExecutor
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import Store
from jtservo.settings import read_toml
from jtservo.sim.plant import real_arm
from jtservo.system import RealtimeSystem, SystemConfig
from jtservo.system.config import PRESETS

PRESET = "realtime-1khz"


def _preset_table() -> dict:
    _, table = read_toml(None, ("jtservo.system", f"data/{PRESET}.toml"))
    return table


def _toml_with(tmp_path: Path, old: str, new: str) -> str:
    """The preset's file with one line changed, written to ``tmp_path``."""
    text = (Path(__file__).parents[1] / "src/jtservo/system/data" / f"{PRESET}.toml").read_text()
    assert old in text, old
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    return str(path)


# -- the config ----------------------------------------------------------------------------


def test_the_1khz_preset_loads_with_its_priorities_and_cpus():
    assert PRESET in PRESETS
    cfg = SystemConfig.load(PRESET)
    assert cfg.period_s == pytest.approx(0.001)
    i = cfg.servo.interface()
    assert i.tick_s == pytest.approx(0.0005)
    # The chain that closes the loop is one board: the torque of a reply goes out in
    # the next exchange.
    board1 = cfg.rcs.processors[0]
    assert board1.processes == (
        "rrc_communications",
        "joint_feedback",
        "forward_kinematics",
        "execution",
    )
    for p in cfg.rcs.processors:
        h = cfg.hardening(p.name)
        assert h == Hardening(p.priority, p.cpu, True, True)
        assert 1 <= h.priority <= 99 and 0 <= h.cpu < CPUS
    plant = cfg.hardening("plant")
    assert plant.priority is not None and plant.priority > board1.priority  # the hardware's tick
    desc = cfg.describe()["realtime"]
    assert desc["plant"] == {"priority": plant.priority, "cpu": plant.cpu}
    assert desc["processors"]["board1"] == {"priority": board1.priority, "cpu": board1.cpu}


@pytest.mark.parametrize("name", ["seed", "measured", "fast", "realtime"])
def test_the_other_presets_ask_the_os_for_nothing(name):
    cfg = SystemConfig.load(name)
    for child in [p.name for p in cfg.rcs.processors] + ["plant"]:
        assert not cfg.hardening(child).asked, child
    assert "realtime" not in cfg.describe()


def test_harden_false_in_the_file_asks_for_nothing():
    table = _preset_table()
    table["realtime"] = {**table["realtime"], "harden": False}
    cfg = SystemConfig.from_table(table)
    for child in [p.name for p in cfg.rcs.processors] + ["plant"]:
        assert not cfg.hardening(child).asked, child
    assert cfg.rcs.processors[0].priority == 80  # still there, not asked for


@pytest.mark.parametrize(
    ("old", "new", "needles"),
    [
        ("priority = 80\n", "priority = 0\n", ["priority", "0", "1 to 99"]),
        ("priority = 80\n", "priority = 100\n", ["priority", "100", "1 to 99"]),
        ("priority = 80\n", 'priority = "80"\n', ["priority", "1 to 99"]),
        ("priority = 80\n", "priority = 80.5\n", ["priority", "1 to 99"]),
        ("priority = 80\n", "priority = true\n", ["priority", "1 to 99"]),
        ("cpu = 0\n", f"cpu = {CPUS}\n", ["cpu", str(CPUS), f"0 to {CPUS - 1}"]),
        ("cpu = 0\n", "cpu = -1\n", ["cpu", "-1", f"0 to {CPUS - 1}"]),
        ("priority = 90\n", "priority = 0\n", ["plant.priority", "1 to 99"]),
        ("cpu = 1\n", f"cpu = {CPUS + 3}\n", ["plant.cpu", f"0 to {CPUS - 1}"]),
        ('gc = "off-in-cycle"', 'gc = "off"', ["realtime.gc", "off-in-cycle"]),
        ("lock_memory = true", "lock_memory = 1", ["realtime.lock_memory", "true or false"]),
        ("lock_memory = true", "lock_memory = true\nfifo = true", ["realtime.fifo", "unknown"]),
    ],
)
def test_a_bad_priority_cpu_or_realtime_entry_is_a_named_error(tmp_path, old, new, needles):
    path = _toml_with(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        SystemConfig.load(path)
    text = str(info.value)
    assert "bad.toml" in text and "\n" not in text
    for n in needles:
        assert n in text, (n, text)


def test_the_command_line_exits_2_with_one_line_for_a_bad_priority(tmp_path, capsys):
    path = _toml_with(tmp_path, "priority = 80\n", "priority = 120\n")
    code = main(["run", "--realtime", "--config", path, "--out", str(tmp_path / "o")])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:") and len(err.strip().splitlines()) == 1, err
    assert "processors[0].priority" in err and "1 to 99" in err, err


# -- asking the OS, and its refusals ------------------------------------------------------


@pytest.fixture
def refusing_os(monkeypatch):
    """Every OS step refused, as on a machine without CAP_SYS_NICE and with an
    RLIMIT_MEMLOCK; the collector's freeze recorded, not made."""
    calls: list[str] = []

    def no_fifo(pid, policy, param):
        calls.append("fifo")
        raise PermissionError(1, "Operation not permitted")

    def no_cpu(pid, cpus):
        calls.append("cpu")
        raise OSError(22, "Invalid argument")

    def no_lock():
        calls.append("mlock")
        raise PermissionError("RLIMIT_MEMLOCK is 8192 KiB and no CAP_IPC_LOCK")

    monkeypatch.setattr(hardening.os, "sched_setscheduler", no_fifo)
    monkeypatch.setattr(hardening.os, "sched_setaffinity", no_cpu)
    monkeypatch.setattr(hardening, "_mlockall", no_lock)
    monkeypatch.setattr(hardening.gc, "freeze", lambda: calls.append("freeze"))
    monkeypatch.delenv(ENV, raising=False)
    return calls


def test_each_refused_step_is_noted_and_the_others_still_applied(refusing_os):
    got = harden(Hardening(priority=80, cpu=1, lock_memory=True, gc_off=True))
    assert refusing_os == ["cpu", "mlock", "freeze", "fifo"]  # each tried, in this order
    assert got.fifo is None and got.cpu is None and not got.mlock
    assert got.gc == "off in cycle"  # the collector needs no permission
    steps = {r.step: r.reason for r in got.refused}
    assert set(steps) == {"SCHED_FIFO", "CPU affinity", "mlockall"}
    assert "PermissionError" in steps["SCHED_FIFO"]
    assert "CPU 1" in steps["CPU affinity"]
    assert "RLIMIT_MEMLOCK" in steps["mlockall"]
    d = got.describe()
    assert d["fifo"] is None and d["gc"] == "off in cycle" and set(d["refused"]) == set(steps)


def test_what_is_granted_is_reported(monkeypatch):
    done = []
    monkeypatch.setattr(hardening.os, "sched_setscheduler", lambda *a: done.append("fifo"))
    monkeypatch.setattr(hardening.os, "sched_setaffinity", lambda *a: done.append("cpu"))
    monkeypatch.setattr(hardening, "_mlockall", lambda: done.append("mlock"))
    monkeypatch.delenv(ENV, raising=False)
    got = harden(Hardening(priority=42, cpu=0, lock_memory=True, gc_off=False))
    assert done == ["cpu", "mlock", "fifo"]
    assert got == Applied(fifo=42, cpu=0, mlock=True, gc="on")
    assert got.describe() == {"fifo": 42, "cpu": 0, "mlock": True, "gc": "on"}


@pytest.mark.parametrize("value", ["off", "0", "no", "FALSE"])
def test_the_environment_turns_it_off_without_asking(refusing_os, value):
    got = harden(Hardening(80, 1, True, True), environ={ENV: value})
    assert refusing_os == ["freeze"]  # no request to the OS; the setup's heap is frozen
    assert got.off == f"{ENV}={value}" and not got.refused and got.fifo is None
    assert got.gc == "on"
    assert harden(Hardening(80, 1, True, True), environ={ENV: "on"}).refused  # asked


def test_nothing_asked_nothing_tried(refusing_os):
    assert harden(Hardening()) == Applied()
    # No request to the OS; the setup's heap (a forked child's: its parent's too) is
    # frozen, so that a collection in a cycle does not walk it.
    assert refusing_os == ["freeze"]


def test_a_finite_memlock_limit_without_the_capability_refuses_mlockall(monkeypatch):
    monkeypatch.setattr(hardening.resource, "getrlimit", lambda r: (8 << 20, 8 << 20))
    monkeypatch.setattr(hardening, "_capability", lambda bit: False)
    with pytest.raises(PermissionError, match="RLIMIT_MEMLOCK is 8192 KiB"):
        hardening._mlockall()


def test_the_refusals_of_many_children_make_one_line():
    fifo = Refusal("SCHED_FIFO", "PermissionError: Operation not permitted")
    mlock = Refusal("mlockall", "RLIMIT_MEMLOCK is 8192 KiB and no CAP_IPC_LOCK")
    applied = {f"board{i}": Applied(refused=(fifo, mlock)) for i in range(1, 5)}
    applied["plant"] = Applied(refused=(fifo,))
    applied["other"] = Applied(fifo=10)
    line = refusal_line(applied)
    assert line is not None and "\n" not in line
    assert line.count("SCHED_FIFO") == 1 and line.count("Operation not permitted") == 1
    assert "board1, board2, board3, board4, plant" in line
    assert "mlockall for board1, board2, board3, board4 (" in line
    assert "other" not in line and ENV in line
    assert refusal_line({"a": Applied(fifo=1)}) is None


# -- the executor: children refused, the run says so once and goes on ---------------------


class _Counter(CyclicProcess):
    def __init__(self, name: str) -> None:
        self.name = name
        self.writes = (name,)
        self.k = 0

    def run(self, io: Io) -> None:
        self.k += 1
        io.write(self.name, k=self.k)


class _Factory:
    def processes(self, names: tuple[str, ...]) -> dict[str, CyclicProcess]:
        return {n: _Counter(n) for n in names}

    def activation(self, store: Store):
        return lambda name: True

    def endpoints(self, store: Store, on_write):
        return {}


def _three_boards(priority: int | None = 70):
    names = ("c1", "c2", "c3")
    table = {
        "processes": {n: {"period_s": 0.005, "exec_s": 0.001} for n in names},
        "processors": [
            {"name": f"cpu{i}", "processes": [n], "priority": priority, "cpu": 0}
            for i, n in enumerate(names)
        ],
        "realtime": {"lock_memory": True, "gc": "off-in-cycle"},
    }
    schemas = tuple(RecordSchema(n, (Field("k", (), "i8"),)) for n in names)
    return parse(table, set(names), set(names), 0.0005), schemas


def test_children_refused_say_so_once_and_run_on(refusing_os, capfd):
    # fork: the children inherit the refusing OS calls (and run under the default
    # scheduler, as on a machine that does not allow SCHED_FIFO).
    config, schemas = _three_boards()
    ex = RealtimeExecutor.on_shared_memory(config, schemas, _Factory(), start_method="fork")
    ex.start()
    try:
        ex.sleep(0.3)
        assert ex.store is not None
        counts = [int(ex.store.read(s.name)["k"]) for s in schemas]
    finally:
        results = ex.stop()
    assert min(counts) >= 20  # 0.3 s at 5 ms each: the run went on
    err = capfd.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("jtservo: warning:")]
    assert len(warnings) == 1, err
    line = warnings[0]
    for step in ("SCHED_FIFO", "CPU affinity", "mlockall"):
        assert line.count(step) == 1, line
    assert "cpu0, cpu1, cpu2" in line
    assert ex.refused == line.removeprefix("jtservo: warning: ")
    assert set(ex.hardening) == {"cpu0", "cpu1", "cpu2"}
    for name in ex.hardening:
        h = results[name]["hardening"]
        assert h["fifo"] is None and h["gc"] == "off in cycle"
        assert set(h["refused"]) == {"SCHED_FIFO", "CPU affinity", "mlockall"}


def test_nothing_asked_nothing_said(capfd):
    config, schemas = _three_boards(priority=None)
    config = replace(config, realtime=replace(config.realtime, harden=False))
    ex = RealtimeExecutor.on_shared_memory(config, schemas, _Factory(), start_method="fork")
    ex.start()
    try:
        ex.sleep(0.1)
    finally:
        results = ex.stop()
    assert "jtservo: warning" not in capfd.readouterr().err
    assert ex.refused is None
    assert results["cpu0"]["hardening"] == {"fifo": None, "cpu": None, "mlock": False, "gc": "on"}


# -- the collector and the wait --------------------------------------------------------------


def test_the_collector_is_off_in_the_loop_and_collects_only_in_long_idle_time():
    was = gc.isenabled()
    with CycleGc(True, min_idle_ns=1_000_000, threshold=10) as cg:
        assert not gc.isenabled()
        junk = [[] for _ in range(50)]  # new objects for generation 0
        cg.idle(500_000)  # too short
        assert cg.collections == 0
        cg.idle(2_000_000)
        assert cg.collections == 1 and cg.max_ns > 0
        del junk
    assert gc.isenabled() == was
    assert cg.garbage_at_stop is not None
    assert cg.describe()["idle_collections"] == 1
    with CycleGc(False) as off:
        assert gc.isenabled() == was
        off.idle(10**9)
    assert off.collections == 0 and off.describe() == {}


def test_a_paced_wait_looks_finely_only_shortly_before_its_usual_answer():
    pace = AwaitPace(True)
    assert pace.fine_from(0, 5_000_000) == 5_000_000  # nothing known yet: coarse
    for waited in (700_000, 650_000, 900_000):
        pace.answered(waited)
    assert pace.fine_from(1_000, 5_000_000) == 1_000 + 650_000 - 100_000
    unpaced = AwaitPace(False)
    unpaced.answered(650_000)
    assert unpaced.fine_from(0, 5_000_000) == 5_000_000


def test_a_process_that_misses_as_many_releases_as_it_runs_is_reported_starved():
    from jtservo.system.realtime import starved_processes

    runs = {
        "jacobian": (126, 1326),  # a CI-like host: board 3 got a CPU now and then
        "gravity": (1450, 3),  # a few late releases: not starved
        "jacobian_tool": (0, 0),  # off: not needed by the mode
        "nullspace": (4, 4),  # too few releases to say
    }
    assert starved_processes(runs) == {"jacobian": "126 runs, 1326 releases missed"}
    assert starved_processes({"jacobian": (5, 5), "gravity": (6, 5)}) == {
        "jacobian": "5 runs, 5 releases missed"
    }


# -- one real run ------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_1khz_preset_runs_holds_and_reports_its_hardening(capsys):
    # The preset's timing with wider hold thresholds: a shared 2-core test machine
    # stalls a process for tens of milliseconds now and then, under SCHED_FIFO too (a
    # CI run held on a 20 ms stale Excmd at 2.7 s), and this test is about the preset
    # running and reporting its hardening; its latencies are the benchmark's
    # (benchmarks/realtime_loop.py, docs/results.md), measured on an idle machine.
    # (2026-12-23: 0.12 s kinematics ages held on a stale Jacobian in 3 of 5 runs here,
    # at this commit and at the one before, on a VM whose host took its time: 0.5 s;
    # a CI run then held on a stale gravity term at 2.7 s, whose 50 ms limit is the
    # models' age: that one too.)
    table = _preset_table()
    table["interface"] = {**table["interface"], "watchdog_s": 0.4}
    ages = dict.fromkeys(
        ("max_feedback_age_s", "max_excmd_age_s", "max_kinematics_age_s", "max_model_age_s"), 0.5
    )
    table["execution"] = {**table["execution"], **ages}
    config = SystemConfig.from_table(table)
    goal, cmd = ready_hold()
    # Once more, and only, when the run's own report says the host starved a board: the
    # preset's CPU 1 carries the plant (FIFO 90), the Job Assigner and board 3's models,
    # about 2/3 of a CPU here, so a CI host half as fast again gives board 3 nothing;
    # the Job Assigner then abandons the first switch and the arm stays on its brakes
    # (a CI run of 2026-12-24; reproduced with a FIFO 95 load of 60 % pinned on CPU 1:
    # Jacobian 1 write in 3 s, no Excmd, no torque).
    for _attempt in range(2):
        capsys.readouterr()  # the warnings of this attempt's run only
        system = RealtimeSystem(config, real_arm())
        system.start()
        t0 = time.monotonic()
        try:
            system.command(cmd)
            system.run(3.0)
        finally:
            system.stop()
        assert time.monotonic() - t0 < 10.0
        rep = system.report(since_s=1.0)
        if not rep["starved"]:
            break
    log = system.plant_log()
    why = (rep["controller"], rep["execution_fault"], rep["starved"], rep["cpu_load"])
    assert rep["controller"]["state"] == "RUNNING", why
    assert rep["abandoned_switches"] == 0, why
    assert rep["execution_fault"] == "none"
    assert not log["braked"][-1]
    err = np.linalg.norm(log["tool"][log["t"] > 2.0] - goal, axis=1)
    assert err.max() < 0.002
    # A new torque every exchange (1 ms) or every other: at least 500 in 2 s, under load.
    assert rep["applied_torques"] > 500
    # Two interface ticks at the least; the figures are the benchmark's.
    assert rep["around_the_loop_p50_ms"] >= 0.99
    assert rep["around_the_loop_max_ms"] >= rep["around_the_loop_p99_ms"]
    hard = rep["realtime"]["hardening"]
    assert set(hard) == {"board1", "board2", "board3", "board4", "plant"}
    said = [
        line for line in capsys.readouterr().err.splitlines() if line.startswith("jtservo: warning")
    ]
    for child, h in hard.items():
        want = config.hardening(child)
        assert h["gc"] == "off in cycle", (child, h)
        if h["fifo"] is None:
            assert "SCHED_FIFO" in h.get("refused", {}) or h.get("off"), (child, h)
        else:
            assert h["fifo"] == want.priority, (child, h)
        if h["cpu"] is not None:
            assert h["cpu"] == want.cpu
    if any(h.get("refused") for h in hard.values()):
        assert len(said) == 1 and rep["realtime"]["refused"] in said[0], said
    else:
        assert said == [] and rep["realtime"]["refused"] is None
    assert set(rep["interface"]) >= {"late_ticks", "late_exchanges", "watchdog"}
    assert rep["interface"]["watchdog"] is False
