"""A run's record: simulations laid end to end in one MCAP file, each a *segment*.

Every simulation starts at t = 0, so a run of several (the demo's timing, contact and
catch trials) puts each at its own offset on the file's clock, a gap after the last.
``/run/segment`` marks each one's beginning (what it is, its settings) and end (what it
measured); :mod:`jtservo.figures.replay` draws every figure from these and the channels.

Channels of a simulated system (:class:`SystemRecorder`):

- ``/rcs/<buffer>``: every common-memory write, exact, as a ``jtservo_msgs`` message
  generated from the buffer's typed schema (the camera pair without its images);
- standard ROS 2 views, so Foxglove and the ROS 2 bag tools show them:
  ``/joint_states`` (sensor_msgs/JointState, from ``joint_feedback``),
  ``/joint_torque_command`` (JointState effort, from ``torque``), ``/tool_pose`` and
  ``/goal_pose`` (geometry_msgs/PoseStamped, from ``cartesian_feedback`` and a Cartesian
  ``excmd``), ``/ball`` (geometry_msgs/PointStamped, from a valid ``ball_state``),
  ``/camera/image_a`` and ``/camera/image_b`` (sensor_msgs/CompressedImage, PNG);
- the plant's truth at every controller tick, for evaluation: ``/truth/joint_states``
  (q, q̇ and the applied torque), ``/truth/tool`` (PointStamped) and, with a force
  sensor in the scene, ``/ft_sensor`` (geometry_msgs/WrenchStamped, the sensor's frame,
  averaged over the tick);
- ``/rcs/trace``: the timing trace (process starts and finishes, writes, torque
  applications), in batches (``jtservo_msgs/msg/TraceBatch``);
- ``/run/segment`` and ``/run/result``: JSON in ``std_msgs/String`` (see the writer).

Frames: ``world`` is the K-1607 base frame. Times: one clock for the run. A message's
log time is the segment's offset plus the simulated time, ns, and a ROS 2 header's stamp
is on the same clock (the log time of the instant it stamps: a write, an exposure), in
every segment, so that plots by header stamp lay the segments end to end as log time
does. The ``/rcs`` records keep their own ``stamp`` and ``t_sample``: the writer's clock,
the segment's simulated time.
"""

from __future__ import annotations

import json
import os
import platform
import secrets
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np
from mcap.reader import make_reader

from jtservo import __version__
from jtservo._json import json_safe
from jtservo.primitive.buffers import REASONS, STATES
from jtservo.rcs import interrupt
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.trace import Trace
from jtservo.record import scene3d
from jtservo.record.bag import write_bag_metadata
from jtservo.record.exceptions import RecordError
from jtservo.record.schemas import (
    CAMERA_INFO,
    MARKER_ARRAY,
    POINT_STAMPED,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
    TRACE_BATCH,
    WRENCH_STAMPED,
)
from jtservo.record.writer import RunWriter
from jtservo.robot import k1607
from jtservo.robot.urdf import urdf
from jtservo.servo.buffers import FAULTS, MODES
from jtservo.servo.command import Mode
from jtservo.sim.board import BOARD_CAMERA
from jtservo.sim.controller import ControllerState
from jtservo.spatial import quat_from_matrix
from jtservo.workcell.geometry import workcell

NS = 1_000_000_000
#: The gap between two segments on the file's clock, ns.
SEGMENT_GAP_NS = NS
JOINTS = tuple(f"joint{i}" for i in range(1, 8))
WORLD = "world"

_SEGMENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "jtservo segment",
    "description": "the beginning or end of one simulation of the run",
    "type": "object",
    "properties": {
        "event": {"enum": ["begin", "end"]},
        "name": {"type": "string"},
        "kind": {"type": "string", "description": "timing, contact, task, catch_trial, ..."},
        "offset_ns": {"type": "integer", "description": "its t = 0 on the file's clock"},
        "info": {"type": "object", "description": "its settings (begin)"},
        "result": {"type": "object", "description": "what it measured (end)"},
    },
    "required": ["event", "name", "kind", "offset_ns"],
}
_RESULT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "jtservo run result",
    "description": "the command's summary, as printed with --json",
    "type": "object",
}
_TRACE_BATCH = 4000  # events per /rcs/trace message


