"""The main job: the paper's two demonstrations on the simulated K-1607, through every
process, beside the paper's own numbers (seed §3, §4.1 and §4.2).

In turn: the Servo processes' timing with the seed's Table 1 times (and, for the table,
with this host's times and with a 1 ms period), the table contact of Figures 4 and 5,
and a series of ball catches with the seed's vision timing. Everything simulated is
recorded in the run's MCAP file when a record is given.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from jtservo.exceptions import InvalidInputError
from jtservo.experiments.catch import CatchSettings, run_catch
from jtservo.experiments.contact import ContactSettings, run_contact
from jtservo.experiments.timing import lockstep_timing
from jtservo.record.system import RunRecord
from jtservo.system import SystemConfig

#: A stage's progress callback, given its label: (done, total) in the stage's units.
StageProgress = Callable[[str, str], Callable[[float, float], None] | None]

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


@dataclass(frozen=True)
class DemoSettings:
    """What the demo runs.

    Attributes:
        catches: ball-catching trials (the paper's rate is "about 80 %").
        seed: seed of the catch trials' layouts and releases.
        timing_s: simulated seconds of each timing run.
        workers: parallel catch trials (None: up to 2).
    """

    catches: int = 20
    seed: int = 0
    timing_s: float = 0.5
    workers: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.catches, bool) or not 1 <= self.catches <= 1000:
            raise InvalidInputError("catches", repr(self.catches), "1 to 1000 trials")
        if not 0.1 <= self.timing_s <= 10.0:
            raise InvalidInputError("timing_s", repr(self.timing_s), "0.1 to 10 s")

    @classmethod
    def quick(cls) -> DemoSettings:
        """A small version for CI: the same stages, three catches."""
        return cls(catches=3, timing_s=0.3)


def run_demo(
    settings: DemoSettings | None = None,
    record: RunRecord | None = None,
    progress: StageProgress | None = None,
) -> dict[str, Any]:
    """Runs the timing, contact and catching experiments; returns the comparison table
    (``comparison``: rows of quantity, paper, this run) and each stage's results."""
    s = settings or DemoSettings()

    def stage(key: str, label: str) -> Callable[[float, float], None] | None:
        return None if progress is None else progress(key, label)

    runs = {
        "seed": "servo timing, seed Table 1",
        "measured": "servo timing, this host's times",
        "fast": "servo timing, 1 ms period",
    }
    timings = {
        name: lockstep_timing(
            SystemConfig.load(name), s.timing_s, progress=stage(name, label), record=record
        )
        for name, label in runs.items()
    }
    timing, measured, fast = timings["seed"], timings["measured"], timings["fast"]
    seed_cfg = SystemConfig.load("seed")
    contact = run_contact(
        ContactSettings(), progress=stage("contact", "table contact"), record=record
    )
    catch = run_catch(
        CatchSettings(),
        s.catches,
        s.seed,
        s.workers,
        progress=stage("catch", f"ball catches ({s.catches})"),
        record=record,
    )
    return {
        "comparison": comparison(seed_cfg, timing, measured, fast, contact, catch),
        "timing": timing,
        "timing_measured": measured,
        "timing_fast": fast,
        "contact": contact,
        "catch": catch,
        "settings": {"catches": s.catches, "seed": s.seed, "timing_s": s.timing_s},
    }


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def comparison(
    seed_cfg: SystemConfig,
    timing: dict[str, Any],
    measured: dict[str, Any],
    fast: dict[str, Any],
    contact: dict[str, Any],
    catch: dict[str, Any],
) -> list[dict[str, Any]]:
    """The paper's numbers beside this run's, one row each."""
    lo, hi = catch["ci95"]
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
        {
            "quantity": "catch rate",
            "paper": "about 80 %",
            "this_run": f"{_pct(catch['catch_rate'])} ({catch['caught']}/{catch['trials']}; "
            f"95 % CI {_pct(lo)}–{_pct(hi)})",
        },
        {
            "quantity": "vision update / latency (ms)",
            "paper": "66.7 / 103",
            "this_run": f"{catch['vision_period_ms']:.1f} / {catch['vision_latency_ms']:.0f}",
        },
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
        ms = seed_cfg.rcs.processes[name].exec_s * 1e3
        h = host.get(name)
        rows.append(
            {
                "quantity": f"{name} execution time (ms)",
                "paper": round(ms, 2),
                "this_run": None if h is None else round(h, 3),
            }
        )
    return rows
