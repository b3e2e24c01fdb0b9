"""Failure behaviour of the Servo Level in lockstep (seed preset, perturbed "real" arm).

Dead processes and processors, stale inputs and invalid commands must end in a hold
(brakes on, the arm stays where it is) or be ignored, never in a falling arm or a torque
computed from old or invalid data.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from jtservo.rcs.config import NS
from jtservo.rcs.store import LocalStore, Record
from jtservo.robot import k1607
from jtservo.servo import buffers as bufs
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.gains import FREE_SPACE, Gains
from jtservo.servo.processes import OUTPUT, Execution
from jtservo.servo.settings import ServoSettings
from jtservo.sim.controller import ControllerState
from jtservo.sim.plant import Plant
from jtservo.spatial import quat_from_matrix
from jtservo.system import LockstepSystem, SystemConfig

CFG = SystemConfig.load("seed")
SPEC = k1607.spec()
MODEL = k1607.nominal(True)
P0, R0 = MODEL.pose(SPEC.ready_q)
QUAT0 = quat_from_matrix(R0)
HOLD_WORLD = ServoCommand.cartesian(P0, QUAT0, FREE_SPACE)
JOINT_GAINS = Gains.diagonal([800, 800, 400, 400, 100, 100, 50], [80, 80, 40, 40, 10, 10, 5])
WATCHDOG_S = CFG.servo.interface().watchdog_s
TICK_S = CFG.servo.interface().tick_s
SAG_LIMIT_M = 0.01


def real_arm() -> Plant:
    """The "real" arm: 2 % off in mass and 2 mm in CG from the controller's model."""
    return Plant(SPEC.perturbed(0, 0.02, 0.002), CFG.rcs.step_s)


def holding_system(settle_s: float = 1.0) -> LockstepSystem:
    """A system that has held the ready pose in world mode for ``settle_s``."""
    system = LockstepSystem(CFG, real_arm())
    system.command(HOLD_WORLD)
    system.run(settle_s)
    assert system.controller.state is ControllerState.RUNNING
    assert system.read("ja_status")["mode"] == bufs.MODES.index(HOLD_WORLD.mode)
    assert not system.log.braked[-1]
    return system


def sag_after(system: LockstepSystem, t_kill: float) -> float:
    """Largest distance of the tool, after ``t_kill``, from where it was just before it, m."""
    log = system.log.arrays()
    before, after = log["t"] < t_kill, log["t"] >= t_kill
    p_kill = log["tool"][before][-1]
    return float(np.linalg.norm(log["tool"][after] - p_kill, axis=1).max())


def braked_after(system: LockstepSystem, t: float) -> np.ndarray:
    log = system.log.arrays()
    return log["braked"][log["t"] >= t]


# -- the watchdog ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "name"),
    [("process", "execution"), ("processor", "board2"), ("processor", "board1")],
    ids=["execution", "board2", "board1-rrc"],
)
def test_a_dead_torque_path_trips_the_watchdog_and_the_brakes_hold_the_arm(kind, name):
    system = holding_system()
    t_kill = system.now
    if kind == "process":
        system.kill_process(name)
    else:
        system.kill_processor(name)
    system.run(2.0)

    c = system.controller
    assert c.state is ControllerState.HELD
    assert "watchdog" in c.hold_reason
    assert c.hold_time is not None
    assert t_kill < c.hold_time <= t_kill + WATCHDOG_S + 3 * TICK_S + 1e-9
    assert braked_after(system, c.hold_time + TICK_S).all()  # and they stay on
    assert sag_after(system, t_kill) < SAG_LIMIT_M


def test_an_unbraked_arm_without_torque_falls_more_than_the_sag_limit():
    """The control for the sag checks: without the brakes, 2 s of zero torque drops the tool."""
    plant = real_arm()
    p0 = plant.tool_position
    plant.set_torque(np.zeros(7))
    worst = 0.0
    for _ in range(round(2.0 / TICK_S)):
        plant.step(round(TICK_S / plant.timestep))
        worst = max(worst, float(np.linalg.norm(plant.tool_position - p0)))
    assert worst > SAG_LIMIT_M


# -- a stale world model ---------------------------------------------------------------


