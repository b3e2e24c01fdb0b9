"""ROS 2 on the wire: the arm's state published as ``rmw_zenoh`` publishes it, so that a
ROS 2 node on ``rmw_zenoh`` (ROS 2's Zenoh middleware) receives it without a ROS
installation here, and a goal pose taken from it.

While a deployment runs, its nodes publish, each time the record is written:

- ``/joint_states`` (``sensor_msgs/msg/JointState``: q, q̇ from ``joint_feedback``),
- ``/tool_pose`` (``geometry_msgs/msg/PoseStamped``: the tool's pose from
  ``cartesian_feedback``, in the ``world`` frame),
  both from the servo node (the one that writes the joint feedback);
- ``/ft_sensor`` (``geometry_msgs/msg/WrenchStamped``, in the ``ft_sensor`` frame) from
  the plant's node, where the scene has the force/torque sensor (``--scene table``).

Each sample is as ``rmw_zenoh`` writes it: on the key
``<domain id>/<topic without its leading '/'>/<DDS type name>/<RIHS01 type hash>``,
its payload the message's CDR (the encoder of the run records,
:func:`jtservo.record.writer.encode_ros2`), its attachment the Zenoh serialization of
(sequence number int64, source timestamp int64 ns, publisher GID 16 bytes), as
``rmw_zenoh_cpp``'s ``AttachmentData`` is. The stamps are the records' on the
publishing node's clock (ns since the run's start).

The operator takes a ``geometry_msgs/msg/PoseStamped`` on ``/jtservo/goal``
(:class:`GoalSubscriber`) as a Cartesian move of the tool to that pose, in free space,
checked like any command (the task file's checks of the numbers, the reach and speed
checks, then Primitive Planning's on its node). Only a session logged in with the
operator's credentials may put it (the operator's access-control list,
:mod:`jtservo.system.security`), and only where the operator listens (``jtservo run
--deployment D --listen ENDPOINT``).

Each publishing session is a ROS node in ``rmw_zenoh``'s graph (``jtservo_<node>``;
the operator's, ``jtservo_operator``, subscribes to the goal): it declares the
liveliness tokens ``rmw_zenoh``'s graph cache reads (:func:`graph_token`), for
``ros2 node list`` and ``ros2 topic list``. Their format follows ``rmw_zenoh``'s
parser (the tests read them by its rules); no ROS installation was at hand to see them
listed.
"""

from __future__ import annotations

import hashlib
import queue
import re
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from jtservo.exceptions import InvalidInputError
from jtservo.primitive import buffers as pb
from jtservo.primitive.exceptions import PrimitiveError
from jtservo.primitive.motion import Motion
from jtservo.primitive.runner import Operator
from jtservo.primitive.task import Task
from jtservo.rcs.clock import NS
from jtservo.rcs.exceptions import RcsError
from jtservo.rcs.network import undeclare_all
from jtservo.rcs.store import Record, Store
from jtservo.record.reader import decode_ros2
from jtservo.record.system import JOINTS, WORLD
from jtservo.record.writer import encode_ros2, joint_state, pose_stamped, wrench_stamped
from jtservo.spatial import quat_from_matrix
from jtservo.system.deployment import PLANT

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
    "geometry_msgs/msg/WrenchStamped": (
        "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
    ),
}
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
#: The goal topic: a PoseStamped in the ``world`` frame, the tool's goal.
GOAL_TOPIC = "/jtservo/goal"
#: The frame of the force/torque sensor's wrench.
FT_FRAME = "ft_sensor"


def dds_type_name(type_name: str) -> str:
    """``sensor_msgs/msg/JointState`` → ``sensor_msgs::msg::dds_::JointState_``."""
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def topic_key(topic: str, type_name: str, domain_id: int = DOMAIN_ID) -> str:
    """The ``rmw_zenoh`` key expression of a topic."""
    return f"{domain_id}/{topic.lstrip('/')}/{dds_type_name(type_name)}/{TYPE_HASHES[type_name]}"


#: The key space of ``rmw_zenoh``'s graph: a liveliness token per ROS node, publisher
#: and subscription (``ros2 node list``, ``ros2 topic list`` read them).
GRAPH_SPACE = "@ros2_lv"
#: A token's QoS, as ``rmw_zenoh`` writes it relative to its default profile (reliable,
#: volatile, keep last 10, no deadline, lifespan or lease): every field the default.
DEFAULT_QOS = "::,:,:,:,,"


