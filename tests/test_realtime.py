"""The real-time executor: OS processes on shared memory, on the wall clock.

These tests run real processes on this machine, so they assert behaviour with margins
(the arm holds, the loop closes, a killed board brings the hold), not tight timings.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from jtservo.experiments.runner import run_episode
from jtservo.experiments.timing import HoldEpisode, ready_hold
from jtservo.rcs.config import parse
from jtservo.rcs.exceptions import ProcessFailedError, StartTimeoutError
from jtservo.rcs.process import CyclicProcess, Io
from jtservo.rcs.realtime import RealtimeExecutor
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import Store
from jtservo.record.reader import RunReader
from jtservo.record.system import RunRecord
from jtservo.sim.plant import real_arm
from jtservo.system import RealtimeSystem, SystemConfig

pytestmark = pytest.mark.slow

COUNTER = RecordSchema("counter", (Field("k", (), "i8"),))


class _Counter(CyclicProcess):
    name = "counter"
    writes = ("counter",)

    def __init__(self, fail_at: int = -1, setup_s: float = 0.0) -> None:
        self.k, self.fail_at, self.setup_s = 0, fail_at, setup_s

    def setup(self) -> None:
        time.sleep(self.setup_s)

    def run(self, io: Io) -> None:
        self.k += 1
        if self.k == self.fail_at:
            raise ValueError("boom in the counter")
        io.write("counter", k=self.k)


class _Factory:
    def __init__(self, fail_at: int = -1, setup_s: float = 0.0) -> None:
        self.fail_at, self.setup_s = fail_at, setup_s

    def processes(self, names: tuple[str, ...]) -> dict[str, CyclicProcess]:
        return {"counter": _Counter(self.fail_at, self.setup_s)}

    def activation(self, store: Store):
        return lambda name: True

    def endpoints(self, store: Store, on_write):
        return {}


def _counter_config():
    table = {
        "processes": {"counter": {"period_s": 0.01, "exec_s": 0.001}},
        "processors": [{"name": "cpu0", "processes": ["counter"]}],
    }
    return parse(table, {"counter"}, {"counter"}, 0.0005)


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_periodic_process_runs_on_absolute_deadlines(method):
    ex = RealtimeExecutor.on_shared_memory(
        _counter_config(), (COUNTER,), _Factory(), start_method=method
    )
    ex.start()
    try:
        ex.sleep(0.5)
        assert ex.store is not None
        k = int(ex.store.read("counter")["k"])
    finally:
        results = ex.stop()
    # 0.5 s at 10 ms: about 50 runs; absolute deadlines do not drift by a period per run.
    assert 40 <= k <= 55
    st = results["cpu0"]["stats"]["counter"]
    assert st["runs"] == len(st["jitter_ns"]) >= 40
    assert np.median(st["jitter_ns"]) < 2e6  # started within 2 ms of its release


def test_an_error_in_a_child_reaches_the_parent_with_its_traceback():
    ex = RealtimeExecutor.on_shared_memory(
        _counter_config(), (COUNTER,), _Factory(fail_at=5), start_method="fork"
    )
    ex.start()
    with pytest.raises(ProcessFailedError, match="boom in the counter") as info:
        ex.sleep(2.0)
        ex.stop()
    assert "Traceback" in info.value.remote_traceback
    # The child's error keeps its type, not only its text.
    assert info.value.error_type == "builtins.ValueError"
    assert info.value.message == "boom in the counter"
    ex._teardown()


def test_a_child_that_is_not_ready_in_time_fails_the_start():
    ex = RealtimeExecutor.on_shared_memory(
        _counter_config(),
        (COUNTER,),
        _Factory(setup_s=2.0),
        start_method="fork",
        start_timeout_s=0.5,
    )
    with pytest.raises(StartTimeoutError, match="not ready"):
        ex.start()


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_the_servo_processes_hold_a_pose_in_real_time(method):
    goal, cmd = ready_hold()
    system = RealtimeSystem(SystemConfig.load("realtime"), real_arm(), start_method=method)
    system.start()
    try:
        system.command(cmd)
        system.run(3.0)
    finally:
        system.stop()
    rep = system.report(since_s=1.0)
    log = system.plant_log()
    assert rep["controller"]["state"] == "RUNNING", (rep["controller"], rep["execution_fault"])
    assert rep["execution_fault"] == "none"
    assert not log["braked"][-1]
    late = log["t"] > 2.0
    err = np.linalg.norm(log["tool"][late] - goal, axis=1)
    assert err.max() < 0.002  # the CLI's 10 s run shows < 1 mm; margin for a busy machine
    # The loop closes through all four boards: about 15 ms, as in the seed.
    assert 10.0 < rep["around_the_loop_p50_ms"] < 25.0
    assert rep["applied_torques"] > 200  # one new torque every 5 ms for 2 s, give or take


def test_killing_the_execution_board_brings_the_watchdog_hold():
    _, cmd = ready_hold()
    system = RealtimeSystem(SystemConfig.load("realtime"), real_arm(), start_method="fork")
    system.start()
    try:
        system.command(cmd)
        system.run(1.5)
        t_kill = system.now
        system.kill_processor("board2")
        system.run(1.5)
    finally:
        system.stop()
    ctl = system.report()["controller"]
    log = system.plant_log()
    assert ctl["state"] == "HELD" and "watchdog" in ctl["hold_reason"]
    watchdog = system.config.servo.interface().watchdog_s
    assert t_kill < ctl["hold_time_s"] < t_kill + watchdog + 0.05
    # (By when each tick ran, on the clock the kill is stamped on: see PlantLog.)
    before = log["tool"][np.searchsorted(log["t_run"], t_kill) - 1]
    after = log["tool"][log["t_run"] >= t_kill]
    assert np.linalg.norm(after - before, axis=1).max() < 0.01  # sags less than 1 cm
    assert log["braked"][-1]


def test_a_child_killed_without_a_word_is_reported_and_the_memory_released():
    import os

    ex = RealtimeExecutor.on_shared_memory(
        _counter_config(), (COUNTER,), _Factory(), start_method="fork"
    )
    ex.start()
    assert ex.store is not None
    segment = ex.store.layout.segment
    ex.supervisor.children["cpu0"].process.kill()  # as the OOM killer or a segfault would
    with pytest.raises(ProcessFailedError, match="died without a word"):
        ex.sleep(1.0)
    assert ex.stop() == {}  # the others stopped in order (none here), nothing to gather
    assert not os.path.exists(f"/dev/shm/{segment}")


def test_the_vision_runs_in_real_time_with_the_camera_in_the_plants_process():
    """The board's camera (its frame grabber in the plant's OS process), Image Processing
    and the Ball World Model as OS processes: a rolling ball's positions reach common
    memory at the camera's rate, and their latency is measured from the trace."""
    from jtservo.experiments.scenes import scene_named
    from jtservo.sensory.settings import VisionSettings
    from jtservo.sim.board import BallRolls

    _, cmd = ready_hold()
    config = SystemConfig.load("realtime").with_vision(VisionSettings.load())
    assert {"vision", "world_model"} <= {p.name for p in config.rcs.processors}
    system = RealtimeSystem(
        config,
        real_arm(),
        start_method="fork",
        scene=scene_named("board"),
        rolls=BallRolls(first_s=0.3, every_s=3.0),
    )
    system.start()
    try:
        system.command(cmd)
        system.run(2.5)
    finally:
        system.stop()
    rep = system.report(since_s=0.5)
    v = rep["vision"]
    assert v["ball_releases"] == 1
    # 2.5 s at 66.7 ms: about 37 image pairs, and a position from each while it rolls.
    assert v["camera_pairs"] >= 25
    assert v["ball_positions"] >= 5
    assert v["update_period_ms"] == pytest.approx(66.7, abs=10.0)
    # The pair is in the frame grabber 50 ms after the first exposure; the processes add
    # their own time on this host (no modelled 103 ms here).
    assert 45.0 < v["latency_p50_ms"] < 400.0
    assert rep["controller"]["state"] == "RUNNING"


