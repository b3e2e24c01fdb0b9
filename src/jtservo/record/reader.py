"""Reading a run's record back: topics, decoded messages, and stacked arrays.

:class:`RunReader` opens any MCAP file but knows the channels :class:`~jtservo.record.
writer.RunWriter` writes: records as their ``jtservo_msgs`` messages (decoded into the
record's own field names and shapes, exactly), JSON in ``std_msgs/String`` (parsed), the
ROS 2 messages of :mod:`jtservo.record.schemas` in CDR (decoded with ``mcap_ros2``), and
the JSON records of earlier versions (``null`` read back as NaN where the schema says
number). Reading a topic seeks to the chunks that hold it and decodes its
messages only.

Time windows are half-open, ``start_ns <= log_time < end_ns``, on the run's clock, ns.
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_ros2.decoder import DecoderFactory

from jtservo.exceptions import InvalidInputError
from jtservo.record.exceptions import RecordError
from jtservo.record.schemas import (
    CDR_LE,
    COMPRESSED_IMAGE,
    JOINT_STATE,
    POINT_STAMPED,
    POSE_STAMPED,
    ROS2_MSGDEFS,
    WRENCH_STAMPED,
    record_layout,
)

_MAGIC = b"\x89MCAP0\r\n"
_HEADER = frozenset({"seq", "stamp", "t_sample"})
_NS = 1_000_000_000
#: What a damaged file makes mcap (and the zstd and struct layers under it) raise.
_DAMAGE: tuple[type[Exception], ...] = (McapError, struct.error, EOFError, ValueError, OSError)
try:
    import zstandard

    _DAMAGE += (zstandard.ZstdError,)
except ImportError:  # pragma: no cover (mcap needs it for the files written here)
    pass


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a run record.

    Attributes:
        topic: the channel's topic.
        schema_name: e.g. ``joint_feedback`` or ``sensor_msgs/msg/JointState``; "" if
            the channel has no schema.
        schema_encoding: ``jsonschema``, ``ros2msg``, …
        message_encoding: ``json``, ``cdr``, …
        count: its messages.
        metadata: the channel's metadata (a JSON channel's ``content_type`` and schema).
    """

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    count: int
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def is_json(self) -> bool:
        """JSON in ``std_msgs/String`` (:meth:`RunWriter.write_json`)."""
        return self.metadata.get("content_type") == "application/json"


def _cdr_records(payloads: list[bytes], dtype: np.dtype[Any]) -> np.ndarray:
    """Record messages' CDR (each the record's bytes after the 4-byte encapsulation
    header) as one (N,) structured array of ``dtype``."""
    size = dtype.itemsize
    assert dtype.fields is not None
    end = 4 + max(off + sub.itemsize for sub, off, *_ in dtype.fields.values())
    if any(len(p) != end or p[:4] != CDR_LE for p in payloads):
        raise ValueError(f"a message that is not a record's CDR ({end} bytes, little-endian)")
    body = b"".join(p[4:].ljust(size, b"\x00") for p in payloads)
    return np.frombuffer(body, dtype=dtype)


def _is_number(schema: Any) -> bool:
    t = schema.get("type") if isinstance(schema, dict) else None
    return t == "number" or (isinstance(t, list) and "number" in t)


def _numbers(value: Any, schema: Any) -> Any:
    """``value`` with what the schema types as a number made a float: ``null`` NaN (JSON
    has no NaN), and integral floats written without a point (1.0 as 1) floats again."""
    if value is None:
        return math.nan if _is_number(schema) else None
    if not isinstance(schema, dict):
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value) if schema.get("type") != "integer" and _is_number(schema) else value
    if isinstance(value, dict):
        props = schema.get("properties", {})
        return {k: _numbers(v, props.get(k)) for k, v in value.items()}
    if isinstance(value, list):
        items = schema.get("items")
        return [_numbers(v, items) for v in value]
    return value


