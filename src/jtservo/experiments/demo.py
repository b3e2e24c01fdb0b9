"""The main job: the paper's results, measured on the simulated K-1607 through every
process (seed §3 and §4.1), beside the paper's own numbers.

Ball catching (§4.2) is not built yet; its row says so.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from jtservo.experiments.contact import ContactSettings, run_contact
from jtservo.servo.scenarios import lockstep_timing
from jtservo.servo.system import SystemConfig

Progress = Callable[[str], None]

#: The processes of the seed's Table 1 (their times are the seed preset's exec_s).
TABLE_1 = (
    "job_assigner",
    "execution",
    "joint_feedback",
    "gravity",
    "nullspace",
    "jacobian",
    "forward_kinematics",
)


def run_demo(out_dir: Path, progress: Progress | None = None) -> dict[str, Any]:
    """Runs the timing and table-contact experiments; returns the comparison and results."""
    say = progress or (lambda _msg: None)
    say("servo timing (lockstep, the seed's Table 1 and allocation)")
    seed = SystemConfig.load("seed")
    timing = lockstep_timing(seed, 0.5, out_dir)
    say("servo timing with this host's execution times")
    measured = lockstep_timing(SystemConfig.load("measured"), 0.5, None)
    say("servo timing with a 1 ms period (beyond the paper)")
    fast = lockstep_timing(SystemConfig.load("fast"), 0.5, None)
    say("table contact (Figures 4 and 5)")
    contact = run_contact(ContactSettings(), out_dir)
    rows: list[dict[str, Any]] = [
        {
            "quantity": "steady contact force (N)",
            "paper": "≈ Kp_z·d = 41.1",
            "this_run": round(contact["steady_force_n"], 2),
        },
        {
            "quantity": "Kp_z·d, measured d (N)",
            "paper": "300 × 0.137 = 41.1",
            "this_run": round(contact["expected_force_n"], 2),
        },
        {
            "quantity": "impact speed (m/s)",
            "paper": "about 0.07",
            "this_run": round(contact["impact_speed_m_s"], 3),
        },
        {"quantity": "catch rate", "paper": "about 80 %", "this_run": "not built yet (issue 5)"},
        {
            "quantity": "around-the-loop time (ms)",
            "paper": "15",
            "this_run": timing["around_the_loop_ms"],
        },
        {
            "quantity": "around the loop, this host's times (ms)",
            "paper": "–",
            "this_run": measured["around_the_loop_ms"],
        },
        {
            "quantity": "around the loop, 1 ms period (ms)",
            "paper": "–",
            "this_run": fast["around_the_loop_ms"],
        },
    ]
    host = measured["host_processes"]
    for name in TABLE_1:
        ms = seed.rcs.processes[name].exec_s * 1e3
        rows.append(
            {
                "quantity": f"{name} execution time (ms)",
                "paper": round(ms, 2),
                "this_run": round(host.get(name, float("nan")), 3),
            }
        )
    return {
        "comparison": rows,
        "timing": timing,
        "contact": contact,
        "figures": [*timing.get("figures", []), contact["figure"]],
    }