def test_a_dead_modelling_board_is_caught_by_the_age_of_its_outputs():
    system = holding_system()
    t_kill = system.now
    system.kill_processor("board4")  # jacobian, jacobian_tool, gravity, nullspace
    system.run(2.0)

    tq = system.read("torque")
    stale = {bufs.FAULTS.index(f) for f in ("stale gravity", "stale jacobian", "stale nullspace")}
    assert tq["hold"] == 1
    assert int(tq["fault"]) in stale
    assert np.array_equal(tq["tau"], np.zeros(7))
    c = system.controller
    assert c.state is ControllerState.HELD
    assert c.hold_reason == "hold requested by the servo"
    # The model outputs age from their last write (before the kill) past max_model_age_s;
    # the hold then needs one servo cycle and the link to reach the controller.
    assert c.hold_time is not None
    max_age = CFG.servo.max_model_age_s
    assert t_kill < c.hold_time <= t_kill + max_age + 2 * CFG.period_s + 1e-9
    assert braked_after(system, c.hold_time + TICK_S).all()
    assert sag_after(system, t_kill) < SAG_LIMIT_M


# -- stale joint feedback ----------------------------------------------------------------


def test_execution_sends_no_torque_from_old_feedback_once_the_rrc_stops():
    system = holding_system()
    system.kill_processor("board1")
    system.run(0.5)

    t_last_feedback = system.trace.writes("rrc_feedback")[-1, 0]
    torques = system.trace.writes("torque")
    late = torques[torques[:, 0] > t_last_feedback]
    assert len(late) <= 1  # at most the cycle that already had the last feedback
    ages = (late[:, 0] - late[:, 2]) / NS
    assert (late[:, 2] >= 0).all()
    assert (ages <= CFG.servo.max_feedback_age_s).all()
    assert system.controller.state is ControllerState.HELD


def test_feedback_that_arrives_old_makes_execution_hold_in_the_running_system():
    """Joint feedback that reaches Execution already older than max_feedback_age_s (the
    RRC board is dead; the record is written straight into common memory) gives a hold,
    not a torque."""
    system = holding_system()
    system.kill_processor("board1")
    system.run(0.01)  # before the watchdog: the controller is still running
    assert system.controller.state is ControllerState.RUNNING
    jf = system.read("joint_feedback")
    old = system.now - 2 * CFG.servo.max_feedback_age_s
    values = {"q": jf["q"], "qd": jf["qd"], "state": jf["state"]}
    seq_before = system.store.seq("torque")
    system.store.write("joint_feedback", values, system.now, old)
    system.run(0.01)

    assert system.store.seq("torque") > seq_before  # Execution ran on it
    tq = system.read("torque")
    assert tq["hold"] == 1
    assert tq["fault"] == bufs.FAULTS.index("stale joint feedback")
    assert np.array_equal(tq["tau"], np.zeros(7))
    assert tq.t_sample == pytest.approx(old)


class FakeIo:
    """The part of the executor's Io that Execution uses, over a store filled by hand."""

    def __init__(self, store: LocalStore, now: float) -> None:
        self.store = store
        self.now = now
        self.clock = store.clock  # the same clock the inputs were stamped on
        self.writes: list[tuple[str, float, dict[str, Any]]] = []

    def read(self, name: str) -> Record:
        return self.store.read(name)

    def seq(self, name: str) -> int:
        return self.store.seq(name)

    def write(self, name: str, t_sample: float = math.nan, **values: Any) -> None:
        self.writes.append((name, t_sample, values))

    def device(self, name: str) -> Any:
        raise AssertionError(f"Execution asked for device {name!r}")


def _execution_inputs(now: float, feedback_age: float) -> LocalStore:
    """Common memory for a joint-mode (7×7 gains) cycle: it needs only gravity."""
    store = LocalStore(bufs.SCHEMAS)
    q = SPEC.ready_q.copy()
    cmd = ServoCommand.joint(q, JOINT_GAINS)
    store.write("excmd", {**bufs.encode(cmd), "switch": 1}, now - 0.004, now - 0.006)
    store.write("gravity", {"tau": MODEL.gravity(q), "q": q}, now - 0.002, now - 0.006)
    t_sample = now - feedback_age
    store.write("joint_feedback", {"q": q, "qd": np.zeros(7), "state": 1}, now - 0.001, t_sample)
    return store


