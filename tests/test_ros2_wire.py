"""ROS 2 on the wire: the arm's state as rmw_zenoh publishes it, read back from a plain
Zenoh subscriber on the ROS keys and decoded by an independent decoder (rosbags)."""

from __future__ import annotations

import json
import struct
import threading
import time

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from jtservo.exceptions import InvalidInputError
from jtservo.experiments.scenes import scene_named
from jtservo.primitive import buffers as pb
from jtservo.primitive.motion import Motion
from jtservo.primitive.runner import Operator
from jtservo.rcs.exceptions import RcsError
from jtservo.rcs.network import ATTACHMENT, Credentials, Endpoints, remote_key, session_id
from jtservo.rcs.store import LocalStore
from jtservo.record.reader import decode_ros2
from jtservo.spatial import quat_from_matrix
from jtservo.system import SystemConfig
from jtservo.system.deployed import DeployedSystem
from jtservo.system.deployment import Deployment
from jtservo.system.ros2 import (
    GOAL_TOPIC,
    SERVO_TOPICS,
    TOPICS,
    TYPE_HASHES,
    GoalPolicy,
    attachment,
    dds_type_name,
    goal_motion,
    graph_key,
    topic_key,
)
from jtservo.system.security import REMOTE
from test_deployment import _hold, deployment_file
from test_security import _loaded_config
from zenoh_helpers import free_port

STORE = get_typestore(Stores.ROS2_JAZZY)


def test_the_type_hashes_are_rosbags_rihs01():
    for type_name, h in TYPE_HASHES.items():
        assert STORE.hash_rihs01(type_name) == h


def test_the_keys_and_the_attachment_are_rmw_zenohs():
    key = topic_key("/joint_states", "sensor_msgs/msg/JointState")
    h = TYPE_HASHES["sensor_msgs/msg/JointState"]
    assert key == f"0/joint_states/sensor_msgs::msg::dds_::JointState_/{h}"
    assert (
        dds_type_name("geometry_msgs/msg/PoseStamped") == "geometry_msgs::msg::dds_::PoseStamped_"
    )
    gid = bytes(range(16))
    assert attachment(7, 123_456_789, gid) == struct.pack("<qq16s", 7, 123_456_789, gid)


def test_a_running_deployment_publishes_its_state_on_the_ros_keys(tmp_path):
    dep = Deployment.load(deployment_file(tmp_path))
    creds = tmp_path / "credentials"
    system = DeployedSystem(
        SystemConfig.load("realtime"), dep, credentials_dir=creds, start_timeout_s=180.0
    )
    got: dict[str, list[tuple[bytes, bytes]]] = {t.topic: [] for t in TOPICS}
    lock = threading.Lock()
    system.start()
    try:
        _hold(system)
        # A plain Zenoh session (with the ROS 2 consumers' credentials: strangers are
        # kept out) subscribing to the ROS keys, as a ROS 2 node on rmw_zenoh does.
        sub = Endpoints((), (dep.node("servo").listen[0],)).open(
            credentials=Credentials.load(creds / "ros2.toml")
        )
        subs = []
        for t in TOPICS:

            def take(sample, topic=t.topic):
                with lock:
                    got[topic].append((sample.payload.to_bytes(), sample.attachment.to_bytes()))

            subs.append(sub.declare_subscriber(topic_key(t.topic, t.type_name), take))
        system.run(2.0)
        # ROS 2's graph, as rmw_zenoh's graph cache asks for it
        tokens = [str(r.ok.key_expr) for r in sub.liveliness().get(graph_key(), timeout=5.0)]
        sub.close()
    finally:
        system.stop()
    js = got["/joint_states"]
    assert len(js) > 100  # the joint feedback at 200 Hz, for 2 s
    seqs = []
    for payload, att in js:
        msg = STORE.deserialize_cdr(payload, "sensor_msgs/msg/JointState")
        assert list(msg.name) == [f"joint{i}" for i in range(1, 8)]
        assert len(msg.position) == 7 and np.all(np.isfinite(msg.position))
        seq, ts, _ = struct.unpack("<qq16s", att)
        assert ts == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        seqs.append(seq)
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    q_end = STORE.deserialize_cdr(js[-1][0], "sensor_msgs/msg/JointState").position
    assert np.allclose(q_end, system.plant_log()["q"][-1], atol=0.02)  # the arm's joints
    poses = got["/tool_pose"]
    assert len(poses) > 100
    pose = STORE.deserialize_cdr(poses[-1][0], "geometry_msgs/msg/PoseStamped")
    p = np.array([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z])
    assert np.linalg.norm(p - system.plant_log()["tool"][-1]) < 0.01
    assert pose.header.frame_id == "world"
    assert got["/ft_sensor"] == []  # no sensor without the table
    graph = [_parse_token(k) for k in tokens]
    (node,) = [g for g in graph if g["entity"] == "NN"]
    assert node["node"] == "jtservo_servo" and node["namespace"] == "/"
    pubs = {g["topic"]: g for g in graph if g["entity"] == "MP"}
    assert set(pubs) == {"/joint_states", "/tool_pose"}
    for t in TOPICS[:2]:  # the token names the data key's type and hash
        g = pubs[t.topic]
        assert (g["zid"], g["node"]) == (node["zid"], "jtservo_servo")
        assert topic_key(t.topic, t.type_name) == f"0/{t.topic[1:]}/{g['type']}/{g['hash']}"
    assert set(SERVO_TOPICS) == {"/joint_states", "/tool_pose"}


