"""Run records in MCAP: what is written reads back, and third-party readers see it too."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from jtservo.exceptions import InvalidInputError, ShapeError
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.record import (
    COMPRESSED_IMAGE,
    JOINT_STATE,
    POINT_STAMPED,
    POSE_STAMPED,
    ROS2_MSGDEFS,
    WRENCH_STAMPED,
    RecordError,
    RunReader,
    RunWriter,
    joint_state,
    json_schema,
    point_stamped,
    pose_stamped,
    wrench_stamped,
)
from jtservo.record.writer import _RecordEncoder
from jtservo.servo.buffers import JOINT_FEEDBACK, SERVO_COMMAND

NS = 1_000_000_000
JOINTS = tuple(f"joint{i}" for i in range(1, 8))
#: u1 arrays, i8 scalars and arrays, and an f8 scalar: every kind and rank
MIXED = RecordSchema(
    "mixed",
    (
        Field("flags", (2, 3), "u1", "bit flags"),
        Field("count", (), "i8", "a signed count"),
        Field("counts", (3,), "i8", "encoder counts"),
        Field("x", (), "f8", "m"),
    ),
    "a record of every field kind",
)


def _record(schema: RecordSchema, seq: int, stamp: float, **values: Any) -> np.ndarray:
    rec = np.zeros(1, dtype=schema.dtype)
    rec["seq"], rec["stamp"], rec["t_sample"] = seq, stamp, values.pop("t_sample", math.nan)
    schema.pack(rec, values)
    return rec


def _feedback(i: int) -> np.ndarray:
    q = np.linspace(-1.0, 1.0, 7) + 1e-3 * i
    qd = np.full(7, 0.1 * i)
    qd[3] = math.nan if i == 1 else qd[3]  # NaN survives as NaN
    return _record(JOINT_FEEDBACK, i + 1, i * 1e-3, t_sample=i * 1e-3, q=q, qd=qd, state=i % 3)


def _command(i: int) -> np.ndarray:
    Kp = np.zeros((7, 7))
    Kp[:6, :6] = np.diag([1000.0, 1000.0, 1000.0, 50.0, 50.0, 50.0 + i])
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    v = np.array([0.1, -0.0, math.inf, -math.inf, 5e-324, 1.7976931348623157e308])
    return _record(
        SERVO_COMMAND,
        i + 1,
        0.01 * i,
        mode=i % 2,
        n=6,
        Kp=Kp,
        Kv=0.1 * Kp,
        p_desired=[0.5, 0.2 + i / 3, 0.3],
        R_desired=R,
        v_desired=v,
        elbow=[0.25, -0.0],
        q_desired=np.arange(7) / 7,
        qd_desired=np.zeros(7),
        R_world_object=np.eye(3),
        p_world_object=[0.0, 0.0, -1e-300],
    )


def _mixed(i: int) -> np.ndarray:
    flags = np.array([[0, 1, 255], [i, 2 * i, 3]], dtype=np.uint8)
    return _record(MIXED, i + 1, 0.5 * i, flags=flags, count=-(2**62) + i, counts=[-i, 0, i], x=i)


def _image(i: int) -> np.ndarray:
    img = np.arange(24 * 32, dtype=np.int64).reshape(24, 32)
    return ((img * (i + 1)) % 256).astype(np.uint8)


def _expected(recs: list[np.ndarray]) -> np.ndarray:
    """What the file gives back: the records as they were (CDR is their bytes: NaN, ±inf
    and the sign of zero kept)."""
    return np.concatenate(recs)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal values, NaN where NaN, and the sign of zero kept."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
        return False
    return a.dtype.kind != "f" or bool(np.all(np.signbit(a) == np.signbit(b)))


def _write_run(path: Path, n: int = 4) -> dict[str, list[Any]]:
    """A run of every channel kind; returns what was written, by topic."""
    written: dict[str, list[Any]] = {}
    with RunWriter(path, chunk_bytes=4096) as w:  # small chunks: several of them
        for i in range(n):
            t = i * 1_000_000
            for topic, schema, rec in (
                ("/rcs/joint_feedback", JOINT_FEEDBACK, _feedback(i)),
                ("/rcs/servo_command", SERVO_COMMAND, _command(i)),
                ("/rcs/mixed", MIXED, _mixed(i)),
            ):
                w.write_record(topic, schema, rec, t)
                written.setdefault(topic, []).append(rec)
            q = np.linspace(0.0, 1.0, 7) * i
            msgs = {
                "/joint_states": (
                    JOINT_STATE,
                    joint_state(t, JOINTS, position=q, velocity=-q, effort=2 * q),
                ),
                "/tool_pose": (
                    POSE_STAMPED,
                    pose_stamped(t, "world", [0.1, 0.2, 0.3 + i], [0.5, -0.5, 0.5, -0.5]),
                ),
                "/ball": (POINT_STAMPED, point_stamped(t, "world", [i, -1.0, 2.5])),
                "/ft_sensor": (
                    WRENCH_STAMPED,
                    wrench_stamped(t, "ft_sensor", [1.0, 2.0, 3.0 + i], [-0.1, -0.2, -0.3]),
                ),
            }
            for topic, (type_name, msg) in msgs.items():
                w.write_ros2(topic, type_name, msg, t)
                written.setdefault(topic, []).append(msg)
            w.write_image("/camera/image_a", _image(i), t - 500, "camera", t)
            written.setdefault("/camera/image_a", []).append(_image(i))
            w.write_json(
                "/run/segment",
                "jtservo/Event",
                {"type": "object", "properties": {"v": {"type": ["number", "null"]}}},
                {"v": math.nan if i == 2 else np.float64(i) / 4, "i": np.int64(i)},
                t,
            )
            written.setdefault("/run/segment", []).append(i)
        w.add_metadata("run", {"command": "test", "argv": "[]"})
        w.add_attachment("gains.toml", "application/toml", b"[gains]\nKp = 1\n", 5)
        assert w.counts == {topic: n for topic in written}
    return written


@pytest.fixture(scope="module")
def run_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[Any]]]:
    path = tmp_path_factory.mktemp("record") / "run.mcap"
    return path, _write_run(path)


# --- the JSON Schema ----------------------------------------------------------------


def test_json_schema_follows_the_typed_schema() -> None:
    js = json_schema(SERVO_COMMAND)
    assert js["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert js["title"] == "servo_command" and js["description"] == SERVO_COMMAND.doc
    assert js["required"] == ["seq", "stamp", "t_sample", "clock", *SERVO_COMMAND.field_names()]
    assert js["additionalProperties"] is False
    p = js["properties"]
    assert p["seq"]["type"] == "integer" and p["t_sample"]["type"] == ["number", "null"]
    Kp = p["Kp"]
    assert (Kp["type"], Kp["minItems"], Kp["maxItems"]) == ("array", 7, 7)
    assert (Kp["items"]["minItems"], Kp["items"]["maxItems"]) == (7, 7)
    assert Kp["items"]["items"] == {"type": ["number", "null"]}
    assert Kp["description"] == "stiffness, seed units; top-left n×n used"
    assert p["mode"]["type"] == "integer"
    flags = json_schema(MIXED)["properties"]["flags"]
    assert flags["items"]["items"] == {"type": "integer", "minimum": 0, "maximum": 255}
    json.dumps(js, allow_nan=False)  # itself strict JSON


_TYPES = {
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "null": lambda v: v is None,
    "array": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
}


def _check(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """The subset of JSON Schema that :func:`json_schema` uses (without jsonschema)."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        assert any(_TYPES[t](value) for t in types), f"{where}: {value!r} not {types}"
    if "minimum" in schema and value is not None:
        assert value >= schema["minimum"], where
    if "maximum" in schema and value is not None:
        assert value <= schema["maximum"], where
    if isinstance(value, list):
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value))
        for i, v in enumerate(value):
            _check(v, schema.get("items", {}), f"{where}[{i}]")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        assert set(schema.get("required", ())) <= set(value), where
        if schema.get("additionalProperties") is False:
            assert set(value) <= set(props), where
        for k, v in value.items():
            _check(v, props.get(k, {}), f"{where}.{k}")


