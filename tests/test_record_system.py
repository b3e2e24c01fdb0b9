"""A simulated system's run record: every common-memory buffer's writes as a channel with
its schema and the right count, the standard ROS 2 views, the plant's truth, the trace;
and a catch trial's camera frames."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from jtservo.experiments.timing import ready_hold
from jtservo.record.reader import RunReader
from jtservo.record.system import RunRecord, recording
from jtservo.sim.plant import Plant, real_arm
from jtservo.system import LockstepSystem, SystemConfig


@pytest.fixture(scope="module")
def hold_record(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    config = SystemConfig.load("seed")
    system = LockstepSystem(config, Plant(real_arm(), config.rcs.step_s))
    writes: Counter[str] = Counter()
    last: dict[str, np.ndarray] = {}

    def count(name: str, rec: np.ndarray) -> None:
        writes[name] += 1
        last[name] = rec.copy()

    system.store.taps.append(count)
    record = RunRecord(path, "test", ["jtservo", "test"])
    record.add_config("config", config.table)
    _, cmd = ready_hold()
    with recording(record, system, "hold", "hold", {"what": "ready hold"}) as rec:
        system.command(cmd)
        system.run(0.3)
        rec.result["ok"] = True
    record.close()
    assert system.log is not None
    return RunReader(path), writes, last, system


def test_every_buffer_written_is_a_record_channel_with_its_count(hold_record):
    from jtservo.record.schemas import record_type_name

    reader, writes, _, system = hold_record
    topics = reader.topics()
    assert len(writes) >= 12  # the Servo Level's buffers and the link's
    for name, n in writes.items():
        info = topics[f"/rcs/{name}"]
        assert info.count == n, name
        assert (info.schema_name, info.schema_encoding, info.message_encoding) == (
            record_type_name(system.store.schemas[name]),
            "ros2msg",
            "cdr",
        )
    never = set(system.store.schemas) - set(writes)
    assert not any(f"/rcs/{n}" in topics for n in never)


def test_standard_views_use_ros2_types_with_the_buffers_counts(hold_record):
    reader, writes, _, system = hold_record
    topics = reader.topics()
    views = {
        "/joint_states": ("sensor_msgs/msg/JointState", writes["joint_feedback"]),
        "/joint_torque_command": ("sensor_msgs/msg/JointState", writes["torque"]),
        "/tool_pose": ("geometry_msgs/msg/PoseStamped", writes["cartesian_feedback"]),
        "/goal_pose": ("geometry_msgs/msg/PoseStamped", writes["excmd"]),
        "/truth/joint_states": ("sensor_msgs/msg/JointState", len(system.log.t)),
        "/truth/tool": ("geometry_msgs/msg/PointStamped", len(system.log.t)),
    }
    for topic, (schema, n) in views.items():
        info = topics[topic]
        assert (info.schema_name, info.schema_encoding, info.message_encoding) == (
            schema,
            "ros2msg",
            "cdr",
        ), topic
        assert info.count == n > 0, topic


def test_the_values_are_the_buffers_own(hold_record):
    reader, _, last, system = hold_record
    jf = reader.record_arrays("/rcs/joint_feedback")
    assert np.array_equal(jf["q"][-1], last["joint_feedback"]["q"][0])
    assert jf["seq"][-1] == last["joint_feedback"]["seq"][0]
    js = reader.ros2_arrays("/joint_states")
    assert np.array_equal(js["position"][-1], last["joint_feedback"]["q"][0])
    tq = reader.ros2_arrays("/joint_torque_command")
    assert np.array_equal(tq["effort"][-1], last["torque"]["tau"][0])
    pose = reader.ros2_arrays("/tool_pose")
    assert np.allclose(pose["p"][-1], last["cartesian_feedback"]["p"][0])
    assert np.isclose(np.linalg.norm(pose["quat_wxyz"][-1]), 1.0)
    truth = reader.ros2_arrays("/truth/tool")
    assert np.allclose(truth["p"], np.asarray(system.log.tool))


def test_the_trace_segments_metadata_and_config_are_kept(hold_record):
    reader, _, _, system = hold_record
    n = sum(len(m["t_ns"]) for _, m in reader.messages("/rcs/trace"))
    assert n == len(system.trace.events)
    seg = [m for _, m in reader.messages("/run/segment")]
    assert [(m["event"], m["name"], m["kind"]) for m in seg] == [
        ("begin", "hold", "hold"),
        ("end", "hold", "hold"),
    ]
    assert seg[1]["result"]["ok"] is True
    assert seg[1]["result"]["processors"]["execution"] == "board2"
    meta = reader.metadata()
    assert meta["run"]["command"] == "test"
    assert len(json.loads(meta["arm"]["torque_limits_Nm"])) == 7
    att = reader.attachments()
    assert "config.json" in att
    kept = json.loads(att["config_hold.json"])
    assert kept["source"] == "preset 'seed'" and kept["describe"]["servo_period_ms"] == 5.0


@pytest.mark.slow
def test_a_catch_trial_records_its_camera_frames_and_paths(tmp_path):
    from jtservo.experiments.catch import CatchSettings, run_trial

    path = tmp_path / "trial.mcap"
    result = run_trial(CatchSettings(record_file=str(path)), 0, 0)
    reader = RunReader(path)
    topics = reader.topics()
    pairs = topics["/rcs/camera_pair"].count
    assert pairs > 10
    for cam in ("/camera/image_a", "/camera/image_b"):
        info = topics[cam]
        assert (info.schema_name, info.count) == ("sensor_msgs/msg/CompressedImage", pairs)
    frames = [m for _, m in reader.messages("/camera/image_a")]
    assert frames[0]["format"] == "png"
    img = frames[len(frames) // 2]["image"]
    assert img.dtype == np.uint8 and img.shape == (240, 240) and img.std() > 0
    ball = reader.ros2_arrays("/truth/ball")
    assert len(ball["stamp"]) > 100 and ball["stamp"][-1] <= result.sim_s + 1e-9
    assert topics["/ball"].count > 5  # the Ball World Model's valid updates


@pytest.mark.slow
def test_a_real_time_run_records_every_os_processs_writes(tmp_path):
    from jtservo.experiments.timing import realtime_hold

    record = RunRecord(tmp_path / "run.mcap", "test")
    out = realtime_hold(SystemConfig.load("realtime"), 1.5, "fork", settle_s=0.5, record=record)
    record.close()
    reader = RunReader(tmp_path / "run.mcap")
    topics = reader.topics()
    # Written in the boards' processes, the plant's (the link) and this one (the command).
    for name in ("joint_feedback", "excmd", "torque", "nullspace", "link_feedback"):
        assert topics[f"/rcs/{name}"].count > 100, name
    assert topics["/rcs/servo_command"].count == 1
    assert topics["/joint_states"].count == topics["/rcs/joint_feedback"].count
    assert out["applied_torques"] > 100
    assert not list(tmp_path.glob(".realtime-*"))  # the parts were merged and removed
    fb = reader.record_arrays("/rcs/joint_feedback")
    assert np.all(np.diff(fb["stamp"]) > 0) and fb["stamp"][-1] < 1.6