def _to_plain(x: Any) -> Any:
    """A decoded ROS 2 message (mcap_ros2's slotted objects) as nested dicts and lists."""
    slots = getattr(type(x), "__slots__", None)
    if slots is not None and not isinstance(x, (bytes, str)):
        return {name: _to_plain(getattr(x, name)) for name in slots}
    if isinstance(x, list):
        return [_to_plain(v) for v in x]
    return x


_DECODERS: dict[str, Callable[[bytes], Any]] = {}


def decode_ros2(type_name: str, data: bytes, what: str = "message") -> dict[str, Any]:
    """A ROS 2 message from its CDR bytes (with the encapsulation header), as nested
    dicts and lists: the decoder of the run records' ROS 2 channels, for the packaged
    types (:data:`~jtservo.record.schemas.ROS2_MSGDEFS`), and of what reaches jtservo's
    ROS 2 topics on Zenoh.

    Raises:
        InvalidInputError: an unknown type, or bytes that are not such a message
            (``what`` names it).
    """
    decode = _DECODERS.get(type_name)
    if decode is None:
        text = ROS2_MSGDEFS.get(type_name)
        if text is None:
            raise InvalidInputError("type_name", f"'{type_name}'", f"one of {sorted(ROS2_MSGDEFS)}")
        schema = Schema(id=0, name=type_name, encoding=SchemaEncoding.ROS2, data=text.encode())
        found = DecoderFactory().decoder_for(MessageEncoding.CDR, schema)
        assert found is not None  # mcap_ros2 decodes every ros2msg schema in CDR
        decode = _DECODERS[type_name] = found
    try:
        msg: dict[str, Any] = _to_plain(decode(bytes(data)))
    except Exception as exc:  # untrusted bytes: the CDR reader raises many types
        raise InvalidInputError(
            what, f"not CDR of a {type_name} ({exc})", f"a {type_name}"
        ) from None
    if not isinstance(msg, dict):
        raise InvalidInputError(what, "not a message", f"a {type_name}")
    return msg


def _cdr_string_value(data: bytes) -> bytes:
    """The UTF-8 bytes of a ``std_msgs/String``'s CDR (little-endian)."""
    if len(data) < 8 or data[1] != 1:
        raise ValueError("not a little-endian CDR string")
    (n,) = struct.unpack_from("<I", data, 4)
    if n < 1 or 8 + n > len(data):
        raise ValueError("a string longer than its message")
    return data[8 : 8 + n - 1]


def _record_dict(rec: np.void) -> dict[str, Any]:
    """One record as the JSON form had it: its fields by their own names, arrays as
    nested lists in their shapes, floats as floats (NaN and ±inf as they are)."""
    return {name: rec[name].tolist() for name in rec.dtype.names or ()}


def _decode_png(data: bytes) -> np.ndarray:
    from PIL import Image  # slow to import; only images need it

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im)


def _field_layout(schema: dict[str, Any]) -> tuple[tuple[int, ...], type]:
    """The (shape, numpy type) a record field's JSON Schema describes."""
    shape: list[int] = []
    node = schema
    while node.get("type") == "array":
        shape.append(int(node["maxItems"]))
        node = node["items"]
    return tuple(shape), (np.int64 if node.get("type") == "integer" else np.float64)


def _stamp_s(header: Any) -> float:
    return float(header.stamp.sec) + header.stamp.nanosec / _NS


_RECORD = struct.Struct("<BQ")  # an MCAP record's opcode and content length
_MESSAGE = struct.Struct("<HIQQ")  # a Message's channel id, sequence, log and publish time


