"""The ``jtservo_msgs`` ROS 2 package: the record types of a run record as ``.msg``
files, for a ROS 2 workspace (``jtservo ros2-msgs --out ~/ros2_ws/src``).

A run record carries each common-memory record as a ``jtservo_msgs/msg/<Record>``
message whose definition is in the file (Foxglove and rosbags need nothing else);
``ros2 bag play`` publishes a type only if its package is built in the ROS 2 system
that plays it, and skips the others. Built with ``colcon build --packages-select
jtservo_msgs`` and sourced, this package makes every record topic play too. The ``.msg``
files are the definitions the records carry (:func:`~jtservo.record.schemas.
record_msgdef`), so the types' hashes and layouts are the records'.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

from jtservo import __version__
from jtservo.rcs.schema import RecordSchema
from jtservo.record.schemas import (
    PACKAGE,
    TRACE_BATCH,
    record_msgdef,
    record_type_name,
    ros2_msgdef,
)


def _package_xml() -> str:
    pkg = ET.Element("package", format="3")
    for tag, text in (
        ("name", PACKAGE),
        ("version", __version__),
        ("description", "jtservo's common-memory records and timing trace as ROS 2 messages"),
        ("maintainer", "jtservo developers"),
        ("license", "MIT"),
        ("buildtool_depend", "ament_cmake"),
        ("buildtool_depend", "rosidl_default_generators"),
        ("exec_depend", "rosidl_default_runtime"),
        ("member_of_group", "rosidl_interface_packages"),
    ):
        el = ET.SubElement(pkg, tag)
        el.text = text
        if tag == "maintainer":
            el.set("email", "jtservo@example.invalid")
    export = ET.SubElement(pkg, "export")
    ET.SubElement(export, "build_type").text = "ament_cmake"
    ET.indent(pkg)
    head = (
        '<?xml version="1.0"?>\n<?xml-model href="http://download.ros.org/schema/'
        'package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>\n'
    )
    return head + ET.tostring(pkg, encoding="unicode") + "\n"


def _cmakelists(files: list[str]) -> str:
    listed = "\n".join(f'  "msg/{f}"' for f in files)
    return (
        "cmake_minimum_required(VERSION 3.8)\n"
        f"project({PACKAGE})\n\n"
        "find_package(ament_cmake REQUIRED)\n"
        "find_package(rosidl_default_generators REQUIRED)\n\n"
        f"rosidl_generate_interfaces(${{PROJECT_NAME}}\n{listed}\n)\n\n"
        "ament_export_dependencies(rosidl_default_runtime)\n"
        "ament_package()\n"
    )


def write_ros2_package(schemas: Iterable[RecordSchema], out_dir: str | Path) -> Path:
    """Writes ``<out_dir>/jtservo_msgs`` (package.xml, CMakeLists.txt, msg/*.msg) for
    these records and the trace batch; returns the package folder. Records of one name
    must have one layout.

    Raises:
        ValueError: two records of one name with different fields.
    """
    defs: dict[str, str] = {}
    for schema in schemas:
        name = record_type_name(schema).rsplit("/", 1)[1]
        text = record_msgdef(schema)
        if defs.get(name, text) != text:
            raise ValueError(f"record {schema.name}: two layouts under one name")
        defs[name] = text
    defs[TRACE_BATCH.rsplit("/", 1)[1]] = ros2_msgdef(TRACE_BATCH) or ""
    root = Path(out_dir) / PACKAGE
    (root / "msg").mkdir(parents=True, exist_ok=True)
    for name, text in sorted(defs.items()):
        (root / "msg" / f"{name}.msg").write_text(text, encoding="utf-8")
    (root / "package.xml").write_text(_package_xml(), encoding="utf-8")
    (root / "CMakeLists.txt").write_text(_cmakelists(sorted(f"{n}.msg" for n in defs)), "utf-8")
    return root
