"""A fault latch and the operator's reset: Execution holds and the controller brakes;
a reset while the cause is there is refused; once it is gone, the arm comes off its
brakes through the float-mode torque and holds its goal again."""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.primitive.exceptions import PrimitiveError
from jtservo.primitive.runner import Operator
from jtservo.robot import k1607
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.sim.controller import ControllerState
from jtservo.sim.plant import Plant
from jtservo.system import LockstepSystem, SystemConfig

SPEC = k1607.spec()
P0, QUAT0 = k1607.nominal(True).fk(SPEC.ready_q)


def _bad_excmd(system: LockstepSystem) -> None:
    """An Excmd with a NaN goal in common memory (a corrupt write): Execution latches."""
    values = bufs.encode(ServoCommand.cartesian(P0, QUAT0, FREE_SPACE))
    values["p_desired"] = np.array([np.nan, 0.0, 0.5])
    system.write("excmd", {**values, "switch": 0})


def test_a_latched_fault_holds_until_a_reset_after_its_cause_is_gone():
    system = LockstepSystem(SystemConfig.load("seed"), Plant(SPEC))
    system.command(ServoCommand.cartesian(P0, QUAT0, FREE_SPACE))
    system.run(1.0)
    op = Operator(system)
    # A latch: the bad Excmd is caught, the Job Assigner's next one is good again, but
    # the fault stays latched and the controller holds the arm on its brakes.
    _bad_excmd(system)
    system.run(0.5)
    tq = system.read("torque")
    assert tq["hold"] == 1 and bufs.FAULTS[int(tq["fault"])] == "invalid excmd"
    assert system.controller.state is ControllerState.HELD
    # The cause gone: the reset is taken, the arm released and back at its goal.
    braked_at = system.plant.tool_position.copy()
    t_reset = op.reset()
    system.run(1.5)
    tq = system.read("torque")
    assert tq["hold"] == 0 and tq["fault"] == 0
    assert system.controller.state is ControllerState.RUNNING
    assert not system.plant.braked
    assert np.linalg.norm(system.plant.tool_position - P0) < 0.002
    # Released through the float-mode torque: the tool does not jump or drop.
    log = system.log.arrays()
    after = log["tool"][log["t"] >= t_reset]
    assert np.linalg.norm(after - braked_at, axis=1).max() < 0.005


def test_a_reset_while_the_cause_is_there_is_refused():
    system = LockstepSystem(SystemConfig.load("seed"), Plant(SPEC))
    system.command(ServoCommand.cartesian(P0, QUAT0, FREE_SPACE))
    system.run(1.0)
    system.kill_process("gravity")  # its output ages past the limit: Execution holds
    system.run(0.5)
    assert system.controller.state is ControllerState.HELD
    with pytest.raises(PrimitiveError, match=r"refused.*stale gravity"):
        Operator(system).reset()
    system.run(0.5)
    assert system.controller.state is ControllerState.HELD and system.plant.braked
    assert system.read("torque")["hold"] == 1


def test_a_reset_with_nothing_latched_changes_nothing():
    system = LockstepSystem(SystemConfig.load("seed"), Plant(SPEC))
    system.command(ServoCommand.cartesian(P0, QUAT0, FREE_SPACE))
    system.run(1.0)
    before = system.plant.tool_position.copy()
    Operator(system).reset()
    system.run(0.5)
    assert system.controller.state is ControllerState.RUNNING
    assert np.linalg.norm(system.plant.tool_position - before) < 1e-3


def test_a_remote_reset_resumes_a_deployment_after_a_stalled_node(tmp_path):
    """A deployment whose world-model node stalls for 0.4 s (SIGSTOP): Execution holds on
    its stale outputs and the controller brakes. `jtservo reset --connect` from another
    process, once the node runs again: the arm comes off its brakes and holds."""
    import subprocess
    import sys

    from jtservo.experiments.timing import ready_hold
    from jtservo.system.deployed import DeployedSystem
    from jtservo.system.deployment import Deployment
    from test_deployment import deployment_file
    from zenoh_helpers import free_port

    dep_file = deployment_file(tmp_path)
    dep = Deployment.load(dep_file)
    listen = f"tcp/127.0.0.1:{free_port()}"
    creds = tmp_path / "credentials"
    system = DeployedSystem(
        SystemConfig.load("realtime"), dep, credentials_dir=creds, listen=(listen,),
        start_timeout_s=180.0,
    )  # fmt: skip
    system.start()
    try:
        system.command(ready_hold()[1])
        system.run(2.0)
        system.pause_node("world", 0.4)
        system.run(0.5)
        latched = system.read("torque")
        reset = subprocess.run(
            [sys.executable, "-m", "jtservo", "reset", "--connect", listen, "--deployment",
             str(dep_file), "--credentials", str(creds / "operator.toml"), "--json"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        system.run(1.5)
        after = system.read("torque")
    finally:
        system.stop()
    assert latched["hold"] == 1 and bufs.FAULTS[int(latched["fault"])].startswith("stale")
    assert reset.returncode == 0, reset.stderr[-1500:]
    assert after["hold"] == 0 and after["fault"] == 0
    log = system.plant_log()
    assert not log["braked"][-1]  # off its brakes again, holding
    assert system.remote_summary == {"relayed": 1, "malformed": 0}
