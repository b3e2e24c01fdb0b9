"""Writing one run's record: an MCAP file that Foxglove, ``ros2 bag`` and rosbags open.

Every channel is ROS 2 CDR with its ``ros2msg`` definition (the file's profile is
``ros2``), of three kinds:

- record channels (:meth:`RunWriter.write_record`): a common-memory record, header
  included, as a ``jtservo_msgs/msg/<Record>`` message generated from its typed schema
  (:func:`~jtservo.record.schemas.record_msgdef`); its CDR is the record's own bytes, so
  it is exact, NaN and ±inf included.
- ROS 2 channels (:meth:`RunWriter.write_ros2` and :meth:`RunWriter.write_image`): the
  standard messages of :mod:`jtservo.record.schemas`, so that the arm's joint states,
  poses and wrenches show in Foxglove's 3D and plot panels as they are.
- JSON channels (:meth:`RunWriter.write_json`): a ``std_msgs/String`` carrying a JSON
  text, its JSON Schema in the channel's metadata, for what no message structure fits
  (a segment's settings and results, the run's summary); the reader returns the JSON.

Times: ``log_time_ns`` is the run's clock in integer nanoseconds (the simulated time in
a lockstep run); it is also the message's publish time. Stamps inside ROS 2 messages are
``builtin_interfaces/Time`` (sec, nanosec) from integer nanoseconds too.

Frames and orientation order follow the project (quaternions (w, x, y, z)); the ROS 2
builders below convert to ROS's (x, y, z, w).
"""

from __future__ import annotations

import functools
import io
import json
import math
import os
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import IO, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from numpy.typing import ArrayLike

from jtservo import __version__
from jtservo.exceptions import InvalidInputError, ShapeError
from jtservo.rcs.schema import RecordSchema
from jtservo.record.bag import QOS_LATCHED, QOS_VOLATILE
from jtservo.record.cdr import Encoder, cdr_encoder
from jtservo.record.exceptions import RecordError
from jtservo.record.reader import RunReader
from jtservo.record.schemas import (
    CAMERA_INFO,
    CDR_LE,
    COMPRESSED_IMAGE,
    JOINT_STATE,
    MARKER_ARRAY,
    POINT_STAMPED,
    POSE_STAMPED,
    ROS2_MSGDEFS,
    STRING,
    TF_MESSAGE,
    WRENCH_STAMPED,
    record_msgdef,
    record_type_name,
    ros2_msgdef,
)

_NS = 1_000_000_000
_U64 = 2**64
_TIME = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec
#: mcap's default. Larger chunks compress better (4 MiB ones: 16 % smaller on joint
#: feedback records), but a reader of one topic decompresses every chunk that holds it.
_CHUNK_BYTES = 1024 * 1024
#: PNG level 1, not Pillow's 6: images are encoded on the simulation's path, and on a
#: 640×480 render it is three times faster for twice the size (8 ms and 54 kB against
#: 24 ms and 29 kB here).
_PNG_LEVEL = 1


@dataclass
class _Channel:
    id: int
    schema_name: str
    schema_encoding: str
    message_encoding: str
    count: int = 0


class _RecordEncoder:
    """Encodes one record schema's records as their ROS 2 message's CDR: the
    encapsulation header, then the record's own bytes up to its last field (the layout
    is aligned as CDR aligns, and CDR has no padding at the end). One bytes copy: about
    1 µs a record, exact."""

    def __init__(self, schema: RecordSchema) -> None:
        dtype = schema.dtype
        assert dtype.fields is not None
        self.schema = schema
        self.dtype = dtype
        self.end = max(off + sub.itemsize for sub, off, *_ in dtype.fields.values())

    def __call__(self, rec: np.ndarray) -> bytes:
        return CDR_LE + rec.tobytes()[: self.end]


def _cdr_string(text: str) -> bytes:
    """A ``std_msgs/String``'s CDR: its one string (uint32 length with the NUL, the
    UTF-8 bytes, the NUL)."""
    data = text.encode()
    return CDR_LE + _U32.pack(len(data) + 1) + data + b"\x00"


def _jsonable(x: Any) -> Any:
    """``x`` with numpy values made Python ones and non-finite floats None (recursively)."""
    if isinstance(x, float):  # np.float64 too: it subclasses float
        return float(x) if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, length; channel, sequence, times
_MESSAGE_FIXED = _MESSAGE_RECORD.size - struct.calcsize("<BQ")  # a Message's fixed fields


