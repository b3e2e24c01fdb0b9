"""Free-space tracking (seed §4.1): a straight-line motion through every process.

The motion runs through the Primitive and Servo processes with the seed's timing, on the
"real" arm. The tracking error is the true tool position against the x_d that Primitive
Execution sent at the same moment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from jtservo.experiments.results import Result
from jtservo.experiments.runner import Episode, Setup, run_episode
from jtservo.primitive.motion import Dwell, Motion, Step
from jtservo.primitive.runner import Operator
from jtservo.record.system import RunRecord
from jtservo.robot import k1607
from jtservo.sim.plant import Plant, real_arm
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_mul
from jtservo.system import System, SystemConfig


@dataclass(frozen=True)
class MoveResult(Result):
    """One tracked move: its shape, contact object and path (world, m), and the true tool
    point's error from the x_d sent at the same moment (RMS and max over the move, and
    from the goal at its end), mm."""

    trajectory: str
    contact: str | None
    offset_m: list[float]
    distance_m: float
    duration_s: float
    start_m: list[float]
    goal_m: list[float]
    rms_error_mm: float
    max_error_mm: float
    final_error_mm: float
    config: str


class MoveEpisode(Episode):
    """To the start pose (1.5 s) and a dwell (1 s), then the move, its error measured
    every controller tick."""

    kind = "move"

    def __init__(
        self,
        offset_m: Sequence[float],
        duration_s: float,
        trajectory: str = "trapezoid",
        contact: str | None = None,
        rotation_deg: float = 0.0,
        axis: Sequence[float] = (0.0, 0.0, 1.0),
        start_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
        config: str = "seed",
        seed: int = 0,
        name: str = "move",
    ) -> None:
        self.name, self.config_name, self.seed = name, config, seed
        self.config = SystemConfig.load(config)
        self.model = k1607.nominal(with_gripper=True)
        p_ready, R = self.model.pose(k1607.spec().ready_q)
        quat = quat_from_matrix(R)
        self.offset_m = [float(x) for x in offset_m]
        self.start = p_ready + np.asarray(start_offset_m, float)
        self.goal = self.start + np.asarray(offset_m, float)
        ax = np.asarray(axis, float)
        ax = ax / np.linalg.norm(ax)
        quat_goal = quat_mul(quat_from_rotvec(np.deg2rad(rotation_deg) * ax), quat)
        move = Motion(self.goal, quat_goal, duration_s, contact, trajectory)
        self.steps: list[Step] = [Motion(self.start, quat, 1.5), Dwell(1.0), move]
        self.trajectory, self.contact, self.duration_s = trajectory, contact, duration_s
        self.errors: list[float] = []
        self.measuring = False
        self.k = 0

    def setup(self) -> Setup:
        return Setup(self.config, real_arm(self.seed))

    def info(self) -> dict[str, Any]:
        return {
            "trajectory": self.trajectory,
            "offset_m": self.offset_m,
            "duration_s": self.duration_s,
        }

    def initialize(self, system: System) -> None:
        self.system = system
        self.operator = Operator(system, self.model)
        system.run(0.05)
        self.operator.check(self.steps)

    def after_tick(self, t: float, plant: Plant) -> None:
        if self.measuring:
            st = self.system.read("primitive_status")
            self.errors.append(float(np.linalg.norm(plant.tool_position - st["p_desired"])))

    def step(self, system: System) -> None:
        self.measuring = self.k == len(self.steps) - 1  # the move itself
        self.operator.execute(self.steps[self.k])
        self.measuring = False
        self.k += 1

    def should_end(self, system: System) -> bool:
        return self.k == len(self.steps)

    def result(self, system: System) -> MoveResult:
        e = np.asarray(self.errors)
        tool = system.plant.tool_position  # type: ignore[attr-defined]
        return MoveResult(
            trajectory=self.trajectory,
            contact=self.contact,
            offset_m=self.offset_m,
            distance_m=float(np.linalg.norm(self.offset_m)),
            duration_s=self.duration_s,
            start_m=self.start.tolist(),
            goal_m=self.goal.tolist(),
            rms_error_mm=float(np.sqrt(np.mean(e**2)) * 1e3),
            max_error_mm=float(e.max() * 1e3),
            final_error_mm=float(np.linalg.norm(tool - self.goal) * 1e3),
            config=self.config_name,
        )


def run_move(
    offset_m: Sequence[float],
    duration_s: float,
    trajectory: str = "trapezoid",
    contact: str | None = None,
    rotation_deg: float = 0.0,
    axis: Sequence[float] = (0.0, 0.0, 1.0),
    start_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
    config: str = "seed",
    seed: int = 0,
    record: RunRecord | None = None,
    name: str = "move",
) -> MoveResult:
    """Moves the tool by ``offset_m`` (and ``rotation_deg`` about ``axis``, world) from
    the ready pose shifted by ``start_offset_m``; returns the tracking errors. With
    ``record``, the run is a ``move`` segment ``name`` of it; Ctrl-C holds the arm.

    Raises:
        UnreachableGoalError, UnknownObjectError: before anything moves.
    """
    episode = MoveEpisode(
        offset_m,
        duration_s,
        trajectory,
        contact,
        rotation_deg,
        axis,
        start_offset_m,
        config,
        seed,
        name,
    )
    return run_episode(episode, record)


def run_tracking(
    trajectory: str,
    distance_m: float = 0.5,
    duration_s: float = 2.0,
    config: str = "seed",
    record: RunRecord | None = None,
) -> MoveResult:
    """The issue's report: ``distance_m`` along y in ``duration_s``, centred on the ready
    pose, with the seed's largest (free-space) gains (with ``record``, the segment
    ``free_space_<trajectory>``)."""
    return run_move(
        (0.0, distance_m, 0.0),
        duration_s,
        trajectory,
        start_offset_m=(0.0, -distance_m / 2, 0.0),
        config=config,
        record=record,
        name=f"free_space_{trajectory}",
    )