def test_record_messages_decode_with_two_independent_ros2_decoders(run_file: Any) -> None:
    """Each record message, decoded by mcap_ros2 and by rosbags from the file's own
    definition: the record written, field for field (lowercase names, flat arrays)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path, written = run_file
    decoded: dict[str, list[Any]] = {}
    stores: dict[str, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros in reader.iter_decoded_messages():
            if not channel.topic.startswith("/rcs/"):
                continue
            assert schema is not None and schema.encoding == "ros2msg"
            assert schema.name.startswith("jtservo_msgs/msg/")
            if schema.name not in stores:
                stores[schema.name] = get_typestore(Stores.EMPTY)
                stores[schema.name].register(get_types_from_msg(schema.data.decode(), schema.name))
            other = stores[schema.name].deserialize_cdr(message.data, schema.name)
            decoded.setdefault(channel.topic, []).append((ros, other))
    assert set(decoded) == {"/rcs/joint_feedback", "/rcs/servo_command", "/rcs/mixed"}
    for topic, pairs in decoded.items():
        for rec, (ros, other) in zip(written[topic], pairs, strict=True):
            for name in rec.dtype.names or ():
                want = rec[name][0].ravel() if rec[name][0].shape else rec[name][0]
                key = name.lower()
                for got in (getattr(ros, key), getattr(other, key)):
                    if isinstance(got, bytes):  # mcap_ros2's uint8[]
                        got = np.frombuffer(got, dtype=np.uint8)
                    assert _same(np.asarray(got), np.asarray(want)), (topic, name)


def test_json_messages_validate_against_their_schema(run_file: Any) -> None:
    """A JSON channel's strings are strict JSON (no NaN) and follow the JSON Schema in
    the channel's metadata."""
    import jsonschema

    path, _ = run_file
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = 0
        for schema, channel, _, ros in reader.iter_decoded_messages(topics=["/run/segment"]):
            assert schema is not None and schema.name == "std_msgs/msg/String"
            assert channel.metadata["content_type"] == "application/json"
            js = json.loads(channel.metadata["json_schema"])
            payload = json.loads(ros.data, parse_constant=lambda c: pytest.fail(c))
            jsonschema.validate(payload, js)
            n += 1
    assert n == 4


