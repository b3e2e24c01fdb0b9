"""A deployment no stranger can drive: authentication and access control on Zenoh, and
the attacks of the issue, each while the arm holds (nothing may move)."""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jtservo.experiments.timing import ready_hold
from jtservo.rcs.network import (
    ATTACHMENT,
    Credentials,
    Endpoints,
    buffer_key,
    session_id,
)
from jtservo.rcs.store import LocalStore
from jtservo.record.reader import RunReader
from jtservo.record.writer import encode_ros2, pose_stamped
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.spatial import quat_from_matrix
from jtservo.system import SystemConfig
from jtservo.system.deployed import DeployedSystem
from jtservo.system.deployment import OPERATOR, Deployment
from jtservo.system.remote import SILENT_S, NotConnectedError, RemoteOperator
from jtservo.system.ros2 import GOAL_TOPIC, TOPICS, topic_key
from jtservo.system.security import access_control, make_credentials
from test_deployment import ROOT, deployment_file
from zenoh_helpers import free_port

SYSTEM = "k1607"


def test_credentials_are_private_and_one_per_node(tmp_path):
    dep = Deployment.load("loopback")
    files = make_credentials(dep, tmp_path / "credentials")
    assert set(files) == {"servo", "world", "primitive", OPERATOR, "ros2"}
    assert files[OPERATOR].name.startswith("operator")
    assert stat.S_IMODE(os.stat(tmp_path / "credentials").st_mode) == 0o700
    passwords = set()
    for user, path in files.items():
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        c = Credentials.load(path)
        assert c.user == user and len(c.password) >= 24
        assert c.dictionary_file is not None
        assert stat.S_IMODE(os.stat(c.dictionary_file).st_mode) == 0o600
        passwords.add(c.password)
    assert len(passwords) == 5


def test_the_access_control_list_denies_by_default_and_names_each_peer():
    dep = Deployment.load("loopback")
    acl = access_control(dep, "servo")
    assert acl["enabled"] and acl["default_permission"] == "deny"
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert set(subjects) == {"world", "primitive", OPERATOR, "ros2"}  # not itself
    # Peers that connect to the servo node were checked there: their user names count.
    assert subjects["world"]["usernames"] == ["world"]
    assert subjects[OPERATOR]["usernames"] == [OPERATOR]
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["put"]}
    assert buffer_key(SYSTEM, "gravity") in puts["world-puts"]
    assert buffer_key(SYSTEM, "servo_command") not in puts["world-puts"]
    assert set(puts["operator-puts"]) == {
        buffer_key(SYSTEM, "servo_command"),
        buffer_key(SYSTEM, "primitive_command"),
        buffer_key(SYSTEM, "reset"),  # a fault latch's reset
    }


def _record_bytes(name: str, values: dict) -> bytes:
    """A well-formed record of ``name``, as a node would publish it."""
    store = LocalStore(SystemConfig.load("realtime").schemas())
    store.write(name, values, 0.0)
    return store.read(name).raw().tobytes()


def _flood(session, keys: list[str], payloads: list[bytes], seconds: float) -> int:
    """Puts every payload on every key, again and again, for ``seconds``."""
    att = ATTACHMENT.pack(0, time.monotonic_ns(), 0)
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        for k in keys:
            for p in payloads:
                session.put(k, p, attachment=att)
                n += 1
        time.sleep(0.005)
    return n