def _parse_token(key: str) -> dict:
    """An rmw_zenoh liveliness token read as rmw_zenoh's graph cache reads it (its
    liveliness_utils: '/'-separated parts, none empty; a topic's QoS in 6 ':'-parts of
    2, 2, 2 and 3 ','-parts; '%' for '/' in names)."""
    parts = key.split("/")
    assert parts[0] == "@ros2_lv" and all(parts), key
    out = dict(zip(("domain", "zid", "nid", "id", "entity"), parts[1:6], strict=True))
    out |= {
        "enclave": parts[6].replace("%", "/"),
        "namespace": parts[7].replace("%", "/"),
        "node": parts[8].replace("%", "/"),
    }
    if out["entity"] == "NN":
        assert len(parts) == 9, key
        return out
    assert out["entity"] in ("MP", "MS", "SS", "SC") and len(parts) == 13, key
    qos = parts[12].split(":")
    assert [len(q.split(",")) for q in qos] == [1, 1, 2, 2, 2, 3], parts[12]
    return out | {"topic": parts[9].replace("%", "/"), "type": parts[10], "hash": parts[11]}


# -- /jtservo/goal ------------------------------------------------------------------------


def _goal_msg(p, quat_xyzw, frame="world") -> dict:
    """rosbags' bytes of a goal, decoded by the records' decoder."""
    return decode_ros2("geometry_msgs/msg/PoseStamped", _pose_cdr(p, quat_xyzw, frame))


def test_a_goal_message_becomes_a_checked_move_from_the_pose_now():
    p0 = np.array([0.7, 0.0, 0.5])
    R0 = np.diag([1.0, -1.0, -1.0])  # a half turn about x: (w, x, y, z) = (0, 1, 0, 0)
    # ROS's (x, y, z, w) order taken into jtservo's (w, x, y, z)
    m = goal_motion(_goal_msg(p0 + [0.0, 0.0, 0.2], (1.0, 0.0, 0.0, 0.0)), p0, R0)
    assert np.allclose(m.p_world_goal, p0 + [0.0, 0.0, 0.2])
    assert np.allclose(np.abs(m.quat_world_goal), [0.0, 1.0, 0.0, 0.0])
    assert m.duration_s == pytest.approx(0.2 / GoalPolicy().speed_m_s)  # 4 s at 5 cm/s
    assert m.contact is None  # free space
    short = goal_motion(_goal_msg(p0 + [0.01, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0)), p0, R0)
    assert short.duration_s == GoalPolicy().min_duration_s
    # a half turn about z on top: the turn sets the time (π at 0.25 rad/s)
    turn = goal_motion(_goal_msg(p0, (0.0, 1.0, 0.0, 0.0)), p0, R0)
    assert turn.duration_s == pytest.approx(np.pi / GoalPolicy().rate_rad_s, rel=1e-6)
    bad = {
        "header.frame_id": _goal_msg(p0, (1.0, 0.0, 0.0, 0.0), frame="base_link"),
        "pose.position": _goal_msg([np.inf, 0.0, 0.5], (1.0, 0.0, 0.0, 0.0)),
        "pose.orientation": _goal_msg(p0, (0.0, 0.0, 0.0, 0.0)),
    }
    for field, msg in bad.items():
        with pytest.raises(InvalidInputError) as e:
            goal_motion(msg, p0, R0)
        assert e.value.field == field
    with pytest.raises(InvalidInputError):  # ±5 m: a goal in millimetres
        goal_motion(_goal_msg([700.0, 0.0, 500.0], (1.0, 0.0, 0.0, 0.0)), p0, R0)