# --- round trip ---------------------------------------------------------------------


def test_every_channel_is_listed_with_its_schema_and_count(run_file: Any) -> None:
    path, written = run_file
    with RunReader(path) as r:
        topics = r.topics()
    assert set(topics) == set(written)
    for topic, info in topics.items():
        assert info.count == len(written[topic]), topic
    for name in topics:  # every channel ROS 2 CDR (the ros2 profile)
        assert (topics[name].schema_encoding, topics[name].message_encoding) == (
            "ros2msg",
            "cdr",
        ), name
    assert topics["/rcs/servo_command"].schema_name == "jtservo_msgs/msg/ServoCommand"
    assert topics["/rcs/mixed"].schema_name == "jtservo_msgs/msg/Mixed"
    assert topics["/run/segment"].schema_name == "std_msgs/msg/String"
    assert topics["/run/segment"].is_json and not topics["/rcs/mixed"].is_json
    with open(path, "rb") as f:
        assert make_reader(f).get_header().profile == "ros2"
    for name, type_name in (
        ("/joint_states", JOINT_STATE),
        ("/tool_pose", POSE_STAMPED),
        ("/ball", POINT_STAMPED),
        ("/ft_sensor", WRENCH_STAMPED),
        ("/camera/image_a", COMPRESSED_IMAGE),
    ):
        info = topics[name]
        assert (info.schema_name, info.schema_encoding, info.message_encoding) == (
            type_name,
            "ros2msg",
            "cdr",
        )


def test_records_read_back_exactly(run_file: Any) -> None:
    path, written = run_file
    with RunReader(path) as r:
        for topic in ("/rcs/joint_feedback", "/rcs/servo_command", "/rcs/mixed"):
            arrays = r.record_arrays(topic)
            want = _expected(written[topic])
            assert list(arrays) == ["log_time_ns", *(want.dtype.names or ())]
            assert _same(arrays["log_time_ns"], np.arange(len(want)) * 1_000_000)
            for name in want.dtype.names or ():
                kind = np.float64 if want.dtype[name].base.kind == "f" else np.int64
                assert arrays[name].dtype == kind, (topic, name)
                assert _same(arrays[name], want[name].astype(kind)), (topic, name)
        fb = r.record_arrays("/rcs/joint_feedback")
        assert math.isnan(fb["qd"][1, 3]) and fb["qd"].shape == (4, 7)
        # the decoded messages: the JSON form, dicts of the record's own names and shapes
        (t, first), *_ = r.messages("/rcs/servo_command")
        assert t == 0 and first["Kp"][0][0] == 1000.0 and isinstance(first["Kp"][0][1], float)
        assert math.isnan(first["t_sample"]) and first["v_desired"][2] == math.inf
        assert math.copysign(1.0, first["elbow"][1]) == -1.0  # -0.0 keeps its sign
        assert isinstance(first["mode"], int) and first["mode"] == 0


def test_a_window_selects_messages_by_log_time(run_file: Any) -> None:
    path, _ = run_file
    with RunReader(path) as r:
        times = [t for t, _ in r.messages("/ball", start_ns=1_000_000, end_ns=3_000_000)]
        assert times == [1_000_000, 2_000_000]
        a = r.record_arrays("/rcs/mixed", start_ns=10**12)
        assert a["flags"].shape == (0, 2, 3) and a["flags"].dtype == np.int64
        assert a["x"].shape == (0,) and a["log_time_ns"].shape == (0,)


