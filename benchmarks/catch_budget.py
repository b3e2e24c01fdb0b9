"""Where a catch's placement error comes from (issue 15): the error budget of the cup.

Runs lockstep catch trials (the same trials ``jtservo catch`` runs for a seed) and, for
each ball that leaves the board, splits the horizontal miss at the rim plane (the
ball's centre minus the cup mouth's centre as the ball crosses the cup's rim plane, the
judge's ``miss_m``) into two parts that add up to it exactly:

* **goal error**: the ball at the crossing minus the catch goal (the mouth goal the
  Primitive Level was sending then): what the vision and the prediction got wrong;
* **tracking error**: the goal minus the mouth, the servo's error of its goal as the
  ball arrives (the loop, the gains, the arm's mass errors).

The goal error is split further: the **vision's error** at its last updates before the
ball left the board (the Ball World Model's position, mapped to the true board, minus
the true ball at the sample time), and the **exit prediction's error** (where the goal
line's ``u`` said the ball would cross minus where it did). Each along the edge (``u``)
and out from it (toward the arm). Prints the RMS, the 90th percentile of the magnitude,
and the mean of each part, for caught balls and for misses; ``--json`` writes every
trial's parts.

It also prints how often each joint's command torque is at its limit (|τ| ≥ 99 % of the
arm's torque limit, sampled every 10 ms of each trial, release to the end; the
benchmark has no ``--dump``): gains that
are stable one at a time can still hold the wrist in a limit cycle between its limits
(issue 15 found one at 12000 / 400 N/m, N s/m: joints 5–7 at a limit 14–19 % of the time).

    python benchmarks/catch_budget.py --seed 1000 --trials 40 [--strategy S]
        [--vision fast_camera] [--camera rendered] [--layout FILE] [--catch-file FILE]
        [--workers 2] [--json F]

The cup's tolerance for reference: a 76.2 mm bore and a 40 mm ball leave 18 mm of
centre error before the ball meets the rim at all.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from jtservo.experiments.catch import CatchSettings, CatchTrial
from jtservo.experiments.runner import run_episode
from jtservo.robot import k1607
from jtservo.sim.board import BALL_RADIUS, CUP_INNER_DIAMETER

TORQUE_LIMIT = np.asarray(k1607.spec().limits.torque, dtype=float)
_AT_LIMIT = 0.99


class BudgetTrial(CatchTrial):
    """A catch trial that also keeps every Ball World Model update it saw."""

    def initialize(self, system: Any) -> None:
        self.samples: dict[int, tuple[float, np.ndarray, int]] = {}
        self.at_limit = np.zeros(7)
        self.torque_samples = 0
        super().initialize(system)

    def step(self, system: Any) -> None:
        super().step(system)
        tq = system.read("torque")
        if not tq.empty:
            self.at_limit += np.abs(tq["tau"]) >= _AT_LIMIT * TORQUE_LIMIT
            self.torque_samples += 1
        bs = system.read("ball_state")
        if not bs.empty and int(bs["valid"]):
            self.samples[int(bs["index"])] = (bs.t_sample, bs["p_world"].copy(), int(bs["count"]))

    def result(self, system: Any) -> Any:
        base = super().result(system)
        execution = system.processes["primitive_execution"]
        ctl = execution._catch  # a benchmark looks inside
        self.extra = {
            "freeze_t": None if ctl is None or ctl.passed_t is None else ctl.passed_t,
            "samples": sorted(self.samples.values(), key=lambda s: s[0]),
            "goal_log": [(t, g.copy()) for t, _, g in execution.catch_log],
            "at_limit": (self.at_limit / max(1, self.torque_samples)).tolist(),
        }
        return base


def _horizontal_parts(board: Any, d: np.ndarray) -> tuple[float, float]:
    """(along the edge u, out from the edge toward the arm) of a world vector, m."""
    R = board.rotation
    out = -R[:, 1].copy()
    out[2] = 0.0
    out /= np.linalg.norm(out)
    return float(d @ R[:, 0]), float(d @ out)


def one_trial(args: tuple[CatchSettings, int, int]) -> dict[str, Any]:
    settings, seed, index = args
    ep = BudgetTrial(settings, seed, index)
    res = run_episode(ep)
    row: dict[str, Any] = {"index": index, "outcome": res.outcome, "miss_m": res.miss_m}
    row["torque_at_limit"] = ep.extra["at_limit"]
    mon, board = ep.judge, ep.board
    if res.outcome == "no exit" or mon.cross is None:
        return row
    ball_x, mouth_x, _ = mon.cross
    paths = mon.paths.arrays()
    t = paths["t"]
    # The crossing's time: the first recorded tick whose ball equals the crossing ball.
    k = int(np.argmin(np.linalg.norm(paths["ball"] - ball_x, axis=1)))
    t_cross = float(t[k])
    g_t = np.array([g[0] for g in ep.extra["goal_log"]])
    goals = np.array([g[1] for g in ep.extra["goal_log"]])
    j = int(np.searchsorted(g_t, t_cross, side="right") - 1)
    goal = goals[max(j, 0)]
    miss = ball_x - mouth_x
    goal_err = ball_x - goal
    track_err = goal - mouth_x
    row["t_cross"] = t_cross
    row["miss"] = _horizontal_parts(board, miss)
    row["goal_err"] = _horizontal_parts(board, goal_err)
    row["track_err"] = _horizontal_parts(board, track_err)
    # The vision: its last three updates before the exit, against the truth then.
    vis = []
    t_exit = mon.t_exit
    for ts, p_w, _count in ep.extra["samples"]:
        if t_exit is not None and ts <= t_exit:
            truth = np.array([np.interp(ts, t, paths["ball"][:, c]) for c in range(3)])
            e = board.to_board(p_w) - board.to_board(truth)
            vis.append((ts, float(e[0]), float(e[1]), float(board.to_board(truth)[1])))
    row["vision_last"] = vis[-3:]
    row["exit_u"] = res.exit_u
    row["exit_t"] = res.exit_t
    row["freeze_before_exit_s"] = (
        None if ep.extra["freeze_t"] is None or t_exit is None else t_exit - ep.extra["freeze_t"]
    )
    # Where the goal said the ball would leave the edge: its u, against the true exit.
    g_board = board.to_board(goal)
    row["goal_u_minus_exit_u"] = float(g_board[0]) - res.exit_u
    return row


def _stats(x: list[float]) -> str:
    a = np.abs(np.asarray(x, float))
    if a.size == 0:
        return "–"
    rms = math.sqrt(float(np.mean(np.square(x))))
    p90 = 1e3 * np.percentile(a, 90)
    return f"rms {1e3 * rms:5.1f}  p90 {p90:5.1f}  mean {1e3 * np.mean(x):+5.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--strategy", default=None)
    ap.add_argument("--vision", default=None)
    ap.add_argument(
        "--camera", default=None, help="raster or rendered (the vision file's otherwise)"
    )
    ap.add_argument("--layout", default=None)
    ap.add_argument("--catch-file", default=None)
    ap.add_argument("--config", default="seed")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write every trial's parts here")
    a = ap.parse_args(argv)
    kw: dict[str, Any] = {"record_paths": True, "config": a.config}
    if a.strategy:
        kw["strategy"] = a.strategy
    if a.vision:
        kw["vision_file"] = a.vision
    if a.camera:
        kw["camera"] = a.camera
    if a.layout:
        kw["layout_file"] = a.layout
    if a.catch_file:
        kw["catch_file"] = a.catch_file
    settings = CatchSettings(**kw)
    jobs = [(settings, a.seed, i) for i in range(a.first, a.first + a.trials)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(one_trial, jobs))
    rolled = [r for r in rows if "miss" in r]
    caught = [r for r in rolled if r["outcome"] == "caught"]
    print(
        f"seed {a.seed}, trials {a.first}..{a.first + a.trials - 1}: {len(caught)} / "
        f"{len(rolled)} caught ({time.perf_counter() - t0:.0f} s); "
        f"cup tolerance {1e3 * (0.5 * CUP_INNER_DIAMETER - BALL_RADIUS):.1f} mm"
    )
    for name, group in (("all", rolled), ("missed", [r for r in rolled if r not in caught])):
        print(f"-- {name} ({len(group)}), mm")
        for part in ("miss", "goal_err", "track_err"):
            for c, axis in ((0, "u"), (1, "out")):
                print(f"  {part:10s} {axis:3s} {_stats([r[part][c] for r in group])}")
        print(f"  goal u - exit u {_stats([r['goal_u_minus_exit_u'] for r in group])}")
        last = [r["vision_last"][-1] for r in group if r["vision_last"]]
        print(f"  vision, last update: u {_stats([v[1] for v in last])}")
        print(f"  vision, last update: v {_stats([v[2] for v in last])}")
        hv = [v[3] for v in last]
        if hv:
            med = 1e3 * np.median(hv)
            print(f"  last update's true v (height above the edge): median {med:.0f} mm")
        fr = [r["freeze_before_exit_s"] for r in group if r["freeze_before_exit_s"] is not None]
        if fr:
            print(f"  goal frozen before the exit: median {1e3 * np.median(fr):.0f} ms")
    share = np.array([r["torque_at_limit"] for r in rows]).reshape(-1, 7)
    if len(share):
        print("-- command torque at its limit (>= 99 %), share of 10 ms samples, joints 1-7, %")
        print("  mean " + " ".join(f"{100 * x:5.1f}" for x in share.mean(axis=0)))
        print("  max  " + " ".join(f"{100 * x:5.1f}" for x in share.max(axis=0)))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
