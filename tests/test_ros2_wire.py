"""ROS 2 on the wire: the arm's state as rmw_zenoh publishes it, read back from a plain
Zenoh subscriber on the ROS keys and decoded by an independent decoder (rosbags)."""

from __future__ import annotations

import struct
import threading

import numpy as np
from rosbags.typesys import Stores, get_typestore

from jtservo.rcs.network import Credentials, Endpoints
from jtservo.system import SystemConfig
from jtservo.system.deployed import DeployedSystem
from jtservo.system.deployment import Deployment
from jtservo.system.ros2 import TOPICS, TYPE_HASHES, attachment, dds_type_name, topic_key
from test_deployment import _hold, deployment_file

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