def chunk_messages(chunk: Chunk) -> list[Message]:
    """The Message records of a chunk, in file order (its Schema and Channel records are
    the summary's too, and skipped).

    The chunk is decompressed and its CRC checked by the MCAP library; the records are
    split here with :mod:`struct` by the MCAP spec's layout (opcode u8, length u64; a
    Message is channel id u16, sequence u32, log time u64, publish time u64, data):
    the library's own split (``breakup_chunk``) reads every field through a stream
    object (1.4 s for the 96 chunks of a demo record, 0.9 s here).

    Raises:
        McapError: the CRC does not match, or a record runs past the chunk's end.
    """
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(n)
    out: list[Message] = []
    pos, head, body = 0, _RECORD.size, _MESSAGE.size
    while pos < n:
        if pos + head > n:
            raise McapError(f"a record's header runs past the chunk's end at byte {pos}")
        op, length = _RECORD.unpack_from(data, pos)
        pos += head
        end = pos + length
        if end > n:
            raise McapError(f"a record runs past the chunk's end at byte {pos}")
        if op == Opcode.MESSAGE:
            if length < body:
                raise McapError(f"a message record of {length} bytes at byte {pos}")
            channel, sequence, log_time, publish_time = _MESSAGE.unpack_from(data, pos)
            out.append(Message(channel, log_time, data[pos + body : end], publish_time, sequence))
        pos = end
    return out


#: Chunks a salvaging reader keeps parsed (1 MiB each, uncompressed, as written here).
_KEPT_CHUNKS = 16


