"""What a run record's channels are declared with: ROS 2 message definitions, for the
standard messages and generated from the typed common-memory records.

A record channel carries each written record, header included, as a
``jtservo_msgs/msg/<Record>`` message (:func:`record_msgdef`): its fields in the
record's layout, arrays flat in C order (row-major) with their shapes in the
definition's comments. Its CDR is the record's own bytes, so it is exact (NaN and ±inf
included). Records of earlier versions were JSON objects with the JSON Schema of
:func:`json_schema` (nested lists, ``null`` for non-finite floats); the reader still
reads them.

The ROS 2 definitions are the ``.msg`` texts of ROS 2 Humble in the ``ros2msg`` schema
encoding of MCAP: the message's own definition, then one section per dependency, each
opened by a line of 80 ``=`` and ``MSG: package/Type``; that is what ``ros2 bag record``
writes, and what Foxglove and ``mcap_ros2`` parse.
"""

from __future__ import annotations

import functools
import math
import re
from typing import Any

import numpy as np

from jtservo.rcs.schema import RecordSchema

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

#: The header every record carries (:mod:`jtservo.rcs.schema`), as JSON Schema properties.
_HEADER_PROPERTIES: dict[str, dict[str, Any]] = {
    "seq": {
        "type": "integer",
        "minimum": 0,
        "maximum": 2**64 - 1,
        "description": "write count, 0 before the first write",
    },
    "stamp": {
        "type": ["number", "null"],
        "description": "the writer's clock when the value was written, s",
    },
    "t_sample": {
        "type": ["number", "null"],
        "description": "when the joint feedback it derives from was sampled, s (null if none)",
    },
    "clock": {
        "type": "integer",
        "minimum": 0,
        "maximum": 2**63 - 1,
        "description": "the writer's clock domain (jtservo.rcs.clock), 0 before any write",
    },
}
_SCALARS: dict[str, dict[str, Any]] = {
    "f8": {"type": ["number", "null"]},  # null: NaN or ±inf
    "i8": {"type": "integer", "minimum": -(2**63), "maximum": 2**63 - 1},
    "u1": {"type": "integer", "minimum": 0, "maximum": 255},
}