class _ChunkedWriter(McapWriter):
    """The ``mcap`` library's writer with a faster :meth:`add_message` for a chunked file.

    The library builds a ``Message`` object for every message and writes each of its
    fields through a stream object (about 10 µs a message; a recorded catch trial has
    12,700 and a merge copies them again). This one makes the same bookkeeping (the
    file's statistics, the chunk's time span and message index) and writes the record
    with one ``struct`` call, by the MCAP spec's layout: the file is byte for byte the
    library's (``tests/test_record.py`` writes both). It reaches into the library's
    writer (its private statistics and chunk builder, checked when it starts); a
    library without them gets the library's own ``add_message``.
    """

    def start(self, *args: Any, **kwargs: Any) -> None:
        super().start(*args, **kwargs)  # (the library's own parameters and defaults)
        cb = getattr(self, "_Writer__chunk_builder", None)
        self._fast = (
            cb is not None
            and hasattr(self, "_Writer__statistics")
            and hasattr(self, "_Writer__maybe_finalize_chunk")
            and isinstance(getattr(getattr(cb, "record_writer", None), "_buffer", None), io.BytesIO)
            and isinstance(getattr(cb, "message_indices", None), dict)
        )

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not getattr(self, "_fast", False):
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics  # type: ignore[attr-defined]
        st.message_start_time = (
            log_time if st.message_count == 0 else min(log_time, st.message_start_time)
        )
        st.message_end_time = max(log_time, st.message_end_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        cb.message_start_time = (
            log_time if cb.num_messages == 0 else min(cb.message_start_time, log_time)
        )
        cb.message_end_time = max(cb.message_end_time, log_time)
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(
            _MESSAGE_RECORD.pack(
                Opcode.MESSAGE,
                _MESSAGE_FIXED + len(data),
                channel_id,
                sequence,
                log_time,
                publish_time,
            )
        )
        buf.write(data)
        self._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]


