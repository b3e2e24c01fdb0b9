"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .exceptions import SimulationError
from .loop import ClosedLoop, Trace
from .mjcf import arm_spec, arm_xml
from .plant import Plant

__all__ = ["ClosedLoop", "Plant", "SimulationError", "Trace", "arm_spec", "arm_xml"]
