"""The plant's truth at every controller tick, for evaluation (never for control)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jtservo.sim.plant import Plant

Array = NDArray[np.float64]


@dataclass
class PlantLog:
    """The plant's state at every tick: time, joints, tool point, torque, brakes."""

    t: list[float] = field(default_factory=list)
    q: list[Array] = field(default_factory=list)
    tool: list[Array] = field(default_factory=list)
    tau: list[Array] = field(default_factory=list)
    braked: list[bool] = field(default_factory=list)

    def record(self, t: float, plant: Plant) -> None:
        """Appends the plant's state at time ``t`` (s)."""
        self.t.append(t)
        self.q.append(plant.q)
        self.tool.append(plant.tool_position)
        self.tau.append(plant.commanded_torque)
        self.braked.append(plant.braked)

    def arrays(self) -> dict[str, Array]:
        """t (N,), q (N, 7), tool (N, 3), braked (N,) at each tick; tau (N, 7), the torque
        applied from that tick on (after the limits)."""
        return {k: np.asarray(getattr(self, k)) for k in ("t", "q", "tool", "tau", "braked")}
