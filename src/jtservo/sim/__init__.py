"""The simulated K-1607: MuJoCo plant, and a lockstep closed loop around it."""

from jtservo.sim.exceptions import SimulationError
from jtservo.sim.loop import ClosedLoop, Trace
from jtservo.sim.mjcf import arm_spec, arm_xml
from jtservo.sim.plant import Plant

__all__ = ["ClosedLoop", "Plant", "SimulationError", "Trace", "arm_spec", "arm_xml"]