def _run_execution(execution: Execution, store: LocalStore, now: float):
    io = FakeIo(store, now)
    assert execution.run(io) is None
    assert [w[0] for w in io.writes] == ["torque"]
    _, t_sample, values = io.writes[0]
    return t_sample, values


def test_execution_holds_on_joint_feedback_older_than_the_limit():
    settings = ServoSettings()
    limit = settings.max_feedback_age_s
    assert set(bufs.needed(ServoCommand.joint(SPEC.ready_q, JOINT_GAINS))) == {"gravity"}
    assert OUTPUT["gravity"] == "gravity"

    # Control: the same inputs with fresh feedback give a torque.
    ok = Execution(settings)
    ok.setup()
    now = 10.0
    _, values = _run_execution(ok, _execution_inputs(now, 0.5 * limit), now)
    assert values["hold"] == 0 and values["fault"] == 0
    assert np.isfinite(values["tau"]).all()
    assert np.abs(values["tau"]).max() > 1.0  # it holds the arm against gravity

    ex = Execution(settings)
    ex.setup()
    age = limit + 0.001
    t_sample, values = _run_execution(ex, _execution_inputs(now, age), now)
    assert values["hold"] == 1
    assert values["fault"] == bufs.FAULTS.index("stale joint feedback")
    assert np.array_equal(values["tau"], np.zeros(7))
    assert t_sample == pytest.approx(now - age)
    assert ex.fault == bufs.FAULTS.index("stale joint feedback")

    # The fault latches: fresh feedback afterwards still gets a hold.
    _, values = _run_execution(ex, _execution_inputs(now + 0.005, 0.0), now + 0.005)
    assert values["hold"] == 1
    assert values["fault"] == bufs.FAULTS.index("stale joint feedback")


# -- nothing commanded ---------------------------------------------------------------------


def test_without_a_command_the_brakes_stay_on_and_no_torque_is_written():
    system = LockstepSystem(CFG, real_arm())
    system.run(0.5)

    log = system.log.arrays()
    assert len(log["t"]) >= round(0.5 / TICK_S)
    assert log["braked"].all()
    assert np.array_equal(log["tau"], np.zeros_like(log["tau"]))
    assert len(system.trace.writes("torque")) == 0
    assert system.store.seq("torque") == 0
    assert system.controller.state is ControllerState.BRAKED
    assert len(system.trace.writes("rrc_feedback")) > 0  # the link itself was running
    assert float(np.linalg.norm(log["tool"] - log["tool"][0], axis=1).max()) < 0.005


# -- invalid commands --------------------------------------------------------------------


def _nan_position(v: dict[str, Any]) -> None:
    v["p_desired"] = np.array([math.nan, 0.0, 0.0])


def _inf_velocity(v: dict[str, Any]) -> None:
    v["v_desired"] = np.array([math.inf, 0.0, 0.0, 0.0, 0.0, 0.0])


def _indefinite_kp(v: dict[str, Any]) -> None:
    v["Kp"] = -v["Kp"]


def _asymmetric_kv(v: dict[str, Any]) -> None:
    Kv = v["Kv"].copy()
    Kv[0, 1] = 50.0
    v["Kv"] = Kv


def _unknown_mode(v: dict[str, Any]) -> None:
    v["mode"] = 99


def _bad_gain_size(v: dict[str, Any]) -> None:
    v["n"] = 5


def _reflected_orientation(v: dict[str, Any]) -> None:
    R = v["R_desired"].copy()
    R[:, 0] = -R[:, 0]  # finite, orthonormal columns, det −1: not a rotation
    v["R_desired"] = R


def _scaled_orientation(v: dict[str, Any]) -> None:
    v["R_desired"] = 100.0 * v["R_desired"]


def _sheared_object_frame(v: dict[str, Any]) -> None:
    R = np.eye(3)
    R[0, 1] = 0.5
    v["R_world_object"] = R


