"""ROS 2 on the wire: the arm's state published as ``rmw_zenoh`` publishes it, so that a
ROS 2 node on ``rmw_zenoh`` (ROS 2's Zenoh middleware) receives it without a ROS
installation here.

While a deployment runs, the node that writes the joint feedback (the servo node)
publishes, each time its records are written:

- ``/joint_states`` (``sensor_msgs/msg/JointState``: q, q̇ from ``joint_feedback``),
- ``/tool_pose`` (``geometry_msgs/msg/PoseStamped``: the tool's pose from
  ``cartesian_feedback``, in the ``world`` frame).

Each sample is as ``rmw_zenoh`` writes it: on the key
``<domain id>/<topic without its leading '/'>/<DDS type name>/<RIHS01 type hash>``,
its payload the message's CDR (the encoder of the run records,
:func:`jtservo.record.writer.encode_ros2`), its attachment the Zenoh serialization of
(sequence number int64, source timestamp int64 ns, publisher GID 16 bytes), as
``rmw_zenoh_cpp``'s ``AttachmentData`` is. The stamps are the records' on the servo
node's clock (ns since the run's start). Not done: the publishers' liveliness tokens
(``@ros2_lv/...``, which ``ros2 topic list`` uses to see them), the ``/ft_sensor`` topic
and the ``/jtservo/goal`` command.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from jtservo.rcs.clock import NS
from jtservo.rcs.network import undeclare_all
from jtservo.rcs.store import Record, Store
from jtservo.record.system import JOINTS, WORLD
from jtservo.record.writer import encode_ros2, joint_state, pose_stamped
from jtservo.spatial import quat_from_matrix

#: The ROS 2 domain (``ROS_DOMAIN_ID``) of the keys.
DOMAIN_ID = 0
#: RIHS01 type hashes (REP 2011) of the types published, as ROS 2 Jazzy computes them
#: (a test recomputes them with ``rosbags``).
TYPE_HASHES: Mapping[str, str] = {
    "sensor_msgs/msg/JointState": (
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    ),
    "geometry_msgs/msg/PoseStamped": (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    ),
}


def dds_type_name(type_name: str) -> str:
    """``sensor_msgs/msg/JointState`` → ``sensor_msgs::msg::dds_::JointState_``."""
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def topic_key(topic: str, type_name: str, domain_id: int = DOMAIN_ID) -> str:
    """The ``rmw_zenoh`` key expression of a topic."""
    return f"{domain_id}/{topic.lstrip('/')}/{dds_type_name(type_name)}/{TYPE_HASHES[type_name]}"


def attachment(seq: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """``rmw_zenoh``'s attachment: (int64, int64, 16 bytes), Zenoh-serialized."""
    if len(gid) != 16:
        raise ValueError(f"a GID is 16 bytes, not {len(gid)}")
    parts = (
        zenoh.ext.Int64(seq),
        zenoh.ext.Int64(source_timestamp_ns),
        tuple(zenoh.ext.UInt8(b) for b in gid),
    )
    return bytes(zenoh.ext.z_serialize(parts).to_bytes())


@dataclass(frozen=True)
class Topic:
    """One published topic: the record it comes from and how it becomes a message."""

    topic: str
    type_name: str
    record: str
    message: Callable[[Record], dict[str, Any]]


def _joint_states(rec: Record) -> dict[str, Any]:
    return joint_state(round(rec.stamp * NS), JOINTS, position=rec["q"], velocity=rec["qd"])


def _tool_pose(rec: Record) -> dict[str, Any]:
    return pose_stamped(round(rec.stamp * NS), WORLD, rec["p"], quat_from_matrix(rec["R"]))


TOPICS = (
    Topic("/joint_states", "sensor_msgs/msg/JointState", "joint_feedback", _joint_states),
    Topic("/tool_pose", "geometry_msgs/msg/PoseStamped", "cartesian_feedback", _tool_pose),
)


class Ros2Publisher:
    """Publishes :data:`TOPICS` from a node's common memory (a thread per topic, asleep
    in ``wait_new`` between writes).

    Args:
        store: the node's store (its records are written there).
        session: the node's Zenoh session.
        domain_id: the ROS 2 domain.
    """

    def __init__(self, store: Store, session: zenoh.Session, domain_id: int = DOMAIN_ID) -> None:
        self.store = store
        self.sent = dict.fromkeys((t.topic for t in TOPICS), 0)
        self._stop = threading.Event()
        zid = str(session.info.zid())
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._gids: dict[str, bytes] = {}
        for i, t in enumerate(TOPICS):
            self._pubs[t.topic] = session.declare_publisher(
                topic_key(t.topic, t.type_name, domain_id),
                congestion_control=zenoh.CongestionControl.DROP,
            )
            self._gids[t.topic] = hashlib.blake2b(f"{zid}/{i}".encode(), digest_size=16).digest()
        self._threads = [
            threading.Thread(target=self._run, args=(t,), name=f"ros2-{t.topic}", daemon=True)
            for t in TOPICS
        ]
        for th in self._threads:
            th.start()

    def _run(self, t: Topic) -> None:
        pub, gid = self._pubs[t.topic], self._gids[t.topic]
        seen = self.store.seq(t.record)
        seq = 0
        try:
            while not self._stop.is_set():
                new = self.store.wait_new(t.record, seen, 0.1)
                if new <= seen:
                    continue
                seen = new
                rec = self.store.read(t.record)
                if rec.empty or not np.isfinite(rec.stamp):
                    continue
                seq += 1
                data = encode_ros2(t.type_name, t.message(rec))
                pub.put(data, attachment=attachment(seq, round(rec.stamp * NS), gid))
                self.sent[t.topic] += 1
        except zenoh.ZError:
            if not self._stop.is_set():
                raise

    def close(self) -> None:
        """Stops publishing."""
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        undeclare_all(self._pubs.values())
        self._pubs = {}


__all__ = ["DOMAIN_ID", "TOPICS", "TYPE_HASHES", "Ros2Publisher", "attachment", "topic_key"]
