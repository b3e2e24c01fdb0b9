"""Lockstep speed: catch trials in one process, their real-time factor, a profile, and a
digest of everything they computed.

The lockstep runs are deterministic, so a change that only makes them faster must leave
the digest unchanged: run this before and after, on the same seed, and compare. The
digest covers each trial's result (its outcome and measurements, not its wall time) and,
with ``--record`` (the default, as ``jtservo catch`` records), every message of its
record decoded: every common-memory write, the plant's truth at every tick, the timing
trace.

Run from the repository root::

    .venv/bin/python benchmarks/lockstep_speed.py [--trials 10] [--seed 0] [--profile 25]

It prints one line per trial (wall s, simulated s, real-time factor), the whole run's
real-time factor (simulated / wall of the trials, as ``jtservo catch`` reports it), the
digest, and with ``--profile N`` the N entries of a cProfile of the trials with the most
time of their own.
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import json
import math
import pstats
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jtservo.experiments.catch import CatchSettings, CatchTrial
from jtservo.experiments.runner import run_episode
from jtservo.record.exceptions import RecordError
from jtservo.record.reader import RunReader
from jtservo.servo.processes import Execution
from jtservo.servo.settings import ServoSettings


def _digest_record(h: hashlib._Hash, path: Path) -> None:
    """Every topic's decoded values into ``h`` (record channels as their arrays, so
    that the digest does not depend on how a record is encoded)."""
    with RunReader(path) as reader:
        for topic in sorted(reader.topics()):
            h.update(topic.encode())
            try:
                arrays = reader.record_arrays(topic)
            except RecordError:  # a ROS 2 or free JSON channel: its messages
                for t, msg in reader.messages(topic):
                    h.update(str(t).encode())
                    h.update(json.dumps(msg, default=repr, sort_keys=True).encode())
                continue
            for name in sorted(arrays):
                h.update(name.encode())
                h.update(np.ascontiguousarray(arrays[name]).tobytes())


def _result_fields(result: object) -> dict[str, object]:
    summary = result.summary() if hasattr(result, "summary") else dict(vars(result))  # type: ignore[attr-defined]
    return {k: v for k, v in summary.items() if k not in ("wall_s", "real_time_factor")}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-record", action="store_true", help="run the trials unrecorded")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print a profile")
    ap.add_argument(
        "--background",
        action="store_true",
        help="records written by a recorder process beside the simulation, as `jtservo "
        "catch --workers 1` writes them (jtservo.record.background)",
    )
    args = ap.parse_args(argv)
    settings = CatchSettings()
    digest = hashlib.sha256()
    walls, sims, cpus = [], [], []
    prof = cProfile.Profile() if args.profile else None
    # The compiled kernels, once per process, before the trials, as `jtservo catch`
    # loads them (written as warm_up does, so that this runs on older trees too).
    Execution(ServoSettings()).setup()
    recorder = None
    if args.background and not args.no_record:
        from jtservo.record.background import RecorderProcess

        recorder = RecorderProcess()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.trials):
            trial = CatchTrial(settings, args.seed, i)
            path = None if args.no_record else Path(tmp) / f"trial{i}.mcap"
            if prof is not None:
                prof.enable()
            t0, c0 = time.perf_counter(), time.process_time()
            extra = {} if recorder is None else {"recorder": recorder}
            result = run_episode(trial, record_file=path, **extra)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            cpus.append(cpu)
            if prof is not None:
                prof.disable()
            walls.append(result.wall_s)
            sims.append(result.sim_s)
            fields = _result_fields(result)
            digest.update(json.dumps(fields, default=repr, sort_keys=True).encode())
            if path is not None:
                if recorder is not None:
                    recorder.settle()  # the file whole
                _digest_record(digest, path)
            print(
                f"trial {i}: {fields.get('outcome')} wall {result.wall_s:.3f} s "
                f"(episode {wall:.3f} s, CPU {cpu:.3f} s) simulated {result.sim_s:.3f} s "
                f"rtf {result.sim_s / result.wall_s:.2f}",
                flush=True,
            )
    if recorder is not None:
        recorder.stop()
    rtf = sum(sims) / sum(walls) if sum(walls) > 0 else math.nan
    print(
        f"real_time_factor {rtf:.2f} (simulated {sum(sims):.2f} s, wall {sum(walls):.2f} s; "
        f"episodes' CPU time {sum(cpus):.2f} s: simulated / CPU {sum(sims) / sum(cpus):.2f})"
    )
    print(f"digest {digest.hexdigest()}")
    if prof is not None:
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(args.profile)
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
