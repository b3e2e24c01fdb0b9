"""The vision's settings: its timing (seed §4.2), camera, and image-processing levels.

The timing is modelled through the runtime: the frame grabber (a device on the lockstep
clock) takes two images of the same field :attr:`~VisionSettings.frame_interval_s` apart
every :attr:`~VisionSettings.update_period_s`; Image Processing and the Ball World Model
are processes whose execution times make the ball's position available
:attr:`~VisionSettings.latency_s` after the first image's exposure.
"""

from __future__ import annotations

from dataclasses import replace
from enum import StrEnum
from typing import Annotated, Any

from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.settings import Allowed, Flag, Int, OptionalPath, Real, SettingsBase, settings


class Camera(StrEnum):
    """How the board camera makes its images."""

    RASTER = "raster"  # drawn without GL from the camera model: fast
    RENDERED = "rendered"  # MuJoCo's offscreen renderer


CAMERAS = tuple(Camera)
#: The processes of the vision and the processors they run on (seed Figure 8).
PROCESSORS = {"vision": ("image_processing",), "world_model": ("ball_world_model",)}


_S = "s"


@settings
class VisionSettings(SettingsBase):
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
        cut_blob_from_far_end: a blob cut by the region's bottom edge gives the ball's
            v from its far end up the slope (:class:`~jtservo.sensory.world_model.
            CutBlobCentre`) instead of its centroid, which rides up the slope there.
        drop_blobs_from_bottom: Image Processing leaves out the blobs that touch the
            region's bottom row (the cup and the arm moving in the rendered camera's
            view enter the region there) while the ball is seen clear of them
            (:func:`~jtservo.sensory.image.locate`'s ``drop_entering``).
        max_cut_width_m: a blob that reaches the region's bottom row and is wider
            along the edge than this (pixel centres, m) is the ball's blob joined with
            the cup's (the ball's own is its 40 mm and its travel across between the two
            images): the ball is placed from the blob's far cap, or the blob rejected
            where that cap is wider than the ball (:meth:`~jtservo.sensory.world_model.
            CutBlobCentre.from_cap`). 0: no such test.
        calibration_file: the camera calibration (None: the packaged one).
        board_file: the taught board pose (None: the packaged one).

    Raises:
        InvalidVisionError: a value out of range, or timings that do not fit together.
    """

    error = InvalidVisionError
    packaged = ("jtservo.sensory", "data/vision.toml")
    examples = ("jtservo.sensory", "data/vision")  # --vision fast_camera

    update_period_s: Annotated[float, Real(0.005, 1.0, _S)] = 0.0667
    latency_s: Annotated[float, Real(0.001, 2.0, _S)] = 0.103
    frame_interval_s: Annotated[float, Real(0.001, 0.5, _S)] = 0.0333
    readout_s: Annotated[float, Real(0.0, 0.5, _S)] = 0.0167
    world_model_s: Annotated[float, Real(1e-5, 0.5, _S)] = 0.002
    camera: Annotated[Camera, Allowed(" or ".join(Camera))] = Camera.RASTER
    width: Annotated[int, Int(32, 2048)] = 240
    height: Annotated[int, Int(32, 2048)] = 240
    threshold: Annotated[int, Int(1, 254)] = 15
    min_pixels: Annotated[int, Int(1, 10**6)] = 12
    max_pixels: Annotated[int, Int(1, 10**7)] = 400
    roi_margin_m: Annotated[float, Real(0.0, 0.1, "m")] = 0.005
    roi_bottom_m: Annotated[float, Real(0.0, 0.3, "m")] = 0.03
    max_speed_m_s: Annotated[float, Real(0.1, 50.0, "m/s")] = 4.0
    cut_blob_from_far_end: Flag = True
    drop_blobs_from_bottom: Flag = True
    max_cut_width_m: Annotated[float, Real(0.0, 1.0, "m")] = 0.065
    calibration_file: OptionalPath = None
    board_file: OptionalPath = None

    def __post_init__(self) -> None:
        if self.max_pixels < self.min_pixels:
            raise InvalidVisionError(
                "max_pixels", f"{self.max_pixels}", f"at least min_pixels ({self.min_pixels})"
            )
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
