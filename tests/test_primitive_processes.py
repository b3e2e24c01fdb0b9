"""Primitive Planning and Execution as processes (seed §4.1), in lockstep with the seed
preset, on an arm whose masses differ from the controller's model.

The records the processes write are taped at every controller tick (2.5 ms, twice per
Primitive cycle), so every x_d, ẋ_d and servo command can be looked at afterwards.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from jtservo.experiments.scenes import scene_named
from jtservo.primitive import buffers as pb
from jtservo.primitive.exceptions import (
    PrimitiveError,
    UnknownObjectError,
    UnreachableGoalError,
)
from jtservo.primitive.motion import Dwell, JointMotion, Motion, Step
from jtservo.primitive.runner import Operator, StepResult
from jtservo.rcs.config import NS
from jtservo.rcs.store import Record
from jtservo.robot import k1607
from jtservo.servo import FREE_SPACE, ServoCommand
from jtservo.servo.buffers import MODES
from jtservo.servo.command import Mode
from jtservo.sim.plant import Plant
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_mul, quat_to_matrix
from jtservo.system import LockstepSystem, SystemConfig

pytestmark = pytest.mark.slow

SPEC = k1607.spec()
MODEL = k1607.nominal(True)
CONFIG = SystemConfig.load("seed")
PERIOD_NS = 5_000_000  # the Primitive Execution's period
TAPED = ("primitive_status", "servo_command", "cartesian_feedback", "joint_feedback", "ja_status")


class Tape:
    """Every new record of some buffers, read at each controller tick."""

    def __init__(self, system: LockstepSystem, buffers: Iterable[str] = TAPED) -> None:
        self.system = system
        self.records: dict[str, list[Record]] = {b: [] for b in buffers}
        system.recorders.append(self)

    def __call__(self, t: float, plant: Plant) -> None:
        for name, recs in self.records.items():
            rec = self.system.read(name)
            if not rec.empty and (not recs or rec.seq != recs[-1].seq):
                recs.append(rec)

    def __getitem__(self, name: str) -> list[Record]:
        recs = self.records[name]
        # The tape must not have missed a write (each writer writes at most once a tick).
        seqs = np.array([r.seq for r in recs])
        assert len(seqs) == 0 or (seqs == np.arange(seqs[0], seqs[0] + len(seqs))).all(), name
        return recs

    def status(self, motion_id: int) -> list[Record]:
        """The status records of one motion, in order."""
        return [r for r in self["primitive_status"] if int(r["motion_id"]) == motion_id]

    def at_stamp(self, name: str, stamp: float) -> Record:
        """The record of ``name`` written at ``stamp`` (the same cycle as another write)."""
        (rec,) = [r for r in self[name] if r.stamp == stamp]
        return rec

    def latest_before(self, name: str, t: float) -> Record:
        """The newest record of ``name`` written at or before ``t``."""
        recs = [r for r in self[name] if r.stamp <= t]
        assert recs, f"no {name} before t = {t}"
        return recs[-1]


@dataclass
class Run:
    """A system with its plant, operator and tape, and the results of the steps run."""

    system: LockstepSystem
    plant: Plant
    op: Operator
    tape: Tape
    results: list[StepResult] = field(default_factory=list)

    def run(self, steps: list[Step]) -> list[StepResult]:
        out = self.op.run(steps)
        self.results.extend(out)
        return out

    def tool_at(self, t: float) -> np.ndarray:
        """The true tool position at the last controller tick at or before ``t``."""
        log = self.system.log.arrays()
        i = int(np.searchsorted(log["t"], t + 1e-12)) - 1
        return log["tool"][i]

    def cycle_start(self, status: Record) -> float:
        """When the Primitive Execution run that wrote ``status`` started (its reads), s."""
        spans = self.system.trace.spans("primitive_execution")
        (row,) = spans[spans[:, 1] == round(status.stamp * NS)]
        return int(row[0]) / NS


def _start(scene: str = "none") -> Run:
    plant = Plant(SPEC.perturbed(0, 0.02, 0.002), CONFIG.rcs.step_s, scene_named(scene))
    system = LockstepSystem(CONFIG, plant)
    tape = Tape(system)
    system.run(0.05)  # joint feedback for the operator
    return Run(system, plant, Operator(system, MODEL), tape)


def _hold(run: Run, duration_s: float = 0.3) -> None:
    """Holds the current pose in world mode (so that Forward Kinematics runs)."""
    p, R, _ = run.op.pose_now()
    run.system.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE))
    run.system.run(duration_s)


def _move(run: Run, offset: Iterable[float], duration_s: float, **kw: Any) -> Motion:
    """A motion by ``offset`` from the previous goal (the current pose for the first)."""
    prev = [r.step for r in run.results if isinstance(r.step, Motion)]
    if prev:
        p, quat = prev[-1].p_world_goal, prev[-1].quat_world_goal
    else:
        p, R, _ = run.op.pose_now()
        quat = quat_from_matrix(R)
    return Motion(p + np.asarray(list(offset), float), quat, duration_s, **kw)


def _primitive_writes(system: LockstepSystem) -> int:
    return len(system.trace.writes("primitive_command"))


# -- a free-space sequence: trapezoid along x, dwell, quintic down, dwell ---------------------


@pytest.fixture(scope="module")
def free() -> Run:
    run = _start()
    m1 = _move(run, [0.1, 0.0, 0.0], 1.5)
    run.run([m1, Dwell(1.0)])
    m2 = _move(run, [0.0, 0.0, -0.05], 1.0, trajectory="quintic")
    run.run([m2, Dwell(0.5)])
    return run


def test_cartesian_motion_reaches_its_goal(free: Run) -> None:
    m1, dwell1, m2, dwell2 = free.results
    assert (m1.motion_id, dwell1.motion_id, m2.motion_id) == (1, 0, 2)
    # Execution reports done one cycle after the motion time has passed.
    assert m1.step.duration_s <= m1.t_end - m1.t_start <= m1.step.duration_s + 0.02
    for motion, dwell in ((m1, dwell1), (m2, dwell2)):
        assert isinstance(motion.step, Motion)
        err = np.linalg.norm(free.tool_at(dwell.t_end) - motion.step.p_world_goal)
        assert err < 0.003, f"motion {motion.motion_id}: {1e3 * err:.2f} mm from its goal"
    # ...and it went there: 0.1 m along x at the end of the first motion.
    moved = free.tool_at(dwell1.t_end) - free.tool_at(m1.t_start)
    np.testing.assert_allclose(moved, [0.1, 0.0, 0.0], atol=0.003)


def test_servo_command_written_every_5_ms_during_the_motion(free: Run) -> None:
    m1 = free.results[0]
    w = free.system.trace.writes("servo_command")[:, 0]
    during = w[(w >= round(m1.t_start * NS)) & (w <= round(m1.t_end * NS))]
    assert len(during) >= round(m1.step.duration_s / 0.005)
    np.testing.assert_array_equal(np.diff(during), PERIOD_NS)
    # ...and on through the dwells and the second motion, without a gap.
    np.testing.assert_array_equal(np.diff(w[w >= round(m1.t_start * NS)]), PERIOD_NS)
    # Every servo command is the Primitive Execution's: x_d of the same cycle's status.
    for st in free.tape.status(1)[::20]:
        cmd = free.tape.at_stamp("servo_command", st.stamp)
        np.testing.assert_array_equal(cmd["p_desired"], st["p_desired"])
        assert int(cmd["mode"]) == MODES.index(Mode.WORLD)


def test_free_space_motion_uses_the_free_space_gains(free: Run) -> None:
    st = free.tape.status(1)[10]
    cmd = free.tape.at_stamp("servo_command", st.stamp)
    assert int(cmd["n"]) == 6
    np.testing.assert_array_equal(np.diag(cmd["Kp"])[:6], np.diag(FREE_SPACE.Kp))
    np.testing.assert_array_equal(np.diag(cmd["Kv"])[:6], np.diag(FREE_SPACE.Kv))


def test_first_motion_of_a_fresh_system_starts_from_the_sensed_pose(free: Run) -> None:
    # Before any command, Forward Kinematics is inactive (no Cartesian mode yet), so the
    # Execution falls back to the pose of the joint feedback it read.
    first = free.tape.status(1)[0]
    t_read = free.cycle_start(first)
    assert not [r for r in free.tape["cartesian_feedback"] if r.stamp <= t_read]
    jf = free.tape.latest_before("joint_feedback", t_read)
    p, R = MODEL.pose(jf["q"])
    np.testing.assert_allclose(first["p_desired"], p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(first["R_desired"], R, rtol=0, atol=1e-9)
    assert pb.STATES[int(first["state"])] == "running"
    assert first["elapsed_s"] == 0.0


def test_second_motion_starts_from_the_previous_goal(free: Run) -> None:
    m1, _, m2, _ = free.results
    s1, s2 = free.tape.status(1), free.tape.status(2)
    assert isinstance(m1.step, Motion) and isinstance(m2.step, Motion)
    np.testing.assert_allclose(s1[-1]["p_desired"], m1.step.p_world_goal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s2[0]["p_desired"], s1[-1]["p_desired"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s2[0]["R_desired"], s1[-1]["R_desired"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s2[-1]["p_desired"], m2.step.p_world_goal, rtol=0, atol=1e-9)
    _assert_smooth(free.tape["primitive_status"], v_max=0.1 * 1.875 / 1.0)


def _assert_smooth(statuses: list[Record], v_max: float) -> None:
    """x_d never steps further in a cycle than the fastest motion moves in one."""
    x = np.array([r["p_desired"] for r in statuses if int(r["motion_id"]) > 0])
    step = np.linalg.norm(np.diff(x, axis=0), axis=1)
    assert step.max() <= 1.01 * v_max * 0.005, f"x_d jumped {1e3 * step.max():.2f} mm"


# -- x_d and ẋ_d of a first motion that starts from the Cartesian feedback --------------------


@pytest.fixture(scope="module", params=["trapezoid", "quintic"])
def held(request: pytest.FixtureRequest) -> Run:
    run = _start()
    _hold(run)  # world mode: the Cartesian feedback is fresh when the motion starts
    run.run([_move(run, [0.05, 0.03, -0.02], 1.0, trajectory=request.param), Dwell(0.05)])
    return run


def test_first_x_d_is_the_cartesian_feedback_and_last_is_the_goal(held: Run) -> None:
    motion = held.results[0].step
    assert isinstance(motion, Motion)
    s = held.tape.status(1)
    t_read = held.cycle_start(s[0])
    fk = held.tape.latest_before("cartesian_feedback", t_read)
    assert t_read - fk.t_sample <= CONFIG.servo.max_kinematics_age_s  # fresh: it is used
    np.testing.assert_allclose(s[0]["p_desired"], fk["p"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s[0]["R_desired"], fk["R"], rtol=0, atol=1e-9)
    # The feedback is not the pose the operator planned from: it is the arm's, measured.
    assert np.linalg.norm(fk["p"] - held.op.model.pose(held.tape["joint_feedback"][0]["q"])[0]) > 0
    done = [r for r in s if pb.STATES[int(r["state"])] == "done"]
    assert done and pb.STATES[int(s[-1]["state"])] == "done"
    np.testing.assert_allclose(done[0]["p_desired"], motion.p_world_goal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(done[0]["R_desired"], motion.R_world_goal, rtol=0, atol=1e-9)
    # Straight line: every x_d on the segment from the start to the goal.
    x = np.array([r["p_desired"] for r in s])
    d = motion.p_world_goal - s[0]["p_desired"]
    along = (x - s[0]["p_desired"]) @ d / (d @ d)
    off = x - s[0]["p_desired"] - np.outer(along, d)
    assert np.abs(off).max() < 1e-9
    assert (np.diff(along) >= -1e-12).all() and along[0] == 0.0


def test_velocity_is_sent_and_zero_at_both_ends(held: Run) -> None:
    motion = held.results[0].step
    s = held.tape.status(1)
    running = [r for r in s if pb.STATES[int(r["state"])] == "running"]
    done = [r for r in s if pb.STATES[int(r["state"])] == "done"]
    np.testing.assert_array_equal(running[0]["v_desired"], np.zeros(6))
    np.testing.assert_allclose(done[0]["v_desired"], np.zeros(6), atol=1e-12)
    v = np.array([r["v_desired"] for r in running])
    x = np.array([r["p_desired"] for r in running])
    speed = np.linalg.norm(v[:, :3], axis=1)
    dist = float(np.linalg.norm(motion.p_world_goal - running[0]["p_desired"]))
    peak = 1.875 if motion.trajectory == "quintic" else 1.0 / (1.0 - 0.05)
    assert speed.max() == pytest.approx(peak * dist / motion.duration_s, rel=0.01)
    # ẋ_d is the derivative of x_d (central differences, 5 ms apart; at the trapezoid's
    # corners they are off by a quarter of a cycle's change of speed, 2.5 % of the top).
    fd = (x[2:] - x[:-2]) / 0.01
    np.testing.assert_allclose(fd, v[1:-1, :3], atol=0.03 * speed.max())
    # ...and it is what the servo command carries.
    for r in running[::10]:
        cmd = held.tape.at_stamp("servo_command", r.stamp)
        np.testing.assert_array_equal(cmd["v_desired"], r["v_desired"])
    # Barely a rotation: from the measured orientation back to the one planned from.
    assert np.abs(v[:, 3:]).max() < 1e-3


# -- a motion into the table that the arm cannot follow, then a slide ----------------------


@pytest.fixture(scope="module")
def contact() -> Run:
    run = _start("table")
    down = _move(run, [0.0, 0.0, -0.2], 1.5, contact="table")  # 0.1 m past the surface
    run.run([down, Dwell(0.5)])
    run.run([_move(run, [0.0, 0.05, 0.0], 1.0, contact="table"), Dwell(0.2)])
    return run


def test_second_motion_starts_from_the_goal_even_when_the_arm_lags(contact: Run) -> None:
    down, _, slide, _ = contact.results
    assert isinstance(down.step, Motion) and isinstance(slide.step, Motion)
    s1, s2 = contact.tape.status(1), contact.tape.status(2)
    fk = contact.tape.latest_before("cartesian_feedback", contact.cycle_start(s2[0]))
    lag = float(np.linalg.norm(fk["p"] - down.step.p_world_goal))
    assert lag > 0.05, f"the arm is only {1e3 * lag:.1f} mm from the goal: no lag to test"
    np.testing.assert_allclose(s2[0]["p_desired"], s1[-1]["p_desired"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s2[0]["p_desired"], down.step.p_world_goal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s2[-1]["p_desired"], slide.step.p_world_goal, rtol=0, atol=1e-9)
    _assert_smooth(contact.tape["primitive_status"], v_max=0.2 / 1.5 / 0.95)
    # The tool stayed on the table (above its goal) through both motions.
    assert contact.tool_at(slide.t_end)[2] > down.step.p_world_goal[2] + 0.05


def test_contact_object_selects_its_gains(contact: Run) -> None:
    for mid in (1, 2):
        for st in contact.tape.status(mid)[::25]:
            cmd = contact.tape.at_stamp("servo_command", st.stamp)
            assert cmd["Kp"][2, 2] == 300.0
            assert cmd["Kp"][0, 0] == 2500.0 and cmd["Kv"][2, 2] == 20.0


# -- a joint motion ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def joint() -> Run:
    run = _start()
    _, _, q0 = run.op.pose_now()
    q_goal = q0.copy()
    q_goal[[0, 1]] += np.deg2rad(10.0)
    run.run([JointMotion(q_goal, 1.5, "joint_high"), Dwell(0.5)])
    return run


def test_joint_motion_reaches_its_joint_goal_in_joint_mode(joint: Run) -> None:
    m, dwell = joint.results
    assert isinstance(m.step, JointMotion)
    q_end = joint.system.log.arrays()["q"][-1]
    err = np.rad2deg(np.abs(q_end - m.step.q_goal))
    assert err.max() < 0.5, f"{err.round(2)}°"
    st = joint.tape.status(1)
    np.testing.assert_allclose(st[-1]["q_desired"], m.step.q_goal, rtol=0, atol=1e-12)
    jf = joint.tape.latest_before("joint_feedback", joint.cycle_start(st[0]))
    np.testing.assert_allclose(st[0]["q_desired"], jf["q"], rtol=0, atol=1e-12)
    ja = joint.tape["ja_status"]
    assert int(ja[-1]["mode"]) == MODES.index(Mode.JOINT)
    assert int(joint.system.read("ja_status")["mode"]) == MODES.index(Mode.JOINT)
    for r in st[::20]:
        cmd = joint.tape.at_stamp("servo_command", r.stamp)
        assert int(cmd["mode"]) == MODES.index(Mode.JOINT) and int(cmd["n"]) == 7
        np.testing.assert_array_equal(np.diag(cmd["Kp"])[:3], [3000.0, 3000.0, 1500.0])
    assert dwell.t_end > m.t_end


# -- unknown contact objects ----------------------------------------------------------------


def test_unknown_object_refused_by_the_operator_before_anything_is_written() -> None:
    run = _start()
    bad = _move(run, [0.05, 0.0, 0.0], 1.0, contact="styrofoam_cup")
    with pytest.raises(UnknownObjectError) as info:
        run.op.check([_move(run, [0.01, 0.0, 0.0], 0.5), bad])
    assert "styrofoam_cup" in str(info.value)
    for name in ("free_space", "table", "joint_high"):
        assert name in info.value.allowed
    with pytest.raises(UnknownObjectError):
        run.op.run([bad])
    # A joint motion must name a joint (7×7) entry, and a Cartesian one a 6×6 entry.
    _, _, q = run.op.pose_now()
    with pytest.raises(UnknownObjectError, match="7×7"):
        run.op.check([JointMotion(q, 1.0, "table")])
    with pytest.raises(UnknownObjectError, match="6×6"):
        run.op.check([_move(run, [0.0, 0.0, 0.0], 1.0, contact="joint_high")])
    assert _primitive_writes(run.system) == 0


def _raw_command(p_goal: np.ndarray, R_goal: np.ndarray, contact: str, mid: int) -> dict:
    return {
        "motion_id": mid,
        "kind": pb.KINDS.index("cartesian"),
        "trajectory": pb.TRAJECTORIES.index("trapezoid"),
        "duration_s": 1.0,
        "p_goal": p_goal,
        "R_goal": R_goal,
        "q_goal": np.zeros(7),
        "contact": pb.encode_name(contact),
    }


def test_unknown_object_in_common_memory_rejected_by_planning_and_the_arm_holds() -> None:
    run = _start()
    first = _move(run, [0.01, 0.0, 0.0], 0.5)
    run.run([first, Dwell(1.0)])  # settled: the tool rings for ~1 s after a brisk start
    t_write = run.system.now
    tool0 = run.plant.tool_position
    goal = first.p_world_goal + [0.1, 0.0, 0.0]
    run.system.write("primitive_command", _raw_command(goal, first.R_world_goal, "cup", 99))
    run.system.run(0.5)
    st = run.system.read("primitive_status")
    assert int(st["motion_id"]) == 99
    assert pb.STATES[int(st["state"])] == "rejected"
    assert int(st["rejected"]) == 1
    # The arm keeps holding the last goal: x_d unchanged, the tool within 1 mm.
    log = run.system.log.arrays()
    after = log["tool"][log["t"] >= t_write]
    assert np.linalg.norm(after - tool0, axis=1).max() < 0.001
    cmds = [r for r in run.tape["servo_command"] if r.stamp > t_write]
    assert len(cmds) >= 90
    for cmd in cmds:
        np.testing.assert_array_equal(cmd["p_desired"], first.p_world_goal)
        assert cmd["Kp"][2, 2] == 4000.0
    # Through the operator (skipping its check) the rejection is reported, not waited out.
    t0 = run.system.now
    with pytest.raises(PrimitiveError, match="rejected"):
        run.op.execute(Motion(goal, first.quat_world_goal, 1.0, contact="cup"))
    assert run.system.now - t0 < 0.05


def test_rejected_first_command_leaves_a_fresh_arm_on_its_brakes() -> None:
    run = _start()
    p, R, _ = run.op.pose_now()
    tool0 = run.plant.tool_position
    run.system.write("primitive_command", _raw_command(p + [0.1, 0, 0], R, "cup", 1))
    run.system.run(0.3)
    st = run.system.read("primitive_status")
    assert pb.STATES[int(st["state"])] == "rejected" and int(st["motion_id"]) == 1
    assert len(run.system.trace.writes("servo_command")) == 0
    assert np.linalg.norm(run.plant.tool_position - tool0) < 0.001


# -- unreachable goals ------------------------------------------------------------------------


def test_unreachable_goals_refused_before_any_motion() -> None:
    run = _start()
    p, R, q0 = run.op.pose_now()
    quat = quat_from_matrix(R)
    goals = {
        "2 m away": p + [2.0, 0.0, 0.0],
        "below the floor": np.array([p[0], p[1], 0.02]),
        "inside the base column": np.array([0.1, 0.05, 0.5]),
    }
    tool0 = run.plant.tool_position
    for what, goal in goals.items():
        m = Motion(goal, quat, 2.0)
        with pytest.raises(UnreachableGoalError):
            run.op.check([m])
        with pytest.raises(UnreachableGoalError):
            run.op.run([_move(run, [0.01, 0.0, 0.0], 0.5), Dwell(0.2), m])
        assert _primitive_writes(run.system) == 0, what
    # A joint goal that puts the tool under the floor.
    q_low = q0.copy()
    q_low[1] = np.deg2rad(-90.0)  # the tool 0.39 m under the base plate
    with pytest.raises(UnreachableGoalError):
        run.op.check([JointMotion(q_low, 2.0)])
    assert _primitive_writes(run.system) == 0
    assert run.system.now == pytest.approx(0.05)
    assert np.linalg.norm(run.plant.tool_position - tool0) < 1e-9


def test_path_through_the_base_column_refused_though_the_goal_is_reachable() -> None:
    run = _start()
    p, R, q0 = run.op.pose_now()
    turn = quat_from_rotvec(np.deg2rad(150.0) * np.array([0.0, 0.0, 1.0]))
    rz = quat_to_matrix(turn)
    goal, R_goal = rz @ p, rz @ R
    # The goal alone is reachable (joint 1 turned by 150°)...
    q_turned = q0.copy()
    q_turned[0] += np.deg2rad(150.0)
    run.op.reach.pose(goal, R_goal, q_turned)
    # ...but the straight line to it passes 0.19 m from the base axis.
    m = Motion(goal, quat_mul(turn, quat_from_matrix(R)), 4.0)
    np.testing.assert_allclose(m.R_world_goal, R_goal, atol=1e-9)
    with pytest.raises(UnreachableGoalError, match="from the base axis"):
        run.op.check([m])
    assert _primitive_writes(run.system) == 0


# -- determinism ------------------------------------------------------------------------------


def _short_sequence() -> Run:
    run = _start()
    run.run([_move(run, [0.03, -0.02, 0.01], 0.5), Dwell(0.1)])
    run.run([_move(run, [0.0, 0.02, 0.0], 0.3, trajectory="quintic"), Dwell(0.1)])
    return run


def test_same_sequence_twice_gives_the_same_trace_and_arm() -> None:
    a, b = _short_sequence(), _short_sequence()
    assert len(a.system.trace.writes("primitive_command")) == 2
    assert a.system.trace.events == b.system.trace.events
    la, lb = a.system.log.arrays(), b.system.log.arrays()
    np.testing.assert_array_equal(la["t"], lb["t"])
    np.testing.assert_array_equal(la["q"], lb["q"])
    np.testing.assert_array_equal(a.plant.q, b.plant.q)
    assert [(r.t_start, r.t_end) for r in a.results] == [(r.t_start, r.t_end) for r in b.results]
