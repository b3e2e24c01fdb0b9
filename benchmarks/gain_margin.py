"""Rotational damping margin: the largest stable rotational Kv at seed timing and at 1 ms.

The seed (NIST, "Implementation of a Jacobian-Transpose Algorithm", §4.1) reports that its
largest free-space gains, Kp = diag(4000, 4000, 4000, 700, 700, 700) and
Kv = diag(200, 200, 200, 30, 30, 30), are limited by the 15 ms around-the-loop time, and that
"considerably higher gains could be used if the around-the-loop time were decreased". This
script measures that on the simulated K-1607: it sweeps the rotational Kv (the last three
diagonal entries; translational Kp, Kv and rotational Kp stay at the seed's values) under two
Servo Level configs,

* ``seed``: the seed's Table 1 execution times and allocation (5 ms servo period,
  about 15 ms around the loop), and
* ``fast``: a 1 ms servo period (about 2 ms around the loop), with this host's measured
  Python execution times (measured once, before the sweep),

and classifies each run as stable or unstable from the plant's measured response.

Each run (``run_step``): a fresh nominal plant at ``k1607.spec().ready_q``; world-frame
Cartesian hold of the start pose for 0.3 s with the seed's own FREE_SPACE gains (so that
every run starts from the same settled state); then a step of the goal by 2 cm along world
x and 5° about the world axis (1, 1, 0)/√2, with the gains under test, simulated for
``--duration`` s (default 3 s). Recorded at every torque-interface tick: joint angles and
applied torques (``LockstepSystem.log``); every 10 ms: the true tool orientation
(``plant.tool_rotation``) and position.

Classification (``classify``), on the interval after the step. Wrist velocities are the
joint 5–7 rates, differentiated from the logged joint angles; "amplitude" is the
peak-to-peak wrist velocity, the largest of the three joints, in a 0.5 s window. A run is
STABLE only if every one of these holds, and UNSTABLE otherwise (the failed criteria are
reported):

1. ``finite``: the simulation did not diverge (no exception, every sample finite);
2. ``no hold``: the controller never braked (fault hold) after the step;
3. ``decays``: the amplitude in the last 0.5 s window is at most 0.5× the amplitude in
   the first 0.5 s window after the step, or below 0.01 rad/s (a settled wrist);
4. ``no saturation``: in the last 0.5 s window, at most 1 % of the ticks have any wrist
   joint's applied torque at or above 99 % of its torque limit (a limit cycle chatters
   between the limits);
5. ``converged``: the largest orientation error to the goal in the last 0.5 s window is
   below 1°.

The "largest stable Kv_rot" of a config is the top of its stable range: the largest swept
value such that it and every smaller swept value are stable (None if the smallest is not).

Run from the repository root::

    .venv/bin/python benchmarks/gain_margin.py [--json] [--duration S] [--kv 30 40 ...]

With ``--json`` only the JSON document is written to stdout. Every number printed is
measured in this run; nothing is quoted from the seed except the gains.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo._json import json_safe
from jtservo.exceptions import JtservoError
from jtservo.robot import k1607
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE, Gains
from jtservo.sim.plant import Plant
from jtservo.spatial import quat_conj, quat_from_matrix, quat_from_rotvec, quat_mul, quat_to_rotvec
from jtservo.system import LockstepSystem, SystemConfig, measure_exec_times

Array = NDArray[np.float64]

#: Configs compared, with the around-the-loop time each is meant to have (labels only).
# "measured" is the control: the seed's 15 ms loop with this host's execution times and a
# 5 ms world model, so a difference from "fast" is the loop time, not the model's rate.
CONFIGS: dict[str, str] = {"seed": "15 ms", "measured": "15 ms", "fast": "2 ms"}
#: Rotational Kv values swept by default, N·m·s/rad.
DEFAULT_KV_ROT: tuple[float, ...] = (30, 40, 50, 60, 80, 100, 150, 200, 300)
#: The seed's translational Kp, Kv and rotational Kp (§4.1).
KP_TRANS, KV_TRANS, KP_ROT = 4000.0, 200.0, 700.0

HOLD_S = 0.3
STEP_M = np.array([0.02, 0.0, 0.0])
STEP_DEG = 5.0
STEP_AXIS = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
SAMPLE_S = 0.01
DEFAULT_DURATION_S = 3.0
WRIST = slice(4, 7)  # joints 5, 6, 7

# Classification thresholds (see the module docstring).
WINDOW_S = 0.5
DECAY_RATIO_MAX = 0.5
SETTLED_AMPLITUDE_RAD_S = 0.01
SATURATION_LEVEL = 0.99
SATURATED_FRACTION_MAX = 0.01
ORIENTATION_ERROR_MAX_DEG = 1.0


def gains(kv_rot: float) -> Gains:
    """The seed's free-space gains with rotational Kv replaced by ``kv_rot``."""
    return Gains.diagonal([KP_TRANS] * 3 + [KP_ROT] * 3, [KV_TRANS] * 3 + [kv_rot] * 3)


