"""The Primitive Level of seed §4.1: time profiles, straight-line trajectories, planning.

Planning reads the trapezoid's acceleration fraction from a planning file and the servo
gains from a file keyed by contact-object name; Execution samples a trajectory each cycle.
"""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
