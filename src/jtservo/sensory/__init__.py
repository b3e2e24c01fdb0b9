"""Sensory processing and world modelling of the ball (seed §4.2): cameras, images,
calibration.

A stationary camera watches the board; two images of the same field are differenced,
thresholded, and the cumulative x and y histograms give the moving ball's centroid
(:mod:`~jtservo.sensory.image`); the camera's calibration maps it to the board plane
(:mod:`~jtservo.sensory.calibration`). :mod:`~jtservo.sensory.pinhole` is the camera
model and the pixel convention.
"""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
