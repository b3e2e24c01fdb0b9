"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .exceptions import RecordError
from .reader import RunReader, TopicInfo, decode_ros2
from .schemas import (
    COMPRESSED_IMAGE,
    JOINT_STATE,
    POINT_STAMPED,
    POSE_STAMPED,
    ROS2_MSGDEFS,
    WRENCH_STAMPED,
    json_schema,
)
from .writer import (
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
    "decode_ros2",
    "header",
    "joint_state",
    "json_schema",
    "point_stamped",
    "pose_stamped",
    "ros2_time",
    "wrench_stamped",
]
