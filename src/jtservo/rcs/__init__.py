"""The process model: common memory, cyclic processes on processors, and two executors.

- :mod:`~jtservo.rcs.schema` and :mod:`~jtservo.rcs.store`: typed records and the stores
  that hold them (process-local, or shared memory under a seqlock); the transport seam;
  :mod:`~jtservo.rcs.network`, the same records between nodes over Zenoh.
- :mod:`~jtservo.rcs.process`: cyclic processes and their triggers.
- :mod:`~jtservo.rcs.config`: allocation of processes to processors, checked once.
- :mod:`~jtservo.rcs.lockstep` and :mod:`~jtservo.rcs.realtime`: the executors.
- :mod:`~jtservo.rcs.trace`: the timing trace and what is measured from it.
"""

import lazy_loader

# The names are in __init__.pyi; each submodule loads when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
