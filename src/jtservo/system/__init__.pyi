"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .config import PRESETS, SystemConfig
from .deployed import DeployedSystem, NodeLostError
from .deployment import Deployment
from .interface import System, held_on_interrupt
from .lockstep import LockstepSystem, measure_exec_times
from .realtime import RealtimeSystem
from .registry import LevelSettings

__all__ = [
    "PRESETS",
    "DeployedSystem",
    "Deployment",
    "LevelSettings",
    "LockstepSystem",
    "NodeLostError",
    "RealtimeSystem",
    "System",
    "SystemConfig",
    "held_on_interrupt",
    "measure_exec_times",
]
