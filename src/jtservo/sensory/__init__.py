"""Sensory processing and world modelling of the ball (seed §4.2): cameras, images,
calibration.

A stationary camera watches the board; two images of the same field are differenced,
thresholded, and the cumulative x and y histograms give the moving ball's centroid
(:mod:`~jtservo.sensory.image`); the camera's calibration maps it to the board plane
(:mod:`~jtservo.sensory.calibration`). :mod:`~jtservo.sensory.pinhole` is the camera
model and the pixel convention.
"""

from jtservo.sensory.calibration import (
    DEFAULT_GRID,
    CameraCalibration,
    Homography,
    calibrate,
    default_grid,
    fit_homography,
)
from jtservo.sensory.exceptions import InvalidVisionError, SensoryError
from jtservo.sensory.image import (
    Centroid,
    centroid,
    cumulative,
    difference,
    histograms,
    locate,
    median,
    polygon_mask,
    threshold,
    to_gray,
)
from jtservo.sensory.pinhole import PinholeCamera

__all__ = [
    "DEFAULT_GRID",
    "CameraCalibration",
    "Centroid",
    "Homography",
    "InvalidVisionError",
    "PinholeCamera",
    "SensoryError",
    "calibrate",
    "centroid",
    "cumulative",
    "default_grid",
    "difference",
    "fit_homography",
    "histograms",
    "locate",
    "median",
    "polygon_mask",
    "threshold",
    "to_gray",
]