def prepared_config(name: str) -> SystemConfig:
    """A packaged config with its execution times fixed (measured once here if it says so)."""
    cfg = SystemConfig.load(name)
    if cfg.measure:
        cfg = cfg.with_exec_times(measure_exec_times(cfg))
    return cfg


@dataclass
class StepResponse:
    """What one run measured, from the step command on (t = 0 at the step).

    Attributes:
        config: config name.
        kv_rot: rotational Kv, N·m·s/rad.
        t: (N,) tick times, s.
        q_wrist: (N, 3) joint 5–7 angles, rad.
        tau_wrist: (N, 3) applied joint 5–7 torques, N·m.
        braked: (N,) brake engaged.
        torque_limit: (3,) joint 5–7 torque limits, N·m.
        t_sample: (M,) orientation sample times, s.
        orientation_error_deg: (M,) angle between true and goal tool orientation, °.
        position_error_m: (M,) distance of the true tool point to the goal, m.
        around_the_loop_ms: median measured around-the-loop time after the step, ms.
        error: the exception text if the simulation stopped, else None.
    """

    config: str
    kv_rot: float
    t: Array
    q_wrist: Array
    tau_wrist: Array
    braked: Array
    torque_limit: Array
    t_sample: Array
    orientation_error_deg: Array
    position_error_m: Array
    around_the_loop_ms: float | None = None
    error: str | None = None
    wall_s: float = 0.0


@dataclass(frozen=True)
class Verdict:
    """The classification of one run and the figures it rests on."""

    stable: bool
    failed: tuple[str, ...]
    first_amplitude_rad_s: float
    last_amplitude_rad_s: float
    decay_ratio: float
    saturated_fraction: float
    final_orientation_error_deg: float
    last_window_max_orientation_error_deg: float
    final_position_error_mm: float
    peak_wrist_torque_Nm: float
    last_window_peak_wrist_torque_Nm: float
    criteria: dict[str, bool] = field(default_factory=dict)


def _orientation_error_deg(goal: Array, R: Array) -> float:
    return math.degrees(
        float(np.linalg.norm(quat_to_rotvec(quat_mul(goal, quat_conj(quat_from_matrix(R))))))
    )


def run_step(
    config: SystemConfig, kv_rot: float, duration: float = DEFAULT_DURATION_S
) -> StepResponse:
    """Hold, then a 2 cm / 5° step with rotational Kv ``kv_rot``; the measured response."""
    spec = k1607.spec()
    p0, R0 = k1607.nominal(True).pose(spec.ready_q)
    quat0 = quat_from_matrix(R0)
    p_goal = p0 + STEP_M
    quat_goal = quat_mul(quat_from_rotvec(math.radians(STEP_DEG) * STEP_AXIS), quat0)
    wall = time.perf_counter()
    system = LockstepSystem(config, Plant(spec))
    system.command(ServoCommand.cartesian(p0, quat0, FREE_SPACE))
    system.run(HOLD_S)
    t_step = system.now
    system.command(ServoCommand.cartesian(p_goal, quat_goal, gains(kv_rot)))
    ts: list[float] = []
    errs: list[float] = []
    perr: list[float] = []
    error = None
    try:
        for _ in range(round(duration / SAMPLE_S)):
            system.run(SAMPLE_S)
            ts.append(system.now - t_step)
            errs.append(_orientation_error_deg(quat_goal, system.plant.tool_rotation))
            perr.append(float(np.linalg.norm(system.plant.tool_position - p_goal)))
    except (JtservoError, FloatingPointError, ValueError) as exc:
        error = f"{type(exc).__name__}: {exc}"
    wall = time.perf_counter() - wall
    log = system.log.arrays() if system.log is not None else {}
    t = np.asarray(log.get("t", np.zeros(0)), dtype=np.float64)
    after = t >= t_step
    try:
        atl = system.summary(t_step).get("around_the_loop_ms")
    except (JtservoError, ValueError):
        atl = None
    return StepResponse(
        config=config.name,
        kv_rot=float(kv_rot),
        t=t[after] - t_step,
        q_wrist=np.asarray(log["q"])[after][:, WRIST] if after.any() else np.zeros((0, 3)),
        tau_wrist=np.asarray(log["tau"])[after][:, WRIST] if after.any() else np.zeros((0, 3)),
        braked=np.asarray(log["braked"])[after] if after.any() else np.zeros(0, dtype=bool),
        torque_limit=np.asarray(spec.limits.torque, dtype=np.float64)[WRIST],
        t_sample=np.asarray(ts),
        orientation_error_deg=np.asarray(errs),
        position_error_m=np.asarray(perr),
        around_the_loop_ms=None if atl is None else float(atl),
        error=error,
        wall_s=wall,
    )