def test_ros2_messages_read_back(run_file: Any) -> None:
    path, written = run_file
    with RunReader(path) as r:
        js = r.ros2_arrays("/joint_states")
        assert list(js["name"]) == list(JOINTS)
        q = np.array([m["position"] for m in written["/joint_states"]])
        assert _same(js["position"], q) and _same(js["velocity"], -q)
        assert _same(js["effort"], 2 * q)
        assert _same(js["stamp"], np.arange(4) * 1e-3)
        pose = r.ros2_arrays("/tool_pose")
        assert _same(pose["quat_wxyz"], np.tile([0.5, -0.5, 0.5, -0.5], (4, 1)))
        assert _same(pose["p"][:, 2], 0.3 + np.arange(4))
        assert _same(r.ros2_arrays("/ball")["p"][3], np.array([3.0, -1.0, 2.5]))
        ft = r.ros2_arrays("/ft_sensor")
        assert _same(ft["force"][2], np.array([1.0, 2.0, 5.0]))
        assert _same(ft["torque"][0], np.array([-0.1, -0.2, -0.3]))
        _, msg = next(r.messages("/tool_pose"))
        # ROS order (x, y, z, w) inside the message, from the project's (w, x, y, z)
        assert msg["pose"]["orientation"] == {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5}
        assert msg["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "world"}
        images = list(r.messages("/camera/image_a"))
        for (_, m), want in zip(images, written["/camera/image_a"], strict=True):
            assert m["format"] == "png" and m["header"]["frame_id"] == "camera"
            assert m["image"].dtype == np.uint8 and _same(m["image"], want)
        assert images[1][1]["header"]["stamp"] == {"sec": 0, "nanosec": 999_500}
        events = [m["v"] for _, m in r.messages("/run/segment")]
        assert events[:2] == [0.0, 0.25] and math.isnan(events[2])


def test_third_party_readers_see_every_channel(run_file: Any) -> None:
    path, written = run_file
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(written)
        for c in channels.values():
            assert summary.schemas[c.schema_id].data  # every channel has its schema
        cdr = [t for t, c in channels.items() if c.message_encoding == "cdr"]
        seen: dict[str, int] = {}
        for _, channel, _, decoded in reader.iter_decoded_messages(topics=cdr):
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == "/tool_pose":
                assert decoded.pose.orientation.w == 0.5
            if channel.topic == "/joint_states":
                assert list(decoded.name) == list(JOINTS)
        assert seen == {t: 4 for t in cdr}
        assert {m.name for m in reader.iter_metadata()} == {"run"}


def test_metadata_and_attachments_read_back(run_file: Any) -> None:
    path, _ = run_file
    with RunReader(path) as r:
        assert r.metadata() == {"run": {"command": "test", "argv": "[]"}}
        assert r.attachments() == {"gains.toml": b"[gains]\nKp = 1\n"}


@pytest.mark.parametrize("type_name", sorted(ROS2_MSGDEFS))
def test_each_message_definition_parses_and_round_trips(type_name: str) -> None:
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    text = ROS2_MSGDEFS[type_name]
    assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text
    stamp = {"sec": -3, "nanosec": 999_999_999}  # int32 sec: before the epoch too
    msg = {"header": {"stamp": stamp, "frame_id": "f"}}
    data = serialize_dynamic(type_name, text)[type_name](msg)
    out = generate_dynamic(type_name, text)[type_name](data)
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (-3, 999_999_999)


def _ros2_examples() -> list[tuple[str, dict[str, Any]]]:
    img = {"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "caméra"}, "format": "png"}
    return [
        (JOINT_STATE, joint_state(-1, JOINTS, position=np.arange(7.0), effort=-np.ones(7))),
        (JOINT_STATE, joint_state(123_456_789_012, ("a", "bb", "ccc"), velocity=[1, 2, 3])),
        (JOINT_STATE, joint_state(0, ())),
        (POSE_STAMPED, pose_stamped(5, "tool_é", [1e-300, -0.0, math.nan], [1, 0, 0, 0])),
        (POSE_STAMPED, pose_stamped(5, "", [1, 2, 3], [0.5, 0.5, 0.5, 0.5])),
        (POINT_STAMPED, point_stamped(2**40, "wo", [math.inf, 2, 3])),
        (WRENCH_STAMPED, wrench_stamped(7, "ft_sensor!", [1, 2, 3], [4, 5, 6])),
        (COMPRESSED_IMAGE, {**img, "data": b"\x89PNG\r"}),
        (COMPRESSED_IMAGE, {**img, "data": b""}),
    ]


@pytest.mark.parametrize(("type_name", "msg"), _ros2_examples())
def test_the_fast_cdr_is_the_generic_encoders_bytes(type_name: str, msg: dict[str, Any]) -> None:
    from mcap_ros2._dynamic import serialize_dynamic

    from jtservo.record.writer import _FAST_CDR

    generic = serialize_dynamic(type_name, ROS2_MSGDEFS[type_name])[type_name]
    assert _FAST_CDR[type_name](msg) == generic(msg)


@pytest.mark.parametrize(("type_name", "msg"), _ros2_examples())
def test_the_generic_encoder_is_mcap_ros2s_bytes(type_name: str, msg: dict[str, Any]) -> None:
    """jtservo's generic encoder (rosbags) against mcap_ros2's own, two independent
    CDR implementations, on the same messages."""
    from mcap_ros2._dynamic import serialize_dynamic

    from jtservo.record.cdr import cdr_encoder

    reference = serialize_dynamic(type_name, ROS2_MSGDEFS[type_name])[type_name]
    plain = {k: v for k, v in msg.items() if k != "data"}  # mcap_ros2 takes lists
    plain = json.loads(json.dumps(plain, default=lambda a: a.tolist()))
    if "data" in msg:
        plain["data"] = msg["data"]
    assert cdr_encoder(type_name, ROS2_MSGDEFS[type_name])(msg) == reference(plain)


@pytest.mark.parametrize(
    ("msg", "where"),
    [
        ({"header": {"stamp": {"sec": 1.5}}}, "header.stamp.sec"),
        ({"header": {"stamp": {"nanosec": -1}}}, "header.stamp.nanosec"),
        ({"header": {"frame_id": 3}}, "header.frame_id"),
        ({"pose": {"position": {"x": "1"}}}, "pose.position.x"),
        ({"pose": {"position": {"w": 1.0}}}, "pose.position"),
    ],
)
def test_the_generic_encoder_names_the_field_that_does_not_encode(
    msg: dict[str, Any], where: str
) -> None:
    from jtservo.record.cdr import cdr_encoder

    encode = cdr_encoder(POSE_STAMPED, ROS2_MSGDEFS[POSE_STAMPED])
    with pytest.raises((TypeError, ValueError), match=re.escape(where)):
        encode(msg)


def test_incomplete_ros2_messages_take_their_defaults(tmp_path: Path) -> None:
    with RunWriter(tmp_path / "run.mcap") as w:
        w.write_ros2("/p", POSE_STAMPED, {"pose": {"position": {"x": np.float64(2.0)}}}, 0)
        w.write_ros2("/j", JOINT_STATE, {"name": np.array(["a"]), "position": np.ones(1)}, 0)
        with pytest.raises(InvalidInputError, match="/j message"):
            w.write_ros2("/j", JOINT_STATE, {"position": "not numbers"}, 1)
    with RunReader(tmp_path / "run.mcap") as r:
        pose = r.ros2_arrays("/p")
        assert _same(pose["quat_wxyz"][0], np.array([1.0, 0, 0, 0]))  # Quaternion's w = 1
        assert _same(pose["p"][0], np.array([2.0, 0, 0]))
        assert list(r.ros2_arrays("/j")["name"]) == ["a"]


# --- the record encoder --------------------------------------------------------------

_F64 = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.lists(_F64, min_size=4, max_size=4), st.integers(-(2**63), 2**63 - 1)),
        min_size=1,
        max_size=5,
    )
)
def test_the_encoder_is_exact_for_any_values(values: list[tuple[list[float], int]]) -> None:
    """Any floats (NaN, ±inf, -0.0, subnormals) and int64s: the CDR bytes are rosbags'
    serialization of the same message, and the reader gives the record back bit for
    bit."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from jtservo.record.schemas import record_msgdef, record_type_name

    schema = RecordSchema("p_q", (Field("x", (2, 2)), Field("k", (), "i8"), Field("f", (), "u1")))
    name = record_type_name(schema)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(record_msgdef(schema), name))
    Msg = store.types[name]
    encode = _RecordEncoder(schema)
    recs = []
    for seq, (x, k) in enumerate(values):
        rec = _record(schema, seq, x[0], x=np.reshape(x, (2, 2)), k=k, f=seq % 256)
        msg = Msg(
            seq=np.uint64(seq), stamp=x[0], t_sample=math.nan, clock=np.uint64(0),
            x=np.array(x), k=k, f=seq % 256,
        )  # fmt: skip
        assert encode(rec) == bytes(store.serialize_cdr(msg, name, little_endian=True))
        recs.append(rec)
    with RunWriter(_tmp_mcap()) as w:
        for i, rec in enumerate(recs):
            w.write_record("/p", schema, rec, i)
        path = w.path
    with RunReader(path) as r:
        got = r.record_arrays("/p")
    want = np.concatenate(recs)
    assert np.array_equal(got["x"].view(np.uint64), want["x"].view(np.uint64))  # every bit
    assert np.array_equal(got["k"], want["k"])


def _tmp_mcap() -> Path:
    import tempfile

    fd, name = tempfile.mkstemp(suffix=".mcap")
    os.close(fd)
    return Path(name)


# --- merging ------------------------------------------------------------------------


def test_merge_shifts_times_and_shares_channels(tmp_path: Path) -> None:
    worker = tmp_path / "worker.mcap"
    with RunWriter(worker) as w:
        for i in range(3):
            w.write_record("/rcs/joint_feedback", JOINT_FEEDBACK, _feedback(i), i * 10)
            w.write_ros2("/ball", POINT_STAMPED, point_stamped(i, "world", [i, 0, 0]), i * 10)
        w.add_metadata("trial", {"k": "v"})
    parent = tmp_path / "parent.mcap"
    with RunWriter(parent) as w:
        w.write_record("/rcs/joint_feedback", JOINT_FEEDBACK, _feedback(9), 5)
        w.write_ros2("/other", WRENCH_STAMPED, wrench_stamped(0, "f", [0, 0, 1], [0, 0, 0]), 5)
        copied = w.merge(worker, offset_ns=7 * NS)
        assert copied == {"/rcs/joint_feedback": 3, "/ball": 3}
        assert w.counts == {"/rcs/joint_feedback": 4, "/other": 1, "/ball": 3}
    with open(parent, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = [c.topic for c in summary.channels.values()]
    assert sorted(topics) == ["/ball", "/other", "/rcs/joint_feedback"]  # shared, not twice
    assert len(summary.schemas) == 3
    with open(parent, "rb") as f:  # one sequence per channel, numbered on across the merge
        seqs = [m.sequence for _, c, m in make_reader(f).iter_messages() if c.topic != "/other"]
    assert sorted(seqs) == [1, 1, 2, 2, 3, 3, 4]
    with RunReader(parent) as r:
        assert {k: v.count for k, v in r.topics().items()} == {
            "/rcs/joint_feedback": 4,
            "/other": 1,
            "/ball": 3,
        }
        fb = r.record_arrays("/rcs/joint_feedback")
        assert list(fb["log_time_ns"]) == [5, 7 * NS, 7 * NS + 10, 7 * NS + 20]
        assert _same(fb["q"][1:], _expected([_feedback(i) for i in range(3)])["q"])
        ball = r.ros2_arrays("/ball")
        assert list(ball["log_time_ns"]) == [7 * NS, 7 * NS + 10, 7 * NS + 20]
        # One clock: the header stamps shifted with the log times, the rest untouched.
        stamps = [m["header"]["stamp"] for _, m in r.messages("/ball")]
        assert stamps == [{"sec": 7, "nanosec": i} for i in range(3)]
        assert _same(ball["p"][:, 0], np.arange(3.0))
        other = [m["header"]["stamp"] for _, m in r.messages("/other")]
        assert other == [{"sec": 0, "nanosec": 0}]  # this file's own: not shifted
        assert r.metadata() == {}  # a worker's metadata stays out


def test_merge_refuses_a_topic_with_another_schema(tmp_path: Path) -> None:
    worker = tmp_path / "worker.mcap"
    with RunWriter(worker) as w:
        w.write_ros2("/x", POINT_STAMPED, point_stamped(0, "world", [0, 0, 0]), 0)
    with RunWriter(tmp_path / "parent.mcap") as w:
        w.write_record("/x", MIXED, _mixed(0), 0)
        with pytest.raises(RecordError, match="topic '/x' has schema 'jtservo_msgs/msg/Mixed'"):
            w.merge(worker, 0)


# --- errors -------------------------------------------------------------------------


def test_damaged_or_missing_files_raise_record_error(tmp_path: Path, run_file: Any) -> None:
    with pytest.raises(RecordError, match="no such file"):
        RunReader(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file, just text\n" * 10)
    with pytest.raises(RecordError, match=r"notes\.mcap: not an MCAP file"):
        RunReader(text)
    data = run_file[0].read_bytes()
    half = tmp_path / "half.mcap"
    half.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordError, match=r"half\.mcap: truncated"):
        RunReader(half)
    with RunWriter(tmp_path / "parent.mcap") as w, pytest.raises(RecordError, match="half"):
        w.merge(half, 0)


def test_unknown_topics_and_wrong_kinds_raise(run_file: Any) -> None:
    path, _ = run_file
    with RunReader(path) as r:
        with pytest.raises(RecordError, match="no topic '/nope'"):
            r.messages("/nope")
        with pytest.raises(RecordError, match="not a record channel"):
            r.record_arrays("/run/segment")
        with pytest.raises(RecordError, match="no topic"):
            r.record_arrays("/nope")
        with pytest.raises(RecordError, match="not a record channel"):
            r.record_arrays("/ball")
        with pytest.raises(RecordError, match="not one of"):
            r.ros2_arrays("/rcs/mixed")


def test_writer_misuse_raises(tmp_path: Path) -> None:
    w = RunWriter(tmp_path / "run.mcap")
    w.write_record("/r", MIXED, _mixed(0), 0)
    with pytest.raises(RecordError, match="record schema 'mixed'"):
        w.write_record("/r", JOINT_FEEDBACK, _feedback(0), 1)
    with pytest.raises(ShapeError):
        w.write_record("/r", MIXED, np.zeros(2, MIXED.dtype), 1)
    with pytest.raises(ShapeError):
        w.write_image("/img", np.zeros((4, 4), np.float32), 0, "camera", 0)
    with pytest.raises(InvalidInputError, match="type_name"):
        w.write_ros2("/x", "std_msgs/msg/Nope", {}, 0)
    with pytest.raises(InvalidInputError, match="log_time_ns"):
        w.write_record("/r", MIXED, _mixed(1), -1)
    with pytest.raises(ShapeError):
        pose_stamped(0, "world", [0, 0, 0], [1, 0, 0])
    w.close()
    w.close()  # twice is fine
    with pytest.raises(RecordError, match="closed"):
        w.write_record("/r", MIXED, _mixed(2), 2)
    with RunReader(tmp_path / "run.mcap") as r:  # what was written before stays readable
        assert r.topics()["/r"].count == 1


def test_a_declared_channel_without_messages_reads_as_empty(tmp_path: Path) -> None:
    with RunWriter(tmp_path / "run.mcap") as w:
        w.declare_record("/rcs/servo_command", SERVO_COMMAND)
    with RunReader(tmp_path / "run.mcap") as r:
        assert r.topics()["/rcs/servo_command"].count == 0
        a = r.record_arrays("/rcs/servo_command")
        assert a["Kp"].shape == (0, 7, 7) and a["mode"].dtype == np.int64
        assert a["seq"].shape == (0,) and list(r.messages("/rcs/servo_command")) == []


_floats = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(
    stamp=st.integers(0, 2**40),
    values=st.lists(_floats, min_size=21, max_size=21),
    parts=st.tuples(st.booleans(), st.booleans(), st.booleans()),
    frame=st.sampled_from(["world", "", "ft_sensor"]),
)
def test_the_recorders_fast_messages_are_the_generic_encoders_bytes(
    tmp_path_factory, stamp, values, parts, frame
):
    """write_joint_state and write_vectors pack one struct per message; their bytes are
    mcap_ros2's generic encoder's for the builders' messages, for every field present
    or left empty."""
    from mcap_ros2._dynamic import serialize_dynamic

    path = tmp_path_factory.mktemp("fast") / "run.mcap"
    v = np.array(values)
    q, qd, tau = (v[7 * i : 7 * i + 7] if on else None for i, on in enumerate(parts))
    names = tuple(f"joint{i}" for i in range(1, 8))
    quat = (
        v[3:7] / np.linalg.norm(v[3:7]) if np.linalg.norm(v[3:7]) > 0 else np.array([1, 0, 0, 0.0])
    )
    want = {
        "js": (JOINT_STATE, joint_state(stamp, names, q, qd, tau)),
        "pt": (POINT_STAMPED, point_stamped(stamp, frame, v[:3])),
        "ps": (POSE_STAMPED, pose_stamped(stamp, frame, v[:3], quat)),
        "w": (WRENCH_STAMPED, wrench_stamped(stamp, frame, v[:3], v[3:6])),
    }
    with RunWriter(path) as w:
        w.write_joint_state("/js", stamp, names, q, qd, tau, 1)
        w.write_vectors("/pt", POINT_STAMPED, stamp, frame, v[:3], log_time_ns=1)
        w.write_vectors("/ps", POSE_STAMPED, stamp, frame, v[:3], quat, log_time_ns=1)
        w.write_vectors("/w", WRENCH_STAMPED, stamp, frame, v[:3], v[3:6], log_time_ns=1)
    with open(path, "rb") as f:
        data = {c.topic: m.data for _, c, m in make_reader(f).iter_messages()}
    for kind, (type_name, msg) in want.items():
        generic = serialize_dynamic(type_name, ROS2_MSGDEFS[type_name])[type_name]
        assert data[f"/{kind}"] == bytes(generic(msg)), kind


def test_a_fast_message_of_the_wrong_shape_is_refused(tmp_path):
    with RunWriter(tmp_path / "run.mcap") as w:
        with pytest.raises(ShapeError, match="position"):
            w.write_joint_state("/js", 0, ("a", "b"), np.zeros(3), None, None, 0)
        with pytest.raises(ShapeError):
            w.write_vectors("/p", POSE_STAMPED, 0, "world", np.zeros(3), log_time_ns=0)


@given(
    st.lists(
        st.tuples(
            st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=9),
            st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=9),
        ),
        min_size=0,
        max_size=8,
    ),
    st.integers(0, 2**62),
)
@settings(max_examples=60, deadline=None)
def test_the_fast_tf_is_the_generic_encoders_bytes(frames: list[tuple[str, str]], t: int) -> None:
    from jtservo.record.schemas import TF_MESSAGE
    from jtservo.record.writer import encode_ros2, tf_cdr

    poses = np.random.default_rng(len(frames)).normal(size=(len(frames), 7))
    sec, nanosec = divmod(t, NS)
    msg = {
        "transforms": [
            {
                "header": {"stamp": {"sec": sec % 2**31, "nanosec": nanosec}, "frame_id": a},
                "child_frame_id": b,
                "transform": {
                    "translation": dict(zip("xyz", q[:3], strict=True)),
                    "rotation": dict(zip("xyzw", q[3:], strict=True)),
                },
            }
            for (a, b), q in zip(frames, poses, strict=True)
        ]
    }
    fast = tf_cdr((sec % 2**31) * NS + nanosec, tuple(frames), poses)
    assert fast == encode_ros2(TF_MESSAGE, msg)


def test_a_record_message_of_the_wrong_length_is_an_error_not_zeros(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with RunWriter(path) as w:
        w.write_record("/rcs/joint_feedback", JOINT_FEEDBACK, _feedback(0), 0)
        ch, encode = w._records["/rcs/joint_feedback"]
        w._add(ch, 1, encode(_feedback(1))[:-8])  # one float short
    with RunReader(path) as r:
        with pytest.raises(RecordError, match="not its records"):
            r.record_arrays("/rcs/joint_feedback")
        with pytest.raises(RecordError, match="not a record's CDR"):
            list(r.messages("/rcs/joint_feedback"))


_SEQS = "float64[] a\nfloat32[] b\nint64[] c\nuint8[] d\nbool[] e\nint16[] f\nstring[] g\n"


class _Str(str):
    """A str subclass: the generic encoder takes it item by item."""


@settings(max_examples=80, deadline=None)
@given(
    st.lists(_F64, max_size=6),
    st.lists(st.floats(-1e30, 1e30, allow_nan=False) | st.integers(-(2**40), 2**40), max_size=6),
    st.lists(st.integers(-(2**63), 2**63 - 1), max_size=6),
    st.lists(st.integers(0, 255), max_size=6),
    st.lists(st.booleans(), max_size=6),
    st.lists(st.integers(-(2**15), 2**15 - 1), max_size=6),
    st.lists(st.text(max_size=4), max_size=4),
)
def test_whole_sequences_encode_as_their_items_do(a, b, c, d, e, f, g) -> None:
    """The generic encoder's whole-sequence path (plain lists, arrays) gives the bytes of
    its item-by-item path (numpy scalars, str subclasses: each item checked)."""
    from jtservo.record.cdr import cdr_encoder

    encode = cdr_encoder("t/msg/Seqs", _SEQS)
    whole = {"a": a, "b": b, "c": c, "d": d, "e": e, "f": f, "g": g}
    items = {
        "a": [np.float64(v) for v in a],
        "b": [np.float64(v) for v in b],
        "c": [np.int64(v) for v in c],
        "d": [np.uint8(v) for v in d],
        "e": [np.bool_(v) for v in e],
        "f": [np.int16(v) for v in f],
        "g": [_Str(v) for v in g],
    }
    arrays = {k: np.asarray(v) for k, v in whole.items() if k not in ("b", "g")}
    assert encode(whole) == encode(items) == encode({**whole, **arrays})


@pytest.mark.parametrize(
    ("field", "value"),
    [("d", [1, 256]), ("f", [2**15]), ("c", [1.5]), ("a", [True]), ("d", np.array([-1]))],
)
def test_a_whole_sequence_that_does_not_fit_is_refused_by_its_item(field, value) -> None:
    from jtservo.record.cdr import cdr_encoder

    with pytest.raises((TypeError, ValueError), match=rf"{field}:"):
        cdr_encoder("t/msg/Seqs", _SEQS)({field: value})


_TEXT = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=9)
_F32 = st.floats(allow_nan=True, allow_infinity=True, width=32)
_XYZ = st.fixed_dictionaries({k: _F64 for k in "xyz"})
_PLAIN_MARKER = st.fixed_dictionaries(
    {
        "header": st.fixed_dictionaries(
            {
                "stamp": st.fixed_dictionaries(
                    {"sec": st.integers(-(2**31), 2**31 - 1), "nanosec": st.integers(0, 2**32 - 1)}
                ),
                "frame_id": _TEXT,
            }
        ),
        "pose": st.fixed_dictionaries(
            {"position": _XYZ, "orientation": st.fixed_dictionaries({k: _F64 for k in "xyzw"})}
        ),
        "ns": _TEXT,
        "id": st.integers(-(2**31), 2**31 - 1),
        "type": st.integers(0, 11),
        "action": st.sampled_from([0, 2, 3]),
        "scale": _XYZ,
        "color": st.fixed_dictionaries({k: _F32 for k in "rgba"}),
        "frame_locked": st.booleans(),
    }
)


@settings(max_examples=80, deadline=None)
@given(st.lists(_PLAIN_MARKER, max_size=5))
def test_the_fast_marker_array_is_the_generic_encoders_bytes(markers) -> None:
    """The scene's and the ball's markers, packed by hand, are rosbags' bytes; a marker
    with any other field (points, text, ...) takes the generic encoder."""
    from jtservo.record.cdr import cdr_encoder
    from jtservo.record.schemas import MARKER_ARRAY, ros2_msgdef
    from jtservo.record.writer import _cdr_marker_array, encode_ros2

    generic = cdr_encoder(MARKER_ARRAY, ros2_msgdef(MARKER_ARRAY))
    msg = {"markers": markers}
    assert _cdr_marker_array(msg) == generic(msg) == encode_ros2(MARKER_ARRAY, msg)
    if markers:
        other = {"markers": [*markers[:-1], {**markers[-1], "text": "label"}]}
        with pytest.raises(KeyError):
            _cdr_marker_array(other)
        assert encode_ros2(MARKER_ARRAY, other) == generic(other)


@settings(max_examples=15, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 3),  # channel
            st.integers(0, 2**40),  # log time, ns (out of order too)
            st.binary(max_size=3000),
        ),
        min_size=1,
        max_size=120,
    ),
    st.sampled_from([512, 4096, 1 << 20]),  # chunk size: many chunks, or one
)
def test_the_fast_message_writer_writes_the_mcap_library_s_bytes(messages, chunk) -> None:
    import io

    from mcap.writer import CompressionType
    from mcap.writer import Writer as LibraryWriter

    from jtservo.record.writer import _ChunkedWriter

    files = []
    for cls in (LibraryWriter, _ChunkedWriter):
        out = io.BytesIO()
        w = cls(out, chunk_size=chunk, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("s", "ros2msg", b"int32 x")
        ids = [w.register_channel(f"/c{k}", "cdr", sid) for k in range(4)]
        for seq, (c, t, data) in enumerate(messages):
            w.add_message(ids[c], t, data, t + 1, seq)
        w.finish()
        files.append(out.getvalue())
    assert files[0] == files[1]