INVALID = [
    _nan_position,
    _inf_velocity,
    _indefinite_kp,
    _asymmetric_kv,
    _unknown_mode,
    _bad_gain_size,
    # A reflection is accepted by a finiteness check, and the law then swings the arm
    # away with saturated torques: the goal orientations must be rotations.
    _reflected_orientation,
    _scaled_orientation,
    _sheared_object_frame,
]


def _check_holding(system: LockstepSystem, n0: int, p_ref: np.ndarray) -> None:
    log = system.log.arrays()
    tau = log["tau"][n0:]
    assert np.isfinite(tau).all()
    assert (np.abs(tau) <= SPEC.limits.torque + 1e-9).all()
    assert not log["braked"][n0:].any()
    assert float(np.linalg.norm(log["tool"][n0:] - p_ref, axis=1).max()) < 0.001
    assert system.controller.state is ControllerState.RUNNING
    tq = system.read("torque")
    assert tq["hold"] == 0 and tq["fault"] == 0
    assert np.isfinite(tq["tau"]).all()
    assert np.isfinite(system.read("link_command")["tau"]).all()


def test_invalid_commands_in_common_memory_are_rejected_and_the_arm_keeps_holding():
    system = holding_system()
    n0 = len(system.log.t)
    p_ref = system.plant.tool_position
    switches = int(system.read("excmd")["switch"])
    for k, corrupt in enumerate(INVALID, start=1):
        values = bufs.encode(HOLD_WORLD)
        corrupt(values)
        system.store.write("servo_command", values, system.now)
        system.run(0.1)
        st = system.read("ja_status")
        assert st["rejected"] == k, corrupt.__name__
        assert st["mode"] == bufs.MODES.index(HOLD_WORLD.mode), corrupt.__name__
        assert st["pending"] == -1, corrupt.__name__
        ex = system.read("excmd")
        assert int(ex["switch"]) == switches, corrupt.__name__
        np.testing.assert_array_equal(ex["p_desired"], P0)
        np.testing.assert_array_equal(ex["Kp"][:6, :6], FREE_SPACE.Kp)
    system.run(0.3)
    _check_holding(system, n0, p_ref)


def test_a_valid_command_after_rejected_ones_is_followed():
    """Rejection is per command: the next valid one is taken up as usual."""
    system = holding_system(0.5)
    values = bufs.encode(HOLD_WORLD)
    _nan_position(values)
    system.store.write("servo_command", values, system.now)
    system.run(0.05)
    goal = P0 + np.array([0.0, 0.0, 0.01])
    system.command(ServoCommand.cartesian(goal, QUAT0, FREE_SPACE))
    system.run(1.0)
    assert system.read("ja_status")["rejected"] == 1
    np.testing.assert_allclose(system.read("excmd")["p_desired"], goal)
    assert system.plant.tool_position[2] - P0[2] > 0.005


def test_a_dead_job_assigner_is_caught_by_the_age_of_the_excmd():
    """Joint mode needs no Forward Kinematics, so only the Excmd's age shows board 3 died."""
    system = holding_system()
    system.command(ServoCommand.joint(system.read("joint_feedback")["q"].copy(), JOINT_GAINS))
    system.run(0.5)
    assert system.read("ja_status")["mode"] == bufs.MODES.index(Mode.JOINT)
    t_kill = system.now
    system.kill_processor("board3")
    system.run(1.0)
    tq = system.read("torque")
    assert tq["hold"] == 1 and bufs.FAULTS[int(tq["fault"])] == "stale excmd"
    assert system.controller.state is ControllerState.HELD
    assert system.controller.hold_time < t_kill + CFG.servo.max_excmd_age_s + 0.02
    assert sag_after(system, t_kill) < 0.01


def test_the_controller_holds_on_a_non_finite_torque_packet():
    system = holding_system()
    link = system.link
    bad = np.full(7, np.nan)
    link.send_command(system.now, 10**9, bad, False, system.now)  # a corrupt packet
    system.kill_process("rrc_communications")  # nothing else on the link
    system.run(0.05)
    assert system.controller.state is ControllerState.HELD
    assert "non-finite" in system.controller.hold_reason
    assert np.isfinite(system.log.arrays()["tau"]).all()