def test_a_vision_config_needs_the_board_in_the_scene():
    from jtservo.rcs.exceptions import ConfigError
    from jtservo.sensory.settings import VisionSettings

    config = SystemConfig.load("realtime").with_vision(VisionSettings.load())
    with pytest.raises(ConfigError, match="board"):
        RealtimeSystem(config, real_arm())


class _KillDuringHold(HoldEpisode):
    """A real-time hold whose ``board`` is SIGKILLed from outside after ``after_s``
    (as the OOM killer or a power cut would: not the executor's own kill)."""

    def __init__(self, board: str, after_s: float) -> None:
        super().__init__(SystemConfig.load("realtime"), 5.0, realtime=True)
        self.board, self.after_s, self.killed_at = board, after_s, None
        self.system = None

    def step(self, system):
        self.system = system
        if self.killed_at is None and system.now >= self.after_s:
            pid = system.executor.supervisor.children[self.board].process.pid
            os.kill(pid, signal.SIGKILL)
            self.killed_at = system.now
        super().step(system)


@pytest.mark.parametrize("board", ["board2", "board4"])
def test_a_board_killed_from_outside_ends_the_run_braked_and_recorded(tmp_path, board):
    """kill -9 of the Execution board (no more torques) or of the modelling board (the
    servo holds on stale outputs): the run stops with the board named, the plant last,
    on its brakes; the record keeps every survivor's writes, the plant's log, the lost
    board and how the controller held, in the segment's end."""
    rec = RunRecord(tmp_path / "run.mcap", "run")
    episode = _KillDuringHold(board, 1.5)
    with pytest.raises(ProcessFailedError, match=board):
        run_episode(episode, rec, realtime=True, start_method="fork")
    rec.close()
    system = episode.system
    log = system.plant_log()
    assert log["braked"][-1]  # the controller's watchdog set the brakes before the stop
    ctl = system.results["plant"]["controller"]
    assert ctl["state"] == "HELD" and "watchdog" in ctl["hold_reason"]
    assert ctl["hold_time_s"] > episode.killed_at
    with RunReader(tmp_path / "run.mcap") as r:
        (end,) = [m["result"] for _, m in r.messages("/run/segment") if m["event"] == "end"]
        topics = r.topics()
        torques = r.record_arrays("/rcs/torque") if "/rcs/torque" in topics else None
    assert board in end["lost_processes"] and board in end["failure"]
    assert end["controller"]["state"] == "HELD"
    assert "/truth/tool" in topics  # the plant's log, to the brakes
    # the survivors' writes up to the stop (RRC Communications' packets, say); a killed
    # board's own writes die with it (each process encodes its record at its end)
    assert "/rcs/rrc_feedback" in topics and "/rcs/servo_command" in topics
    if board == "board4":  # Execution lived: its torques until it stopped
        assert torques is not None and len(torques["seq"]) > 200
        assert np.all(np.isfinite(torques["tau"]))
        assert "/rcs/jacobian" not in topics  # board4's own
    else:
        assert torques is None
