"""The Primitive Level refuses what would move the arm dangerously, and never jumps x_d.

Lockstep, seed preset, the "real" arm. Each test can fail: it checks the measured x_d
sequence, forces or the rejection, not only that no exception was raised.
"""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.experiments.scenes import ready_table
from jtservo.primitive import buffers as pb
from jtservo.primitive.exceptions import PlanningFileError, UnknownObjectError, UnreachableGoalError
from jtservo.primitive.motion import Dwell, JointMotion, Motion
from jtservo.primitive.planning import GainsTable
from jtservo.primitive.runner import Operator
from jtservo.robot import k1607
from jtservo.sim.plant import Plant
from jtservo.sim.scenes import FT_FORCE
from jtservo.spatial import quat_from_matrix
from jtservo.system import LockstepSystem, SystemConfig

pytestmark = pytest.mark.slow
SPEC = k1607.spec()
MODEL = k1607.nominal(True)
P0, R0 = MODEL.pose(SPEC.ready_q)
Q0 = quat_from_matrix(R0)


def _system(scene=None, config=None):
    cfg = config or SystemConfig.load("seed")
    s = LockstepSystem(cfg, Plant(SPEC.perturbed(0, 0.02, 0.002), cfg.rcs.step_s, scene))
    s.run(0.05)
    return s


def _tape(system):
    """x_d as sent, at every tick once Primitive Execution has started."""
    tape = []

    def record(t, plant):
        st = system.read("primitive_status")
        if not st.empty:
            tape.append((t, st["p_desired"].copy()))

    system.recorders.append(record)
    return tape


def test_a_motion_that_preempts_another_starts_from_the_x_d_being_sent():
    s = _system()
    tape = _tape(s)
    op = Operator(s)
    op.execute(Motion(P0, Q0, 0.5))
    first = Motion(P0 + [0.0, 0.2, 0.0], Q0, 2.0)
    op.send(first)
    s.run(1.0)  # half way
    second = Motion(P0 + [0.0, 0.1, 0.05], Q0, 1.5)
    op.execute(second)
    x = np.array([p for _, p in tape])
    steps = np.linalg.norm(np.diff(x, axis=0), axis=1)
    # x_d moves at most ~0.2 m / (0.95 × 2 s) × 5 ms per cycle: no jump to an old goal.
    assert steps.max() < 0.002
    assert np.linalg.norm(s.plant.tool_position - second.p_world_goal) < 0.01


def test_new_gains_start_from_the_feedback_so_the_old_error_does_not_meet_them():
    """Down onto the table with the table gains, then up with free-space gains."""
    table = ready_table()
    s = _system(table)
    peak = [0.0]
    s.recorders.append(
        lambda t, plant: peak.__setitem__(
            0, max(peak[0], plant.sensor_mean(FT_FORCE)[2]) if t > 5.5 else peak[0]
        )
    )
    op = Operator(s)
    goal = P0 - [0.0, 0.0, 0.237]
    op.run([Motion(P0, Q0, 0.5), Motion(goal, Q0, 3.5, contact="table"), Dwell(1.5)])
    op.execute(Motion(P0, Q0, 3.5))  # no contact named: free-space gains, Kp_z 4000
    assert peak[0] < 60.0  # with the old goal's 0.137 m error it would be ~550 N


def test_a_motion_too_fast_for_the_arm_is_refused_before_it_moves():
    s = _system()
    op = Operator(s)
    with pytest.raises(UnreachableGoalError) as err:
        op.check([Motion(P0 + [0.0, 0.3, 0.0], Q0, 0.1)])
    assert err.value.field == "step[0].duration_s" and "m/s" in str(err.value)
    q = SPEC.ready_q + np.deg2rad([150.0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(UnreachableGoalError) as err:
        op.check([JointMotion(np.clip(q, -2.9, 2.9), 0.1)])
    assert "joint 1" in str(err.value)


def test_a_too_fast_motion_written_into_common_memory_is_rejected_by_execution():
    s = _system()
    op = Operator(s)
    op.execute(Motion(P0, Q0, 0.5))
    p_before = s.plant.tool_position
    op_send = op.send(Motion(P0 + [0.0, 0.3, 0.0], Q0, 0.1))  # skips check(): raw
    s.run(0.5)
    st = s.read("primitive_status")
    assert int(st["motion_id"]) == op_send
    assert pb.STATES[int(st["state"])] == "rejected"
    assert pb.REASONS[int(st["reason"])] == "too fast"
    assert np.linalg.norm(s.plant.tool_position - p_before) < 0.002


def test_a_goal_outside_the_workspace_in_common_memory_is_rejected_by_planning():
    s = _system()
    op = Operator(s)
    op.execute(Motion(P0, Q0, 0.5))
    mid = op.send(Motion(P0 + [2.5, 0.0, 0.0], Q0, 10.0))
    s.run(0.3)
    st = s.read("primitive_status")
    assert int(st["motion_id"]) == mid
    assert pb.REASONS[int(st["reason"])] == "outside the workspace"


def test_motion_ids_continue_across_operators():
    s = _system()
    Operator(s).execute(Motion(P0, Q0, 0.3))
    second = Operator(s)
    r = second.execute(Motion(P0 + [0.0, 0.05, 0.0], Q0, 0.5))
    assert r.motion_id == 2
    assert np.linalg.norm(s.plant.tool_position - (P0 + [0.0, 0.05, 0.0])) < 0.01


def test_the_operator_checks_objects_against_the_configured_gains_file(tmp_path):
    gains = tmp_path / "gains.toml"
    gains.write_text(
        "[free_space]\nKp = [4000, 4000, 4000, 700, 700, 700]\nKv = [200, 200, 200, 30, 30, 30]\n"
        "[cup]\nKp = [2500, 2500, 100, 500, 500, 500]\nKv = [55, 55, 10, 30, 30, 30]\n"
    )
    cfg = tmp_path / "cfg.toml"
    seed = SystemConfig.load("seed").source
    assert seed
    from importlib import resources

    text = resources.files("jtservo.system").joinpath("data/seed.toml").read_text()
    cfg.write_text(text + f'\n[primitive]\ngains_file = "{gains}"\n')
    s = _system(config=SystemConfig.load(str(cfg)))
    op = Operator(s)
    op.check([Motion(P0, Q0, 1.0, contact="cup")])  # known in that file
    with pytest.raises(UnknownObjectError) as err:
        op.check([Motion(P0, Q0, 1.0, contact="table")])  # only in the packaged one
    assert "cup" in err.value.allowed


def test_gains_that_are_only_semi_definite_are_refused_in_a_gains_file(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text("[limp]\nKp = [0, 0, 0, 0, 0, 0]\nKv = [0, 0, 0, 0, 0, 0]\n")
    with pytest.raises(PlanningFileError) as err:
        GainsTable.load(f)
    assert "limp.Kp" in err.value.field
