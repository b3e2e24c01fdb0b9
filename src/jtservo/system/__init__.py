"""The composition root: where the levels are put together into a running system.

- :mod:`~jtservo.system.config`: the system config, every level's settings composed;
- :mod:`~jtservo.system.registry`: every level's processes and records;
- :mod:`~jtservo.system.lockstep` and :mod:`~jtservo.system.realtime`: the same
  processes with the simulated K-1607, in simulated time or as OS processes in real
  time, behind one interface (:class:`~jtservo.system.interface.System`), with the safe
  hold.

The levels below (``servo``, ``primitive``, ``sensory``) know nothing of one another's
settings or of the simulator; only this package (and what is above it) does.
"""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
