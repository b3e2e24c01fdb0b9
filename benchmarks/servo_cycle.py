"""Servo-cycle benchmark: seed eq. (7) in jtservo, per term, and against a Robotics Toolbox peer.

A thin command line around :func:`jtservo.bench.run_bench` (what is measured, and how, is
described there; ``jtservo bench`` runs the same). The peer comparison runs when
``roboticstoolbox`` imports (``pip install -e '.[bench]'``, which ``make bench`` does);
``--no-peer`` skips it.

Run from the repository root::

    .venv/bin/python benchmarks/servo_cycle.py [--json]

With ``--json`` only the JSON document is written to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from jtservo.bench import DEFAULT_BLOCKS, DEFAULT_POOL, DEFAULT_SAMPLES, format_report, run_bench
from jtservo.exceptions import JtservoError


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="write only JSON to stdout")
    ap.add_argument(
        "--iterations", type=int, default=DEFAULT_SAMPLES, help="timed calls per jtservo case"
    )
    ap.add_argument("--peer-iterations", type=int, default=2000, help="timed calls per rtb case")
    ap.add_argument("--warmup", type=int, default=2000, help="untimed calls before each case")
    ap.add_argument(
        "--blocks",
        type=int,
        default=DEFAULT_BLOCKS,
        help="alternating blocks for the two full cycles",
    )
    ap.add_argument(
        "--pool", type=int, default=DEFAULT_POOL, help="number of random (q, q̇) samples"
    )
    ap.add_argument("--seed", type=int, default=0, help="random seed for the pool")
    ap.add_argument("--no-peer", action="store_true", help="skip the Robotics Toolbox comparison")
    args = ap.parse_args(argv)
    if min(args.iterations, args.peer_iterations, args.pool, args.blocks) < 1 or args.warmup < 0:
        ap.error("iterations, blocks and pool must be >= 1, warmup >= 0")
    try:
        result = run_bench(
            args.iterations,
            peer=False if args.no_peer else None,
            peer_samples=args.peer_iterations,
            warmup=args.warmup,
            blocks=args.blocks,
            pool=args.pool,
            seed=args.seed,
        )
    except JtservoError as exc:
        print(f"servo_cycle: {exc}", file=sys.stderr)
        return 1
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_report(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
