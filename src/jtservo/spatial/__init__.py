"""Rotations and poses. Quaternions are (w, x, y, z), unit norm."""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
