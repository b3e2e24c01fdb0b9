"""Free-space tracking (seed §4.1): a straight-line motion through every process.

The motion runs through the Primitive and Servo processes with the seed's timing, on the
"real" arm. The tracking error is the true tool position against the x_d that Primitive
Execution sent at the same moment.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from jtservo.primitive.motion import Dwell, Motion, Step
from jtservo.primitive.runner import Operator
from jtservo.record.system import RunRecord, recording
from jtservo.robot import k1607
from jtservo.sim.plant import Plant
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_mul
from jtservo.system import LockstepSystem, SystemConfig, held_on_interrupt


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
) -> dict[str, Any]:
    """Moves the tool by ``offset_m`` (and ``rotation_deg`` about ``axis``, world) from
    the ready pose shifted by ``start_offset_m``; returns the tracking errors. With
    ``record``, the run is a ``move`` segment ``name`` of it; Ctrl-C holds the arm.

    Raises:
        UnreachableGoalError, UnknownObjectError: before anything moves.
    """
    cfg = SystemConfig.load(config)
    spec = k1607.spec()
    model = k1607.nominal(with_gripper=True)
    p_ready, R = model.pose(spec.ready_q)
    quat = quat_from_matrix(R)
    start = p_ready + np.asarray(start_offset_m, float)
    goal = start + np.asarray(offset_m, float)
    ax = np.asarray(axis, float)
    ax = ax / np.linalg.norm(ax)
    quat_goal = quat_mul(quat_from_rotvec(np.deg2rad(rotation_deg) * ax), quat)
    system = LockstepSystem(cfg, Plant(spec.perturbed(seed, 0.02, 0.002), cfg.rcs.step_s))
    err: list[float] = []
    measuring = [False]

    def log_error(t: float, plant: Plant) -> None:
        if measuring[0]:
            st = system.read("primitive_status")
            err.append(float(np.linalg.norm(plant.tool_position - st["p_desired"])))

    system.recorders.append(log_error)
    op = Operator(system, model)
    info = {"trajectory": trajectory, "offset_m": list(offset_m), "duration_s": duration_s}
    with recording(record, system, name, "move", info), held_on_interrupt(system):
        system.run(0.05)
        setup: list[Step] = [Motion(start, quat, 1.5), Dwell(1.0)]
        move = Motion(goal, quat_goal, duration_s, contact, trajectory)
        op.check([*setup, move])
        for step in setup:
            op.execute(step)
        measuring[0] = True
        op.execute(move)
        measuring[0] = False
    e = np.asarray(err)
    return {
        "trajectory": trajectory,
        "contact": contact,
        "offset_m": [float(x) for x in offset_m],
        "distance_m": float(np.linalg.norm(offset_m)),
        "duration_s": duration_s,
        "start_m": start.tolist(),
        "goal_m": goal.tolist(),
        "rms_error_mm": float(np.sqrt(np.mean(e**2)) * 1e3),
        "max_error_mm": float(e.max() * 1e3),
        "final_error_mm": float(np.linalg.norm(system.plant.tool_position - goal) * 1e3),
        "config": config,
    }


def run_tracking(
    trajectory: str,
    distance_m: float = 0.5,
    duration_s: float = 2.0,
    config: str = "seed",
    record: RunRecord | None = None,
) -> dict[str, Any]:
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
