"""The work cell: the objects around the arm (board, pins, ball, cup, chute, table).

One data file, ``data/workcell.toml``, that the simulator and the controller both read
(as both read ``robot/data/k1607.toml`` for the arm). A leaf: it imports no other layer.
"""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