def ros_node_name(name: str) -> str:
    """The ROS node name of a jtservo node (``jtservo_<name>``, a valid ROS name)."""
    return "jtservo_" + re.sub(r"[^A-Za-z0-9_]", "_", name)


def graph_key(domain_id: int = DOMAIN_ID, zid: str = "*") -> str:
    """The graph's tokens of one Zenoh session (or of all, with ``*``)."""
    return f"{GRAPH_SPACE}/{domain_id}/{zid}/**"


def graph_token(
    zid: str,
    node: str,
    entity: str = "NN",
    entity_id: int = 0,
    topic: str | None = None,
    type_name: str | None = None,
    domain_id: int = DOMAIN_ID,
) -> str:
    """An ``rmw_zenoh`` liveliness token:
    ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>``
    and, for a publisher (MP) or a subscription (MS),
    ``/<topic>/<DDS type name>/<type hash>/<QoS>``; ``/`` in a name becomes ``%`` (the
    root enclave and namespace are ``%``). jtservo's sessions hold one ROS node each
    (node id 0, its own entity id 0)."""
    parts = [GRAPH_SPACE, str(domain_id), zid, "0", str(entity_id), entity, "%", "%", node]
    if entity != "NN":
        assert topic is not None and type_name is not None
        parts += [
            topic.replace("/", "%"),
            dds_type_name(type_name),
            TYPE_HASHES[type_name],
            DEFAULT_QOS,
        ]
    return "/".join(parts)


def declare_graph(
    session: zenoh.Session,
    node: str,
    entities: list[tuple[str, str, str]],
    domain_id: int = DOMAIN_ID,
) -> list[Any]:
    """Declares a ROS node's token and one per ``(MP|MS, topic, type)``; returns them
    (undeclare them to leave the graph)."""
    zid = str(session.info.zid())
    keys = [graph_token(zid, node, domain_id=domain_id)]
    keys += [
        graph_token(zid, node, kind, i + 1, topic, type_name, domain_id)
        for i, (kind, topic, type_name) in enumerate(entities)
    ]
    return [session.liveliness().declare_token(k) for k in keys]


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


def _wrench(rec: Record) -> dict[str, Any]:
    # Stamped with the reading's time (the end of the tick it averages).
    t = rec.t_sample if np.isfinite(rec.t_sample) else rec.stamp
    return wrench_stamped(round(t * NS), FT_FRAME, rec["force"], rec["torque"])


TOPICS = (
    Topic("/joint_states", "sensor_msgs/msg/JointState", "joint_feedback", _joint_states),
    Topic("/tool_pose", POSE_STAMPED, "cartesian_feedback", _tool_pose),
    Topic("/ft_sensor", "geometry_msgs/msg/WrenchStamped", "ft_sensor", _wrench),
)
#: The topics the servo node publishes (the others come from where their record is
#: written).
SERVO_TOPICS = ("/joint_states", "/tool_pose")
#: The topics the plant's node publishes (a record written there, read by no process).
PLANT_TOPICS = ("/ft_sensor",)


def topics_of(
    exports: frozenset[str] | set[str], boards: tuple[str, ...], force_sensor: bool = True
) -> tuple[str, ...]:
    """The ROS 2 topics a node publishes: the arm's state where the joint feedback is
    written (the node exports it), the force/torque sensor's where the plant is and
    (``force_sensor``) its scene has the sensor."""
    servo = SERVO_TOPICS if "joint_feedback" in exports else ()
    return (*servo, *(PLANT_TOPICS if PLANT in boards and force_sensor else ()))


