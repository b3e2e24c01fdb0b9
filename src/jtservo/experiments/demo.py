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
from typing import Annotated, Any

from jtservo.experiments.catch import CatchReport, CatchSettings, run_catch
from jtservo.experiments.contact import ContactResult, ContactSettings, run_contact
from jtservo.experiments.results import Result
from jtservo.experiments.timing import LockstepTiming, lockstep_timing
from jtservo.record.system import RunRecord
from jtservo.settings import Int, Real, SettingsBase, settings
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


@settings
class DemoSettings(SettingsBase):
    """What the demo runs.

    Attributes:
        catches: ball-catching trials (the paper's rate is "about 80 %").
        seed: seed of the catch trials' layouts and releases.
        timing_s: simulated seconds of each timing run.
        workers: parallel catch trials (None: up to 2).

    Raises:
        InvalidInputError: a value out of its range (``field`` names it).
    """

    catches: Annotated[int, Int(1, 1000)] = 20
    seed: Annotated[int, Int(0, 2**31 - 1)] = 0
    timing_s: Annotated[float, Real(0.1, 10.0, "s")] = 0.5
    workers: Annotated[int | None, Int(1, 64)] = None

    @classmethod
    def quick(cls) -> DemoSettings:
        """A small version for CI: the same stages, three catches."""
        return cls(catches=3, timing_s=0.3)


@dataclass(frozen=True)
class DemoResult(Result):
    """The main job's results: the comparison with the paper (rows of quantity, paper,
    this run) and each stage's result."""

    comparison: list[dict[str, Any]]
    timing: LockstepTiming
    timing_measured: LockstepTiming
    timing_fast: LockstepTiming
    contact: ContactResult
    catch: CatchReport
    settings: dict[str, Any]


def run_demo(
    settings: DemoSettings | None = None,
    record: RunRecord | None = None,
    progress: StageProgress | None = None,
) -> DemoResult:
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
    return DemoResult(
        comparison(seed_cfg, timing, measured, fast, contact, catch),
        timing,
        measured,
        fast,
        contact,
        catch,
        {"catches": s.catches, "seed": s.seed, "timing_s": s.timing_s},
    )


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def comparison(
    seed_cfg: SystemConfig,
    timing: LockstepTiming,
    measured: LockstepTiming,
    fast: LockstepTiming,
    contact: ContactResult,
    catch: CatchReport,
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
            "quantity": f"catch rate ({catch['strategy']})",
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
