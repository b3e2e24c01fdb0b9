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

Each run (``run_step``) and its classification (``classify``) are those of the stability
map, :mod:`jtservo.experiments.stability` (its docstring states them in full): a 0.3 s
hold of the ready pose with the seed's gains, then a step of the goal by 2 cm along world x
and 5° about (1, 1, 0)/√2 with the gains under test, simulated for ``--duration`` s
(default 3 s). A run is STABLE only if it is finite, never held, its joint-velocity
amplitude decays (last 0.5 s at most 0.5× the first, or below 0.01 rad/s), at most 1 % of
the last 0.5 s's ticks have a joint at its torque limit, and the last 0.5 s stays within
1° and 10 mm of the goal. The "largest stable Kv_rot" of a config is the top of its stable
range: the largest swept value such that it and every smaller swept value are stable
(None if the smallest is not). ``benchmarks/stability_map.py`` sweeps the other gains and
more loop times, with lag-lead off and on.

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
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from jtservo._json import json_safe
from jtservo.experiments import stability
from jtservo.experiments.stability import (
    DEFAULT_DURATION_S,
    WINDOW_S,
    StepResponse,
    Verdict,
    classify,
    largest_stable,
    prepared_config,
)
from jtservo.servo.gains import Gains
from jtservo.system import SystemConfig

__all__ = [
    "StepResponse",
    "Verdict",
    "classify",
    "gains",
    "largest_stable",
    "main",
    "prepared_config",
    "run_step",
    "sweep",
]

#: Configs compared, with the around-the-loop time each is meant to have (labels only).
# "measured" is the control: the seed's 15 ms loop with this host's execution times and a
# 5 ms world model, so a difference from "fast" is the loop time, not the model's rate.
CONFIGS: dict[str, str] = {"seed": "15 ms", "measured": "15 ms", "fast": "2 ms"}
#: Rotational Kv values swept by default, N·m·s/rad.
DEFAULT_KV_ROT: tuple[float, ...] = (30, 40, 50, 60, 80, 100, 150, 200, 300)
#: The seed's translational Kp, Kv and rotational Kp (§4.1).
KP_TRANS, KV_TRANS, KP_ROT = 4000.0, 200.0, 700.0


def gains(kv_rot: float) -> Gains:
    """The seed's free-space gains with rotational Kv replaced by ``kv_rot``."""
    return stability.gains_with("kv_rot", kv_rot)


def run_step(
    config: SystemConfig, kv_rot: float, duration: float = DEFAULT_DURATION_S
) -> StepResponse:
    """Hold, then a 2 cm / 5° step with rotational Kv ``kv_rot``; the measured response."""
    return stability.run_step(config, gains(kv_rot), duration)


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
            "step": stability.step_description(duration),
            "criteria": stability.criteria(),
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
    print("  joint-velocity amplitude; sat%: ticks at a torque limit in the last 0.5 s")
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
