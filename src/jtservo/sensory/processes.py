"""Image Processing and the Ball World Model as processes on the runtime (seed Figure 8).

A frame grabber (the simulator's is :class:`jtservo.sim.framegrabber.FrameGrabber`) writes a
pair of images of the same field every update period. Image Processing differences
them, thresholds, takes the cumulative x and y histograms and the centroid, inside the
board's playing area. The Ball World Model gates the centroid, maps it to the board and
the world, and writes P_n and P_{n−1} for Primitive Execution.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from jtservo.rcs.process import CyclicProcess, Io
from jtservo.sensory.board_pose import BoardPose
from jtservo.sensory.calibration import CameraCalibration
from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.image import locate, polygon_mask
from jtservo.sensory.settings import VisionSettings
from jtservo.sensory.world_model import BallSample, BallTracker, CutBlobCentre
from jtservo.workcell import workcell


def calibration_path(settings: VisionSettings) -> Path:
    """The camera calibration file the settings name (or the packaged one)."""
    if settings.calibration_file is not None:
        return Path(settings.calibration_file)
    return Path(str(resources.files("jtservo.sensory").joinpath("data/camera_calibration.toml")))


def board_pose_path(settings: VisionSettings) -> Path:
    """The taught board pose file the settings name (or the packaged one)."""
    if settings.board_file is not None:
        return Path(settings.board_file)
    return Path(BoardPose.default_path())


def load_calibration(settings: VisionSettings) -> CameraCalibration:
    """The camera calibration, which must be for the vision's image size.

    Raises:
        InvalidVisionError: unreadable or malformed, or made for another image size.
    """
    calib = CameraCalibration.load(calibration_path(settings))
    if (calib.width, calib.height) != (settings.width, settings.height):
        raise InvalidVisionError(
            "calibration_file",
            f"made for {calib.width} × {calib.height} images",
            f"a calibration of the vision's {settings.width} × {settings.height} images",
        )
    return calib


#: The far cap of a blob (Image Processing's ``cap``): the set pixels within this
#: share of the ball's radius of its far end up the slope (the first exposure's top).
CAP_DEPTH_RADII = 0.5
#: The widest far cap that is the ball's, along the edge, beyond its diameter, m (the
#: ball's cap at half its radius is 35 mm wide; the cup's rim is wider).
CAP_WIDTH_MARGIN_M = 0.005


class ImageProcessing(CyclicProcess):
    """The centroid of the moving ball in each image pair (seed §4.2)."""

    name = "image_processing"
    reads = ("camera_pair",)
    writes = ("ball_image",)

    def __init__(self, settings: VisionSettings) -> None:
        self.vision = settings

    def setup(self) -> None:
        v = self.vision
        size = workcell().board.size_m
        calib = load_calibration(v)
        h, m, b = 0.5 * size - v.roi_margin_m, v.roi_margin_m, v.roi_bottom_m
        corners = np.array([(-h, b), (h, b), (h, size - m), (-h, size - m)])
        self.roi = polygon_mask(v.width, v.height, calib.board_to_image(corners))
        # The board's v at every pixel's centre: the blob's far end up the slope is the
        # pixel highest in it. The edge band is the region's bottom row of pixels (those
        # within 1.5 pixels' height of its boundary on the board): a blob in it is cut.
        cols, rows = np.meshgrid(np.arange(v.width) + 0.5, np.arange(v.height) + 0.5)
        uv = calib.image_to_board(np.column_stack((cols.ravel(), rows.ravel())))
        self.v_map = np.ascontiguousarray(uv[:, 1].reshape(v.height, v.width))
        self.u_map = np.ascontiguousarray(uv[:, 0].reshape(v.height, v.width))
        px_m = float(np.median(np.abs(np.diff(self.v_map, axis=0))[self.roi[1:]]))
        self.edge = self.roi & (self.v_map < b + 1.5 * px_m)
        r = workcell().ball.radius_m
        self.cap_m = CAP_DEPTH_RADII * r
        self.max_cap_width_m = 2.0 * r + CAP_WIDTH_MARGIN_M

    def run(self, io: Io) -> None:
        rec = io.read("camera_pair")
        if rec.empty:
            return
        v = self.vision
        c = locate(
            rec["image_a"],
            rec["image_b"],
            v.threshold,
            self.roi,
            v.min_pixels,
            rank=self.v_map,
            edge=self.edge,
            drop_entering=v.drop_blobs_from_bottom,
            across=self.u_map,
            cap=self.cap_m,
        )
        valid = c.valid and c.pixels <= v.max_pixels
        merged = c.clipped and v.max_cut_width_m > 0.0 and c.extent_across > v.max_cut_width_m
        if merged:
            # The ball's blob joined with the cup's, which rises into view across the
            # region's bottom: the ball is its far cap, where that is ball-sized.
            valid = (
                c.cap_pixels >= 1
                and c.cap_extent_across <= self.max_cap_width_m
                and c.pixels >= v.min_pixels
            )
        io.write(
            "ball_image",
            t_sample=rec.t_sample,
            x_px=c.x_px if valid else np.nan,
            y_px=c.y_px if valid else np.nan,
            pixels=c.pixels,
            valid=int(valid),
            index=int(rec["index"]),
            far_x_px=c.far_x_px if valid else np.nan,
            far_y_px=c.far_y_px if valid else np.nan,
            clipped=int(valid and c.clipped),
            merged=int(valid and merged),
            cap_x_px=c.cap_x_px if valid else np.nan,
            cap_y_px=c.cap_y_px if valid else np.nan,
        )


class BallWorldModel(CyclicProcess):
    """The ball's position in the board and world frames, P_n and P_{n−1} (seed §4.2)."""

    name = "ball_world_model"
    reads = ("ball_image",)
    writes = ("ball_state",)

    def __init__(self, settings: VisionSettings) -> None:
        self.vision = settings

    def setup(self) -> None:
        self.calib = load_calibration(self.vision)
        self.pose = BoardPose.load(board_pose_path(self.vision))
        self.tracker = BallTracker(self.vision.max_speed_m_s)
        self.cut = CutBlobCentre() if self.vision.cut_blob_from_far_end else None

    def _world(self, uv: tuple[float, float]) -> np.ndarray:
        # The ball's centre rides one radius above the surface.
        r = workcell().ball.radius_m
        return np.asarray(self.pose.to_world((uv[0], uv[1], r)), dtype=np.float64)

    def run(self, io: Io) -> None:
        rec = io.read("ball_image")
        if rec.empty:
            return
        sample = None
        if int(rec["valid"]):
            uv = self.calib.image_to_board(np.array([rec["x_px"], rec["y_px"]]))
            u, v = float(uv[0]), float(uv[1])
            placed: tuple[float, float] | None = (u, v)
            if self.cut is not None:
                far = self.calib.image_to_board(np.array([rec["far_x_px"], rec["far_y_px"]]))
                cap = self.calib.image_to_board(np.array([rec["cap_x_px"], rec["cap_y_px"]]))
                if int(rec["merged"]):
                    placed = self.cut.from_cap(rec.t_sample, float(cap[0]), float(far[1]))
                else:
                    v = self.cut.centre_v(
                        rec.t_sample, v, float(far[1]), bool(rec["clipped"]), float(cap[0]) - u
                    )
                    placed = (u, v)
            elif int(rec["merged"]):
                placed = None  # the centroid is the cup's as much as the ball's
            if placed is not None:
                sample = BallSample(rec.t_sample, placed, int(rec["index"]))
        accepted = self.tracker.update(sample)
        tr = self.tracker
        if tr.last is None:
            return  # nothing seen yet: no ball state at all
        last = tr.last
        prev = tr.prev if tr.prev is not None else last
        p = self._world(last.uv)
        p_prev = self._world(prev.uv)
        dt = last.t - prev.t
        vel = (p - p_prev) / dt if dt > 0.0 else np.zeros(3)
        R = np.asarray(self.pose.R_world_board)
        io.write(
            "ball_state",
            t_sample=last.t,
            valid=int(accepted),
            count=tr.count,
            p_world=p,
            p_prev_world=p_prev,
            dt_s=dt,
            v_world=vel,
            p_board=np.asarray(self.pose.to_board(p), dtype=np.float64),
            p_prev_board=np.asarray(self.pose.to_board(p_prev), dtype=np.float64),
            v_board=R.T @ vel,
            index=last.index,
            period_s=self.vision.update_period_s,
        )


FACTORIES: dict[str, type[CyclicProcess]] = {
    ImageProcessing.name: ImageProcessing,
    BallWorldModel.name: BallWorldModel,
}
