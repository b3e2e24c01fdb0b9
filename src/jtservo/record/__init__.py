"""Run records: every run of jtservo writes one MCAP file that Foxglove and ROS 2 bag
tools open.

- :mod:`~jtservo.record.writer`: :class:`RunWriter`, the file being written (common-memory
  records as JSON, ROS 2 messages and images in CDR, metadata, attachments, merging of
  per-worker files), and builders of the standard ROS 2 messages.
- :mod:`~jtservo.record.reader`: :class:`RunReader`, decoded messages and stacked arrays.
- :mod:`~jtservo.record.schemas`: the JSON Schemas generated from the record schemas, and
  the ROS 2 message definitions.
"""

from jtservo.record.exceptions import RecordError
from jtservo.record.reader import RunReader, TopicInfo
from jtservo.record.schemas import (
    COMPRESSED_IMAGE,
    JOINT_STATE,
    POINT_STAMPED,
    POSE_STAMPED,
    ROS2_MSGDEFS,
    WRENCH_STAMPED,
    json_schema,
)
from jtservo.record.writer import (
    RunWriter,
    header,
    joint_state,
    point_stamped,
    pose_stamped,
    ros2_time,
    wrench_stamped,
)

__all__ = [
    "COMPRESSED_IMAGE",
    "JOINT_STATE",
    "POINT_STAMPED",
    "POSE_STAMPED",
    "ROS2_MSGDEFS",
    "WRENCH_STAMPED",
    "RecordError",
    "RunReader",
    "RunWriter",
    "TopicInfo",
    "header",
    "joint_state",
    "json_schema",
    "point_stamped",
    "pose_stamped",
    "ros2_time",
    "wrench_stamped",
]
