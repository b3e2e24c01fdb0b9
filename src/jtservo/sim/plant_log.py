"""The plant's truth at every controller tick, for evaluation (never for control)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jtservo.sim.plant import Plant

Array = NDArray[np.float64]


@dataclass
class PlantLog:
    """The plant's state at every tick: time, joints, tool point, torque, brakes.

    ``t`` is the tick's own time (its physics); ``t_run`` when it ran on the run's clock,
    the clock the other processes' events are stamped on. In lockstep the two are one;
    in real time a late plant runs its ticks back to back, behind the clock, and only
    ``t_run`` says where a tick falls among the run's events (a kill, a stop).
    """

    t: list[float] = field(default_factory=list)
    t_run: list[float] = field(default_factory=list)
    q: list[Array] = field(default_factory=list)
    tool: list[Array] = field(default_factory=list)
    tau: list[Array] = field(default_factory=list)
    braked: list[bool] = field(default_factory=list)

    def record(self, t: float, plant: Plant, t_run: float | None = None) -> None:
        """Appends the plant's state at tick time ``t`` (s), which ran at ``t_run`` (s,
        the run's clock; default ``t``)."""
        self.t.append(t)
        self.t_run.append(t if t_run is None else t_run)
        self.q.append(plant.q)
        self.tool.append(plant.tool_position)
        self.tau.append(plant.commanded_torque)
        self.braked.append(plant.braked)

    def arrays(self) -> dict[str, Array]:
        """t and t_run (N,), q (N, 7), tool (N, 3), braked (N,) at each tick; tau (N, 7),
        the torque applied from that tick on (after the limits)."""
        keys = ("t", "t_run", "q", "tool", "tau", "braked")
        return {k: np.asarray(getattr(self, k)) for k in keys}
