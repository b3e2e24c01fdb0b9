"""Writes the Foxglove layout jtservo ships (``src/jtservo/record/data/foxglove_layout.json``)
with the foxglove-sdk's typed layout API: the 3D view of the arm and its scene, the
board camera's image, the contact force and the joint torques.

    .venv/bin/python scripts/foxglove_layout.py [--check]

With ``--check`` it compares instead of writing (exit 1 if the shipped file differs):
the tests run it so, and a change of the layout is made here, not by hand in the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).resolve().parents[1] / "src/jtservo/record/data/foxglove_layout.json"


def layout() -> fl.Layout:
    visible = fl.BaseRendererRosMarkerTopicSettings(visible=True)
    three_d = fl.ThreeDeePanel(
        title="The K-1607 and its work cell",
        config=fl.ThreeDeeConfig(
            follow_tf="world",
            topics={
                "/robot_description": fl.BaseRendererUrdfTopicSettings(visible=True),
                "/scene": visible,
                "/scene/moving": visible,
                "/markers": visible,
                "/goal_pose": fl.BaseRendererPoseTopicSettings(visible=True),
            },
        ),
    )
    image = fl.ImagePanel(
        title="Board camera",
        config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic="/camera/image_a", calibration_topic="/camera/camera_info"
            )
        ),
    )
    force = fl.PlotPanel(
        title="Contact force (N, tool from the sensor)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    value="/ft_sensor.wrench.force.z", label="Fz", timestamp_method="headerStamp"
                )
            ]
        ),
    )
    torques = fl.PlotPanel(
        title="Joint torques commanded (N·m)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    value=f"/joint_torque_command.effort[{i}]",
                    label=f"joint{i + 1}",
                    timestamp_method="headerStamp",
                )
                for i in range(7)
            ]
        ),
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=image),
            fl.SplitItem(content=force),
            fl.SplitItem(content=torques),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(content=right)],
        )
    )


def text() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the shipped file")
    args = ap.parse_args()
    if args.check:
        same = OUT.is_file() and OUT.read_text(encoding="utf-8") == text()
        print(f"{OUT}: {'up to date' if same else 'differs: run scripts/foxglove_layout.py'}")
        return 0 if same else 1
    OUT.write_text(text(), encoding="utf-8")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