class RunReader:
    """Reads a run's MCAP file; a context manager (or call :meth:`close`).

    Args:
        path: the file.
        salvage: read past damage: a chunk that does not decompress or fails its CRC is
            skipped, and its file offset kept in :attr:`damaged` (the messages of every
            other chunk are read). Without it, damage raises :class:`RecordError`.

    Raises:
        RecordError: the file is missing, not an MCAP file, or truncated or corrupt
            (as a file whose writer did not finish is).
    """

    def __init__(self, path: str | os.PathLike[str], salvage: bool = False) -> None:
        self.path = os.fspath(path)
        self.salvage = salvage
        #: The file offsets of the chunks skipped as damaged (with ``salvage``).
        self.damaged: list[int] = []
        try:
            self._stream: IO[bytes] = open(self.path, "rb")  # closed in close()
        except FileNotFoundError:
            raise RecordError(f"{self.path}: no such file") from None
        except OSError as exc:
            raise RecordError(f"{self.path}: cannot open ({exc.strerror})") from None
        try:
            self._reader, self._summary = self._open()
        except BaseException:
            self._stream.close()
            raise
        self._topics: dict[str, TopicInfo] | None = None
        self._ros2 = DecoderFactory()
        self._kept: OrderedDict[int, list[Any]] = OrderedDict()

    def _open(self) -> tuple[McapReader, Summary | None]:
        s = self._stream
        if s.read(len(_MAGIC)) != _MAGIC:
            raise RecordError(f"{self.path}: not an MCAP file (no MCAP magic at its start)")
        s.seek(-len(_MAGIC), io.SEEK_END)
        if s.tell() < len(_MAGIC) or s.read(len(_MAGIC)) != _MAGIC:
            raise RecordError(
                f"{self.path}: truncated (no MCAP magic at its end: the writer did not finish)"
            )
        s.seek(0)
        try:
            reader = make_reader(s)
            reader.get_header()
            summary = reader.get_summary()
        except _DAMAGE as exc:
            raise RecordError(f"{self.path}: truncated or corrupt ({exc})") from None
        return reader, summary

    def __enter__(self) -> RunReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Closes the file."""
        self._stream.close()

    # --- what is in the file ----------------------------------------------------------

    def _raw_messages(
        self,
        topics: list[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        log_time_order: bool = False,
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """The undecoded messages, in file order unless ``log_time_order``."""
        if self._summary is not None and self._summary.chunk_indexes:
            yield from self._indexed(topics, start_ns, end_ns, log_time_order)
            return
        try:
            yield from self._reader.iter_messages(
                topics,
                log_time_order=log_time_order,
                starting_at=start_ns,
                ending_before=end_ns,
            )
        except _DAMAGE as exc:
            raise RecordError(f"{self.path}: corrupt ({exc}){self._where_damaged()}") from None

    def _where_damaged(self) -> str:
        """Where the first damaged chunk is, as a message's end (or nothing)."""
        if self._summary is None:
            return ""
        for offset in self._chunk_offsets():
            try:
                self._chunk_records(offset)
            except _DAMAGE:
                return f" in the chunk at byte {offset}"
        return ""

    def _chunk_offsets(self) -> list[int]:
        assert self._summary is not None
        return sorted(ci.chunk_start_offset for ci in self._summary.chunk_indexes)

    def _chunk_records(self, offset: int) -> list[Any]:
        """The records of the chunk at ``offset``, decompressed and CRC-checked (the last
        :data:`_KEPT_CHUNKS` read are kept: a figure reads several topics of one time
        window, and parsing a chunk's records is most of reading it)."""
        assert self._summary is not None
        kept = self._kept.get(offset)
        if kept is not None:
            self._kept.move_to_end(offset)
            return kept
        records = self._read_chunk(offset)
        self._kept[offset] = records
        if len(self._kept) > _KEPT_CHUNKS:
            self._kept.popitem(last=False)
        return records

    def _read_chunk(self, offset: int) -> list[Any]:
        assert self._summary is not None
        index = {ci.chunk_start_offset: ci for ci in self._summary.chunk_indexes}[offset]
        self._stream.seek(offset)
        data = self._stream.read(index.chunk_length)
        reader = StreamReader(io.BytesIO(data), skip_magic=True, emit_chunks=True)
        chunk = next(iter(reader.records))
        if not isinstance(chunk, Chunk):
            raise McapError(f"no chunk at byte {offset}")
        return chunk_messages(chunk)

    def _indexed(
        self,
        topics: list[str] | None,
        start_ns: int | None,
        end_ns: int | None,
        log_time_order: bool,
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """The messages of the chunks that hold the window (by their index), through
        the kept chunks; with ``salvage`` a damaged chunk is skipped and noted, without
        it, it raises."""
        assert self._summary is not None
        channels, schemas = self._summary.channels, self._summary.schemas
        out: list[tuple[Schema | None, Channel, Message]] = []
        by_offset = {ci.chunk_start_offset: ci for ci in self._summary.chunk_indexes}
        wanted = (
            None if topics is None else {cid for cid, ch in channels.items() if ch.topic in topics}
        )
        for offset in self._chunk_offsets():
            ci = by_offset[offset]
            if (start_ns is not None and ci.message_end_time < start_ns) or (
                end_ns is not None and ci.message_start_time >= end_ns
            ):
                continue  # (by its index) no message of the window in it
            held = ci.message_index_offsets
            if wanted is not None and held and wanted.isdisjoint(held):
                continue  # (by its message indexes) none of the topics' channels in it
            try:
                records = self._chunk_records(offset)
            except _DAMAGE as exc:
                if not self.salvage:
                    raise RecordError(
                        f"{self.path}: corrupt ({exc}) in the chunk at byte {offset}"
                    ) from None
                if offset not in self.damaged:
                    self.damaged.append(offset)
                continue
            for r in records:
                if not isinstance(r, Message):
                    continue
                ch = channels.get(r.channel_id)
                if ch is None or (topics is not None and ch.topic not in topics):
                    continue
                if start_ns is not None and r.log_time < start_ns:
                    continue
                if end_ns is not None and r.log_time >= end_ns:
                    continue
                out.append((schemas.get(ch.schema_id), ch, r))
        if log_time_order:
            out.sort(key=lambda x: x[2].log_time)
        yield from out

    def topics(self) -> dict[str, TopicInfo]:
        """Every topic, with its schema, encodings and message count (from the summary
        when the file has one with statistics, else by scanning the file once)."""
        if self._topics is not None:
            return dict(self._topics)
        summary = self._summary
        counts: dict[int, int]
        channels: dict[int, Channel]
        schemas: dict[int, Schema]
        if summary is not None and summary.statistics is not None:
            channels, schemas = summary.channels, summary.schemas
            counts = dict(summary.statistics.channel_message_counts)
        else:
            channels, schemas, counts = {}, {}, {}
            for schema, channel, _ in self._raw_messages():
                channels[channel.id] = channel
                if schema is not None:
                    schemas[schema.id] = schema
                counts[channel.id] = counts.get(channel.id, 0) + 1
            if summary is not None:  # channels without messages are only listed there
                channels = {**summary.channels, **channels}
                schemas = {**summary.schemas, **schemas}
        out: dict[str, TopicInfo] = {}
        for cid, ch in channels.items():
            schema = schemas.get(ch.schema_id)
            info = TopicInfo(
                topic=ch.topic,
                schema_name=schema.name if schema is not None else "",
                schema_encoding=schema.encoding if schema is not None else "",
                message_encoding=ch.message_encoding,
                count=counts.get(cid, 0),
                metadata=dict(ch.metadata),
            )
            prev = out.get(ch.topic)
            if prev is not None:  # two channels on one topic (not written here): add up
                info = TopicInfo(**{**prev.__dict__, "count": prev.count + info.count})
            out[ch.topic] = info
        self._topics = out
        return dict(out)

    def metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records, by name."""
        try:
            return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except _DAMAGE as exc:
            raise RecordError(f"{self.path}: corrupt metadata ({exc})") from None

    def attachments(self) -> dict[str, bytes]:
        """The attachments' contents, by name."""
        try:
            return {a.name: bytes(a.data) for a in self._reader.iter_attachments()}
        except _DAMAGE as exc:
            raise RecordError(f"{self.path}: corrupt attachment ({exc})") from None

    def _info(self, topic: str) -> TopicInfo:
        info = self.topics().get(topic)
        if info is None:
            known = ", ".join(sorted(self.topics())) or "none"
            raise RecordError(f"{self.path}: no topic '{topic}' (topics: {known})")
        return info

    def schema(self, topic: str) -> Schema | None:
        """The topic's schema record (name, encoding, data), None if it has none."""
        self._info(topic)
        if self._summary is not None:
            for ch in self._summary.channels.values():
                if ch.topic == topic:
                    return self._summary.schemas.get(ch.schema_id)
        for schema, _, _ in self._raw_messages([topic]):
            return schema
        return None

    # --- messages ---------------------------------------------------------------------

    def _decoder(self, topic: str) -> Callable[[bytes], Any]:
        info = self._info(topic)
        schema = self.schema(topic)
        if info.message_encoding == MessageEncoding.JSON:
            js: Any = None
            if schema is not None and schema.encoding == SchemaEncoding.JSONSchema:
                js = json.loads(schema.data)
            return lambda data: _numbers(orjson.loads(data), js)
        if info.message_encoding == MessageEncoding.CDR and info.is_json:
            js = json.loads(info.metadata.get("json_schema", "null"))
            return lambda data: _numbers(orjson.loads(_cdr_string_value(data)), js)
        layout = None if schema is None else record_layout(schema.data)
        if info.message_encoding == MessageEncoding.CDR and layout is not None:
            return lambda data: _record_dict(_cdr_records([data], layout)[0])
        if info.message_encoding == MessageEncoding.CDR and schema is not None:
            try:
                decode = self._ros2.decoder_for(MessageEncoding.CDR, schema)
            except Exception as exc:  # the vendored rosidl parser raises many types
                raise RecordError(f"{self.path}: '{topic}': bad ros2msg schema ({exc})") from None
            if decode is not None:
                if schema.name == COMPRESSED_IMAGE:

                    def image(data: bytes) -> dict[str, Any]:
                        msg: dict[str, Any] = _to_plain(decode(data))
                        msg["image"] = _decode_png(msg["data"])
                        return msg

                    return image
                return lambda data: _to_plain(decode(data))
        raise RecordError(
            f"{self.path}: '{topic}': cannot decode {info.message_encoding} messages "
            f"with a '{info.schema_encoding}' schema"
        )

    def messages(
        self, topic: str, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, Any]]:
        """The topic's messages, decoded, in log-time order.

        JSON messages come as dicts (numbers as floats, ``null`` as NaN, where the
        schema says number); CDR
        ones as nested dicts and lists (``uint8[]`` as bytes); a CompressedImage also
        has its pixels under ``"image"``, a uint8 (H, W) or (H, W, 3) array.

        Args:
            topic: the topic.
            start_ns: first log time included, ns (None: from the start).
            end_ns: first log time excluded, ns (None: to the end).

        Yields:
            (log time ns, message).

        Raises:
            RecordError: no such topic, or a message does not decode.
        """
        decode = self._decoder(topic)  # raises here, not at the first next()
        return self._decoded(topic, decode, start_ns, end_ns)

    def _decoded(
        self,
        topic: str,
        decode: Callable[[bytes], Any],
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[tuple[int, Any]]:
        for _, _, message in self._raw_messages([topic], start_ns, end_ns, log_time_order=True):
            try:
                value = decode(message.data)
            except _DAMAGE as exc:
                raise RecordError(
                    f"{self.path}: '{topic}' message at {message.log_time} ns: {exc}"
                ) from None
            yield message.log_time, value

    def record_arrays(
        self, topic: str, start_ns: int | None = None, end_ns: int | None = None
    ) -> dict[str, np.ndarray]:
        """A record channel's values, stacked.

        Args:
            topic: a channel written by :meth:`RunWriter.write_record`.
            start_ns, end_ns: the log-time window, as in :meth:`messages`.

        Returns:
            ``log_time_ns`` (N,) int64; ``seq`` (N,) int64, ``stamp`` and ``t_sample``
            (N,) float64, s; each field (N, *shape), float64 for f8 fields (``null``
            read as NaN) and int64 for i8 and u1 ones. With no messages, N = 0.

        Raises:
            RecordError: no such topic, not a record channel, or a message that does not
                match the channel's schema.
        """
        schema = self.schema(topic)
        info = self._info(topic)
        cdr = None if schema is None else record_layout(schema.data)
        if info.message_encoding == MessageEncoding.CDR and cdr is not None:
            return self._cdr_record_arrays(topic, cdr, start_ns, end_ns)
        props: Any = None
        if schema is not None and schema.encoding == SchemaEncoding.JSONSchema:
            props = json.loads(schema.data).get("properties")
        try:
            if info.message_encoding != MessageEncoding.JSON or not _HEADER <= set(props):
                raise TypeError
            layout = {name: _field_layout(p) for name, p in props.items()}
        except (TypeError, KeyError, ValueError, AttributeError):
            raise RecordError(f"{self.path}: '{topic}' is not a record channel") from None
        times: list[int] = []
        cols: dict[str, list[Any]] = {name: [] for name in layout}
        loads = orjson.loads  # strict JSON, three times json's speed on these
        for _, _, message in self._raw_messages([topic], start_ns, end_ns, log_time_order=True):
            times.append(message.log_time)
            try:
                d = loads(message.data)
                for name, col in cols.items():
                    col.append(d[name])
            except (ValueError, KeyError, TypeError) as exc:
                raise RecordError(
                    f"{self.path}: '{topic}' message at {message.log_time} ns: "
                    f"not a {schema.name if schema else ''} record ({exc!r})"
                ) from None
        out: dict[str, np.ndarray] = {"log_time_ns": np.array(times, dtype=np.int64)}
        for name, col in cols.items():
            shape, kind = layout[name]
            try:
                arr: np.ndarray = np.array(col, dtype=kind) if col else np.empty((0, *shape), kind)
            except (ValueError, TypeError, OverflowError) as exc:
                raise RecordError(f"{self.path}: '{topic}'.{name}: {exc}") from None
            if arr.shape[1:] != shape:
                raise RecordError(
                    f"{self.path}: '{topic}'.{name}: shape {arr.shape[1:]}, schema {shape}"
                )
            out[name] = arr
        return out

    def _cdr_record_arrays(
        self, topic: str, layout: np.dtype[Any], start_ns: int | None, end_ns: int | None
    ) -> dict[str, np.ndarray]:
        times: list[int] = []
        payloads: list[bytes] = []
        for _, _, message in self._raw_messages([topic], start_ns, end_ns, log_time_order=True):
            times.append(message.log_time)
            payloads.append(message.data)
        try:
            recs = _cdr_records(payloads, layout)
        except ValueError as exc:
            raise RecordError(f"{self.path}: '{topic}': not its records ({exc})") from None
        out: dict[str, np.ndarray] = {"log_time_ns": np.array(times, dtype=np.int64)}
        for name in layout.names or ():
            col = recs[name]
            # As the JSON records read: floats float64, integers (u1, i8, u8) int64.
            kind = np.float64 if col.dtype.base.kind == "f" else np.int64
            out[name] = col.astype(kind)
        return out

    def ros2_arrays(
        self, topic: str, start_ns: int | None = None, end_ns: int | None = None
    ) -> dict[str, np.ndarray]:
        """A standard ROS 2 channel's values, stacked.

        Every result has ``log_time_ns`` (N,) int64 and ``stamp`` (N,) float64, s (the
        header's). Then, by type:

        - JointState: ``name`` (n,) str (from the first message), ``position``,
          ``velocity``, ``effort`` (N, n) float64 (n = 0 where left empty);
        - PoseStamped: ``p`` (N, 3) m, ``quat_wxyz`` (N, 4) in (w, x, y, z);
        - PointStamped: ``p`` (N, 3) m;
        - WrenchStamped: ``force`` (N, 3) N, ``torque`` (N, 3) N·m.

        Args:
            topic: the topic.
            start_ns, end_ns: the log-time window, as in :meth:`messages`.

        Raises:
            RecordError: no such topic, another type, or JointStates of varying sizes.
        """
        info = self._info(topic)
        kind = info.schema_name
        # field -> (width, the row of one decoded message); JointState widths vary
        rows: dict[str, tuple[int, Callable[[Any], Any]]]
        if kind == JOINT_STATE:
            rows = {
                "position": (0, lambda m: m.position),
                "velocity": (0, lambda m: m.velocity),
                "effort": (0, lambda m: m.effort),
            }
        elif kind == POSE_STAMPED:
            rows = {
                "p": (3, lambda m: (m.pose.position.x, m.pose.position.y, m.pose.position.z)),
                "quat_wxyz": (
                    4,
                    lambda m: (
                        m.pose.orientation.w,
                        m.pose.orientation.x,
                        m.pose.orientation.y,
                        m.pose.orientation.z,
                    ),
                ),
            }
        elif kind == POINT_STAMPED:
            rows = {"p": (3, lambda m: (m.point.x, m.point.y, m.point.z))}
        elif kind == WRENCH_STAMPED:
            rows = {
                "force": (3, lambda m: (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z)),
                "torque": (
                    3,
                    lambda m: (m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z),
                ),
            }
        else:
            raise RecordError(
                f"{self.path}: '{topic}' is a '{kind}' channel, not one of "
                f"{[JOINT_STATE, POSE_STAMPED, POINT_STAMPED, WRENCH_STAMPED]}"
            )
        schema = self.schema(topic)
        assert schema is not None
        decode = self._ros2.decoder_for(MessageEncoding.CDR, schema)
        assert decode is not None
        times: list[int] = []
        stamps: list[float] = []
        cols: dict[str, list[Any]] = {k: [] for k in rows}
        names: list[str] | None = None
        for log_time, m in self._decoded(topic, decode, start_ns, end_ns):
            times.append(log_time)
            stamps.append(_stamp_s(m.header))
            if names is None and kind == JOINT_STATE:
                names = list(m.name)
            for k, (_, row) in rows.items():
                cols[k].append(row(m))
        out: dict[str, np.ndarray] = {
            "log_time_ns": np.array(times, dtype=np.int64),
            "stamp": np.array(stamps, dtype=np.float64),
        }
        if kind == JOINT_STATE:
            out["name"] = np.array(names or [], dtype=str)
        for k, col in cols.items():
            try:
                arr: np.ndarray = (
                    np.array(col, dtype=np.float64) if col else np.empty((0, rows[k][0]))
                )
            except ValueError:  # ragged
                raise RecordError(
                    f"{self.path}: '{topic}'.{k}: messages of different sizes"
                ) from None
            out[k] = arr
        return out


__all__ = ["RunReader", "TopicInfo", "decode_ros2"]
