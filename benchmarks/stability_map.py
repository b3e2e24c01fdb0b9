"""The stability map: the largest stable Kp and Kv, translational and rotational, against
the measured around-the-loop time, with the lag-lead on the velocity feedback off and on.

The seed (NIST, "Implementation of a Jacobian-Transpose Algorithm") says its free-space
gains are limited by the 15 ms around-the-loop time (§4.1) and hopes that a shorter loop
and "lag-lead compensation ... in the velocity feedback path" (§2) would allow higher
ones. This script measures both, with :mod:`jtservo.experiments.stability` (whose
docstring states the loop-time points, the one lag-lead rule, the step every run makes
and the stability criterion), and writes ``stability_map.png``, ``stability_map.json``
and ``stability_map.md`` in ``--out`` (what ``jtservo bench --stability`` writes too).

Run from the repository root::

    .venv/bin/python benchmarks/stability_map.py [--quick] [--out DIR] [--json]
        [--points seed seed*0.4 fast] [--axes kv_rot kv_trans]
        [--multipliers 0.5 1 2 4] [--duration S] [--lag-zero P] [--lag-pole P]

``--lag-zero``/``--lag-pole`` set the rule's τ_z and τ_p in servo periods (default 0 and
0.8). The default grid takes 6 to 7 minutes on the project's 2-core machine. With
``--json`` only the JSON document is written to stdout. Every number is measured in the
run; nothing is quoted from the seed but its gains.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from jtservo.bench import run_stability
from jtservo.exceptions import JtservoError
from jtservo.experiments.stability import (
    AXES,
    QUICK_GRID,
    Grid,
    LeadLagRule,
    format_report,
)


def _progress(done: float, total: float) -> None:
    print(f"\r  runs {done:.0f} of at most {total:.0f}", end="", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quick grid (for tests)")
    ap.add_argument("--out", type=Path, default=Path("runs/stability"), help="output folder")
    ap.add_argument("--json", action="store_true", help="write only JSON to stdout")
    ap.add_argument("--points", nargs="+", help="loop-time points: PRESET or PRESET*S")
    ap.add_argument("--axes", nargs="+", choices=list(AXES), help="gain axes")
    ap.add_argument("--multipliers", type=float, nargs="+", help="× the seed's value")
    ap.add_argument("--duration", type=float, help="simulated s after the step, 1 to 60")
    ap.add_argument("--lag-zero", type=float, default=0.0, help="τ_z, servo periods, 0 to 20")
    ap.add_argument("--lag-pole", type=float, default=0.8, help="τ_p, servo periods, 0 to 20")
    args = ap.parse_args(argv)
    base = QUICK_GRID if args.quick else Grid()
    try:
        grid = Grid(
            tuple(args.points or base.points),
            tuple(args.axes or base.axes),
            tuple(args.multipliers or base.multipliers),
            base.duration_s if args.duration is None else args.duration,
            LeadLagRule(args.lag_zero, args.lag_pole),
        )
        doc = run_stability(args.out, grid=grid, progress=None if args.json else _progress)
    except JtservoError as exc:
        ap.error(" ".join(str(exc).split()))
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(file=sys.stderr)
        print(format_report(doc))
        print("  files: " + ", ".join(doc["files"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