class RunWriter:
    """Writes one run's MCAP file; a context manager (the file is finished on exit, also
    after an error, so what was written until then can be read).

    Schemas and channels are registered on first use: one channel per topic, with one
    schema (a topic written again with another schema raises). Chunks are zstd
    compressed; the file carries a summary (channels, schemas, message counts, chunk,
    metadata and attachment indexes), so a reader seeks to one topic's chunks.

    Args:
        path: the file to create (replaced if it exists).
        chunk_bytes: uncompressed size at which a chunk is closed, bytes.

    Raises:
        RecordError: the file cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], chunk_bytes: int = _CHUNK_BYTES) -> None:
        self.path = os.fspath(path)
        try:
            self._stream: IO[bytes] = open(self.path, "wb")  # closed in close()
        except OSError as exc:
            raise RecordError(f"{self.path}: cannot create ({exc.strerror})") from None
        self._mcap = _ChunkedWriter(
            self._stream, chunk_size=chunk_bytes, compression=CompressionType.ZSTD
        )
        # Profile "ros2": every channel is CDR with a ros2msg schema (rosbag2's MCAP
        # storage and rosbags require it).
        self._mcap.start(profile="ros2", library=f"jtservo/{__version__} {LIBRARY_IDENTIFIER}")
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, _Channel] = {}
        self._records: dict[str, tuple[_Channel, _RecordEncoder]] = {}
        self._json_topics: dict[str, str] = {}  # topic -> the schema name it was given
        self._closed = False

    # --- context manager -----------------------------------------------------------

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Writes the summary and closes the file; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.finish()
        finally:
            self._stream.close()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, by topic (merged ones included)."""
        return {topic: ch.count for topic, ch in self._channels.items()}

    # --- registration --------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RecordError(f"{self.path}: the writer is closed")

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        sid = self._schemas.get(key)
        if sid is None:
            sid = self._schemas[key] = self._mcap.register_schema(name, encoding, data)
        return sid

    def _channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        metadata: Mapping[str, str] | None = None,
    ) -> _Channel:
        """The topic's channel, registered with its schema if new."""
        ch = self._channels.get(topic)
        if ch is not None:
            if (ch.schema_name, ch.schema_encoding, ch.message_encoding) != (
                schema_name,
                schema_encoding,
                message_encoding,
            ):
                raise RecordError(
                    f"{self.path}: topic '{topic}' has schema '{ch.schema_name}' "
                    f"({ch.schema_encoding}/{ch.message_encoding}), not '{schema_name}' "
                    f"({schema_encoding}/{message_encoding})"
                )
            return ch
        self._check_open()
        sid = self._schema_id(schema_name, schema_encoding, schema_data) if schema_name else 0
        # Every channel offers its QoS, as rosbag2's MCAP storage writes it (and reads it:
        # the bag's metadata.yaml must say the same).
        meta = {"offered_qos_profiles": QOS_VOLATILE, **(metadata or {})}
        cid = self._mcap.register_channel(topic, message_encoding, sid, meta)
        ch = self._channels[topic] = _Channel(cid, schema_name, schema_encoding, message_encoding)
        return ch

    def _add(self, ch: _Channel, log_time_ns: int, data: bytes) -> None:
        if self._closed:
            raise RecordError(f"{self.path}: the writer is closed")
        if not 0 <= log_time_ns < _U64:
            raise InvalidInputError("log_time_ns", str(log_time_ns), "0 <= t < 2**64 ns")
        ch.count += 1
        self._mcap.add_message(ch.id, log_time_ns, data, log_time_ns, ch.count & 0xFFFFFFFF)

    # --- JSON ----------------------------------------------------------------------

    def write_json(
        self,
        topic: str,
        schema_name: str,
        schema: Mapping[str, Any],
        payload: Mapping[str, Any],
        log_time_ns: int,
    ) -> None:
        """Writes a JSON text as a ``std_msgs/String`` message; the channel's metadata
        holds ``content_type: application/json``, the JSON Schema of the payload
        (``json_schema``) and its name (``json_schema_name``), and the reader returns the
        parsed JSON (:meth:`~jtservo.record.reader.RunReader.messages`).

        Args:
            topic: the channel's topic.
            schema_name: the JSON Schema's name; it is stored once per topic (later calls
                on the topic only check the name).
            schema: the JSON Schema of the payload.
            payload: the message; numpy scalars and arrays are converted, and NaN and
                ±inf written as ``null``, at any depth.
            log_time_ns: the run's clock, ns.

        Raises:
            RecordError: the topic already has another schema, or the writer is closed.
            InvalidInputError: ``log_time_ns`` out of range, or the payload is not JSON.
        """
        known = self._json_topics.get(topic)
        if known is None:
            meta = {
                "content_type": "application/json",
                "json_schema_name": schema_name,
                "json_schema": json.dumps(_jsonable(schema), allow_nan=False),
            }
            ch = self._ros2_channel(topic, STRING, metadata=meta)
            self._json_topics[topic] = schema_name
        elif known != schema_name:
            raise RecordError(
                f"{self.path}: topic '{topic}' has JSON schema '{known}', not '{schema_name}'"
            )
        else:
            ch = self._channels[topic]
        try:
            # Plain values (the trace's batches of ints and strings) go straight to the C
            # encoder; numpy values and non-finite floats take the conversion first.
            text = json.dumps(payload, allow_nan=False, separators=(",", ":"))
        except (TypeError, ValueError):
            try:
                text = json.dumps(_jsonable(payload), allow_nan=False, separators=(",", ":"))
            except (TypeError, ValueError) as exc:
                raise InvalidInputError(f"{topic} payload", str(exc), "JSON values") from None
        self._add(ch, log_time_ns, _cdr_string(text))

    def declare_record(self, topic: str, record_schema: RecordSchema) -> None:
        """Registers a record channel before (or without) any message, so that a reader
        finds the topic and its fields even if nothing is ever written on it."""
        if topic in self._records:
            return
        text = record_msgdef(record_schema).encode()
        ch = self._channel(
            topic, record_type_name(record_schema), SchemaEncoding.ROS2, text, MessageEncoding.CDR
        )
        self._records[topic] = (ch, _RecordEncoder(record_schema))

    def _record_entry(
        self, topic: str, record_schema: RecordSchema
    ) -> tuple[_Channel, _RecordEncoder]:
        entry = self._records.get(topic)
        if entry is None:
            self.declare_record(topic, record_schema)
            return self._records[topic]
        encoder = entry[1]
        if encoder.schema != record_schema:
            raise RecordError(
                f"{self.path}: topic '{topic}' has record schema "
                f"'{encoder.schema.name}' {encoder.schema.fields}, not "
                f"'{record_schema.name}' {record_schema.fields}"
            )
        # An equal schema made again (each simulation builds its own): adopt it, so that
        # the identity test above passes from now on.
        encoder.schema, encoder.dtype = record_schema, record_schema.dtype
        return entry

    def write_record(
        self, topic: str, record_schema: RecordSchema, rec: np.ndarray, log_time_ns: int
    ) -> None:
        """Writes one common-memory record, header included, as its ROS 2 message
        (:func:`~jtservo.record.schemas.record_msgdef`): its own bytes, exact.

        Args:
            topic: the channel's topic (usually the buffer's name).
            record_schema: the record's layout; the topic keeps the first one given.
            rec: the record, a (1,) structured array of ``record_schema.dtype``.
            log_time_ns: the run's clock, ns.

        Raises:
            InvalidInputError: ``rec`` is not a (1,) array of the schema's dtype.
            RecordError: the topic already has another schema, or the writer is closed.
        """
        entry = self._records.get(topic)
        if entry is None or entry[1].schema is not record_schema:
            entry = self._record_entry(topic, record_schema)
        ch, encode = entry
        if (rec.dtype is not encode.dtype and rec.dtype != encode.dtype) or rec.shape != (1,):
            raise ShapeError(
                f"{topic} record",
                f"shape {rec.shape}, dtype {rec.dtype}",
                f"a (1,) array of the {record_schema.name} dtype",
            )
        self._add(ch, log_time_ns, encode(rec))

    # --- ROS 2 ---------------------------------------------------------------------

    def write_ros2(
        self,
        topic: str,
        type_name: str,
        msg: Mapping[str, Any],
        log_time_ns: int,
        msgdef: str | None = None,
        latched: bool = False,
    ) -> None:
        """Writes a ROS 2 message in CDR (schema encoding ``ros2msg``).

        Args:
            topic: the channel's topic.
            type_name: the ROS 2 type, ``package/msg/Type``.
            msg: the message as nested dicts (missing fields take their defaults); numpy
                arrays are accepted, uint8 ones as bytes.
            log_time_ns: the run's clock, ns.
            msgdef: the full ``ros2msg`` definition; by default the one in
                :data:`~jtservo.record.schemas.ROS2_MSGDEFS`.
            latched: the topic is offered transient-local (``/tf_static``, a robot
                description), when its channel is made.

        Raises:
            InvalidInputError: an unknown type without ``msgdef``, or a message that does
                not encode as the type.
            RecordError: the topic already has another type, or the writer is closed.
        """
        ch = self._ros2_channel(topic, type_name, _msgdef(type_name, msgdef), latched)
        data = encode_ros2(type_name, msg, msgdef, f"{topic} message")
        self._add(ch, log_time_ns, data)

    # The recorders' messages, at every write and every tick: the bytes of
    # :meth:`write_ros2` with the builders below, packed by one struct call each.

    def _ros2_channel(
        self,
        topic: str,
        type_name: str,
        text: str | None = None,
        latched: bool = False,
        metadata: Mapping[str, str] | None = None,
    ) -> _Channel:
        """The topic's ROS 2 channel, made with the type's definition (``text``, default
        the packaged one) if new; ``latched`` offers it transient-local."""
        ch = self._channels.get(topic)
        if ch is None or ch.schema_name != type_name:
            meta = {
                **(metadata or {}),
                **({"offered_qos_profiles": QOS_LATCHED} if latched else {}),
            }
            data = (text if text is not None else _msgdef(type_name, None)).encode()
            ch = self._channel(
                topic, type_name, SchemaEncoding.ROS2, data, MessageEncoding.CDR, meta or None
            )
        return ch

    def write_joint_state(
        self,
        topic: str,
        stamp_ns: int,
        names: tuple[str, ...],
        position: np.ndarray | None,
        velocity: np.ndarray | None,
        effort: np.ndarray | None,
        log_time_ns: int,
    ) -> None:
        """Writes :func:`joint_state` (``stamp_ns``, ``names``, ...) as
        :meth:`write_ros2` would, fast: the arrays (n,) float64 (None: left empty)."""
        parts = [
            () if a is None else _vec(f"{topic} {k}", a, len(names))
            for k, a in (("position", position), ("velocity", velocity), ("effort", effort))
        ]
        packer = _joint_state_packer(names, (len(parts[0]), len(parts[1]), len(parts[2])))
        ch = self._ros2_channel(topic, JOINT_STATE)
        self._add(ch, log_time_ns, packer.pack(int(stamp_ns), *parts))

    def write_vectors(
        self,
        topic: str,
        type_name: str,
        stamp_ns: int,
        frame_id: str,
        *vectors: np.ndarray,
        log_time_ns: int,
    ) -> None:
        """Writes a PointStamped (p), PoseStamped (p, quat (w, x, y, z)) or
        WrenchStamped (force, torque) as :meth:`write_ros2` with :func:`point_stamped`,
        :func:`pose_stamped` or :func:`wrench_stamped` would, fast."""
        sizes = _VECTOR_TYPES[type_name]
        if len(vectors) != len(sizes):
            raise ShapeError(f"{topic} message", f"{len(vectors)} arrays", f"{len(sizes)}")
        parts = [_vec(f"{topic} message", v, n) for v, n in zip(vectors, sizes, strict=True)]
        if type_name == POSE_STAMPED:  # (w, x, y, z) here, (x, y, z, w) in ROS
            w, x, y, z = parts[1]
            parts[1] = [x, y, z, w]
        packer = _vectors_packer(frame_id, sizes)
        ch = self._ros2_channel(topic, type_name)
        self._add(ch, log_time_ns, packer.pack(int(stamp_ns), *parts))

    def write_tf(
        self,
        topic: str,
        stamp_ns: int,
        frames: tuple[tuple[str, str], ...],
        poses: np.ndarray,
        log_time_ns: int,
        latched: bool = False,
    ) -> None:
        """Writes a ``tf2_msgs/TFMessage`` as :meth:`write_ros2` would, fast (one struct
        call): transforms (parent, child) in ``frames``, all stamped ``stamp_ns``, their
        poses (n, 7) as translation (x, y, z) m then rotation (x, y, z, w)."""
        ch = self._ros2_channel(topic, TF_MESSAGE, latched=latched)
        self._add(ch, log_time_ns, tf_cdr(stamp_ns, frames, poses))

    def write_image(
        self,
        topic: str,
        image: ArrayLike,
        stamp_ns: int,
        frame_id: str,
        log_time_ns: int,
    ) -> None:
        """Writes an image as a PNG ``sensor_msgs/msg/CompressedImage``.

        Args:
            topic: the channel's topic.
            image: uint8 grey (H, W) (or RGB (H, W, 3)), row 0 = top.
            stamp_ns: the exposure time, ns.
            frame_id: the camera's optical frame.
            log_time_ns: the run's clock, ns.

        Raises:
            ShapeError: not a uint8 (H, W) or (H, W, 3) array.
        """
        from PIL import Image  # Pillow is slow to import, and only images need it

        arr = np.asarray(image)
        if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
            raise ShapeError("image", f"{arr.dtype} {arr.shape}", "uint8 (H, W) or (H, W, 3)")
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(arr)).save(
            buf, format="PNG", compress_level=_PNG_LEVEL
        )
        msg = {"header": header(stamp_ns, frame_id), "format": "png", "data": buf.getvalue()}
        self.write_ros2(topic, COMPRESSED_IMAGE, msg, log_time_ns)

    # --- metadata, attachments, merging ----------------------------------------------

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Adds a named metadata record (string keys and values), e.g. the run's
        settings; Foxglove shows it beside the file."""
        self._check_open()
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise InvalidInputError(f"metadata {name}", f"non-string entries {bad}", "str: str")
        self._mcap.add_metadata(name, dict(data))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0) -> None:
        """Adds a file to the record (a gains file, a figure), e.g. ``("gains.toml",
        "application/toml", ...)``; ``log_time_ns`` is when it applies, ns."""
        self._check_open()
        self._mcap.add_attachment(0, log_time_ns, name, media_type, bytes(data))

    def merge(
        self, other_path: str | os.PathLike[str], offset_ns: int = 0, floor_at_zero: bool = False
    ) -> dict[str, int]:
        """Copies every message of another MCAP file into this one.

        Each topic of the other file joins this file's channel of the same topic (which
        must have the same schema name and encodings) or a new one; log and publish times
        are shifted by ``offset_ns``, and so is the header stamp of a ROS 2 message that
        begins with a ``std_msgs/Header`` (one clock for the run: a stamp is the log time
        it was written at, in every segment); other payloads are copied as they are. Used
        to gather the trials that worker processes recorded into temporary files. The
        other file's metadata and attachments are not copied: they describe a trial, and
        the merging run writes its own.

        Args:
            other_path: a finished MCAP file.
            offset_ns: added to every message's times, ns.
            floor_at_zero: a time shifted below 0 becomes 0 instead of an error (a
                deployment's node whose clock read ahead of the run's by a little).

        Returns:
            The messages copied, by topic.

        Raises:
            RecordError: the other file is missing or malformed, one of its topics has
                another schema here, or a shifted time is out of range.
        """
        self._check_open()
        copied: dict[str, int] = {}
        with RunReader(other_path) as other:
            ids: dict[int, _Channel] = {}
            stamped: set[int] = set()  # the other file's channels whose stamps shift
            for schema, channel, message in other._raw_messages():
                ch = ids.get(channel.id)
                if ch is None:
                    name = schema.name if schema is not None else ""
                    enc = schema.encoding if schema is not None else ""
                    data = schema.data if schema is not None else b""
                    ch = ids[channel.id] = self._channel(
                        channel.topic, name, enc, data, channel.message_encoding, channel.metadata
                    )
                    if offset_ns and channel.message_encoding == "cdr" and _has_header(data):
                        stamped.add(channel.id)
                payload = message.data
                if channel.id in stamped:
                    payload = _shift_stamp(payload, offset_ns, floor_at_zero)
                t = message.log_time + offset_ns
                p = message.publish_time + offset_ns
                if floor_at_zero:
                    t, p = max(t, 0), max(p, 0)
                if not (0 <= t < _U64 and 0 <= p < _U64):
                    raise RecordError(
                        f"{other.path}: message on '{channel.topic}' at {message.log_time} ns "
                        f"shifted by {offset_ns} ns is out of range"
                    )
                ch.count += 1
                try:  # numbered on from this file's channel: one sequence per channel
                    self._mcap.add_message(ch.id, t, payload, p, ch.count & 0xFFFFFFFF)
                except McapError as exc:
                    raise RecordError(f"{self.path}: {exc}") from None
                copied[channel.topic] = copied.get(channel.topic, 0) + 1
        return copied


def _has_header(msgdef: bytes) -> bool:
    """A ``ros2msg`` definition whose first field is ``std_msgs/Header header``."""
    for line in msgdef.decode("utf-8", "replace").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return line.split() == ["std_msgs/Header", "header"]
    return False


def _shift_stamp(data: bytes, offset_ns: int, floor_at_zero: bool) -> bytes:
    """A CDR message (little-endian, its Header first) with its stamp moved by
    ``offset_ns`` (floored at 0 with ``floor_at_zero``)."""
    if len(data) < 12 or data[1] != 1:  # not CDR_LE: left as it is
        return data
    sec, nanosec = _TIME.unpack_from(data, 4)
    ns = sec * _NS + nanosec + offset_ns
    if floor_at_zero:
        ns = max(ns, 0)
    sec, nanosec = divmod(ns, _NS)
    if not -(2**31) <= sec < 2**31:
        raise RecordError(f"a header stamp shifted by {offset_ns} ns is out of range")
    return data[:4] + _TIME.pack(sec, nanosec) + data[12:]


# --- CDR of the standard messages, fast ------------------------------------------------
#
# mcap_ros2's encoder walks the parsed definition field by field (about 125 µs for a
# JointState of 7 joints here); these write the same bytes with one struct call on a
# layout made once (a _Packer per joint names, frame and sizes), for messages as the
# builders below make them (complete, plain values). Anything else (missing fields,
# other types) raises, and the generic encoder takes over. CDR: a
# 4-byte encapsulation header (little-endian CDR), then each value aligned to its size,
# counted from after the header; strings are a uint32 length with the NUL, the bytes
# and the NUL; sequences a uint32 count, then the items.

#: The double arrays of the stamped vector messages, in order.
_VECTOR_TYPES = {POINT_STAMPED: (3,), POSE_STAMPED: (3, 4), WRENCH_STAMPED: (3, 3)}
_U32 = struct.Struct("<I")


class _Packer:
    """One message layout whose strings and sequence lengths are fixed (a recorder's
    joint states: the same names every time), packed by one ``struct`` call: about
    1 µs against about 15 for a message laid out at each call, and 125 for
    mcap_ros2's encoder, at every controller tick.

    Built by laying the message out once: :meth:`fixed` bytes and :meth:`values` slots
    of doubles, each aligned as CDR aligns it (counted from after the encapsulation
    header); :meth:`pack` fills the slots in order, the stamp first.
    """

    def __init__(self) -> None:
        self._fmt = ["<4siI"]  # the encapsulation header, then the stamp (sec, nanosec)
        self._fixed: list[bytes] = []
        self._pending = b""
        self._n = 8
        self._slots: list[int] = []  # doubles per slot, in order

    def fixed(self, b: bytes) -> None:
        self._pending += b
        self._n += len(b)

    def align(self, size: int) -> None:
        r = self._n % size
        if r:
            self.fixed(b"\0" * (size - r))

    def string(self, value: str) -> None:
        b = value.encode()
        self.align(4)
        self.fixed(_U32.pack(len(b) + 1) + b + b"\0")

    def _flush(self) -> None:
        if self._pending:
            self._fmt.append(f"{len(self._pending)}s")
            self._fixed.append(self._pending)
            self._pending = b""
        else:
            self._fixed.append(b"")
            self._fmt.append("0s")

    def values(self, n: int) -> None:
        """A slot of ``n`` doubles (a fixed array or a sequence's items), aligned."""
        if n:
            self.align(8)
        self._flush()
        self._fmt.append(f"{n}d")
        self._n += 8 * n
        self._slots.append(n)

    def sequence(self, n: int) -> None:
        """A sequence of ``n`` doubles: its count, then the slot."""
        self.align(4)
        self.fixed(_U32.pack(n))
        self.values(n)

    def done(self) -> _Packer:
        self._flush()
        self._struct = struct.Struct("".join(self._fmt))
        return self

    def pack(self, stamp_ns: int, *slots: Sequence[float]) -> bytes:
        """The message at ``stamp_ns`` with the slots' values, in layout order."""
        sec, nanosec = divmod(stamp_ns, _NS)
        return self.pack_time(sec, nanosec, *slots)

    def pack_time(self, sec: int, nanosec: int, *slots: Sequence[float]) -> bytes:
        """:meth:`pack` with the stamp as ``builtin_interfaces/Time``'s two fields."""
        args: list[Any] = [CDR_LE, sec, nanosec]
        fixed = self._fixed
        for i, values in enumerate(slots):
            args.append(fixed[i])
            args.extend(values)
        args.append(fixed[-1])
        return self._struct.pack(*args)


@functools.lru_cache(maxsize=64)
def _tf_struct(frames: tuple[tuple[str, str], ...]) -> struct.Struct:
    """A TFMessage of these (parent, child) frames laid out once: per transform its
    stamp (int32, uint32), the two strings and 7 doubles, aligned as CDR aligns."""
    fmt, n = ["<4sI"], 4  # the encapsulation header, the sequence's count
    for parent, child in frames:
        pad = -n % 4  # the header: its stamp, then the parent's name; then the child's
        fmt.append(f"{pad}xiI")
        n += pad + 8
        for text in (parent, child):
            b = text.encode()
            pad = -n % 4
            fmt.append(f"{pad}xI{len(b) + 1}s")
            n += pad + 4 + len(b) + 1
        pad = -n % 8
        fmt.append(f"{pad}x7d")
        n += pad + 56
    return struct.Struct("".join(fmt))


def tf_cdr(stamp_ns: int, frames: tuple[tuple[str, str], ...], poses: np.ndarray) -> bytes:
    """A ``tf2_msgs/TFMessage``'s CDR (see :meth:`RunWriter.write_tf`)."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    args: list[Any] = [CDR_LE, len(frames)]
    for (parent, child), pose in zip(frames, np.asarray(poses, dtype=float).tolist(), strict=True):
        pb, cb = parent.encode(), child.encode()
        args += [sec, nanosec, len(pb) + 1, pb, len(cb) + 1, cb, *pose]
    return _tf_struct(frames).pack(*args)


def _header_packer(frame_id: str) -> _Packer:
    p = _Packer()
    p.string(frame_id)
    return p


@functools.lru_cache(maxsize=64)
def _joint_state_packer(
    names: tuple[str, ...], counts: tuple[int, int, int], frame_id: str = ""
) -> _Packer:
    p = _header_packer(frame_id)
    p.align(4)
    p.fixed(_U32.pack(len(names)))
    for name in names:
        p.string(name)
    for n in counts:
        p.sequence(n)
    return p.done()


@functools.lru_cache(maxsize=64)
def _vectors_packer(frame_id: str, sizes: tuple[int, ...]) -> _Packer:
    """A stamped message of fixed double arrays: PointStamped (3), PoseStamped (3, 4),
    WrenchStamped (3, 3)."""
    p = _header_packer(frame_id)
    for n in sizes:
        p.values(n)
    return p.done()


def _cdr_joint_state(m: Mapping[str, Any]) -> bytes:
    names = m["name"]
    if isinstance(names, str):  # a str is a sequence too, of one-letter names
        raise TypeError("name is a str, not a sequence of str")
    h, parts = m["header"], (m["position"], m["velocity"], m["effort"])
    counts = (len(parts[0]), len(parts[1]), len(parts[2]))
    packer = _joint_state_packer(tuple(names), counts, h["frame_id"])
    return packer.pack_time(h["stamp"]["sec"], h["stamp"]["nanosec"], *parts)


def _xyz_values(v: Mapping[str, float]) -> tuple[float, float, float]:
    return v["x"], v["y"], v["z"]


def _cdr_vectors(type_name: str, m: Mapping[str, Any], *parts: Sequence[float]) -> bytes:
    h = m["header"]
    packer = _vectors_packer(h["frame_id"], _VECTOR_TYPES[type_name])
    return packer.pack_time(h["stamp"]["sec"], h["stamp"]["nanosec"], *parts)


def _cdr_pose_stamped(m: Mapping[str, Any]) -> bytes:
    q = m["pose"]["orientation"]
    xyzw = (q["x"], q["y"], q["z"], q["w"])
    return _cdr_vectors(POSE_STAMPED, m, _xyz_values(m["pose"]["position"]), xyzw)


def _cdr_point_stamped(m: Mapping[str, Any]) -> bytes:
    return _cdr_vectors(POINT_STAMPED, m, _xyz_values(m["point"]))


def _cdr_wrench_stamped(m: Mapping[str, Any]) -> bytes:
    w = m["wrench"]
    return _cdr_vectors(WRENCH_STAMPED, m, _xyz_values(w["force"]), _xyz_values(w["torque"]))


def _cdr_compressed_image(m: Mapping[str, Any]) -> bytes:
    h, data = m["header"], m["data"]
    if not isinstance(data, bytes):
        raise TypeError("data is not bytes")
    p = _header_packer(h["frame_id"])  # then the format, and the pixels' uint8 sequence
    p.string(m["format"])
    p.align(4)
    p.fixed(_U32.pack(len(data)))
    return p.done().pack_time(h["stamp"]["sec"], h["stamp"]["nanosec"]) + data


#: The fields of the markers :func:`_cdr_marker_array` packs (the scene's and the ball's:
#: no points, colors, texture, text or mesh); any other marker takes the generic path.
_PLAIN_MARKER = frozenset(
    {"header", "pose", "ns", "id", "type", "action", "scale", "color", "frame_locked"}
)
_MARKER_MID = struct.Struct("<3i")  # id, type, action
_MARKER_POSE = struct.Struct("<10d")  # position, orientation (x, y, z, w), scale
_MARKER_COLOR = struct.Struct("<4f2iB")  # color, lifetime (0), frame_locked
#: After frame_locked (at an offset ≡ 1 mod 4, where every plain marker's ends): the
#: empty points, colors, texture_resource, texture, uv_coordinates, text, mesh_resource
#: and mesh_file, and mesh_use_embedded_materials false.
_U32_0, _EMPTY, _PAD3 = b"\0" * 4, struct.pack("<IB", 1, 0), b"\0" * 3
_MARKER_TAIL = b"".join(
    (
        _PAD3 + _U32_0 + _U32_0,  # points, colors
        _EMPTY,  # texture_resource
        _PAD3 + _U32_0 + _U32_0 + _EMPTY,  # texture: its header (stamp, frame_id)
        _PAD3 + _EMPTY + _PAD3 + _U32_0,  # its format, its data
        _U32_0,  # uv_coordinates
        _EMPTY + _PAD3 + _EMPTY,  # text, mesh_resource
        _PAD3 + _EMPTY + _PAD3 + _U32_0,  # mesh_file: filename, data
        b"\0",  # mesh_use_embedded_materials
    )
)


def _cdr_marker_array(m: Mapping[str, Any]) -> bytes:
    """A MarkerArray of plain markers, laid out by hand (the generic encoder took about
    0.4 ms for each of a trial's hundred-odd); KeyError for any other."""
    if set(m) != {"markers"}:
        raise KeyError("markers")
    out = [CDR_LE, _U32.pack(len(m["markers"]))]
    n = 4  # offset from after the encapsulation header
    for mk in m["markers"]:
        if set(mk) != _PLAIN_MARKER or type(mk["frame_locked"]) is not bool:
            raise KeyError("marker")
        h, pose = mk["header"], mk["pose"]
        pad = (-n) % 4
        frame, ns = h["frame_id"].encode(), mk["ns"].encode()
        part = b"\0" * pad + struct.pack("<iI", h["stamp"]["sec"], h["stamp"]["nanosec"])
        for b in (frame, ns):
            part += _U32.pack(len(b) + 1) + b + b"\0"
            part += b"\0" * ((-(n + len(part))) % 4)
        part += _MARKER_MID.pack(mk["id"], mk["type"], mk["action"])
        part += b"\0" * ((-(n + len(part))) % 8)
        p, q, sc, c = pose["position"], pose["orientation"], mk["scale"], mk["color"]
        part += _MARKER_POSE.pack(
            p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"], sc["x"], sc["y"], sc["z"]
        )
        part += _MARKER_COLOR.pack(c["r"], c["g"], c["b"], c["a"], 0, 0, mk["frame_locked"])
        part += _MARKER_TAIL
        out.append(part)
        n += len(part)
    return b"".join(out)


_FAST_CDR: dict[str, Callable[[Mapping[str, Any]], bytes]] = {
    MARKER_ARRAY: _cdr_marker_array,
    JOINT_STATE: _cdr_joint_state,
    POSE_STAMPED: _cdr_pose_stamped,
    POINT_STAMPED: _cdr_point_stamped,
    WRENCH_STAMPED: _cdr_wrench_stamped,
    COMPRESSED_IMAGE: _cdr_compressed_image,
}


# --- ROS 2 message builders ------------------------------------------------------------


def ros2_time(stamp_ns: int) -> dict[str, int]:
    """A ``builtin_interfaces/Time`` from integer nanoseconds (nanosec in [0, 1e9))."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return {"sec": sec, "nanosec": nanosec}


_ENCODERS: dict[tuple[str, str], Encoder] = {}


def _msgdef(type_name: str, msgdef: str | None) -> str:
    text = msgdef if msgdef is not None else ros2_msgdef(type_name)
    if text is None:
        known = sorted([*ROS2_MSGDEFS, STRING, TF_MESSAGE, MARKER_ARRAY, CAMERA_INFO])
        raise InvalidInputError("type_name", f"'{type_name}'", f"one of {known}")
    return text


def encode_ros2(
    type_name: str, msg: Mapping[str, Any], msgdef: str | None = None, what: str = "message"
) -> bytes:
    """A ROS 2 message's CDR bytes (little-endian, with its encapsulation header): the
    encoding of the run records' ROS 2 channels, and of jtservo's ROS 2 topics on Zenoh.

    Args:
        type_name: ``package/msg/Type``.
        msg: the message as nested dicts (as :meth:`RunWriter.write_ros2` takes it).
        msgdef: its ``ros2msg`` definition (default: the packaged one).
        what: names the message in an error.

    Raises:
        InvalidInputError: an unknown type, or a message that does not encode as it.
    """
    text = _msgdef(type_name, msgdef)
    encoder = _ENCODERS.get((type_name, text))
    if encoder is None:
        try:
            encoder = cdr_encoder(type_name, text)
        except ValueError as exc:
            raise InvalidInputError("msgdef", f"{type_name}: {exc}", "a ros2msg text") from None
        _ENCODERS[(type_name, text)] = encoder
    fast = _FAST_CDR.get(type_name) if msgdef is None else None
    if fast is not None:
        try:
            return fast(msg)
        except (KeyError, TypeError, AttributeError, ValueError, struct.error):
            pass  # defaults, coercions and errors: the generic encoder's
    try:
        return encoder(msg)
    except (ValueError, TypeError, AttributeError, NotImplementedError, struct.error) as e:
        raise InvalidInputError(what, str(e), f"a {type_name}") from None


def header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    """A ``std_msgs/Header``."""
    return {"stamp": ros2_time(stamp_ns), "frame_id": frame_id}


def _vec(field: str, value: ArrayLike, n: int) -> list[float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(field, f"shape {arr.shape}", f"shape ({n},)")
    out: list[float] = arr.tolist()
    return out


def _xyz(field: str, value: ArrayLike) -> dict[str, float]:
    x, y, z = _vec(field, value, 3)
    return {"x": x, "y": y, "z": z}


def joint_state(
    stamp_ns: int,
    names: Sequence[str],
    position: ArrayLike | None = None,
    velocity: ArrayLike | None = None,
    effort: ArrayLike | None = None,
) -> dict[str, Any]:
    """A ``sensor_msgs/msg/JointState``.

    Args:
        stamp_ns: when the state was sampled, ns.
        names: the joints' names, n.
        position: (n,) rad (or m); None leaves it empty, as ROS does for a missing part.
        velocity: (n,) rad/s.
        effort: (n,) N·m.

    Raises:
        ShapeError: a given array is not (n,).
    """
    n = len(names)
    return {
        "header": header(stamp_ns, ""),
        "name": [str(s) for s in names],
        "position": [] if position is None else _vec("position", position, n),
        "velocity": [] if velocity is None else _vec("velocity", velocity, n),
        "effort": [] if effort is None else _vec("effort", effort, n),
    }


def pose_stamped(
    stamp_ns: int, frame_id: str, p: ArrayLike, quat_wxyz: ArrayLike
) -> dict[str, Any]:
    """A ``geometry_msgs/msg/PoseStamped``.

    Args:
        stamp_ns: ns.
        frame_id: the frame ``p`` and the orientation are expressed in.
        p: (3,) position, m.
        quat_wxyz: (4,) unit quaternion (w, x, y, z), the project's order; written in
            ROS's (x, y, z, w).

    Raises:
        ShapeError: wrong shapes.
    """
    w, x, y, z = _vec("quat_wxyz", quat_wxyz, 4)
    return {
        "header": header(stamp_ns, frame_id),
        "pose": {"position": _xyz("p", p), "orientation": {"x": x, "y": y, "z": z, "w": w}},
    }


def point_stamped(stamp_ns: int, frame_id: str, p: ArrayLike) -> dict[str, Any]:
    """A ``geometry_msgs/msg/PointStamped``: ``p`` (3,), m, in ``frame_id``."""
    return {"header": header(stamp_ns, frame_id), "point": _xyz("p", p)}


def wrench_stamped(
    stamp_ns: int, frame_id: str, force: ArrayLike, torque: ArrayLike
) -> dict[str, Any]:
    """A ``geometry_msgs/msg/WrenchStamped``: ``force`` (3,) N and ``torque`` (3,) N·m, in
    the axes of ``frame_id``."""
    return {
        "header": header(stamp_ns, frame_id),
        "wrench": {"force": _xyz("force", force), "torque": _xyz("torque", torque)},
    }


__all__ = [
    "RunWriter",
    "header",
    "joint_state",
    "point_stamped",
    "pose_stamped",
    "ros2_time",
    "wrench_stamped",
]
