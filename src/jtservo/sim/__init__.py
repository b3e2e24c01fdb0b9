"""The simulated K-1607: MuJoCo plant, and a lockstep closed loop around it."""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
