"""Deployments: the file and its checks, which records cross, and runs on three nodes
over Zenoh with their faults (a node killed, a node stopped, clocks that differ)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from jtservo.experiments.catch import CatchSettings, RealtimeCatchTrial, run_catch_realtime
from jtservo.experiments.catch_judge import CAUSES
from jtservo.experiments.runner import run_episode
from jtservo.experiments.timing import ready_hold
from jtservo.primitive.motion import Motion
from jtservo.primitive.runner import Operator
from jtservo.rcs.exceptions import ConfigError
from jtservo.record.reader import RunReader
from jtservo.record.system import RunRecord
from jtservo.servo.buffers import FAULTS
from jtservo.spatial import quat_from_matrix
from jtservo.system import SystemConfig
from jtservo.system.deployed import DeployedSystem, NodeLostError
from jtservo.system.deployment import OPERATOR, Deployment
from zenoh_helpers import free_port

ROOT = Path(__file__).resolve().parents[1]
STALE_OR_LOST = {"stale gravity", "stale jacobian", "stale nullspace", "lost process"}


def deployment_file(tmp: Path, world_offset_s: float = 0.0, **changes: str) -> Path:
    """The loopback deployment on free ports (tests may run side by side)."""
    text = (ROOT / "configs/deployments/loopback.toml").read_text()
    for port in (7461, 7462, 7463):
        text = text.replace(f":{port}", f":{free_port()}")
    if world_offset_s:
        text = text.replace(
            'boards = ["board4"]', f'boards = ["board4"]\nclock_offset_s = {world_offset_s}'
        )
    for old, new in changes.items():
        text = text.replace(old, new)
    path = tmp / "deployment.toml"
    path.write_text(text)
    return path


# -- the file ---------------------------------------------------------------------------


def test_the_packaged_loopback_is_the_one_in_configs():
    packaged = ROOT / "src/jtservo/system/data/deployments/loopback.toml"
    assert packaged.read_text() == (ROOT / "configs/deployments/loopback.toml").read_text()
    dep = Deployment.load("loopback")
    assert len(dep.nodes) >= 3 and dep.system == "k1607"
    assert all(n.host == "here" and n.listen for n in dep.nodes)
    dep.check(SystemConfig.load(dep.config))
    Deployment.load(ROOT / "configs/deployments/two_hosts.toml").check(
        SystemConfig.load("realtime")
    )


def test_only_records_read_on_another_node_cross():
    dep, cfg = Deployment.load("loopback"), SystemConfig.load("realtime")
    flows = dep.flows(cfg)
    assert flows["world"].exports == {"gravity", "jacobian", "jacobian_tool", "nullspace"}
    assert flows["world"].imports == {"joint_feedback", "activation"}
    # The 5 ms loop's packets and feedback never leave the servo node to the world model
    # but what it reads; the link's packets never leave at all.
    for f in flows.values():
        assert not {"link_command", "link_feedback"} & (f.exports | f.imports)
    for node, f in flows.items():
        for b in f.exports:  # someone elsewhere reads it
            assert any(b in g.imports for n, g in flows.items() if n != node)
        for b in f.imports:  # someone elsewhere writes it
            assert any(b in g.exports for n, g in flows.items() if n != node)
    assert flows[OPERATOR].exports == {"servo_command", "primitive_command", "reset"}


@pytest.mark.parametrize(
    "change, field",
    [
        ({'"plant", ': ""}, "nodes"),  # nobody runs the plant
        ({'"board4"]': '"board4", "board1"]'}, "nodes"),  # a board twice
        ({'"plant", "board1", ': '"board1", ', '"board4"]': '"board4", "plant"]'}, "nodes"),
        ({'"board4"]': '"board4", "board9"]'}, "nodes"),  # not in the config
        ({'listen = ["tcp/127.0.0.1:': 'listen = ["carrier-pigeon/127.0.0.1:'}, "listen"),
        ({'name = "world"': 'name = "servo"'}, "nodes"),  # a name twice
        ({'name = "world"': 'name = "world"\nclock_offset_s = 1e9'}, "clock_offset_s"),
        ({'name = "world"': 'name = "world/x"'}, "name"),
    ],
)
def test_a_bad_deployment_is_refused_in_one_line_before_anything_starts(tmp_path, change, field):
    path = deployment_file(tmp_path, **change)
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "jtservo", "run", "--realtime", "--deployment", str(path),
         "--out", str(out), "--duration", "2"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jtservo: error:") and field in lines[0]
    assert "Traceback" not in r.stderr and not (out / "run.mcap").exists()


def test_a_node_that_is_not_in_the_deployment_is_refused():
    r = subprocess.run(
        [sys.executable, "-m", "jtservo", "node", "--deployment", "loopback", "--node", "nope",
         "--credentials", "nope.toml"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "node" in r.stderr and "servo, world, primitive" in r.stderr


def test_deployment_errors_name_the_key():
    with pytest.raises(ConfigError, match="deployment"):
        Deployment.load("no-such-deployment")


# -- runs ---------------------------------------------------------------------------------


def test_a_hold_on_three_nodes_from_the_command_line(tmp_path):
    """`jtservo run --realtime --deployment FILE`: the report names the transport, the
    nodes and each link, and the record has every node's writes on one clock."""
    path = deployment_file(tmp_path)
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "jtservo", "run", "--realtime", "--deployment", str(path),
         "--duration", "4", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    net = s["network"]
    assert net["transport"] == "zenoh"
    nodes = {n["name"]: n for n in net["nodes"]}
    assert set(nodes) == {"servo", "world", "primitive"}
    assert len({n["pid"] for n in nodes.values()}) == 3  # three OS processes
    assert nodes["world"]["boards"] == ["board4"]
    link = net["links"]["gravity → servo"]
    assert link["received"] > 300 and 0 < link["p50_ms"] < 5
    assert s["execution_fault"] == "none" and s["controller"]["state"] == "RUNNING"
    assert s["hold_error_final_mm"] < 3.0
    assert 10 < s["around_the_loop_p50_ms"] < 25

    with (out / "run.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    topic = {c.id: c.topic for c in summary.channels.values()}
    counts = {topic[i]: n for i, n in summary.statistics.channel_message_counts.items()}
    assert counts["/rcs/gravity"] > 300  # the world node's writes
    assert counts["/rcs/torque"] > 300  # the servo node's
    assert counts["/rcs/servo_command"] >= 1  # the operator's


def _hold(system: DeployedSystem) -> np.ndarray:
    p, cmd = ready_hold()
    system.command(cmd)
    return p


def test_a_node_on_another_clock_holds_nothing_and_a_stopped_node_is_caught(tmp_path):
    """The world model's clock reads 1 s ahead: no false hold; then it stops for 1 s
    (SIGSTOP): Execution holds on its stale output."""
    dep = Deployment.load(deployment_file(tmp_path, world_offset_s=1.0))
    cfg = SystemConfig.load("realtime")
    system = DeployedSystem(cfg, dep, start_timeout_s=180.0)
    system.start()
    try:
        _hold(system)
        system.run(3.0)
        assert system.read("torque")["fault"] == 0, "a false hold on a clock offset"
        assert abs(system.offsets_ns["world"] - system.offsets_ns["servo"] - 1e9) < 0.05e9
        t_stop = system.now
        system.pause_node("world", 1.0)
        time.sleep(0.3)
        fault = int(system.read("torque")["fault"])
    finally:
        system.stop()
    assert FAULTS[fault] in STALE_OR_LOST
    assert system.final["execution_fault"] in STALE_OR_LOST
    log = system.plant_log()
    assert log["braked"][-1] or system.results["plant"]["controller"]["state"] != "RUNNING"
    assert t_stop > 2.5


def test_a_killed_node_holds_the_arm_at_once_and_the_record_keeps_the_rest(tmp_path):
    dep = Deployment.load(deployment_file(tmp_path, world_offset_s=-1.0))
    cfg = SystemConfig.load("realtime")
    system = DeployedSystem(cfg, dep, record_dir=tmp_path / "parts", start_timeout_s=180.0)
    system.start()
    try:
        _hold(system)
        system.run(2.5)
        assert system.read("torque")["fault"] == 0
        t_kill = system.now
        system.kill_node("world")
        with pytest.raises(NodeLostError, match="world"):
            system.run(5.0)
    finally:
        system.stop()
    assert system.final["execution_fault"] == "lost process"
    assert [x["node"] for x in system.lost][:1] == ["world"]
    # The hold came at once (the liveliness token, not the age limit), on the run's clock.
    t_kill_run = t_kill + system.shifts_ns()[OPERATOR] / 1e9
    hold_at = system.results["plant"]["controller"]["hold_time_s"]
    assert hold_at is not None and 0 <= hold_at - t_kill_run < 0.1, (hold_at, t_kill_run)
    # What the surviving nodes kept is there; the dead node's boards are named as lost.
    servo = {k for k, v in system.results.items() if v.get("node") == "servo"}
    assert {"plant", "board1", "board2", "board3"} <= servo
    assert "board4" not in system.results
    files = sorted(p.name for p in (tmp_path / "parts").glob("*.mcap"))
    assert any(f.startswith("servo.") for f in files)
    assert not any(f.startswith("world.") for f in files)


def test_a_primitive_node_killed_during_a_move_leaves_the_arm_holding_its_last_goal(tmp_path):
    """The Primitive Level's node dies mid-motion: the servo keeps the last goal it was
    sent (its processes are all alive), the run stops with the node named, and the arm
    stays on it, neither falling nor running on."""
    dep = Deployment.load(deployment_file(tmp_path))
    system = DeployedSystem(SystemConfig.load("realtime"), dep, start_timeout_s=180.0)
    system.start()
    try:
        p0 = _hold(system)
        system.run(1.0)
        op = Operator(system)
        goal = p0 + np.array([0.0, 0.15, 0.0])
        op.send(Motion(goal, quat_from_matrix(op.pose_now()[1]), 3.0))
        system.run(1.2)
        system.kill_node("primitive")
        with pytest.raises(NodeLostError, match="primitive"):
            system.run(3.0)
        excmd = system.read("excmd")["p_desired"].copy()
        # The servo node runs on until the stop: 2 s, for the arm to come to rest on the
        # last goal from the motion's speed (after 1 s, a full suite's run found it still
        # moving 3.2 mm in the last 200 ticks).
        time.sleep(2.0)
    finally:
        system.stop()
    assert system.final["execution_fault"] == "none"
    log = system.plant_log()
    assert not log["braked"][-1]  # held by the servo, not dropped onto the brakes
    tool = log["tool"]
    moved = np.linalg.norm(tool[-1] - p0)
    assert 0.02 < moved < 0.14  # stopped part-way, not at the goal
    assert np.linalg.norm(tool[-1] - excmd) < 0.01  # on the last goal it was sent
    assert np.linalg.norm(tool[-1] - tool[-200]) < 0.002  # still (the last 0.5 s)


def test_a_cut_link_holds_the_arm_and_the_node_comes_back_for_the_record(tmp_path):
    """The world-model node's session is closed for 1 s and opened again: the servo
    holds at once (its processes' tokens went), stays held (a fault latches), and the
    node, back on the network, still hands in its record at the stop."""
    dep = Deployment.load(deployment_file(tmp_path))
    system = DeployedSystem(
        SystemConfig.load("realtime"), dep, record_dir=tmp_path / "parts", start_timeout_s=180.0
    )
    system.start()
    try:
        _hold(system)
        system.run(2.0)
        system.cut_link("world", 1.0)
        with pytest.raises(NodeLostError, match="world"):
            system.run(3.0)
        deadline = time.monotonic() + 10.0
        while not system.restored and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [r["node"] for r in system.restored] == ["world"]
        time.sleep(0.5)
    finally:
        system.stop()
    assert system.final["execution_fault"] == "lost process"
    assert "board4" in system.results  # the node came back and handed in its results
    files = sorted(p.name for p in (tmp_path / "parts").glob("*.mcap"))
    assert any(f.startswith("world.") for f in files)
    lost, back = system.lost[0]["t_s"], system.restored[0]["t_s"]
    assert 0.8 < back - lost < 5.0


def _counts(path: Path) -> dict[str, int]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    topic = {c.id: c.topic for c in summary.channels.values()}
    return {topic[i]: n for i, n in summary.statistics.channel_message_counts.items()}


def test_a_catch_with_its_vision_on_another_node(tmp_path):
    """A real-time catch trial on three nodes: the camera's pairs are grabbed on the
    servo node (the plant's) and cross Zenoh to Image Processing on the Primitive node,
    whose ball positions drive the catch; the trial is judged in the plant's process."""
    dep = Deployment.load(deployment_file(tmp_path))
    rec = RunRecord(tmp_path / "run.mcap", "catch")
    report = run_catch_realtime(CatchSettings(config="realtime"), 1, 0, dep, record=rec)
    rec.close()
    (r,) = report.results
    assert r.outcome in {"caught", *CAUSES}
    assert 0.5 < r.exit_t < 5.0 and math.isfinite(r.miss_m)
    counts = _counts(tmp_path / "run.mcap")
    assert counts["/rcs/camera_pair"] > 20  # written on the servo node
    assert counts["/rcs/ball_state"] > 20  # on the Primitive node, from those pairs


class _KillDuringCatch(RealtimeCatchTrial):
    """A real-time catch trial that SIGKILLs one node ``after_s`` after the release."""

    def __init__(self, node: str, after_s: float) -> None:
        super().__init__(CatchSettings(config="realtime"), 0, 0)
        self.node, self.after_s, self.killed_at = node, after_s, None

    def step(self, system):
        # After the release, and once the servo has been sending torques for 0.25 s (the
        # arm off its power-up brakes: on a loaded machine the start can take a second).
        running = system.read("torque").seq > 50
        if self.killed_at is None and running and system.now - self.t_release >= self.after_s:
            system.kill_node(self.node)
            self.killed_at = system.now
        super().step(system)


def test_a_vision_node_killed_during_a_catch_holds_the_arm(tmp_path):
    """The vision on a node of its own, killed while the ball rolls: the run stops with
    the node named, the servo holds the cup where the catch had sent it (its own
    processes are alive), and the record keeps the other nodes' writes."""
    path = deployment_file(tmp_path)
    text = path.read_text().replace(
        'boards = ["board5", "vision", "world_model"]', 'boards = ["board5"]'
    )
    text += '\n[[nodes]]\nname = "vision"\nboards = ["vision", "world_model"]\n'
    text += f'listen = ["tcp/127.0.0.1:{free_port()}"]\n'
    path.write_text(text)
    dep = Deployment.load(path)
    assert dep.boards("vision", CatchSettings(config="realtime").system_config()) == (
        "vision",
        "world_model",
    )
    rec = RunRecord(tmp_path / "run.mcap", "catch")
    episode = _KillDuringCatch("vision", 0.3)
    with pytest.raises(NodeLostError, match="vision"):
        run_episode(episode, rec, realtime=True, deployment=dep)
    rec.close()
    system = episode.system
    assert episode.killed_at is not None
    assert system.final["execution_fault"] == "none"  # the servo's processes are alive
    log = system.plant_log()
    t_kill = episode.killed_at + system.shifts_ns()["operator"] / 1e9  # on the run's clock
    # (By when each tick ran: a plant late on a loaded host runs its ticks behind the
    # run's clock, which the kill and the stop are stamped on.)
    after = (log["t_run"] >= t_kill) & (log["t_run"] < system.stop_requested_s)
    ctl = system.results["plant"]["controller"]
    # held by the servo after the kill, off its brakes (not dropped onto them) ...
    assert after.any() and not log["braked"][after].all(), (ctl, t_kill, system.stop_requested_s)
    assert log["braked"][-1]  # then stopped safely: the plant last, on its brakes
    counts = _counts(tmp_path / "run.mcap")
    # (the run lasts the kill's 0.3 s and the hold's 0.5 s grace past the release: about
    # 160 torques at 200 Hz when idle, 98 once under a full test suite's load)
    assert counts["/rcs/torque"] > 50 and counts["/rcs/primitive_status"] > 10
    assert "/rcs/ball_state" not in counts  # the vision's own writes died with its node
    with RunReader(tmp_path / "run.mcap") as r:
        ends = [m for _, m in r.messages("/run/segment") if m["event"] == "end"]
    (end,) = ends
    assert [x["node"] for x in end["result"]["lost_nodes"]] == ["vision"]
    assert end["result"]["nodes"]["vision"] == ["vision", "world_model"]