class Ros2Publisher:
    """Publishes some of :data:`TOPICS` from a node's common memory (a thread per topic,
    asleep in ``wait_new`` between writes; a record never written publishes nothing).

    Args:
        store: the node's store (its records are written there).
        session: the node's Zenoh session.
        topics: which of :data:`TOPICS` (their names).
        node: the ROS node they are published by (its graph tokens name it).
        domain_id: the ROS 2 domain.
    """

    def __init__(
        self,
        store: Store,
        session: zenoh.Session,
        topics: tuple[str, ...] = SERVO_TOPICS,
        node: str = "jtservo",
        domain_id: int = DOMAIN_ID,
    ) -> None:
        self.store = store
        chosen = [t for t in TOPICS if t.topic in topics]
        self._tokens = declare_graph(
            session, node, [("MP", t.topic, t.type_name) for t in chosen], domain_id
        )
        self.sent = dict.fromkeys((t.topic for t in chosen), 0)
        self._stop = threading.Event()
        zid = str(session.info.zid())
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._gids: dict[str, bytes] = {}
        for i, t in enumerate(TOPICS):
            if t not in chosen:
                continue
            self._pubs[t.topic] = session.declare_publisher(
                topic_key(t.topic, t.type_name, domain_id),
                congestion_control=zenoh.CongestionControl.DROP,
            )
            self._gids[t.topic] = hashlib.blake2b(f"{zid}/{i}".encode(), digest_size=16).digest()
        self._threads = [
            threading.Thread(target=self._run, args=(t,), name=f"ros2-{t.topic}", daemon=True)
            for t in chosen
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
        undeclare_all([*self._pubs.values(), *self._tokens])
        self._pubs, self._tokens = {}, []


@dataclass(frozen=True)
class GoalPolicy:
    """How a goal pose becomes a motion: a goal has no duration, so it takes the longest
    of ``min_duration_s``, its travel at ``speed_m_s`` and its turn at ``rate_rad_s``
    (the motion's average speeds; the planning file's trapezoid peaks about 5 % above).

    Attributes:
        speed_m_s: the tool's average speed, m/s.
        rate_rad_s: its average turning rate, rad/s.
        min_duration_s: the shortest motion, s.
        settle_s: after a goal's motion should have ended, how long before the next one
            is taken even if no status said so, s.
    """

    speed_m_s: float = 0.05
    rate_rad_s: float = 0.25
    min_duration_s: float = 1.0
    settle_s: float = 2.0

    def duration_s(self, distance_m: float, angle_rad: float) -> float:
        """The motion time of a goal ``distance_m`` and ``angle_rad`` away, s."""
        return max(self.min_duration_s, distance_m / self.speed_m_s, angle_rad / self.rate_rad_s)


def goal_motion(
    msg: Mapping[str, Any],
    p_world_tool: np.ndarray,
    R_world_tool: np.ndarray,
    policy: GoalPolicy = GoalPolicy(),
    default_trajectory: str = "trapezoid",
) -> Motion:
    """The motion a decoded goal (a ``PoseStamped`` as nested dicts) asks for, from the
    tool's pose now: a task-file move step, checked as one (its numbers, its bounds).

    Raises:
        InvalidInputError: the frame is not ``world``, or a number is bad (``field``
            names the message's field: ``pose.position``, ``pose.orientation``).
    """
    frame = str(msg["header"]["frame_id"])
    if frame != WORLD:
        raise InvalidInputError(
            "header.frame_id", repr(frame)[:40], f"'{WORLD}' (a goal in the world frame)"
        )
    pos, ori = msg["pose"]["position"], msg["pose"]["orientation"]
    p = [float(pos[k]) for k in "xyz"]
    quat = [float(ori[k]) for k in "wxyz"]  # ROS's (x, y, z, w) into jtservo's (w, x, y, z)
    step = {"type": "move", "position": p, "quaternion": quat, "duration_s": 1.0}
    try:
        (probe,) = Task.from_table({"name": "goal", "step": [step]}, GOAL_TOPIC).resolve(
            p_world_tool, R_world_tool, default_trajectory=default_trajectory
        )
        assert isinstance(probe, Motion)
        R = R_world_tool.T @ probe.R_world_goal
        angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
        dist = float(np.linalg.norm(probe.p_world_goal - p_world_tool))
        step["duration_s"] = policy.duration_s(dist, angle)
        (motion,) = Task.from_table({"name": "goal", "step": [step]}, GOAL_TOPIC).resolve(
            p_world_tool, R_world_tool, default_trajectory=default_trajectory
        )
    except InvalidInputError as exc:
        raise InvalidInputError(_goal_field(exc.field), exc.problem, exc.allowed) from None
    assert isinstance(motion, Motion)
    return motion


def _goal_field(field: str) -> str:
    """A task step's field (``step[0].position``) as the goal message's."""
    key = field.split(".")[-1]
    return {"position": "pose.position", "quaternion": "pose.orientation"}.get(key, key)


@dataclass
class GoalLog:
    """What became of each goal: one entry per sample (dicts: ``t_s``, ``seq``,
    ``accepted``, and ``motion_id``, ``position_m``, ``duration_s`` or ``why``)."""

    entries: list[dict[str, Any]] = field(default_factory=list)
    dropped: int = 0

    def summary(self) -> dict[str, Any]:
        """Counts and the entries."""
        ok = sum(1 for e in self.entries if e["accepted"])
        return {
            "received": len(self.entries) + self.dropped,
            "accepted": ok,
            "refused": len(self.entries) - ok,
            "dropped": self.dropped,  # arrived faster than they were checked
            "goals": list(self.entries),
        }


class GoalSubscriber:
    """Takes ``/jtservo/goal`` on the operator's session (see the module): each goal is
    decoded, checked and sent as a Primitive motion by ``operator``, one at a time, in
    a thread of its own (the Zenoh callback only queues it). A goal while a motion runs
    is refused (not queued behind it: a stale goal must not move the arm later);
    samples that arrive faster than they are checked are dropped and counted.

    Args:
        session: the operator's Zenoh session.
        operator: sends the motions (its system is the running deployment).
        policy: how a goal's duration is chosen.
        domain_id: the ROS 2 domain.
    """

    def __init__(
        self,
        session: zenoh.Session,
        operator: Operator,
        policy: GoalPolicy = GoalPolicy(),
        domain_id: int = DOMAIN_ID,
    ) -> None:
        self.operator = operator
        self.policy = policy
        self.log = GoalLog()
        self._queue: queue.Queue[tuple[bytes, bytes | None]] = queue.Queue(maxsize=4)
        self._stop = threading.Event()
        self._busy_until = -np.inf
        self._last_id = 0
        self._sub = session.declare_subscriber(
            topic_key(GOAL_TOPIC, POSE_STAMPED, domain_id), self._on_sample
        )
        self._tokens = declare_graph(
            session, ros_node_name("operator"), [("MS", GOAL_TOPIC, POSE_STAMPED)], domain_id
        )
        self._thread = threading.Thread(target=self._run, name="ros2-goal", daemon=True)
        self._thread.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        item = (bytes(sample.payload.to_bytes()), None if att is None else bytes(att.to_bytes()))
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.log.dropped += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                payload, att = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self._take(payload, att)

    def _busy(self) -> str | None:
        """Why a goal cannot be taken now, or None."""
        st = self.operator.system.read("primitive_status")
        if not st.empty and pb.STATES[int(st["state"])] == "running":
            return f"motion {int(st['motion_id'])} is running"
        now = self.operator.system.now
        if self._last_id and now < self._busy_until:
            if (
                st.empty
                or int(st["motion_id"]) != self._last_id
                or (pb.STATES[int(st["state"])] not in ("done", "rejected"))
            ):
                return f"goal motion {self._last_id} has not ended"
        return None

    def _take(self, payload: bytes, att: bytes | None) -> None:
        entry: dict[str, Any] = {"t_s": round(self.operator.system.now, 4)}
        seq = _attachment_seq(att)
        if seq is not None:
            entry["seq"] = seq
        try:
            msg = decode_ros2(POSE_STAMPED, payload, GOAL_TOPIC)
            busy = self._busy()
            if busy is not None:
                raise PrimitiveError(f"busy: {busy}")
            p, R, _ = self.operator.pose_now()
            motion = goal_motion(msg, p, R, self.policy, self.operator.planning.default_trajectory)
            try:
                self.operator.check([motion])
            except InvalidInputError as exc:  # named as the message's field, not a step's
                raise type(exc)(_goal_field(exc.field), exc.problem, exc.allowed) from None
            mid = self.operator.send(motion)
        except (InvalidInputError, PrimitiveError, RcsError) as exc:
            entry.update(accepted=False, why=str(exc))
        else:
            self._last_id = mid
            self._busy_until = self.operator.system.now + motion.duration_s + self.policy.settle_s
            entry.update(
                accepted=True,
                motion_id=mid,
                position_m=[round(float(v), 6) for v in motion.p_world_goal],
                duration_s=round(motion.duration_s, 4),
            )
        self.log.entries.append(entry)

    def close(self) -> None:
        """Stops taking goals."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        undeclare_all([self._sub, *self._tokens])


def _attachment_seq(att: bytes | None) -> int | None:
    """The sequence number of an ``rmw_zenoh`` attachment, or None."""
    if att is None or len(att) < 8:
        return None
    return int.from_bytes(att[:8], "little", signed=True)


__all__ = [
    "DOMAIN_ID",
    "GOAL_TOPIC",
    "TOPICS",
    "TYPE_HASHES",
    "GoalLog",
    "GoalPolicy",
    "GoalSubscriber",
    "Ros2Publisher",
    "attachment",
    "declare_graph",
    "goal_motion",
    "graph_key",
    "graph_token",
    "ros_node_name",
    "topic_key",
    "topics_of",
]