def test_the_attacks_move_nothing(tmp_path):
    """While the arm holds on a deployment: a node with wrong credentials cannot join; a
    session without credentials floods every key; an authenticated node writes Servo
    commands it does not own; the operator's credentials write servo-level records.
    The tool moves less than 3 mm, and no attacker's write reaches a process."""
    dep = Deployment.load(deployment_file(tmp_path))
    creds_dir = tmp_path / "out" / "credentials"
    config = SystemConfig.load(_loaded_config(tmp_path))  # the flood loads 2 cores
    system = DeployedSystem(config, dep, credentials_dir=creds_dir, start_timeout_s=180.0)
    servo_ep = dep.node("servo").listen[0]
    every = [n.listen[0] for n in dep.nodes]
    names = [s.name for s in config.schemas()]
    p0, hold = ready_hold()
    away = ServoCommand.cartesian(
        p0 + np.array([0.0, 0.0, 0.1]), quat_from_matrix(hold.R_desired), FREE_SPACE
    )
    command = _record_bytes("servo_command", bufs.encode(away))
    torque = _record_bytes("torque", {"tau": np.full(7, 50.0)})
    system.start()
    attack: dict[str, object] = {}
    try:
        system.command(hold)
        system.run(1.5)
        t0 = system.now
        # 1. A node with the wrong password cannot join.
        wrong = Credentials("world", "not-the-password")
        s = Endpoints((), (servo_ep,)).open(credentials=wrong, zid=session_id(SYSTEM, "x1"))
        time.sleep(1.0)
        attack["wrong credentials: peers"] = len(s.info.peers_zid())
        s.close()
        # 2. No credentials at all: garbage and well-formed commands on every key.
        s = Endpoints((), tuple(every)).open()
        keys = [buffer_key(SYSTEM, n) for n in names] + [f"jtservo/{SYSTEM}/node/servo/control"]
        keys += [topic_key(t.topic, t.type_name) for t in TOPICS]  # and the ROS keys
        keys.append(topic_key(GOAL_TOPIC, "geometry_msgs/msg/PoseStamped"))
        goal = encode_ros2(
            "geometry_msgs/msg/PoseStamped",
            pose_stamped(0, "world", away.p_desired, quat_from_matrix(hold.R_desired)),
        )
        attack["no credentials: puts"] = _flood(s, keys, [b"garbage", command, goal], 2.0)
        attack["no credentials: peers"] = len(s.info.peers_zid())
        s.close()
        # 3. An authenticated node writes what it does not own.
        world = Credentials.load(creds_dir / "world.toml")
        s = Endpoints((), tuple(every)).open(credentials=world, zid=session_id(SYSTEM, "x2"))
        attack["world's credentials: puts"] = _flood(
            s, [buffer_key(SYSTEM, "servo_command"), buffer_key(SYSTEM, "torque")],
            [command, torque], 1.5,
        )  # fmt: skip
        s.close()
        # 4. The operator's credentials write servo-level records directly.
        op = Credentials.load(creds_dir / "operator.toml")
        s = Endpoints((), tuple(every)).open(credentials=op, zid=session_id(SYSTEM, "x3"))
        attack["operator's credentials: puts"] = _flood(
            s, [buffer_key(SYSTEM, n) for n in ("torque", "excmd", "joint_feedback", "gravity")],
            [torque, command], 1.5,
        )  # fmt: skip
        s.close()
        t1 = system.now
        system.run(0.3)
    finally:
        system.stop()
    assert attack["wrong credentials: peers"] == 0
    assert attack["no credentials: peers"] == 0
    log = system.plant_log()
    t, tool = log["t"], log["tool"]
    span = (t >= t0) & (t <= t1 + 0.3)
    moved = np.linalg.norm(tool[span] - tool[span][0], axis=1).max()
    assert moved < 0.003, (moved, attack)
    assert system.final["execution_fault"] == "none"
    servo_links = system.node_results["servo"]["links"]
    assert servo_links["servo_command"]["received"] == 1  # the operator's one hold
    assert servo_links["servo_command"]["malformed"] == 0  # no attacker's sample came in
    for node in ("world", "primitive"):
        for link in system.node_results[node]["links"].values():
            assert link["malformed"] == 0
    Path(tmp_path / "attacks.txt").write_text(repr(attack))


def _loaded_config(tmp_path: Path) -> Path:
    """The realtime preset with wider hold thresholds (0.5 s ages, a 0.4 s watchdog):
    these tests load this 2-core machine themselves (a flood, client processes), and a
    board stalled past the preset's 120 ms makes a safe hold, which is the real-time
    loop's problem (docs/results.md), not the security these tests are about."""
    config = tmp_path / "loaded.toml"
    text = (ROOT / "src/jtservo/system/data/realtime.toml").read_text()
    text = text.replace("watchdog_s = 0.1", "watchdog_s = 0.4")
    for key in ("max_feedback_age_s", "max_kinematics_age_s", "max_excmd_age_s"):
        text = re.sub(rf"{key} = [0-9.]+", f"{key} = 0.5", text)
    config.write_text(text.replace('name = "realtime"', 'name = "realtime-loaded"'))
    return config


def _nice() -> None:
    os.nice(19)


def _wait_running(deployment: Path, ros2_credentials: Path, samples: int) -> None:
    """Waits until the servo node has published ``samples`` joint states (2 s at
    200 Hz): the deployment is up and past its start."""
    dep = Deployment.load(deployment)
    while not ros2_credentials.exists():
        time.sleep(0.2)
    seen: list[int] = []
    s = Endpoints((), (dep.node("servo").listen[0],)).open(
        credentials=Credentials.load(ros2_credentials)
    )
    key = topic_key("/joint_states", "sensor_msgs/msg/JointState")
    sub = s.declare_subscriber(key, lambda _: seen.append(1))
    deadline = time.monotonic() + 180.0
    while len(seen) < samples and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    s.close()
    assert len(seen) >= samples, "the deployment did not start"


