"""Mode switches in lockstep (seed preset, perturbed "real" arm).

The Job Assigner starts a new mode only once every process it needs has written output
after the activation that switched those processes on, then switches the unneeded ones
off; Execution fades the step between the two laws' torques out (bumpless transfer).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from jtservo.experiments.timing import ready_hold
from jtservo.rcs.config import to_ns
from jtservo.rcs.trace import START
from jtservo.robot import k1607
from jtservo.servo import buffers as bufs
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.gains import FREE_SPACE, Gains
from jtservo.servo.processes import OUTPUT
from jtservo.sim.controller import ControllerState
from jtservo.sim.plant import Plant
from jtservo.spatial import quat_from_matrix
from jtservo.system import LockstepSystem, SystemConfig

CFG = SystemConfig.load("seed")
NO_BLEND = dataclasses.replace(CFG, servo=dataclasses.replace(CFG.servo, switch_blend_s=0.0))
SPEC = k1607.spec()
MODEL = k1607.nominal(True)
P0, R0 = MODEL.pose(SPEC.ready_q)
QUAT0 = quat_from_matrix(R0)
HOLD_WORLD = ServoCommand.cartesian(P0, QUAT0, FREE_SPACE)
JOINT_GAINS = Gains.diagonal([800, 800, 400, 400, 100, 100, 50], [80, 80, 40, 40, 10, 10, 5])
ELBOW_GAINS = Gains.diagonal(
    [4000, 4000, 4000, 700, 700, 700, 100], [200, 200, 200, 30, 30, 30, 10]
)
TICK_S = CFG.servo.interface().tick_s
EXEC_NS = {n: to_ns(p.exec_s) for n, p in CFG.rcs.processes.items()}
#: Torque-step bounds: the largest tick-to-tick change after a switch command may be at
#: most twice the largest one in the same time before it plus REL_SLACK_NM, and never
#: above ABS_BOUND_NM on any joint.
REL_SLACK_NM = 0.25
ABS_BOUND_NM = 20.0
WINDOW_S = 0.3  # covers the switch (≤ 50 ms here) and the 0.1 s blend, with margin

CommandFn = Callable[[LockstepSystem], ServoCommand]


def _q(system: LockstepSystem) -> np.ndarray:
    return system.read("joint_feedback")["q"].copy()


def joint_here(system: LockstepSystem) -> ServoCommand:
    return ServoCommand.joint(_q(system), JOINT_GAINS)


def tool_same_pose(system: LockstepSystem) -> ServoCommand:
    return ServoCommand.cartesian(P0, QUAT0, FREE_SPACE, frame="tool")


def world_here(system: LockstepSystem) -> ServoCommand:
    p, R = MODEL.pose(_q(system))
    return ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE)


def elbow_here(system: LockstepSystem) -> ServoCommand:
    return ServoCommand.elbow(P0, QUAT0, MODEL.elbow_angle(_q(system)), ELBOW_GAINS)


def floating(system: LockstepSystem) -> ServoCommand:
    return ServoCommand.float_mode()


def joint6_away(system: LockstepSystem) -> ServoCommand:
    """Joint mode, K1 = JᵀKpJ from the 6×6 gains, θ_d 1° away on joints 2 and 4."""
    q = _q(system)
    q[[1, 3]] += np.deg2rad(1.0)
    return ServoCommand.joint(q, FREE_SPACE)


def joint7_away(system: LockstepSystem) -> ServoCommand:
    """Joint mode with 7×7 joint gains, θ_d 1° away on joints 2 and 4."""
    q = _q(system)
    q[[1, 3]] += np.deg2rad(1.0)
    return ServoCommand.joint(q, JOINT_GAINS)


def joint6_same_goal(system: LockstepSystem) -> ServoCommand:
    """The same joint goal with 6×6 gains: still joint mode, but now J and P are needed."""
    return ServoCommand.joint(system.read("excmd")["q_desired"].copy(), FREE_SPACE)


#: name: (the commands before the switch with their durations, the switch command).
CASES: dict[str, tuple[tuple[tuple[CommandFn, float], ...], CommandFn]] = {
    "world-joint": (((lambda s: HOLD_WORLD, 1.0),), joint_here),
    "world-tool": (((lambda s: HOLD_WORLD, 1.0),), tool_same_pose),
    # Float from rest (after holding in world mode), where stiction keeps the arm still.
    "float-world": (((lambda s: HOLD_WORLD, 1.0), (floating, 0.4)), world_here),
    "world-elbow": (((lambda s: HOLD_WORLD, 1.0),), elbow_here),
    "world-float": (((lambda s: HOLD_WORLD, 1.0),), floating),
    "world-joint6-away": (((lambda s: HOLD_WORLD, 1.0),), joint6_away),
    # Not a new mode, but new processes: Jacobian and Nullspace come on for K1 = JᵀKpJ.
    "joint7-joint6": (((lambda s: HOLD_WORLD, 1.0), (joint7_away, 1.0)), joint6_same_goal),
}
MODE_SWITCHES = ["world-joint", "world-tool", "float-world", "world-elbow"]
SWITCHES = [*MODE_SWITCHES, "joint7-joint6"]


@dataclass
class Switch:
    """One switch, observed: the system afterwards and what happened around it."""

    system: LockstepSystem
    old: ServoCommand
    new: ServoCommand
    t_cmd_ns: int
    t_act_ns: int  # the Job Assigner's activation write that started the switch
    t_switch_ns: int  # its activation write that ended it (with the first new excmd)
    excmd: dict[int, tuple[int, int]]  # seq: (stamp ns, mode code), as read every tick
    status: dict[int, tuple[int, int, int]]  # ja_status seq: (stamp ns, mode, pending)


@functools.cache
def run_switch(case: str, blend: bool = True) -> Switch:
    prelude, second = CASES[case]
    system = LockstepSystem(CFG if blend else NO_BLEND, Plant(SPEC.perturbed(0, 0.02, 0.002)))
    old = None
    for make, duration in prelude:
        old = make(system)
        system.command(old)
        system.run(duration)
    assert old is not None
    assert system.read("ja_status")["mode"] == bufs.MODES.index(old.mode)
    assert system.read("ja_status")["pending"] == -1
    t_cmd_ns = system.executor.now_ns
    new = second(system)
    system.command(new)
    excmd: dict[int, tuple[int, int]] = {}
    status: dict[int, tuple[int, int, int]] = {}
    for _ in range(round(WINDOW_S / TICK_S)):  # the Job Assigner writes every 2 ticks
        system.run(TICK_S)
        ex, st = system.read("excmd"), system.read("ja_status")
        excmd[ex.seq] = (to_ns(ex.stamp), int(ex["mode"]))
        status[st.seq] = (to_ns(st.stamp), int(st["mode"]), int(st["pending"]))
    system.run(0.2)
    acts = system.trace.writes("activation")
    after = acts[acts[:, 0] > t_cmd_ns, 0]
    assert len(after) == 2, f"expected one widening and one narrowing activation, got {after}"
    return Switch(system, old, new, t_cmd_ns, int(after[0]), int(after[1]), excmd, status)


def _writes(sw: Switch, buffer: str) -> np.ndarray:
    return sw.system.trace.writes(buffer)[:, 0]


def _starts(sw: Switch, process: str) -> np.ndarray:
    ev = sw.system.trace.events
    return np.array([t for t, kind, name, _, _ in ev if kind == START and name == process])


def _first_fresh(sw: Switch, process: str) -> int:
    """When ``process`` first wrote output that the Job Assigner counts as fresh."""
    t_act = sw.t_act_ns
    writes = _writes(sw, OUTPUT[process])
    writes = writes[writes > t_act]
    if process != "nullspace":
        assert len(writes), f"{process} never wrote after the activation"
        return int(writes[0])
    # The projector must also come from a Jacobian written after the activation.
    jac = np.concatenate([_writes(sw, "jacobian"), _writes(sw, "jacobian_tool")])
    starts = _starts(sw, "nullspace")
    for w in writes:
        start = starts[starts <= w].max()  # the run that wrote it read its inputs here
        if jac[jac <= start].max() > t_act:
            return int(w)
    raise AssertionError("nullspace never wrote a projector from a fresh Jacobian")


# -- when the new mode starts ------------------------------------------------------------


@pytest.mark.parametrize("case", MODE_SWITCHES)
def test_the_new_mode_starts_only_once_every_process_it_needs_has_fresh_output(case):
    sw = run_switch(case)
    old_code, new_code = bufs.MODES.index(sw.old.mode), bufs.MODES.index(sw.new.mode)
    assert old_code != new_code
    assert sw.t_cmd_ns < sw.t_act_ns < sw.t_switch_ns

    # Every Excmd in the window was seen (the buffer keeps only the latest value).
    seqs = sorted(sw.excmd)
    assert seqs == list(range(seqs[0], seqs[-1] + 1))
    for _seq, (stamp, mode) in sorted(sw.excmd.items()):
        expected = old_code if stamp < sw.t_switch_ns else new_code
        assert mode == expected, f"excmd at {stamp} ns has mode {bufs.MODES[mode]}"
    assert any(stamp == sw.t_switch_ns for stamp, _ in sw.excmd.values())
    # While the switch is pending the Job Assigner says so, and keeps the old mode.
    pending = [v for v in sw.status.values() if sw.t_act_ns <= v[0] < sw.t_switch_ns]
    assert pending
    assert all(mode == old_code and p == new_code for _, mode, p in pending)
    done = [v for v in sw.status.values() if v[0] >= sw.t_switch_ns]
    assert done
    assert all(mode == new_code and p == -1 for _, mode, p in done)

    # The run of the Job Assigner that switched read its inputs at its start; by then
    # every process the new mode needs had written after the activation, and the run
    # before it had not yet seen them all.
    ja_start = sw.t_switch_ns - EXEC_NS["job_assigner"]
    assert ja_start in set(_starts(sw, "job_assigner").tolist())
    fresh = {p: _first_fresh(sw, p) for p in bufs.needed(sw.new)}
    assert all(t <= ja_start for t in fresh.values()), fresh
    ja_runs = _starts(sw, "job_assigner")
    earlier = ja_runs[(ja_runs > sw.t_act_ns) & (ja_runs < ja_start)]
    if len(earlier):
        assert earlier.max() < max(fresh.values()), "the Job Assigner waited longer than needed"

    s = sw.system
    assert s.read("ja_status")["mode"] == new_code
    assert s.controller.state is ControllerState.RUNNING


@pytest.mark.parametrize("case", SWITCHES)
def test_the_active_set_grows_for_the_switch_and_shrinks_after_it(case):
    sw = run_switch(case)
    need_old, need_new = bufs.needed(sw.old), bufs.needed(sw.new)
    final = sw.system.read("activation")["active"]
    active = {p for p, a in zip(bufs.PROCESSES, final, strict=True) if a}
    assert active == set(bufs.ALWAYS_ACTIVE | need_new)

    # Newly needed processes were off before the switch started ...
    for p in need_new - need_old:
        w = _writes(sw, OUTPUT[p])
        quiet_from = sw.t_cmd_ns - to_ns(0.2)
        assert not ((w > quiet_from) & (w <= sw.t_act_ns)).any(), p
        assert (w > sw.t_act_ns).any(), p
    # ... and the ones only the old mode needed stop once it has ended (a run already
    # under way when the narrowing activation appears may still finish).
    for p in need_old - need_new:
        w = _writes(sw, OUTPUT[p])
        assert ((w > sw.t_act_ns) & (w <= sw.t_switch_ns)).any(), p  # on during the switch
        assert not (w > sw.t_switch_ns + EXEC_NS[p]).any(), p


def test_world_to_tool_brings_in_the_end_effector_jacobian_and_drops_the_world_one():
    sw = run_switch("world-tool")
    assert sw.new.mode is Mode.TOOL
    tool_writes = _writes(sw, "jacobian_tool")
    assert not (_starts(sw, "jacobian_tool") <= sw.t_act_ns).any()
    assert not (tool_writes <= sw.t_act_ns).any()  # never ran in world mode
    assert (tool_writes > sw.t_act_ns).any()
    end_ns = sw.system.executor.now_ns
    assert tool_writes.max() > end_ns - to_ns(0.03)  # and keeps running in tool mode

    world_writes = _writes(sw, "jacobian")
    assert (world_writes < sw.t_cmd_ns).sum() > 10  # it ran in world mode
    assert not (world_writes > sw.t_switch_ns + EXEC_NS["jacobian"]).any()
    assert "jacobian" in bufs.needed(sw.old) and "jacobian" not in bufs.needed(sw.new)

    log = sw.system.log.arrays()
    before, after = log["t"] < sw.t_cmd_ns / 1e9, log["t"] >= sw.t_cmd_ns / 1e9
    p_cmd = log["tool"][before][-1]
    assert float(np.linalg.norm(log["tool"][after] - p_cmd, axis=1).max()) < 0.001


# -- no torque jump --------------------------------------------------------------------


def torque_steps(sw: Switch) -> tuple[float, float]:
    """Largest tick-to-tick change of the applied torque on any joint (N·m), in
    WINDOW_S before the switch command and in WINDOW_S from it."""
    log = sw.system.log.arrays()
    step = np.abs(np.diff(log["tau"], axis=0)).max(axis=1)
    t = log["t"][1:]
    t_cmd = sw.t_cmd_ns / 1e9
    before = step[(t >= t_cmd - WINDOW_S) & (t < t_cmd)]
    around = step[(t >= t_cmd) & (t < t_cmd + WINDOW_S)]
    assert len(before) == len(around) == round(WINDOW_S / TICK_S)
    return float(before.max()), float(around.max())


def relative_bound(before: float) -> float:
    return 2.0 * before + REL_SLACK_NM


@pytest.mark.parametrize("case", SWITCHES)
def test_a_mode_switch_does_not_make_the_torque_jump(case):
    sw = run_switch(case)
    blend_ns = to_ns(CFG.servo.switch_blend_s)
    assert sw.t_switch_ns + blend_ns < sw.t_cmd_ns + to_ns(WINDOW_S)  # the window covers it
    assert np.isfinite(sw.system.log.arrays()["tau"]).all()
    before, around = torque_steps(sw)
    assert around <= relative_bound(before), (before, around)
    assert around < ABS_BOUND_NM


@pytest.mark.parametrize(
    ("case", "bound"),
    [
        # Holding against the 2 % gravity-model error, then gravity compensation only.
        ("world-float", "relative"),
        # A steady step between the laws: joint PD with K1 = JᵀKpJ towards θ_d 1° away.
        ("world-joint6-away", "absolute"),
    ],
)
def test_without_the_blend_the_same_switch_jumps_past_the_bound(case, bound):
    blended, unblended = run_switch(case, blend=True), run_switch(case, blend=False)
    for sw in (blended, unblended):
        assert sw.system.read("ja_status")["mode"] == bufs.MODES.index(sw.new.mode)
    before_b, around_b = torque_steps(blended)
    before_u, around_u = torque_steps(unblended)
    assert before_b == pytest.approx(before_u, rel=1e-6, abs=1e-9)  # the same run till then
    if bound == "relative":
        assert around_b <= relative_bound(before_b)
        assert around_u > 2.0 * relative_bound(before_u)
    else:
        assert around_b < ABS_BOUND_NM
        assert around_u > 2.0 * ABS_BOUND_NM
    assert around_u > 5.0 * around_b


def test_going_back_mid_switch_switches_the_extra_processes_off_again():
    system = LockstepSystem(CFG, Plant(SPEC.perturbed(0, 0.02, 0.002)))
    system.command(HOLD_WORLD)
    system.run(1.0)
    system.command(tool_same_pose(system))
    system.run(0.007)  # the Job Assigner has widened the active set, not finished
    assert system.read("ja_status")["pending"] == bufs.MODES.index(Mode.TOOL)
    system.command(HOLD_WORLD)
    system.run(0.3)
    active = system.read("activation")["active"]
    assert not active[bufs.PROCESSES.index("jacobian_tool")]
    assert system.read("ja_status")["mode"] == bufs.MODES.index(Mode.WORLD)


def test_a_switch_whose_process_never_answers_is_abandoned_and_the_old_mode_stays():
    system = LockstepSystem(CFG, Plant(SPEC.perturbed(0, 0.02, 0.002)))
    system.command(HOLD_WORLD)
    system.run(1.0)
    system.kill_process("jacobian_tool")
    system.command(tool_same_pose(system))
    system.run(CFG.servo.max_switch_s + 0.1)
    st = system.read("ja_status")
    assert st["abandoned"] == 1 and st["pending"] == -1
    assert st["mode"] == bufs.MODES.index(Mode.WORLD)
    assert system.controller.state is ControllerState.RUNNING
    assert not system.read("activation")["active"][bufs.PROCESSES.index("jacobian_tool")]
    assert np.linalg.norm(system.plant.tool_position - P0) < 0.002


# -- liveliness (a deployment's `alive` record) ---------------------------------------------


def test_a_mode_whose_processes_are_not_alive_is_refused_and_a_lost_one_holds_at_once():
    """On a deployment each node writes the processes alive into its `alive` record;
    on one host it is never written and only the ages decide (the other tests)."""
    system = LockstepSystem(CFG, Plant(SPEC.perturbed(0, 0.02, 0.002)))
    _, cmd = ready_hold()
    assert "gravity" in bufs.needed(cmd)
    everyone = frozenset(bufs.PROCESSES)
    system.write("alive", {"alive": bufs.activation_mask(everyone - {"gravity"})})
    system.command(cmd)
    system.run(0.3)
    ja = system.read("ja_status")
    assert int(ja["refused"]) == 1 and int(ja["mode"]) == -1  # refused: no mode
    assert system.read("torque").empty  # nothing commanded: the arm stays on its brakes
    system.write("alive", {"alive": bufs.activation_mask(everyone)})
    system.command(cmd)
    system.run(0.3)
    assert bufs.MODES[int(system.read("ja_status")["mode"])] is Mode.WORLD
    assert int(system.read("torque")["fault"]) == 0
    system.write("alive", {"alive": bufs.activation_mask(everyone - {"nullspace"})})
    system.run(0.02)
    tq = system.read("torque")
    assert bufs.FAULTS[int(tq["fault"])] == bufs.Fault.LOST_PROCESS and int(tq["hold"]) == 1
