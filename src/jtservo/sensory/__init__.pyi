"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .calibration import (
    DEFAULT_GRID,
    CameraCalibration,
    Homography,
    calibrate,
    default_grid,
    fit_homography,
)
from .exceptions import InvalidVisionError, SensoryError
from .image import (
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
from .pinhole import PinholeCamera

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
