"""The Servo Level on the process model, in lockstep with the emulated K-1607 and the arm."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from jtservo.rcs.trace import APPLY, FINISH, START, WRITE
from jtservo.robot import k1607
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.sim.plant import Plant
from jtservo.system import LockstepSystem, SystemConfig

SPEC = k1607.spec()
MODEL = k1607.nominal(True)
P0, QUAT0 = MODEL.fk(SPEC.ready_q)

#: The seed's Table 1 execution times, ms.
TABLE_1_MS = {
    "execution": 3.5,
    "joint_feedback": 0.5,
    "forward_kinematics": 3.2,
    "job_assigner": 1.4,
    "gravity": 2.1,
    "nullspace": 17.6,
    "jacobian": 4.7,
}


def holding(preset: str, duration: float) -> LockstepSystem:
    """A fresh system holding the ready pose in the world frame for ``duration`` s."""
    system = LockstepSystem(SystemConfig.load(preset), Plant(SPEC))
    system.command(ServoCommand.cartesian(P0, QUAT0, FREE_SPACE))
    system.run(duration)
    return system


@pytest.fixture(scope="module")
def seed() -> LockstepSystem:
    return holding("seed", 0.5)


def test_seed_runs_for_the_time_asked(seed):
    assert seed.now == pytest.approx(0.5)
    assert seed.plant.time == pytest.approx(0.5, abs=0.003)
    log = seed.log.arrays()
    assert len(log["t"]) == 201  # one row per 2.5 ms tick, 0 to 0.5 s
    assert np.allclose(np.diff(log["t"]), 0.0025)


def test_seed_around_the_loop_time_is_15_ms(seed):
    summary = seed.summary(0.2)
    assert summary["around_the_loop_ms"] == 15.0
    assert summary["around_the_loop_max_ms"] == 15.0
    assert summary["around_the_loop_p99_ms"] == 15.0
    atl = seed.trace.around_the_loop_ns(200_000_000)
    assert len(atl) >= 50  # every torque applied since 0.2 s
    assert np.all(atl == 15_000_000)


def test_seed_execution_times_are_table_1(seed):
    processes = seed.summary(0.2)["processes"]
    for name, ms in TABLE_1_MS.items():
        assert processes[name] == ms, name
    # The end-effector Jacobian is inactive in world mode: it never ran.
    assert "jacobian_tool" not in processes
    assert seed.executor.stats()["jacobian_tool"]["runs"] == 0


def test_seed_has_no_overruns_and_every_process_ran(seed):
    summary = seed.summary(0.2)
    assert set(summary["overruns"].values()) == {0}
    stats = seed.executor.stats()
    for name in TABLE_1_MS:
        assert stats[name]["runs"] > 0, name
    # Joint feedback and execution follow every feedback packet: one per 5 ms.
    assert stats["joint_feedback"]["runs"] == pytest.approx(100, abs=2)
    assert abs(stats["execution"]["runs"] - stats["joint_feedback"]["runs"]) <= 1
    # Board 4's free-running processes share it in turn.
    runs4 = [stats[n]["runs"] for n in ("jacobian", "gravity", "nullspace")]
    assert max(runs4) - min(runs4) <= 1


def test_seed_processes_run_on_their_boards(seed):
    assert seed.trace.processor == {
        "rrc_communications": "board1",
        "joint_feedback": "board2",
        "execution": "board2",
        "job_assigner": "board3",
        "forward_kinematics": "board3",
        "jacobian": "board4",
        "jacobian_tool": "board4",
        "gravity": "board4",
        "nullspace": "board4",
        "primitive_planning": "board5",
        "primitive_execution": "board5",
    }
    # No two runs overlap on one board.
    by_board: dict[str, list[tuple[int, int]]] = {}
    for name, board in seed.trace.processor.items():
        by_board.setdefault(board, []).extend(map(tuple, seed.trace.spans(name)))
    for board, spans in by_board.items():
        spans.sort()
        for (_, end), (start, _) in itertools.pairwise(spans):
            assert start >= end, board


def test_seed_brakes_are_on_until_the_first_torque(seed):
    log = seed.log.arrays()
    braked = log["braked"]
    assert braked.dtype == bool
    assert braked[0]
    applied = [t for t, k, _, _, _ in seed.trace.events if k == APPLY]
    assert len(applied) > 50
    first = applied[0] / 1e9  # the first torque reached the arm
    t = log["t"]
    assert np.all(braked[t < first - 1e-9])  # nothing was applied before: brakes on
    assert not np.any(braked[t >= first - 1e-9])  # released by it, and they stay off
    assert 0.0 < first < 0.1
    assert not braked[-1]
    # No torque on the arm while braked: the command is zero until the first one arrives.
    assert np.all(log["tau"][t < first - 1e-9] == 0.0)
    assert np.any(log["tau"][-10:] != 0.0)


def test_seed_holds_the_ready_pose(seed):
    log = seed.log.arrays()
    drift = np.linalg.norm(log["tool"] - P0, axis=1)
    assert drift.max() < 0.01  # m
    assert np.linalg.norm(seed.plant.tool_position - P0) < 0.005
    assert seed.read("torque")["hold"] == 0
    assert seed.read("torque")["fault"] == 0


def test_seed_trace_has_every_kind_of_event(seed):
    kinds = {k for _, k, _, _, _ in seed.trace.events}
    assert kinds == {START, FINISH, WRITE, APPLY}
    times = [t for t, *_ in seed.trace.events]
    assert times[0] == 0
    assert max(times) <= 500_000_000


def test_lockstep_is_deterministic():
    a = holding("seed", 0.3)
    b = holding("seed", 0.3)
    assert len(a.trace.events) > 500
    assert a.trace.events == b.trace.events
    qa, qb = a.log.arrays()["q"], b.log.arrays()["q"]
    assert qa.shape == qb.shape == (121, 7)
    assert np.array_equal(qa, qb)
    assert np.array_equal(a.plant.q, b.plant.q)
    assert np.array_equal(a.log.arrays()["tau"], b.log.arrays()["tau"])
    assert a.executor.stats() == b.executor.stats()


@pytest.mark.slow
def test_fast_preset_cuts_the_around_the_loop_time():
    # exec_s = "measured": the constructor first times each process on this host.
    system = holding("fast", 0.5)
    assert system.config.measure is False
    for spec in system.config.rcs.processes.values():
        assert 0 < spec.exec_s < 0.001
    summary = system.summary(0.2)
    assert summary["around_the_loop_ms"] is not None
    assert summary["around_the_loop_ms"] <= 2.0
    assert summary["around_the_loop_max_ms"] <= 2.0
    assert set(summary["overruns"].values()) == {0}
    assert np.linalg.norm(system.plant.tool_position - P0) < 0.005
    assert not system.log.arrays()["braked"][-1]


def test_the_link_wakes_rrc_communications_at_its_reply_and_not_at_a_command():
    """The lockstep executor's wake-up for RRC Communications' wait is the reply's
    arrival: its poll fails just before it and succeeds at it; a command in flight is
    no reason to poll."""
    from jtservo.rcs.config import NS, to_ns
    from jtservo.rcs.store import LocalStore
    from jtservo.servo.link import SCHEMAS
    from jtservo.sim.link import SerialLink

    link = SerialLink(LocalStore(SCHEMAS), 0.0015, 0.002)
    assert link.next_reply_ns() is None
    packet = link.send_command(0.001, 1, np.zeros(7), False, 0.0)
    assert link.command(0, 0.0024) is None
    assert link.command(0, 0.0025) is not None  # the command arrives at 2.5 ms...
    assert link.next_reply_ns() is None  # ...which no poll can use
    link.send_feedback(0.0025, packet, np.zeros(7, np.int64), np.zeros(7), 1)
    t = link.next_reply_ns()
    assert t == to_ns(0.0025 + 0.002)
    assert link.reply(packet, (t - 1) / NS) is None
    assert link.reply(packet, t / NS) is not None
    assert link.next_reply_ns() == t  # asked again, the same answer
