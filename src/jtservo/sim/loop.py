"""A single-process closed loop in lockstep: plant at its physics step, law every period.

The law sees only what the controller's sensors give, joint positions and velocities,
and its torque is held (zero-order hold) until the next servo cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from jtservo.robot.model import ArmModel
from jtservo.servo.command import ServoCommand
from jtservo.servo.law import JacobianTransposeServo, ServoOutput
from jtservo.sim.exceptions import SimulationError
from jtservo.sim.plant import Plant

Array = NDArray[np.float64]


@dataclass
class Trace:
    """Per-servo-cycle record: time (s), q (rad), tool position (m, true), τ (N·m)."""

    t: list[float] = field(default_factory=list)
    q: list[Array] = field(default_factory=list)
    tool: list[Array] = field(default_factory=list)
    tau: list[Array] = field(default_factory=list)

    def arrays(self) -> dict[str, Array]:
        """The trace as arrays: t (N,), q (N, 7), tool (N, 3), tau (N, 7)."""
        return {k: np.asarray(getattr(self, k)) for k in ("t", "q", "tool", "tau")}


#: The longest run of one call, s of simulated time (a day).
MAX_RUN_S = 86400.0


class ClosedLoop:
    """The servo law closing the loop around the plant, in simulated time.

    Args:
        plant: the simulated arm.
        servo: the law, on the controller's own world model.
        period: servo period, s; must be an integer multiple of the physics step.
    """

    def __init__(
        self, plant: Plant, servo: JacobianTransposeServo, period: float | None = None
    ) -> None:
        self.plant = plant
        self.servo = servo
        period = servo.params.period if period is None else period
        if not isinstance(period, int | float) or not 0.0 < period <= 1.0:
            raise SimulationError(f"period: {period!r} s (allowed: more than 0, at most 1 s)")
        ratio = period / plant.timestep
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise SimulationError(
                f"period: {period} s is not an integer multiple of the physics step "
                f"{plant.timestep} s"
            )
        self.period = period
        self.substeps = round(ratio)
        self.command: ServoCommand = ServoCommand.float_mode()
        self.last: ServoOutput | None = None
        self.trace = Trace()

    @property
    def model(self) -> ArmModel:
        """The controller's world model."""
        return self.servo.model

    def set_command(self, command: ServoCommand) -> None:
        """Sets the servo goal and gains used from the next cycle on."""
        self.command = command

    def step(self) -> ServoOutput:
        """One servo cycle: sense, compute, command, then advance the plant one period."""
        out = self.servo.cycle(self.plant.q, self.plant.qd, self.command)
        self.plant.set_torque(out.tau)
        tr = self.trace
        tr.t.append(self.plant.time)
        tr.q.append(self.plant.q)
        tr.tool.append(self.plant.tool_position)
        tr.tau.append(out.tau)
        self.plant.step(self.substeps)
        self.last = out
        return out

    def run(self, duration: float) -> ServoOutput | None:
        """Runs servo cycles for ``duration`` seconds of simulated time.

        Raises:
            SimulationError: ``duration`` is not a finite time from 0 to a day.
        """
        if not isinstance(duration, int | float) or not 0.0 <= duration <= MAX_RUN_S:
            raise SimulationError(
                f"duration: {duration!r} s (allowed: 0 to {MAX_RUN_S:g} s, finite)"
            )
        for _ in range(round(duration / self.period)):
            self.step()
        return self.last
