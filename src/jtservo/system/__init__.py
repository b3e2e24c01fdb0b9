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

from jtservo.system.config import PRESETS, SystemConfig
from jtservo.system.interface import System, held_on_interrupt
from jtservo.system.lockstep import LockstepSystem, measure_exec_times
from jtservo.system.realtime import RealtimeSystem
from jtservo.system.registry import LevelSettings

__all__ = [
    "PRESETS",
    "LevelSettings",
    "LockstepSystem",
    "RealtimeSystem",
    "System",
    "SystemConfig",
    "held_on_interrupt",
    "measure_exec_times",
]