@dataclass
class Segment:
    """One simulation in the record.

    Attributes:
        name: unique in the run.
        kind: what it is (the figures drawn from it depend on it).
        offset_ns: its t = 0 on the file's clock.
        info: its settings.
        end_ns: the latest simulated time recorded in it, ns (grows as it records).
        ended: its end has been written.
    """

    name: str
    kind: str
    offset_ns: int
    info: dict[str, Any] = field(default_factory=dict)
    end_ns: int = 0
    ended: bool = False

    def log_time(self, t_s: float) -> int:
        """The file's clock at simulated time ``t_s``, ns (and the segment's end grows)."""
        t = round(t_s * NS)
        if t > self.end_ns:
            self.end_ns = t
        return self.offset_ns + max(t, 0)


class RunRecord:
    """The run's MCAP file: metadata, the config, and the segments in order.

    Args:
        path: the ``.mcap`` file to write.
        command: the command that made it (``demo``, ``contact`` ...).
        argv: the command line, kept in the metadata.
    """

    def __init__(self, path: str | Path, command: str, argv: list[str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Written aside and renamed when finished: a run refused or killed half-way never
        # replaces the record of the last one. The partial file is this run's own
        # (a unique name, created exclusively): no other run truncates or removes it.
        self.partial = self.path.with_name(
            f".{self.path.name}.{os.getpid()}.{secrets.token_hex(4)}.partial"
        )
        os.close(os.open(self.partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        self.writer = RunWriter(self.partial)
        self._next_ns = 0
        self.segments: list[Segment] = []
        self._files: set[str] = set()
        self.closed = False
        self.writer.add_metadata(
            "run",
            {
                "command": command,
                "argv": json.dumps(list(argv or [])),
                "jtservo": __version__,
                "python": platform.python_version(),
                "host": platform.node(),
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            },
        )
        lim = k1607.spec().limits
        self.writer.add_metadata(
            "arm",
            {
                "model": "Robotics Research K-1607 (simulated)",
                "joints": json.dumps(JOINTS),
                "torque_limits_Nm": json.dumps(np.asarray(lim.torque).tolist()),
                "velocity_limits_rad_s": json.dumps(np.asarray(lim.velocity).tolist()),
                "frames": "world: the K-1607 base frame, +Z up; quaternions (w, x, y, z) in "
                "jtservo, (x, y, z, w) in the ROS 2 messages",
            },
        )
        # What the integer codes in the records mean, as this version numbers them.
        self.writer.add_metadata(
            "codes",
            {
                "primitive_states": json.dumps(list(STATES)),
                "primitive_reasons": json.dumps(list(REASONS)),
                "servo_modes": json.dumps([str(m) for m in MODES]),
                "servo_faults": json.dumps(list(FAULTS)),
                "controller_states": json.dumps([c.name for c in ControllerState]),
            },
        )

        # The arm for a 3D view, latched: the record's first message (scene3d).
        self.writer.write_ros2(
            "/robot_description", STRING, {"data": urdf(k1607.spec())}, 0, latched=True
        )

    def add_config(self, name: str, config: Mapping[str, Any]) -> None:
        """Keeps a config (its parsed table, or any JSON-ready mapping) as an attachment."""
        data = json.dumps(json_safe(dict(config)), indent=1).encode()
        self.writer.add_attachment(f"{name}.json", "application/json", data)

    def add_system_config(self, name: str, config: Any) -> None:
        """Keeps a :class:`~jtservo.system.SystemConfig` as ``config_<name>.json``:
        its table (what its TOML said), its source, the allocation it gave and the
        vision's settings, if it runs the vision."""
        vision = None if config.vision is None else asdict(config.vision)
        self.add_config(
            f"config_{name}",
            {
                "source": config.source,
                "table": dict(config.table),
                "describe": config.describe(),
                "vision": vision,
            },
        )
        files = {
            "servo_file": config.servo.servo_file,
            "gains_file": config.primitive.gains_file,
            "planning_file": config.primitive.planning_file,
            "catch_file": config.primitive.catch_file,
        }
        for key, f in files.items():  # None: the packaged file of this version
            if f is not None and Path(f).is_file() and f"{key}_{name}" not in self._files:
                self._files.add(f"{key}_{name}")
                self.add_file(f"{name}_{key}_{Path(f).name}", f)

    def add_file(self, name: str, path: str | Path) -> None:
        """Keeps a settings file as it was read (TOML, text)."""
        self.writer.add_attachment(name, "text/plain", Path(path).read_bytes())

    def begin(self, name: str, kind: str, info: Mapping[str, Any] | None = None) -> Segment:
        """Starts a segment after the last one."""
        if any(s.name == name for s in self.segments):
            raise ValueError(f"segment '{name}' already in the record")
        if self.segments:
            last = self.segments[-1]
            self._next_ns = max(self._next_ns, last.offset_ns + last.end_ns + SEGMENT_GAP_NS)
        seg = Segment(name, kind, self._next_ns, dict(json_safe(dict(info or {}))))
        self.segments.append(seg)
        self._segment_event(seg, "begin", info=seg.info)
        return seg

    def end(self, seg: Segment, result: Mapping[str, Any] | None = None) -> None:
        """Ends a segment with what it measured."""
        self._segment_event(seg, "end", result=json_safe(dict(result or {})))
        seg.ended = True

    def _segment_event(self, seg: Segment, event: str, **extra: Any) -> None:
        t = seg.offset_ns + (seg.end_ns if event == "end" else 0)
        payload = {"event": event, "name": seg.name, "kind": seg.kind, "offset_ns": seg.offset_ns}
        payload.update(extra)
        self.writer.write_json("/run/segment", "jtservo/Segment", _SEGMENT_SCHEMA, payload, t)

    def merge(
        self, seg: Segment, path: str | Path, duration_s: float = 0.0, shift_ns: int = 0
    ) -> None:
        """Copies a worker's record of one simulation into ``seg`` (at its offset, its
        times moved by ``shift_ns`` onto the run's clock); the segment lasts
        ``duration_s`` or up to the file's last message, if later."""
        # A malformed file raises RecordError here.
        self.writer.merge(path, seg.offset_ns + shift_ns, floor_at_zero=shift_ns != 0)
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        last = 0
        if summary is not None and summary.statistics is not None:
            last = int(summary.statistics.message_end_time)
        seg.end_ns = max(seg.end_ns, round(duration_s * NS), last)

    def result(self, summary: Mapping[str, Any]) -> None:
        """The command's summary, at the end of the run."""
        t = self._next_ns
        if self.segments:
            last = self.segments[-1]
            t = max(t, last.offset_ns + last.end_ns)
        self.writer.write_json(
            "/run/result", "jtservo/RunResult", _RESULT_SCHEMA, json_safe(dict(summary)), t
        )

    @property
    def simulated_s(self) -> float:
        """The longest simulated time of any segment so far, s."""
        return max((seg.end_ns for seg in self.segments), default=0) / NS

    def close(self) -> None:
        """Finishes the file (its summary and index) under its name; safe to call twice.
        A Ctrl-C meanwhile waits until the file is whole (then it is raised)."""
        if not self.closed:
            with interrupt.simulating():  # the signal is held back, not lost
                self.writer.close()
                self.partial.replace(self.path)
                self.closed = True
                write_bag_metadata(self.path)  # the folder is a rosbag2 bag

    def discard(self) -> None:
        """Drops the record (a run refused before it ran), keeping any earlier one."""
        if not self.closed:
            self.writer.close()
            self.closed = True
        self.partial.unlink(missing_ok=True)


class BufferRecorder:
    """Records every write of a common memory (a tap on a :class:`~jtservo.rcs.store.Store`):
    the lossless ``/rcs/<buffer>`` channels and their standard ROS 2 views.

    Args:
        writer: the file.
        segment: where on the file's clock (``Segment.log_time``).
        schemas: the store's record schemas, by name.
        camera_fovy_deg: the board camera's vertical field of view, deg: the first image
            pair also writes its ``/camera/camera_info`` (None: none).
    """

    def __init__(
        self,
        writer: RunWriter,
        segment: Segment,
        schemas: Mapping[str, RecordSchema],
        camera_fovy_deg: float | None = None,
    ) -> None:
        self.writer = writer
        self.segment = segment
        self._schemas = dict(schemas)
        self._fovy = camera_fovy_deg  # the board camera's, for its CameraInfo
        self._camera_info = False
        self._next_goal_ns = 0
        self._pair = (
            _without_images(self._schemas["camera_pair"])
            if "camera_pair" in self._schemas
            else None
        )
        cartesian = (Mode.WORLD, Mode.TOOL, Mode.OBJECT, Mode.ELBOW)
        self._cartesian_codes = {MODES.index(m) for m in cartesian}

    def on_write(self, name: str, rec: np.ndarray) -> None:
        """The store's tap: one write of buffer ``name``."""
        w = self.writer
        seg = self.segment
        t = stamp_ns = seg.log_time(float(rec["stamp"][0]))  # one clock: the stamp is t
        r = rec[0]
        if name == "camera_pair":
            assert self._pair is not None
            w.write_image("/camera/image_a", r["image_a"], seg.log_time(r["t_a"]), "camera", t)
            w.write_image("/camera/image_b", r["image_b"], seg.log_time(r["t_b"]), "camera", t)
            if not self._camera_info and self._fovy is not None:
                h, wd = r["image_a"].shape[:2]
                info = scene3d.camera_info(t, wd, h, self._fovy)
                w.write_ros2("/camera/camera_info", CAMERA_INFO, info, t, latched=True)
                self._camera_info = True
            small = np.zeros(1, dtype=self._pair.dtype)
            for f in small.dtype.names or ():
                small[f] = rec[f]
            w.write_record("/rcs/camera_pair", self._pair, small, t)
            return
        w.write_record(f"/rcs/{name}", self._schemas[name], rec, t)
        if name == "joint_feedback":
            w.write_joint_state("/joint_states", stamp_ns, JOINTS, r["q"], r["qd"], None, t)
        elif name == "torque":
            w.write_joint_state("/joint_torque_command", stamp_ns, JOINTS, None, None, r["tau"], t)
        elif name == "cartesian_feedback":
            w.write_vectors(
                "/tool_pose", POSE_STAMPED, stamp_ns, WORLD, r["p"], _quat(r["R"]), log_time_ns=t
            )
        elif name == "excmd" and int(r["mode"]) in self._cartesian_codes:
            goal = (r["p_desired"], _quat(r["R_desired"]))
            w.write_vectors("/goal_pose", POSE_STAMPED, stamp_ns, WORLD, *goal, log_time_ns=t)
            if t >= self._next_goal_ns:
                self._next_goal_ns = t + round(scene3d.MARKER_PERIOD_S * NS)
                marker = scene3d.point_marker(t, "goal", r["p_desired"], 0.02, _GOAL_RGB)
                w.write_ros2("/markers", MARKER_ARRAY, marker, t)
        elif name == "ball_state" and int(r["valid"]):
            w.write_vectors("/ball", POINT_STAMPED, stamp_ns, WORLD, r["p_world"], log_time_ns=t)
            d = 2.0 * BALL_RADIUS_M
            marker = scene3d.point_marker(t, "ball_estimate", r["p_world"], d, _ESTIMATE_RGB)
            w.write_ros2("/markers", MARKER_ARRAY, marker, t)


_GOAL_RGB = (0.1, 0.8, 0.2)
_ESTIMATE_RGB = (1.0, 0.5, 0.0)
BALL_RADIUS_M = workcell().ball.radius_m


#: Writes a real-time process keeps before it encodes them as they come (see below).
DEFERRED_WRITES = 100_000


@contextmanager
def store_recording(store: Any, path: str | Path) -> Iterator[None]:
    """Records every write to ``store`` into its own file for the ``with`` block (an OS
    process of a real-time run, on its clock; the parent merges the files).

    Encoding a write takes about 65 µs, which inside a process's cycle doubled the
    real-time processes' measured times and caused overruns; the tap only keeps the
    record (its array is never written again) and the writes are encoded when the block
    ends. Past :data:`DEFERRED_WRITES` (a long run; about 100 MB) they are encoded as
    they come.
    """
    writer = RunWriter(path)
    rec = BufferRecorder(writer, Segment(Path(path).stem, "part", 0), store.schemas)
    kept: list[tuple[str, np.ndarray]] = []

    def keep(name: str, value: np.ndarray) -> None:
        if len(kept) < DEFERRED_WRITES:
            kept.append((name, value))
        else:
            rec.on_write(name, value)

    store.taps.append(keep)
    try:
        yield
    finally:
        store.taps.remove(keep)
        try:
            for name, value in kept:
                rec.on_write(name, value)
        finally:
            writer.close()


class SystemChannels:
    """One simulated system's channels in a segment, from what the recorder reads of it:
    its common-memory writes (:meth:`on_write`), the plant's state at each tick
    (:meth:`on_tick`), paths (:meth:`write_points`) and its trace (:func:`write_trace`).

    Apart from the system itself, so that another OS process can run it on what the
    simulation sends (:mod:`jtservo.record.background`) and write the same file.

    Args:
        writer: the file.
        segment: where on the file's clock (``Segment.log_time``).
        schemas: the store's record schemas, by name.
        model: the plant's MuJoCo model (the scene, the camera, the moving bodies).
        force_sensor: the scene has the force sensor (``/ft_sensor``).
    """

    def __init__(
        self,
        writer: RunWriter,
        segment: Segment,
        schemas: Mapping[str, RecordSchema],
        model: Any,
        force_sensor: bool,
    ) -> None:
        self.writer = writer
        self.segment = segment
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, BOARD_CAMERA)
        fovy = float(model.cam_fovy[cam]) if cam >= 0 else None
        self.buffers = BufferRecorder(writer, segment, schemas, fovy)
        self.on_write = self.buffers.on_write
        self._ft = force_sensor
        self._spec = k1607.spec()
        write_scene(writer, segment, model)
        #: The geoms that move with the ball and the cup (``/scene/moving``).
        self.moving = scene3d.scene_geoms(model)[2]
        self._next_tf_ns = self._next_marker_ns = 0

    def on_tick(self, t_s: float, plant: Any) -> None:
        """The plant's truth at one controller tick (a :class:`~jtservo.sim.plant.Plant`,
        or anything with its ``q``, ``qd``, ``commanded_torque``, ``tool_position``,
        ``sensor_mean`` and the ``model``/``data`` of the moving geoms)."""
        w = self.writer
        t = stamp = self.segment.log_time(t_s)
        w.write_joint_state(
            "/truth/joint_states", stamp, JOINTS, plant.q, plant.qd, plant.commanded_torque, t
        )
        w.write_vectors(
            "/truth/tool", POINT_STAMPED, stamp, WORLD, plant.tool_position, log_time_ns=t
        )
        if self._ft:
            f, m = plant.sensor_mean("ft_force"), plant.sensor_mean("ft_torque")
            w.write_vectors("/ft_sensor", WRENCH_STAMPED, stamp, "ft_sensor", f, m, log_time_ns=t)
        if t >= self._next_tf_ns:  # the arm's frames, 50 Hz
            self._next_tf_ns = t + round(scene3d.TF_PERIOD_S * NS)
            poses = scene3d.link_poses(self._spec, plant.q)
            w.write_tf("/tf", t, scene3d.LINK_FRAMES, poses, t)
        if self.moving and t >= self._next_marker_ns:  # the ball, the cup
            self._next_marker_ns = t + round(scene3d.MARKER_PERIOD_S * NS)
            markers = scene3d.geom_markers(plant.model, plant.data, self.moving, t)
            w.write_ros2("/scene/moving", MARKER_ARRAY, markers, t)

    def write_points(self, topic: str, t_s: np.ndarray, p: np.ndarray) -> None:
        """Writes a path (N,) s, (N, 3) world m, as PointStamped messages."""
        for ti, pi in zip(t_s.tolist(), p, strict=True):
            t = self.segment.log_time(ti)
            self.writer.write_vectors(topic, POINT_STAMPED, t, WORLD, pi, log_time_ns=t)


class PathRecorder(Protocol):
    """What an episode writes its own channels through (:class:`SystemRecorder`, or
    :class:`~jtservo.record.background.BackgroundRecorder`)."""

    def write_points(self, topic: str, t_s: np.ndarray, p: np.ndarray) -> None:
        """Writes a path (N,) s, (N, 3) world m, as PointStamped messages."""


class SystemRecorder:
    """Records one simulated system into a segment: its common memory, the plant's truth
    and, at :meth:`finish`, its timing trace (:class:`SystemChannels`, hooked to the
    system's store and its tick recorders).

    Args:
        writer: the file.
        segment: where on the file's clock (``Segment.log_time``).
        system: a :class:`~jtservo.system.LockstepSystem` (its store and recorders
            are hooked here).
        truth: record the plant's state every controller tick.
    """

    def __init__(self, writer: RunWriter, segment: Segment, system: Any, truth: bool = True):
        self.writer = writer
        self.segment = segment
        self.system = system
        plant = system.plant
        self.channels = SystemChannels(
            writer, segment, system.store.schemas, plant.model, plant.has_sensor("ft_force")
        )
        self._on_write = self.channels.on_write
        self._on_tick = self.channels.on_tick
        system.store.taps.append(self._on_write)
        if truth:
            system.recorders.append(self._on_tick)
        #: What the segment measured: the caller fills it; it goes into the segment's end.
        self.result: dict[str, Any] = {}
        self.finished = False

    def write_points(self, topic: str, t_s: np.ndarray, p: np.ndarray) -> None:
        """Writes a path (N,) s, (N, 3) world m, as PointStamped messages."""
        self.channels.write_points(topic, t_s, p)

    def close(self) -> None:
        """Finishes and closes the file (a file of the episode's own)."""
        self.finish()
        self.writer.close()

    def finish(self) -> None:
        """Writes the timing trace and detaches from the system."""
        if self.finished:
            return
        self.finished = True
        write_trace(self.writer, self.segment, self.system.trace)
        if self._on_write in self.system.store.taps:
            self.system.store.taps.remove(self._on_write)
        if self._on_tick in self.system.recorders:
            self.system.recorders.remove(self._on_tick)


def write_trace(writer: RunWriter, segment: Segment, trace: Trace) -> None:
    """The trace's events as ``/rcs/trace`` batches; its processor map goes in the
    segment's end (``result["processors"]``)."""
    ev = trace.events
    for i in range(0, len(ev), _TRACE_BATCH):
        chunk = ev[i : i + _TRACE_BATCH]
        payload = {
            "t_ns": [e[0] for e in chunk],
            "kind": [e[1] for e in chunk],
            "name": [e[2] for e in chunk],
            "seq": [e[3] for e in chunk],
            "t_sample_ns": [e[4] for e in chunk],
        }
        t = segment.log_time(chunk[-1][0] / NS)
        writer.write_ros2("/rcs/trace", TRACE_BATCH, payload, t)


def write_scene(writer: RunWriter, segment: Segment, model: Any) -> None:
    """A segment's fixed frames (``/tf_static``) and fixed objects (``/scene``), latched,
    at its start, from the simulated work cell's MuJoCo model (:mod:`scene3d`)."""
    t = segment.log_time(0.0)
    tf = scene3d.tf_message(scene3d.static_transforms(k1607.spec(), model, t))
    writer.write_ros2("/tf_static", TF_MESSAGE, tf, t, latched=True)
    fixed, on_arm, _ = scene3d.scene_geoms(model)
    if fixed or on_arm:
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        markers = scene3d.geom_markers(model, data, fixed, t)
        markers["markers"] += scene3d.geom_markers(model, data, on_arm, t, True)["markers"]
        writer.write_ros2("/scene", MARKER_ARRAY, markers, t, latched=True)


def write_plant_log(writer: RunWriter, segment: Segment, log: Mapping[str, np.ndarray]) -> None:
    """A plant log gathered after the run (a real-time run's: t, q, tool, tau at each
    tick) as ``/truth/joint_states`` and ``/truth/tool``, and the arm's frames on ``/tf``."""
    spec, next_tf = k1607.spec(), 0
    for t, q, p, tau in zip(log["t"], log["q"], log["tool"], log["tau"], strict=True):
        lt = segment.log_time(float(t))  # and the stamp: one clock
        writer.write_joint_state("/truth/joint_states", lt, JOINTS, q, None, tau, lt)
        writer.write_vectors("/truth/tool", POINT_STAMPED, lt, WORLD, p, log_time_ns=lt)
        if lt >= next_tf:  # the arm's frames, as a lockstep run records them
            next_tf = lt + round(scene3d.TF_PERIOD_S * NS)
            poses = scene3d.link_poses(spec, q)
            writer.write_tf("/tf", lt, scene3d.LINK_FRAMES, poses, lt)


def merge_parts(
    record: RunRecord, seg: Segment, folder: str | Path, shift_ns: Mapping[str, int] | None = None
) -> list[str]:
    """Merges the files a real-time run's OS processes wrote (:func:`store_recording`)
    into ``seg``, then removes the folder; returns the processes whose file was lost
    (killed before they closed it).

    Args:
        shift_ns: for a deployment's files (``<node>.<board>.mcap``), what puts each
            node's times on the run's clock, ns, by node.
    """
    lost: list[str] = []
    shifts = dict(shift_ns or {})
    try:
        for f in sorted(Path(folder).glob("*.mcap")):
            node = f.stem.split(".")[0] if "." in f.stem else ""
            try:
                record.merge(seg, f, shift_ns=shifts.get(node, 0))
            except RecordError:  # a process killed before it closed its file
                lost.append(f.stem)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return lost


def parts_folder(record: RunRecord) -> Path:
    """A new folder beside the record for the parts of a real-time run."""
    return Path(tempfile.mkdtemp(prefix=".realtime-", dir=record.path.parent))


@contextmanager
def recording(
    record: RunRecord | None,
    system: Any,
    name: str,
    kind: str,
    info: Mapping[str, Any] | None = None,
    truth: bool = True,
) -> Iterator[SystemRecorder | None]:
    """Records ``system`` as a segment of ``record`` for the ``with`` block (nothing if
    ``record`` is None). The segment's end carries ``recorder.result`` and the trace's
    processor map."""
    if record is None:
        yield None
        return
    seg = record.begin(name, kind, info)
    record.add_system_config(name, system.config)
    rec = SystemRecorder(record.writer, seg, system, truth)
    try:
        yield rec
    finally:
        rec.finish()
        record.end(seg, {**rec.result, "processors": dict(system.trace.processor)})


def recorded_schemas(schemas: Iterable[RecordSchema]) -> list[RecordSchema]:
    """The record layouts as a :class:`BufferRecorder` writes them (the camera pair
    without its images, which go on their own channels)."""
    return [_without_images(s) if s.name == "camera_pair" else s for s in schemas]


def _without_images(schema: RecordSchema) -> RecordSchema:
    fields = tuple(f for f in schema.fields if not f.name.startswith("image_"))
    return RecordSchema(schema.name, fields, schema.doc + " (images on /camera/image_a, _b)")


def _quat(R: np.ndarray) -> np.ndarray:
    return quat_from_matrix(np.asarray(R, dtype=float))
