"""The vision's settings: its timing (seed §4.2), camera, and image-processing levels.

The timing is modelled through the runtime: the frame grabber (a device on the lockstep
clock) takes two images of the same field :attr:`~VisionSettings.frame_interval_s` apart
every :attr:`~VisionSettings.update_period_s`; Image Processing and the Ball World Model
are processes whose execution times make the ball's position available
:attr:`~VisionSettings.latency_s` after the first image's exposure.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from jtservo.sensory.exceptions import InvalidVisionError


class Camera(StrEnum):
    """How the board camera makes its images."""

    RASTER = "raster"  # drawn without GL from the camera model: fast
    RENDERED = "rendered"  # MuJoCo's offscreen renderer


CAMERAS = tuple(Camera)
#: The processes of the vision and the processors they run on (seed Figure 8).
PROCESSORS = {"vision": ("image_processing",), "world_model": ("ball_world_model",)}


def _number(key: str, value: Any, lo: float, hi: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidVisionError(key, f"{value!r}", f"a number, {lo} to {hi} {unit}")
    if not lo <= value <= hi:
        raise InvalidVisionError(key, f"{value} {unit}", f"{lo} to {hi} {unit}")
    return float(value)


def _integer(key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise InvalidVisionError(key, f"{value!r}", f"an integer, {lo} to {hi}")
    return int(value)


@dataclass(frozen=True)
class VisionSettings:
    """The vision's timing, camera and image processing (defaults: ``vision.toml``).

    Attributes:
        update_period_s: a new ball position every this, s (seed: 66.7 ms).
        latency_s: from the first image's exposure to the ball position in common
            memory, s (seed: 103 ms).
        frame_interval_s: between the two images of the same field, s (one video frame).
        readout_s: from an image's exposure to its last line in the frame grabber, s
            (one video field).
        world_model_s: the Ball World Model's execution time, s.
        camera: "raster" (fast, no GL) or "rendered" (MuJoCo's offscreen renderer).
        width, height: image size, pixels.
        threshold: grey-level threshold on the absolute difference, 1 to 254.
        min_pixels, max_pixels: the thresholded blob's size accepted as the ball.
        roi_margin_m: the board's playing area, shrunk by this, is the region of interest.
        roi_bottom_m: the region stops this far above the bottom edge, m: the cup waits
            just under the edge, and the camera sees it there when the arm moves.
        max_speed_m_s: samples implying a faster ball are rejected, m/s.
        calibration_file: the camera calibration (None: the packaged one).
        board_file: the taught board pose (None: the packaged one).
    """

    update_period_s: float = 0.0667
    latency_s: float = 0.103
    frame_interval_s: float = 0.0333
    readout_s: float = 0.0167
    world_model_s: float = 0.002
    camera: str = "raster"
    width: int = 240
    height: int = 240
    threshold: int = 15
    min_pixels: int = 12
    max_pixels: int = 400
    roi_margin_m: float = 0.005
    roi_bottom_m: float = 0.03
    max_speed_m_s: float = 4.0
    calibration_file: str | None = None
    board_file: str | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(
            self,
            "update_period_s",
            _number("update_period_s", self.update_period_s, 0.005, 1.0, "s"),
        )
        put(self, "latency_s", _number("latency_s", self.latency_s, 0.001, 2.0, "s"))
        put(
            self,
            "frame_interval_s",
            _number("frame_interval_s", self.frame_interval_s, 0.001, 0.5, "s"),
        )
        put(self, "readout_s", _number("readout_s", self.readout_s, 0.0, 0.5, "s"))
        put(self, "world_model_s", _number("world_model_s", self.world_model_s, 1e-5, 0.5, "s"))
        if self.camera not in CAMERAS:
            raise InvalidVisionError("camera", repr(self.camera), " or ".join(CAMERAS))
        put(self, "width", _integer("width", self.width, 32, 2048))
        put(self, "height", _integer("height", self.height, 32, 2048))
        put(self, "threshold", _integer("threshold", self.threshold, 1, 254))
        put(self, "min_pixels", _integer("min_pixels", self.min_pixels, 1, 10**6))
        put(self, "max_pixels", _integer("max_pixels", self.max_pixels, self.min_pixels, 10**7))
        put(self, "roi_margin_m", _number("roi_margin_m", self.roi_margin_m, 0.0, 0.1, "m"))
        put(self, "roi_bottom_m", _number("roi_bottom_m", self.roi_bottom_m, 0.0, 0.3, "m"))
        put(self, "max_speed_m_s", _number("max_speed_m_s", self.max_speed_m_s, 0.1, 50.0, "m/s"))
        for key in ("calibration_file", "board_file"):
            v = getattr(self, key)
            if v is not None and not isinstance(v, str):
                raise InvalidVisionError(key, repr(v), "a file path, or absent")
        if self.frame_interval_s >= self.update_period_s:
            raise InvalidVisionError(
                "frame_interval_s",
                f"{self.frame_interval_s} s",
                f"less than update_period_s ({self.update_period_s} s): both images of "
                "an update are taken within its period",
            )
        if self.frame_interval_s + self.readout_s > self.update_period_s:
            raise InvalidVisionError(
                "readout_s",
                f"frame_interval_s + readout_s = {self.frame_interval_s + self.readout_s} s",
                f"at most update_period_s ({self.update_period_s} s): a pair is in the frame "
                "grabber before the next one starts",
            )
        if self.image_exec_s <= 0.0:
            raise InvalidVisionError(
                "latency_s",
                f"{self.latency_s} s",
                f"more than frame_interval_s + readout_s + world_model_s ({self._fixed_s} s)",
            )
        if self.image_exec_s > self.update_period_s:
            raise InvalidVisionError(
                "latency_s",
                f"{self.latency_s} s leaves Image Processing {self.image_exec_s * 1e3:.1f} ms",
                f"at most frame_interval_s + readout_s + world_model_s + update_period_s "
                f"({self._fixed_s + self.update_period_s} s), "
                "or the image processor falls behind the camera",
            )

    @property
    def _fixed_s(self) -> float:
        return self.frame_interval_s + self.readout_s + self.world_model_s

    @property
    def image_exec_s(self) -> float:
        """Image Processing's execution time: the latency left after the second image
        is in the frame grabber and for the world model, s."""
        return self.latency_s - self._fixed_s

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides: Any) -> VisionSettings:
        """The packaged ``vision.toml`` (or ``path``), with keyword overrides.

        Raises:
            InvalidVisionError: a missing or malformed file, an unknown key, a bad value.
        """
        if path is None:
            ref = resources.files("jtservo.sensory").joinpath("data/vision.toml")
            text, source = ref.read_text(), "packaged vision.toml"
        else:
            try:
                text, source = Path(path).read_text(encoding="utf-8"), str(path)
            except (OSError, UnicodeDecodeError) as exc:
                raise InvalidVisionError(
                    "vision_file", f"cannot read {path}: {exc}", "a UTF-8 TOML file"
                ) from None
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InvalidVisionError("vision_file", f"{source}: {exc}", "valid TOML") from None
        known = {f.name for f in fields(cls)}
        table.update(overrides)
        bad = sorted(set(table) - known)
        if bad:
            raise InvalidVisionError("vision", f"unknown keys {bad}", ", ".join(sorted(known)))
        return cls(**table)

    def with_timing(
        self, update_period_s: float | None = None, latency_s: float | None = None
    ) -> VisionSettings:
        """A copy with a new update period and/or latency, s."""
        return replace(
            self,
            update_period_s=self.update_period_s if update_period_s is None else update_period_s,
            latency_s=self.latency_s if latency_s is None else latency_s,
        )

    def rcs_table(self) -> dict[str, Any]:
        """The vision processes' entries for a system config table (``processes`` and
        ``processors``), with execution times from this timing."""
        return {
            "processes": {
                "image_processing": {"on_new": "camera_pair", "exec_s": self.image_exec_s},
                "ball_world_model": {"on_new": "ball_image", "exec_s": self.world_model_s},
            },
            "processors": [{"name": n, "processes": list(p)} for n, p in PROCESSORS.items()],
        }
