"""The slow half of the fault campaign: each board (and the plant) of a real-time hold
killed from outside with SIGKILL, as the OOM killer or a power cut would.

For each victim, runs the ready-pose hold on the ``realtime`` config with every board an
OS process (``jtservo run --realtime``'s system), kills the victim ``--after`` s in, and
prints: how the run ended (the error named), whether the plant's last sample is on the
brakes, the controller's state and reason, the time from the kill to the controller's
hold (ms), the tool's largest move after the kill (mm), and how many torques and feedback
packets the record kept. Prints measured figures only.

    python benchmarks/faults.py [--after 1.5] [--victims board1 board2 board3 board4 plant]
        [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from jtservo.experiments.runner import run_episode
from jtservo.experiments.timing import HoldEpisode
from jtservo.rcs.exceptions import ProcessFailedError
from jtservo.record.reader import RunReader
from jtservo.record.system import RunRecord
from jtservo.system import SystemConfig


class _Kill(HoldEpisode):
    """A real-time hold that SIGKILLs one child ``after_s`` in."""

    def __init__(self, victim: str, after_s: float, duration_s: float) -> None:
        super().__init__(SystemConfig.load("realtime"), duration_s, realtime=True)
        self.victim, self.after_s = victim, after_s
        self.killed_at: float | None = None
        self.system: Any = None

    def step(self, system: Any) -> None:
        self.system = system
        if self.killed_at is None and system.now >= self.after_s:
            pid = system.executor.supervisor.children[self.victim].process.pid
            os.kill(pid, signal.SIGKILL)
            self.killed_at = system.now
        super().step(system)


def one(victim: str, after_s: float, folder: Path) -> dict[str, Any]:
    """Kills ``victim`` during a recorded hold; what the run and its record kept."""
    path = folder / f"{victim}.mcap"
    rec = RunRecord(path, "run")
    episode = _Kill(victim, after_s, after_s + 3.0)
    ended = "ran to its end"
    try:
        run_episode(episode, rec, realtime=True, start_method="fork")
    except ProcessFailedError as exc:
        ended = f"stopped: {exc.who} {exc.message or exc.error_type or 'died'}"
    finally:
        rec.close()
    system = episode.system
    assert episode.killed_at is not None
    out: dict[str, Any] = {"victim": victim, "ended": ended}
    plant = system.results.get("plant")
    if plant is None:
        out["plant"] = "lost with its process"
    else:
        log, ctl = plant["log"], plant["controller"]
        t, tool = np.asarray(log["t"]), np.asarray(log["tool"])
        k = int(np.searchsorted(t, episode.killed_at))
        out |= {
            "braked_at_end": bool(log["braked"][-1]),
            "controller": f"{ctl['state']} ({ctl['hold_reason']})",
            "kill_to_hold_ms": None
            if ctl["hold_time_s"] is None
            else round((ctl["hold_time_s"] - episode.killed_at) * 1e3, 1),
            "tool_moved_after_kill_mm": round(
                float(np.linalg.norm(tool[k:] - tool[max(k - 1, 0)], axis=1).max()) * 1e3, 3
            ),
        }
    with RunReader(path) as r:
        topics = r.topics()
        out["record"] = {
            name: topics[name].count if name in topics else 0
            for name in ("/rcs/torque", "/rcs/rrc_feedback", "/truth/tool")
        }
        ends = [m["result"] for _, m in r.messages("/run/segment") if m["event"] == "end"]
    out["lost_processes"] = ends[0].get("lost_processes") if ends else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--after", type=float, default=1.5, help="kill this many s in")
    ap.add_argument(
        "--victims", nargs="+", default=["board1", "board2", "board3", "board4", "plant"]
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(v, args.after, Path(tmp)) for v in args.victims]
    machine = f"{platform.node()} ({os.cpu_count()} CPUs, {platform.processor() or 'cpu'})"
    if args.json:
        print(json.dumps({"machine": machine, "rows": rows}, indent=2))
        return
    print(f"machine: {machine}")
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
