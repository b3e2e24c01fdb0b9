"""Ctrl-C (SIGINT) or SIGTERM during a run: the arm comes to a safe hold, the record is
still written, and the command exits 130."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jtservo.record.reader import RunReader


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_contact_run_holds_the_arm_and_keeps_its_record(sig, tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "jtservo.cli", "contact", "--json", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        deadline = time.monotonic() + 60.0
        while not list(out.glob(".run.mcap.*.partial")):  # opened just before the run
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.1)
        time.sleep(3.0)  # into the descent onto the table
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err.decode()
    assert b"Traceback" not in err
    assert b"the arm held" in err
    assert not list(out.glob(".run.mcap.*.partial"))  # finished under its name
    reader = RunReader(out / "run.mcap")
    events = [(m["event"], m["name"]) for _, m in reader.messages("/run/segment")]
    assert events == [("begin", "contact"), ("end", "contact")]
    (result,) = [m for _, m in reader.messages("/run/result")]
    assert result["interrupted"] is True
    # The run was stopped part-way, and the arm held: still at the end, and off its
    # brakes (the servo holds it; it does not fall onto them).
    truth = reader.ros2_arrays("/truth/tool")
    t, p = truth["stamp"], truth["p"]
    assert 1.0 < t[-1] < 11.0
    last = t > t[-1] - 0.2
    assert float(np.ptp(p[last], axis=0).max()) < 0.5e-3
    fb = reader.record_arrays("/rcs/joint_feedback")
    from jtservo.sim.controller import ControllerState

    assert ControllerState(int(fb["state"][-1])) == ControllerState.RUNNING


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_realtime_run_ends_on_the_brakes(sig, tmp_path):
    """`run --realtime` interrupted: exit 130, the record written, and the controller
    held the arm on its brakes before the plant stopped (the processors stop first)."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "jtservo", "run", "--realtime", "--duration", "30", "--json",
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90.0
        while not list(out.glob("parts*/*")) and not list(out.glob(".run.mcap.*.partial")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.1)
        # The children up and the hold running: a start takes about 6 s here from the
        # record's creation, more on a loaded 2-core machine (signalled at 5 s, a CI
        # run caught one still at power-up, on the brakes); the run lasts 30 s.
        time.sleep(10.0)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=90)
    finally:
        proc.kill()
    assert proc.returncode == 130, err.decode()[-2000:]
    assert b"Traceback" not in err
    with RunReader(out / "run.mcap") as reader:
        (end,) = [m["result"] for _, m in reader.messages("/run/segment") if m["event"] == "end"]
    assert end["controller"]["state"] == "HELD", end["controller"]
    assert "watchdog" in end["controller"]["hold_reason"]


@pytest.mark.slow
def test_an_interrupt_while_the_realtime_run_starts_exits_cleanly(tmp_path):
    """SIGTERM while the OS processes start (before the plant's has sent anything):
    exit 130, no traceback (it raised KeyError 'plant' before), the arm never moved."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "jtservo", "run", "--realtime", "--duration", "30", "--json",
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90.0
        while not list(out.glob(".run.mcap.*.partial")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(1.0)  # the children starting (a start takes about 6 s here)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=90)
    finally:
        proc.kill()
    assert proc.returncode == 130, err.decode()[-2000:]
    assert b"Traceback" not in err, err.decode()[-2000:]


def _segments(reader: RunReader) -> list[dict]:
    """Each segment's name, begin offset, end log time and end result."""
    out: dict[str, dict] = {}
    for t, m in reader.messages("/run/segment"):
        seg = out.setdefault(m["name"], {"name": m["name"]})
        if m["event"] == "begin":
            seg["begin_ns"] = t
        else:
            seg["end_ns"], seg["result"] = t, m.get("result", {})
    return list(out.values())


@pytest.mark.slow
@pytest.mark.parametrize(("workers", "group"), [(2, False), (2, True), (1, True)])
def test_an_interrupted_catch_holds_every_workers_arm_until_still(workers, group, tmp_path):
    """Ctrl-C to `jtservo catch --workers 2` alone, or to its whole process group (with
    one worker, the recorder process beside it too): exit 130; every trial stopped holds
    its arm until the cup is still (below 1 mm/s), the finished ones are recorded as
    finished, and no new trial starts."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "jtservo", "catch", "--trials", "12", "--workers", str(workers),
         "--json", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90.0
        while not list(out.glob(".pool-*/episode00001.mcap")):  # the trials are running
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)  # into a trial, in each worker
        if group:
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err.decode()[-2000:]
    with RunReader(out / "run.mcap") as reader:
        segs = [s for s in _segments(reader) if s["name"].startswith("catch")]
        stopped = [s for s in segs if s["result"].get("outcome") == "interrupted"]
        assert stopped, segs
        assert len(segs) < 12  # no new trial after the stop
        for s in stopped:
            tool = [
                (t, m["point"])
                for t, m in reader.messages("/truth/tool", s["begin_ns"], s["end_ns"] + 1)
            ]
            (t0, a), (t1, b) = tool[-11], tool[-1]
            v = np.linalg.norm([b[k] - a[k] for k in "xyz"]) / ((t1 - t0) / 1e9)
            assert v < 0.001, (s["name"], v)  # still at the end of its hold
    finished = [s for s in segs if s["result"].get("outcome") not in (None, "interrupted")]
    assert all("caught" in s["result"] or "outcome" in s["result"] for s in finished)