def _pose_cdr(p, quat_xyzw, frame: str = "world") -> bytes:
    """A PoseStamped's CDR from rosbags' own encoder (not jtservo's)."""
    T = STORE.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=frame
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=quat_xyzw[0], y=quat_xyzw[1], z=quat_xyzw[2], w=quat_xyzw[3]
            ),
        ),
    )
    return bytes(STORE.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_a_goal_on_jtservo_goal_moves_the_arm_only_from_the_operator_and_only_when_good(
    tmp_path,
):
    """While the arm holds on a deployment whose operator listens: goals on the ROS key
    from a session without credentials, with the ROS 2 consumers' (subscribe only) and
    with a node's are never taken; the operator's malformed, unreachable or misframed
    goals are refused and logged; neither moves the tool 3 mm. Then one good goal 5 cm
    up moves it there, and a second one while it runs is refused."""
    dep = Deployment.load(deployment_file(tmp_path))
    creds = tmp_path / "credentials"
    listen = f"tcp/127.0.0.1:{free_port()}"
    system = DeployedSystem(
        SystemConfig.load(_loaded_config(tmp_path)),  # the attackers load the 2 cores
        dep,
        credentials_dir=creds,
        listen=(listen,),
        start_timeout_s=180.0,
    )
    key = topic_key(GOAL_TOPIC, "geometry_msgs/msg/PoseStamped")
    gid = bytes(16)
    system.start()
    try:
        p0 = _hold(system)
        system.run(1.5)
        R0 = system.read("cartesian_feedback")["R"].copy()
        w, x, y, z = quat_from_matrix(R0)
        quat = (x, y, z, w)
        up = p0 + np.array([0.0, 0.0, 0.05])
        good = _pose_cdr(up, quat)
        local = LocalStore(system.config.schemas())
        values = {"kind": pb.KINDS.index("cartesian"), "p_goal": up, "R_goal": R0}
        values |= {"motion_id": 99, "duration_s": 1.0}
        local.write("primitive_command", values, 0.0)
        command = local.read("primitive_command").raw().tobytes()
        t0 = system.now
        # Strangers, the subscribe-only user and a node: their goals never arrive.
        with pytest.raises(RcsError):  # a client without credentials is not let in
            Endpoints((), (listen,), mode="client").open()
        for who in (None, "ros2", "world"):
            c = None if who is None else Credentials.load(creds / f"{who}.toml")
            # (a peer without credentials opens, alone, and puts anyway)
            s = Endpoints((), (listen,), mode="peer" if who is None else "client").open(
                credentials=c
            )
            pub = s.declare_publisher(key)
            for i in range(20):
                pub.put(good, attachment=attachment(i + 1, 0, gid))
                pub.put(b"garbage")
                # and a well-formed Primitive command, as a remote operator sends it
                s.put(
                    remote_key(dep.system, "primitive_command"),
                    command,
                    attachment=ATTACHMENT.pack(0, 0, 0),
                )
                time.sleep(0.02)
            s.close()
        system.run(0.5)
        assert system.goals is not None and system.goals.log.entries == []
        # The operator's credentials, bad goals: each refused, with its reason.
        op = Endpoints((), (listen,), mode="client").open(
            credentials=Credentials.load(creds / "operator.toml")
        )
        pub = op.declare_publisher(key)
        # The graph through the operator: the goal's subscription, and the nodes' topics
        graph = [
            _parse_token(str(r.ok.key_expr)) for r in op.liveliness().get(graph_key(), timeout=5.0)
        ]
        # (the remote key is the remote operator's, with its Zenoh id: garbage there is
        # dropped by the relay; with another Zenoh id, by the access-control list)
        op.put(
            remote_key(dep.system, "primitive_command"),
            command,
            attachment=ATTACHMENT.pack(0, 0, 0),
        )
        remote = Endpoints((), (listen,), mode="client").open(
            credentials=Credentials.load(creds / "operator.toml"),
            zid=session_id(dep.system, REMOTE),
        )
        remote.put(remote_key(dep.system, "primitive_command"), b"garbage")
        remote.close()
        bad = [
            b"garbage",
            _pose_cdr([float("nan"), 0.0, 1.0], quat),
            _pose_cdr(p0 + np.array([1.5, 0.0, 0.0]), quat),  # out of reach
            _pose_cdr(up, quat, frame="base_link"),
            _pose_cdr(up, (0.0, 0.0, 0.0, 0.5)),  # not a unit quaternion
        ]
        for i, data in enumerate(bad):
            pub.put(data, attachment=attachment(i + 1, 0, gid))
            system.run(0.3)
        t1 = system.now
        refused = list(system.goals.log.entries)
        # A good goal, then another while it runs.
        pub.put(good, attachment=attachment(10, 0, gid))
        system.run(0.3)
        pub.put(_pose_cdr(p0, quat), attachment=attachment(11, 0, gid))
        system.run(3.0)
        op.close()
        log = system.goals.log.summary()
    finally:
        system.stop()
    assert len(refused) == len(bad) and not any(e["accepted"] for e in refused), refused
    why = [e["why"] for e in refused]
    assert "not CDR" in why[0]
    assert "pose.position" in why[1]
    assert why[2].startswith("pose.position") and "reach" in why[2], why[2]
    assert "frame_id" in why[3]
    assert "pose.orientation" in why[4]
    assert [e["seq"] for e in refused] == [1, 2, 3, 4, 5]  # from the rmw_zenoh attachment
    ok, busy = log["goals"][-2:]
    assert ok["accepted"] and ok["position_m"] == pytest.approx(up.tolist(), abs=1e-6)
    assert not busy["accepted"] and "busy" in busy["why"]
    plant = system.plant_log()
    t, tool = plant["t"], plant["tool"]
    span = (t >= t0) & (t <= t1)
    moved = np.linalg.norm(tool[span] - tool[span][0], axis=1).max()
    assert moved < 0.003, moved
    assert np.linalg.norm(tool[-1] - up) < 0.005  # the good goal: 5 cm up
    assert system.final["execution_fault"] == "none"
    assert system.remote_summary == {"relayed": 0, "malformed": 1}
    seen = {(g["entity"], g["node"], g.get("topic")) for g in graph}
    assert ("MS", "jtservo_operator", GOAL_TOPIC) in seen
    assert ("MP", "jtservo_servo", "/joint_states") in seen  # relayed by the operator
    # What happened, for docs/results.md (pytest --basetemp=DIR keeps it).
    (tmp_path / "goals.json").write_text(
        json.dumps({"goals": log, "moved_mm": moved * 1e3, "relay": system.remote_summary})
    )


def test_the_force_sensor_is_on_ft_sensor_where_the_scene_has_it(tmp_path):
    """With the table and its force/torque sensor, the plant's node publishes
    /ft_sensor (WrenchStamped, the sensor's frame, every controller tick): no force
    while the arm holds above the plate, the tool's push once it presses on it."""
    dep = Deployment.load(deployment_file(tmp_path))
    system = DeployedSystem(
        SystemConfig.load("realtime"),
        dep,
        credentials_dir=tmp_path / "credentials",
        scene=scene_named("table"),
        start_timeout_s=180.0,
    )
    got: list[tuple[float, bytes]] = []
    system.start()
    try:
        p0 = _hold(system)
        sub = Endpoints((), (dep.node("servo").listen[0],)).open(
            credentials=Credentials.load(tmp_path / "credentials" / "ros2.toml")
        )
        key = topic_key("/ft_sensor", "geometry_msgs/msg/WrenchStamped")
        s = sub.declare_subscriber(key, lambda x: got.append((system.now, x.payload.to_bytes())))
        system.run(1.0)
        t_free = system.now
        quat = quat_from_matrix(system.read("cartesian_feedback")["R"].copy())
        Operator(system).execute(Motion(p0 - np.array([0.0, 0.0, 0.12]), quat, 2.0, "table"))
        system.run(1.0)
        s.undeclare()
        sub.close()
    finally:
        system.stop()
    assert len(got) > 400  # 400 Hz for more than 4 s
    msgs = [(t, STORE.deserialize_cdr(b, "geometry_msgs/msg/WrenchStamped")) for t, b in got]
    assert {m.header.frame_id for _, m in msgs} == {"ft_sensor"}
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs]
    assert stamps == sorted(stamps)
    force = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in msgs])
    t = np.array([t for t, _ in msgs])
    assert np.all(np.isfinite(force))
    assert np.abs(force[t < t_free]).max() < 0.5  # nothing touches the plate
    pressed = np.linalg.norm(force[t > t[-1] - 0.5], axis=1)
    assert pressed.min() > 2.0, pressed.min()  # the tool pushes on it
