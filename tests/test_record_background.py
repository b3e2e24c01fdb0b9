"""An episode's record written by a recorder process beside the simulation: the same
messages as the simulation's own recorder writes, and still the whole file when the
recorder dies."""

from __future__ import annotations

import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from jtservo.experiments.catch import CatchSettings, CatchTrial
from jtservo.experiments.contact import ContactEpisode, ContactSettings
from jtservo.experiments.runner import lockstep_system
from jtservo.record.background import BackgroundRecorder, RecorderProcess
from jtservo.record.system import Segment, SystemRecorder
from jtservo.record.writer import RunWriter


def _messages(path: Path) -> list[tuple[str, str, int, int, bytes]]:
    with open(path, "rb") as f:
        return [
            (ch.topic, sch.name if sch else "", m.log_time, m.publish_time, m.data)
            for sch, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def _both(tmp_path: Path, system: Any, recorder: RecorderProcess, kill_after_s: float = 0.0):
    """Records ``system`` for 0.4 s simulated with both recorders at once; with
    ``kill_after_s`` the recorder process is killed then."""
    seg = Segment("episode", "test", 0)
    here = SystemRecorder(RunWriter(tmp_path / "here.mcap"), seg, system)
    there_seg = Segment("episode", "test", 0)
    there = BackgroundRecorder(recorder, tmp_path / "there.mcap", there_seg, system)
    if kill_after_s:
        system.run(kill_after_s)
        recorder._proc.kill()
        recorder._proc.join(5.0)
    system.run(0.4 - kill_after_s)
    t = np.linspace(0.0, 0.3, 4)
    for rec in (here, there):
        rec.write_points("/truth/ball", t, np.column_stack([t, -t, 2 * t]))
    here.close()
    there.close()
    return _messages(tmp_path / "here.mcap"), _messages(tmp_path / "there.mcap"), there


@pytest.fixture(scope="module")
def recorder():
    proc = RecorderProcess()
    yield proc
    proc.stop()


def _catch_system():
    # A board scene: the camera's pairs, the ball and cup as moving markers.
    return lockstep_system(CatchTrial(CatchSettings(), 0, 0).setup())


def _contact_system():
    # A table with the force sensor: /ft_sensor.
    return lockstep_system(ContactEpisode(ContactSettings()).setup())


@pytest.mark.parametrize("build", [_catch_system, _contact_system], ids=["board", "table"])
def test_the_recorder_process_writes_the_messages_the_simulation_would(tmp_path, recorder, build):
    system = build()
    here, there, rec = _both(tmp_path, system, recorder)
    assert rec.fallback is None
    topics = {m[0] for m in here}
    assert {"/rcs/joint_feedback", "/truth/joint_states", "/tf", "/rcs/trace"} <= topics
    assert ("/ft_sensor" in topics) == (build is _contact_system)
    assert ("/scene/moving" in topics) == (build is _catch_system)
    assert len(here) > 200
    assert there == here  # topic, schema, log and publish times, bytes: in order


def test_a_dead_recorder_leaves_the_whole_file_written_by_the_simulation(tmp_path):
    proc = RecorderProcess()
    try:
        system = _catch_system()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            here, there, rec = _both(tmp_path, system, proc, kill_after_s=0.2)
        assert rec.fallback is not None and "recorder process" in rec.fallback
        (said,) = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
        assert said.startswith("the recorder process") and "simulation's process" in said
        assert not proc.alive
        assert there == here
    finally:
        proc.stop()


def test_a_pool_of_one_records_through_the_recorder_process_the_same_run(tmp_path, monkeypatch):
    from jtservo.experiments import runner
    from jtservo.experiments.timing import HoldEpisode
    from jtservo.record.system import RunRecord
    from jtservo.system import SystemConfig

    started: list[RecorderProcess] = []

    class Counted(RecorderProcess):
        def __init__(self) -> None:
            super().__init__()
            started.append(self)

    monkeypatch.setattr(runner, "RecorderProcess", Counted)
    runs = {}
    for spare in (False, True):  # no core to spare: the pool writes the records itself
        monkeypatch.setattr(runner, "_spare_core", lambda spare=spare: spare)
        episodes = [HoldEpisode(SystemConfig.load("seed"), 0.3, scene="board") for _ in range(2)]
        for i, e in enumerate(episodes):
            e.name = f"hold{i}"
        path = tmp_path / f"run{spare}.mcap"
        record = RunRecord(path, "test")
        runner.run_pool(episodes, 1, record)
        record.close()
        runs[spare] = [m for m in _messages(path) if m[0] != "/run/segment"]
    assert len(started) == 1 and not started[0].alive  # used for the two, then stopped
    topics = {m[0] for m in runs[True]}
    assert topics >= {"/rcs/camera_pair", "/truth/joint_states", "/rcs/trace"}
    assert runs[True] == runs[False]


def test_a_core_kept_busy_by_another_process_is_not_spare():
    from jtservo.experiments import runner

    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)  # it runs
        assert runner._busy_cpus(0.3) > 0.8
        if runner._cpus() <= 2:
            assert not runner._spare_core()
    finally:
        busy.kill()
        busy.wait()
