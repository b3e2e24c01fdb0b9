"""A run folder as a rosbag2 bag: the ``metadata.yaml`` that ``ros2 bag`` reads beside
the record's MCAP file.

``ros2 bag info runs/demo`` and ``ros2 bag play runs/demo`` open a folder that holds a
``metadata.yaml`` naming its storage (``mcap``), its files and its topics with their
types, serialisation (``cdr``) and QoS, and the message counts and time span. The
record's own summary has all of it: :func:`write_bag_metadata` writes it from there,
when the record is finished. It is rosbag2's metadata version 5 (ROS 2 Humble's; later
distributions read it too).

QoS: every topic as ``ros2 bag record`` would have offered it (reliable, volatile),
except the latched ones (``/tf_static``, ``/robot_description``, the scene), which are
transient-local, so that ``ros2 bag play`` hands them to a late subscriber as a static
transform broadcaster and ``robot_state_publisher`` do. The same QoS text is in each
MCAP channel's ``offered_qos_profiles`` metadata, where rosbag2's MCAP storage looks.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from jtservo.record.exceptions import RecordError

#: The rosbag2 metadata version written (Humble's).
VERSION = 5
#: The file beside the record that makes its folder a bag.
METADATA = "metadata.yaml"

# rmw's QoS enums (rmw/types.h): reliability 1 reliable; durability 1 transient local,
# 2 volatile; history 3 unknown (as ros2 bag record writes it); liveliness 1 automatic.
# Durations: 0 the default, (2^31 - 1 s, 2^32 - 1 ns) infinite. One fixed text each.
_QOS = """- history: 3
  depth: 0
  reliability: 1
  durability: {durability}
  deadline:
    sec: {sec}
    nsec: {nsec}
  lifespan:
    sec: {sec}
    nsec: {nsec}
  liveliness: 1
  liveliness_lease_duration:
    sec: {sec}
    nsec: {nsec}
  avoid_ros_namespace_conventions: false
"""
#: A volatile (ordinary) topic's and a latched topic's ``offered_qos_profiles``.
QOS_VOLATILE = _QOS.format(durability=2, sec=0, nsec=0)
QOS_LATCHED = _QOS.format(durability=1, sec=2147483647, nsec=4294967295)


def write_bag_metadata(mcap_path: str | os.PathLike[str]) -> Path:
    """Writes ``metadata.yaml`` beside a finished record, from its summary (written
    aside and renamed: a reader never sees half of it).

    Returns:
        The metadata file.

    Raises:
        RecordError: the record has no summary (it was not finished).
    """
    from ruamel.yaml import YAML

    path = Path(mcap_path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise RecordError(f"{path}: no summary with statistics: not a finished record")
    stats = summary.statistics
    start = int(stats.message_start_time) if stats.message_count else 0
    duration = int(stats.message_end_time) - start if stats.message_count else 0
    topics: list[dict[str, Any]] = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        topics.append(
            {
                "topic_metadata": {
                    "name": ch.topic,
                    "type": schema.name if schema is not None else "",
                    "serialization_format": ch.message_encoding,
                    "offered_qos_profiles": ch.metadata.get("offered_qos_profiles", QOS_VOLATILE),
                },
                "message_count": int(stats.channel_message_counts.get(cid, 0)),
            }
        )

    def span() -> dict[str, Any]:  # a new dict each time: no YAML anchors
        return {
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
        }

    info = {
        "rosbag2_bagfile_information": {
            "version": VERSION,
            "storage_identifier": "mcap",
            **span(),
            "message_count": int(stats.message_count),
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [path.name],
            "files": [{"path": path.name, **span(), "message_count": int(stats.message_count)}],
        }
    }
    out = path.with_name(METADATA)
    partial = path.with_name(f".{METADATA}.{os.getpid()}.partial")
    yaml = YAML()
    yaml.default_flow_style = False
    with open(partial, "w", encoding="utf-8") as out_file:
        yaml.dump(info, out_file)
    partial.replace(out)
    return out