def _amplitude(t: Array, qd: Array, lo: float, hi: float) -> float:
    s = (t >= lo) & (t < hi)
    if s.sum() < 2:
        return math.nan
    return float(np.ptp(qd[s], axis=0).max())


def classify(r: StepResponse) -> Verdict:
    """Stable or unstable, by the five criteria of the module docstring."""
    n = len(r.t)
    finite = (
        r.error is None
        and n > 2
        and len(r.orientation_error_deg) > 0
        and bool(np.isfinite(r.q_wrist).all() and np.isfinite(r.tau_wrist).all())
        and bool(np.isfinite(r.orientation_error_deg).all())
    )
    end = float(r.t[-1]) if n else 0.0
    nan = math.nan
    first = last = ratio = sat = nan
    err_final = err_win = pos_final = peak = peak_win = nan
    if n > 2:
        qd = np.gradient(r.q_wrist, r.t, axis=0)
        first = _amplitude(r.t, qd, 0.0, WINDOW_S)
        last = _amplitude(r.t, qd, end - WINDOW_S, end + 1e-9)
        ratio = last / first if first > 0 else nan
        win = r.t >= end - WINDOW_S
        at_limit = np.abs(r.tau_wrist[win]) >= SATURATION_LEVEL * r.torque_limit
        sat = float(at_limit.any(axis=1).mean())
        peak = float(np.nanmax(np.abs(r.tau_wrist)))
        peak_win = float(np.nanmax(np.abs(r.tau_wrist[win])))
    if len(r.t_sample):
        err_final = float(r.orientation_error_deg[-1])
        pos_final = 1e3 * float(r.position_error_m[-1])
        sw = r.t_sample >= r.t_sample[-1] - WINDOW_S
        err_win = float(np.nanmax(r.orientation_error_deg[sw]))
    criteria = {
        "finite": finite,
        "no hold": not bool(r.braked.any()),
        "decays": bool(ratio <= DECAY_RATIO_MAX or last < SETTLED_AMPLITUDE_RAD_S),
        "no saturation": bool(sat <= SATURATED_FRACTION_MAX),
        "converged": bool(err_win < ORIENTATION_ERROR_MAX_DEG),
    }
    failed = tuple(k for k, ok in criteria.items() if not ok)
    return Verdict(
        stable=not failed,
        failed=failed,
        first_amplitude_rad_s=first,
        last_amplitude_rad_s=last,
        decay_ratio=ratio,
        saturated_fraction=sat,
        final_orientation_error_deg=err_final,
        last_window_max_orientation_error_deg=err_win,
        final_position_error_mm=pos_final,
        peak_wrist_torque_Nm=peak,
        last_window_peak_wrist_torque_Nm=peak_win,
        criteria=criteria,
    )


def largest_stable(kvs: Sequence[float], stable: Sequence[bool]) -> float | None:
    """The top of the stable range from the smallest swept value up."""
    best = None
    for kv, ok in sorted(zip(kvs, stable, strict=True)):
        if not ok:
            break
        best = kv
    return best


def sweep(
    kvs: Sequence[float], duration: float, configs: Sequence[str] = tuple(CONFIGS)
) -> dict[str, Any]:
    """Every (config, Kv_rot) run, classified; a JSON-ready document."""
    runs: list[dict[str, Any]] = []
    largest: dict[str, float | None] = {}
    described: dict[str, Any] = {}
    for name in configs:
        cfg = prepared_config(name)
        described[name] = cfg.describe()
        verdicts = []
        for kv in kvs:
            r = run_step(cfg, kv, duration)
            v = classify(r)
            verdicts.append(v.stable)
            runs.append(
                {
                    "config": name,
                    "kv_rot": float(kv),
                    "around_the_loop_ms": r.around_the_loop_ms,
                    "error": r.error,
                    "wall_s": r.wall_s,
                    **asdict(v),
                }
            )
        largest[name] = largest_stable(kvs, verdicts)
    return json_safe(
        {
            "benchmark": "gain_margin",
            "host": {"python": platform.python_version(), "machine": platform.machine()},
            "gains": {
                "kp": [KP_TRANS] * 3 + [KP_ROT] * 3,
                "kv_trans": KV_TRANS,
                "kv_rot_swept": [float(k) for k in kvs],
            },
            "step": {
                "hold_s": HOLD_S,
                "position_m": STEP_M.tolist(),
                "angle_deg": STEP_DEG,
                "axis": STEP_AXIS.tolist(),
                "duration_s": duration,
            },
            "criteria": {
                "window_s": WINDOW_S,
                "decay_ratio_max": DECAY_RATIO_MAX,
                "settled_amplitude_rad_s": SETTLED_AMPLITUDE_RAD_S,
                "saturation_level": SATURATION_LEVEL,
                "saturated_fraction_max": SATURATED_FRACTION_MAX,
                "orientation_error_max_deg": ORIENTATION_ERROR_MAX_DEG,
            },
            "configs": described,
            "runs": runs,
            "largest_stable_kv_rot": largest,
        }
    )


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


