"""Where the ball leaves the pinned board (seed §4.2; issue 5 asks for at least ±15 cm).

Rolls balls down random pin layouts (:meth:`PinLayout.random`) from random releases
(:meth:`BoardScene.release`), the board and ball alone (no arm), at the plant's 0.5 ms
step, and reports the lateral exit position ``u`` where the ball's centre crosses the
bottom edge: mean, standard deviation, range; the deflection (exit u − release u), which
is what the pins add to the spread of the releases; the share of exits that ran down
along a side rail; the fractions that exit, stick or are lost; and the roll time. Also
the roll time with no pins from rest at the top, which sets the default tilt (about 1 s).
Prints measured figures only.

    python benchmarks/board_exits.py [--layouts 20] [--releases 20] [--seed 0] [--json]
        [--pins 16] [--pin-radius 0.00635] [--tilt 11.6] [--fig7] [--no-rails]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import mujoco
import numpy as np

from jtservo.sim.board import (
    BALL_RADIUS,
    BOARD_SIZE,
    DEFAULT_PIN_COUNT,
    DEFAULT_PIN_RADIUS,
    DEFAULT_TILT_DEG,
    RELEASE_V,
    BoardScene,
    PinLayout,
)

#: |u| from which an exit counts as "along a rail": the ball within 1 cm of touching it, m.
RAIL_LANE = 0.5 * BOARD_SIZE - BALL_RADIUS - 0.01


def _stats(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan}
    return {
        "mean": float(x.mean()),
        "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "min": float(x.min()),
        "max": float(x.max()),
        "p05": float(np.percentile(x, 5)),
        "p95": float(np.percentile(x, 95)),
    }


def no_pin_roll_time(tilt: float) -> float:
    """From rest at the top centre to the bottom edge, no pins, s."""
    scene = BoardScene(tilt_deg=tilt, pins=PinLayout.empty())
    model = scene.bare_spec().compile()
    data = mujoco.MjData(model)
    scene.place_ball(model, data, 0.0, RELEASE_V)
    return scene.roll(model, data).time


def run(
    layouts: int,
    releases: int,
    seed: int,
    pins: int,
    radius: float,
    tilt: float,
    fig7: bool = False,
    rails: bool = True,
) -> dict:
    root = np.random.default_rng(seed)
    exit_u, release_u, times, outcomes = [], [], [], []
    t_wall = time.perf_counter()
    for _ in range(layouts):
        layout_seed, release_seed = root.integers(0, 2**31, size=2)
        layout = PinLayout.fig7() if fig7 else PinLayout.random(int(layout_seed), pins, radius)
        scene = BoardScene(tilt_deg=tilt, pins=layout, rails=rails)
        model = scene.bare_spec().compile()
        data = mujoco.MjData(model)
        rng = np.random.default_rng(int(release_seed))
        for _ in range(releases):
            mujoco.mj_resetData(model, data)
            rel = scene.release(model, data, rng)
            roll = scene.roll(model, data)
            outcomes.append(roll.outcome)
            if roll.outcome == "exit":
                exit_u.append(roll.exit_u)
                release_u.append(rel.u)
                times.append(roll.time)
    n = len(outcomes)
    eu, ru, rt = np.array(exit_u), np.array(release_u), np.array(times)
    return {
        "layouts": layouts,
        "releases_per_layout": releases,
        "seed": seed,
        "layout": "fig7" if fig7 else "random",
        "pins": len(PinLayout.fig7()) if fig7 else pins,
        "pin_radius_m": PinLayout.fig7().radius if fig7 else radius,
        "tilt_deg": tilt,
        "rails": rails,
        "balls": n,
        "exit_fraction": outcomes.count("exit") / n,
        "stuck_fraction": outcomes.count("stuck") / n,
        "lost_fraction": outcomes.count("lost") / n,
        "timeout_fraction": outcomes.count("timeout") / n,
        "exit_u_m": _stats(eu),
        # Balls that ran down along a side rail (centre within 1 cm of touching it).
        "exit_along_rail_fraction": float(np.mean(np.abs(eu) >= RAIL_LANE)) if eu.size else 0.0,
        "release_u_m": _stats(ru),
        "deflection_m": _stats(eu - ru),
        "roll_time_s": _stats(rt),
        "no_pin_roll_time_s": no_pin_roll_time(tilt),
        "wall_s": time.perf_counter() - t_wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layouts", type=int, default=20, help="random pin layouts")
    ap.add_argument("--releases", type=int, default=20, help="releases per layout")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pins", type=int, default=DEFAULT_PIN_COUNT, help="pins per layout")
    ap.add_argument("--pin-radius", type=float, default=DEFAULT_PIN_RADIUS, help="m")
    ap.add_argument("--tilt", type=float, default=DEFAULT_TILT_DEG, help="deg")
    ap.add_argument("--fig7", action="store_true", help="the packaged layout, not random ones")
    ap.add_argument("--no-rails", action="store_true", help="no side and top rails")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args()
    r = run(a.layouts, a.releases, a.seed, a.pins, a.pin_radius, a.tilt, a.fig7, not a.no_rails)
    if a.json:
        print(json.dumps(r, indent=2))
        return
    e, d, t = r["exit_u_m"], r["deflection_m"], r["roll_time_s"]
    print(
        f"{r['balls']} balls, {r['layouts']} {r['layout']} layouts of {r['pins']} pins "
        f"(r = {1e3 * r['pin_radius_m']:.2f} mm), tilt {r['tilt_deg']}°"
        + ("" if r["rails"] else ", no rails (lost = off a side)")
    )
    print(
        f"exit {100 * r['exit_fraction']:.1f} %, stuck {100 * r['stuck_fraction']:.1f} %, "
        f"lost {100 * r['lost_fraction']:.1f} %, timeout {100 * r['timeout_fraction']:.1f} %"
    )
    print(
        f"exit u: mean {100 * e['mean']:+.1f} cm, std {100 * e['std']:.1f} cm, "
        f"min {100 * e['min']:+.1f}, max {100 * e['max']:+.1f}, "
        f"5–95 % {100 * e['p05']:+.1f} to {100 * e['p95']:+.1f} cm"
    )
    print(
        f"deflection (exit − release u): std {100 * d['std']:.1f} cm; "
        f"along a rail: {100 * r['exit_along_rail_fraction']:.1f} % of exits"
    )
    print(
        f"roll time: mean {t['mean']:.3f} s, std {t['std']:.3f}, min {t['min']:.3f}, "
        f"max {t['max']:.3f}; no pins, from rest: {r['no_pin_roll_time_s']:.3f} s"
    )
    print(f"wall time {r['wall_s']:.1f} s")


if __name__ == "__main__":
    main()