def json_schema(schema: RecordSchema) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a record's JSON encoding.

    Args:
        schema: the typed record layout.

    Returns:
        An object schema with ``seq``, ``stamp``, ``t_sample``, ``clock`` and one property
        per field, all required and no others: scalars are numbers (f8, ``null`` allowed
        for non-finite values) or integers (i8 in the int64 range, u1 in 0..255); an
        array field of shape (a, b, …) is an array of ``a`` arrays of ``b`` … with
        ``minItems`` = ``maxItems`` at each level. Titles and descriptions come from
        the schema's name and docs.
    """
    props: dict[str, Any] = {k: dict(v) for k, v in _HEADER_PROPERTIES.items()}
    for f in schema.fields:
        node: dict[str, Any] = dict(_SCALARS[f.dtype])
        for n in reversed(f.shape):  # innermost dimension first
            node = {"type": "array", "minItems": n, "maxItems": n, "items": node}
        if f.doc:
            node["description"] = f.doc
        props[f.name] = node
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": schema.name,
        "description": schema.doc,
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


# --- ROS 2 message definitions (Humble), one .msg text each -------------------------

_SEPARATOR = "=" * 80

_MSG: dict[str, str] = {
    "builtin_interfaces/Time": (
        "# This message communicates ROS Time, which is defined here:\n"
        "# https://design.ros2.org/articles/clock_and_time.html\n"
        "\n"
        "# The seconds component, valid over all int32 values.\n"
        "int32 sec\n"
        "\n"
        "# The nanoseconds component, valid in the range [0, 10e9).\n"
        "uint32 nanosec\n"
    ),
    "std_msgs/Header": (
        "# Standard metadata for higher-level stamped data types.\n"
        "# This is generally used to communicate timestamped data\n"
        "# in a particular coordinate frame.\n"
        "\n"
        "# Two-integer timestamp that is expressed as seconds and nanoseconds.\n"
        "builtin_interfaces/Time stamp\n"
        "\n"
        "# Transform frame with which this data is associated.\n"
        "string frame_id\n"
    ),
    "geometry_msgs/Vector3": (
        "# This represents a vector in free space.\n\nfloat64 x\nfloat64 y\nfloat64 z\n"
    ),
    "geometry_msgs/Point": (
        "# This contains the position of a point in free space\nfloat64 x\nfloat64 y\nfloat64 z\n"
    ),
    "geometry_msgs/Quaternion": (
        "# This represents an orientation in free space in quaternion form.\n"
        "\n"
        "float64 x 0\n"
        "float64 y 0\n"
        "float64 z 0\n"
        "float64 w 1\n"
    ),
    "geometry_msgs/Pose": (
        "# A representation of pose in free space, composed of position and orientation.\n"
        "\n"
        "Point position\n"
        "Quaternion orientation\n"
    ),
    "geometry_msgs/Wrench": (
        "# This represents force in free space, separated into its linear and angular parts.\n"
        "\n"
        "Vector3  force\n"
        "Vector3  torque\n"
    ),
    "geometry_msgs/PoseStamped": (
        "# A Pose with reference coordinate frame and timestamp\n"
        "\n"
        "std_msgs/Header header\n"
        "Pose pose\n"
    ),
    "geometry_msgs/PointStamped": (
        "# This represents a Point with reference coordinate frame and timestamp\n"
        "\n"
        "std_msgs/Header header\n"
        "Point point\n"
    ),
    "geometry_msgs/WrenchStamped": (
        "# A wrench with reference coordinate frame and timestamp\n"
        "std_msgs/Header header\n"
        "Wrench wrench\n"
    ),
    "sensor_msgs/JointState": (
        "# This is a message that holds data to describe the state of a set of torque "
        "controlled joints.\n"
        "#\n"
        "# The state of each joint (revolute or prismatic) is defined by:\n"
        "#  * the position of the joint (rad or m),\n"
        "#  * the velocity of the joint (rad/s or m/s) and\n"
        "#  * the effort that is applied in the joint (Nm or N).\n"
        "#\n"
        "# Each joint is uniquely identified by its name\n"
        "# The header specifies the time at which the joint states were recorded. All the "
        "joint states\n"
        "# in one message have to be recorded at the same time.\n"
        "#\n"
        "# This message consists of a multiple arrays, one for each part of the joint "
        "state.\n"
        "# The goal is to make each of the fields optional. When e.g. your joints have no\n"
        "# effort associated with them, you can leave the effort array empty.\n"
        "#\n"
        "# All arrays in this message should have the same size, or be empty.\n"
        "# This is the only way to uniquely associate the joint name with the correct\n"
        "# states.\n"
        "\n"
        "std_msgs/Header header\n"
        "\n"
        "string[] name\n"
        "float64[] position\n"
        "float64[] velocity\n"
        "float64[] effort\n"
    ),
    "sensor_msgs/CompressedImage": (
        "# This message contains a compressed image.\n"
        "\n"
        "std_msgs/Header header # Header timestamp should be acquisition time of image\n"
        "                             # Header frame_id should be optical frame of camera\n"
        "                             # origin of frame should be optical center of camera\n"
        "                             # +x should point to the right in the image\n"
        "                             # +y should point down in the image\n"
        "                             # +z should point into to plane of the image\n"
        "\n"
        "string format                # Specifies the format of the data\n"
        "                             #   Acceptable values:\n"
        "                             #     jpeg, png, tiff\n"
        "\n"
        "uint8[] data                 # Compressed image buffer\n"
    ),
}

#: Each message's dependencies, in the order ``ros2 bag`` writes them (depth first).
_DEPENDS: dict[str, tuple[str, ...]] = {
    "sensor_msgs/JointState": ("std_msgs/Header", "builtin_interfaces/Time"),
    "sensor_msgs/CompressedImage": ("std_msgs/Header", "builtin_interfaces/Time"),
    "geometry_msgs/PoseStamped": (
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
    ),
    "geometry_msgs/PointStamped": (
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Point",
    ),
    "geometry_msgs/WrenchStamped": (
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Wrench",
        "geometry_msgs/Vector3",
    ),
}


def _concatenated(short: str) -> str:
    sections = [_MSG[short]]
    sections += [f"{_SEPARATOR}\nMSG: {dep}\n{_MSG[dep]}" for dep in _DEPENDS[short]]
    return "\n".join(sections)


#: The full ``ros2msg`` schema text of each supported type, by its ROS 2 name
#: (``package/msg/Type``, the schema name ``ros2 bag`` gives a channel).
ROS2_MSGDEFS: dict[str, str] = {
    short.replace("/", "/msg/"): _concatenated(short) for short in _DEPENDS
}

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"


# --- common-memory records as ROS 2 messages --------------------------------------------

#: The CDR encapsulation header of every message written: plain CDR, little-endian.
CDR_LE = b"\x00\x01\x00\x00"
#: The package of jtservo's own ROS 2 message types (the records, the trace).
PACKAGE = "jtservo_msgs"
_ROS2_SCALARS = {"f8": "float64", "i8": "int64", "u1": "uint8"}
_HEADER_TYPES = {"seq": "uint64", "stamp": "float64", "t_sample": "float64", "clock": "uint64"}
_HEADER_DOCS = {n: p["description"] for n, p in _HEADER_PROPERTIES.items()}
_HEADER_DOCS["t_sample"] = "when the joint feedback it derives from was sampled, s (NaN: none)"
#: The marker of a field line's comment in a record's definition: the record's own
#: field name and shape (ROS 2 field names are lowercase, and arrays flat).
RECORD_FIELD_MARK = "jtservo:"


def record_type_name(schema: RecordSchema) -> str:
    """The ROS 2 type of a record: ``jtservo_msgs/msg/<CamelCase of its name>``."""
    return f"{PACKAGE}/msg/" + "".join(w[:1].upper() + w[1:] for w in schema.name.split("_"))


def ros2_field_name(name: str) -> str:
    """A record field's name as a ROS 2 field name (lowercase: ``R`` → ``r``,
    ``J_elbow`` → ``j_elbow``)."""
    return name.lower()


def record_msgdef(schema: RecordSchema) -> str:
    """The ``.msg`` definition of a record (:func:`record_type_name`): the header and
    the fields in the record's layout order, scalars as they are, an array of any shape
    as a fixed-size flat array in row-major order (numpy's). Each field's comment starts
    with :data:`RECORD_FIELD_MARK`, the record's own name and its shape, so a reader
    gets the arrays back as they were (``float64[9] r  # jtservo: R (3, 3) ...``).

    Its CDR (little-endian) is the record's own bytes, header included: the record's
    layout is aligned as CDR aligns (8-byte values at multiples of 8 from the start).
    """
    lines = [f"# jtservo common-memory record '{schema.name}': {schema.doc}".rstrip(": ")]
    lines.append("# (the fields in the record's layout; arrays flat, row-major)")
    for name, kind in _HEADER_TYPES.items():
        lines.append(f"{kind} {name}  # {RECORD_FIELD_MARK} {name} (): {_HEADER_DOCS[name]}")
    names = [ros2_field_name(f.name) for f in schema.fields]
    if len(set(names) | set(_HEADER_TYPES)) != len(names) + len(_HEADER_TYPES):
        raise ValueError(f"record {schema.name}: fields that differ only in case: {names}")
    for f, ros_name in zip(schema.fields, names, strict=True):
        n = math.prod(f.shape)
        kind = _ROS2_SCALARS[f.dtype] + (f"[{n}]" if f.shape else "")
        shape = ", ".join(map(str, f.shape)) + ("," if len(f.shape) == 1 else "")
        doc = f": {f.doc}" if f.doc else ""
        lines.append(f"{kind} {ros_name}  # {RECORD_FIELD_MARK} {f.name} ({shape}){doc}")
    return "\n".join(lines) + "\n"


# One field line of a record's definition: "float64[9] r  # jtservo: R (3, 3): ...".
_RECORD_LINE = re.compile(
    r"^(float64|int64|uint64|uint8)(?:\[(\d+)\])?\s+\w+\s+#\s*"
    + re.escape(RECORD_FIELD_MARK)
    + r"\s*(\w+)\s*\(([\d,\s]*)\)"
)
_RECORD_BASES = {"float64": "<f8", "int64": "<i8", "uint64": "<u8", "uint8": "u1"}


def record_layout(msgdef: bytes | str) -> np.dtype[Any] | None:
    """The record dtype a ``jtservo_msgs`` record definition describes (its fields'
    own names and shapes, aligned as the record and CDR align them), or None if the
    text is not a record's."""
    text = msgdef.decode("utf-8", "replace") if isinstance(msgdef, bytes) else msgdef
    spec: list[tuple[str, str, tuple[int, ...]]] = []
    for line in text.splitlines():
        m = _RECORD_LINE.match(line.strip())
        if m is None:
            if line.strip() and not line.lstrip().startswith("#"):
                return None  # a field that is not a record's
            continue
        base, count, name, shape_text = m.groups()
        shape = tuple(int(x) for x in shape_text.replace(",", " ").split())
        if math.prod(shape) != (int(count) if count else 1) or (count and not shape):
            return None
        spec.append((name, _RECORD_BASES[base], shape))
    if [n for n, _, _ in spec[:3]] != ["seq", "stamp", "t_sample"]:
        return None
    return np.dtype(spec, align=True)


#: A batch of timing-trace events (jtservo.rcs.trace.Trace.events), in order.
TRACE_BATCH = f"{PACKAGE}/msg/TraceBatch"
_TRACE_MSGDEF = (
    "# A batch of jtservo timing-trace events (jtservo.rcs.trace), in order.\n"
    "int64[] t_ns  # the event's time, simulated (or the run's) ns\n"
    "string[] kind  # start, finish, write or apply\n"
    "string[] name  # the process (start, finish) or the record (write, apply)\n"
    "int64[] seq  # the record's write count (write, apply); 0 otherwise\n"
    "int64[] t_sample_ns  # the feedback sample it derives from, ns; -1: none\n"
)
#: ``std_msgs/String``: the run's segments and summary carry JSON in it.
STRING = "std_msgs/msg/String"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
#: Standard types whose definitions come from rosbags' ROS 2 Humble type store.
_HUMBLE = (STRING, TF_MESSAGE, MARKER_ARRAY, CAMERA_INFO)


@functools.cache
def ros2_msgdef(type_name: str) -> str | None:
    """The full ``ros2msg`` definition of a type jtservo writes (None: not one):
    :data:`ROS2_MSGDEFS`, jtservo's trace batch, or String, TFMessage, MarkerArray and
    CameraInfo as rosbags' ROS 2 Humble store defines them."""
    if type_name in ROS2_MSGDEFS:
        return ROS2_MSGDEFS[type_name]
    if type_name == TRACE_BATCH:
        return _TRACE_MSGDEF
    if type_name in _HUMBLE:
        from rosbags.typesys import Stores, get_typestore

        text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(type_name, ros_version=2)
        return str(text)
    return None