#: Per-config table columns: (heading, run key, scale, width, decimals).
_COLUMNS: tuple[tuple[str, str, float, int, int], ...] = (
    ("err°", "final_orientation_error_deg", 1.0, 6, 2),
    ("τpk", "peak_wrist_torque_Nm", 1.0, 6, 1),
    ("τend", "last_window_peak_wrist_torque_Nm", 1.0, 6, 1),
    ("decay", "decay_ratio", 1.0, 6, 2),
    ("sat%", "saturated_fraction", 100.0, 5, 0),
)


def _cells(run: dict[str, Any]) -> str:
    out = ""
    for _, key, scale, width, decimals in _COLUMNS:
        v = run[key]
        out += f"{'-':>{width}}" if v is None else f"{scale * v:>{width}.{decimals}f}"
    return out


def print_report(doc: dict[str, Any]) -> None:
    names = list(doc["largest_stable_kv_rot"])
    kvs = doc["gains"]["kv_rot_swept"]
    by = {(r["config"], r["kv_rot"]): r for r in doc["runs"]}
    step = doc["step"]
    print(
        f"Rotational Kv sweep: step {1e2 * step['position_m'][0]:.0f} cm and "
        f"{step['angle_deg']:.0f}°, {step['duration_s']:.1f} s after the step; "
        f"Kp = {doc['gains']['kp']}, Kv_trans = {doc['gains']['kv_trans']:.0f}"
    )
    for n in names:
        atl = [a for k in kvs if (a := by[(n, k)]["around_the_loop_ms"]) is not None]
        median = float(np.median(atl)) if atl else None
        print(
            f"  {n}: servo period {doc['configs'][n]['servo_period_ms']:.1f} ms, measured "
            f"around-the-loop median {_fmt(median, '.2f')} ms"
        )
    print("  err°: orientation error at the end; τpk / τend: peak |τ| of joints 5-7 after the")
    print("  step / in the last 0.5 s, N·m (limits 80, 80, 40); decay: last / first 0.5 s")
    print("  wrist-velocity amplitude; sat%: ticks at the torque limit in the last 0.5 s")
    head = f"{'Kv_rot':>7}"
    for n in names:
        head += f" | {n + ' (' + CONFIGS.get(n, '?') + ')':<14}"
        head += "".join(f"{h:>{w}}" for h, _, _, w, _ in _COLUMNS)
    print(head)
    print("-" * len(head))
    for kv in kvs:
        line = f"{kv:>7.0f}"
        for n in names:
            r = by[(n, kv)]
            line += f" | {'stable' if r['stable'] else 'UNSTABLE':<14}{_cells(r)}"
        print(line)
    for r in doc["runs"]:
        if not r["stable"]:
            why = ", ".join(r["failed"]) + (f" ({r['error']})" if r["error"] else "")
            print(f"  {r['config']} Kv_rot = {r['kv_rot']:.0f}: failed {why}")
    for n in names:
        best = _fmt(doc["largest_stable_kv_rot"][n], ".0f")
        print(f"largest stable Kv_rot, {n}: {best} N·m·s/rad")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="write only JSON to stdout")
    ap.add_argument(
        "--duration",
        type=float,
        default=DEFAULT_DURATION_S,
        help="simulated seconds after the step (at least 1)",
    )
    ap.add_argument(
        "--kv",
        type=float,
        nargs="+",
        default=list(DEFAULT_KV_ROT),
        help="rotational Kv values, N·m·s/rad",
    )
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    args = ap.parse_args(argv)
    if not (args.duration >= 2 * WINDOW_S and math.isfinite(args.duration)):
        ap.error(f"--duration must be at least {2 * WINDOW_S} s")
    if any(not (math.isfinite(k) and k >= 0) for k in args.kv):
        ap.error("--kv values must be finite and non-negative")
    doc = sweep(sorted(set(args.kv)), args.duration, args.configs)
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print_report(doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