def test_a_remote_operator_moves_the_arm_with_the_credentials_and_not_without(tmp_path):
    """`jtservo run --realtime --deployment D --listen EP` holds the arm; `jtservo move
    --connect EP --credentials operator.toml --offset 0 0 0.05` moves it 5 cm and exits
    0; with wrong credentials it exits non-zero and nothing moves."""
    path = deployment_file(tmp_path)
    out = tmp_path / "out"
    listen = f"tcp/127.0.0.1:{free_port()}"
    # Wider hold thresholds than the realtime preset's: on this 2-core machine the
    # servo node's boards stalled for more than 120 ms in 2 of 5 runs while the clients
    # below started beside them (a safe hold, and then no move): a real-time problem
    # of its own (docs/results.md), not this test's subject.
    # 45 s: the three clients below take about 20 s here after the start, and a CI run
    # 1.5 times slower ended a 30 s run during the last motion (the arm 13 mm short).
    config = _loaded_config(tmp_path)
    run = subprocess.Popen(
        [sys.executable, "-m", "jtservo", "run", "--realtime", "--deployment", str(path),
         "--config", str(config),
         "--listen", listen, "--duration", "45", "--out", str(out), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        creds = out / "credentials" / "operator.toml"
        bad = tmp_path / "operator_wrong.toml"
        Credentials("operator", "wrong", None).save(bad)

        def move(credentials: Path) -> subprocess.CompletedProcess[str]:
            # A remote operator belongs on another host: here it shares 2 cores with a
            # real-time deployment, whose 100 ms watchdog it must not starve (it did
            # once, at normal priority, while it started: a safe hold, and no move).
            return subprocess.run(
                [sys.executable, "-m", "jtservo", "move", "--connect", listen,
                 "--deployment", str(path), "--credentials", str(credentials),
                 "--offset", "0", "0", "0.05", "--json"],
                capture_output=True, text=True, timeout=120, preexec_fn=_nice,
            )  # fmt: skip

        _wait_running(path, out / "credentials" / "ros2.toml", 400)
        refused = move(bad)
        good = move(creds)
        task = tmp_path / "back.toml"
        task.write_text(
            'name = "back down"\n[[step]]\ntype = "move"\noffset = [0.0, 0.0, -0.05]\n'
            'duration_s = 1.5\n[[step]]\ntype = "dwell"\nduration_s = 0.3\n'
        )
        back = subprocess.run(
            [sys.executable, "-m", "jtservo", "run", str(task), "--connect", listen,
             "--deployment", str(path), "--credentials", str(creds), "--json"],
            capture_output=True, text=True, timeout=120, preexec_fn=_nice,
        )  # fmt: skip
        stdout, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, stderr[-1500:]
    s = json.loads(stdout)
    held = (s["controller"], s["execution_fault"])
    assert refused.returncode != 0 and "Traceback" not in refused.stderr
    assert good.returncode == 0, good.stderr[-1500:]
    (step,) = json.loads(good.stdout)["steps"]
    assert step["error_at_end_mm"] < 5.0, held
    # A task file the same way: back down to the held pose.
    assert back.returncode == 0, back.stderr[-1500:]
    steps = json.loads(back.stdout)["steps"]
    assert [x["type"] for x in steps] == ["move", "dwell"]
    assert steps[0]["error_at_end_mm"] < 5.0, (held, s["hold_error_final_mm"], steps)
    # The running system's truth: no fault, and the tool back where it held.
    assert s["execution_fault"] == "none"
    assert s["hold_error_final_mm"] < 5.0
    # Its record holds the remote's two motions, as the operator's own commands.
    assert s["network"]["remote_commands"] == {"relayed": 2, "malformed": 0}
    with RunReader(out / "run.mcap") as r:
        cmds = r.record_arrays("/rcs/primitive_command")
    assert len(cmds["seq"]) == 2
    assert np.allclose(np.diff(cmds["p_goal"], axis=0), [[0.0, 0.0, -0.05]], atol=1e-3)


def test_a_remote_operator_stops_waiting_when_the_running_system_goes_silent():
    """A remote motion outlasting the running system (its --duration ended, or the link
    was lost) must not be reported as done from the last feedback heard: the remote's
    wait raises once the joint feedback is older than the links' lease. (A CI run
    exited 0 with the arm 13 mm from the goal, the system having stopped mid-motion.)"""
    op = RemoteOperator(
        Deployment.load("loopback"), ("tcp/127.0.0.1:9",), Credentials("operator", "x", None)
    )
    # As start() leaves it, without the network: the store its subscribers fill.
    op.store = LocalStore(op.config.schemas(), op.clock.domain)  # type: ignore[assignment]
    heard = {"q": np.zeros(7), "qd": np.zeros(7), "state": 0}
    op.store.write("joint_feedback", heard, op.now - 0.2)
    op.run(0.01)  # heard 0.2 s ago: waiting goes on
    op.store.write("joint_feedback", heard, op.now - SILENT_S - 0.1)
    with pytest.raises(NotConnectedError, match="went silent"):
        op.run(0.01)
    op.store = None


def test_a_node_needs_its_own_credentials(tmp_path):
    files = make_credentials(Deployment.load("loopback"), tmp_path / "credentials")
    base = [sys.executable, "-m", "jtservo", "node", "--deployment", "loopback"]
    r = subprocess.run([*base, "--node", "world"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--credentials" in r.stderr  # none: refused
    r = subprocess.run(
        [*base, "--node", "world", "--credentials", str(files["servo"])],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "servo" in r.stderr and "Traceback" not in r.stderr
