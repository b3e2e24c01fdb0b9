"""The jtservo command line.

Example:
    jtservo demo                      # the main job: a Cartesian step on the simulated K-1607
    jtservo demo --dx 0.05 --rot-deg 10 --json
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from jtservo.exceptions import JtservoError
from jtservo.rcs.exceptions import ConfigError, RcsError

EXIT_BAD_INPUT = 2
EXIT_FAILURE = 1  # the run itself failed (a child process died, a start timed out)


def _finite(name: str) -> Callable[[str], float]:
    """An argparse type that accepts only finite numbers and names the option otherwise."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: '{text}' is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name}: must be finite, got {text}")
        return value

    return parse


def run_demo(args: argparse.Namespace) -> dict[str, Any]:
    """Moves the simulated K-1607 to a Cartesian goal with eq. (7); returns the summary."""
    from jtservo.robot import k1607
    from jtservo.servo import FREE_SPACE, JacobianTransposeServo, ServoCommand, ServoParams
    from jtservo.sim import ClosedLoop, Plant
    from jtservo.spatial import (
        quat_conj,
        quat_from_matrix,
        quat_from_rotvec,
        quat_mul,
        quat_to_rotvec,
    )

    spec = k1607.spec()
    real = spec.perturbed(args.seed, args.mass_error, args.com_error) if args.perturb else spec
    plant = Plant(real)
    controller = k1607.nominal(with_gripper=True)
    servo = JacobianTransposeServo(controller, ServoParams.load(spec))
    loop = ClosedLoop(plant, servo)

    axis = np.array(args.axis, dtype=float)
    if not np.isfinite(axis).all() or np.linalg.norm(axis) < 1e-9:
        raise JtservoError("--axis: must be a finite, non-zero 3-vector")
    axis /= np.linalg.norm(axis)
    p0, quat0 = controller.fk(plant.q)
    p_goal = p0 + np.array([args.dx, args.dy, args.dz])
    quat_goal = quat_mul(quat_from_rotvec(np.deg2rad(args.rot_deg) * axis), quat0)
    command = ServoCommand.cartesian(p_goal, quat_goal, FREE_SPACE, frame=args.frame)
    loop.set_command(command)

    wall0 = time.perf_counter()
    report_every = max(1, round(0.5 / loop.period))
    n = round(args.duration / loop.period)
    saturated_cycles = 0
    peak_ratio = 0.0
    for k in range(n):
        out = loop.step()
        saturated_cycles += bool(out.saturated.any())
        peak_ratio = max(peak_ratio, float(np.max(np.abs(out.tau) / spec.limits.torque)))
        if not args.json and (k + 1) % report_every == 0:
            err_mm = 1000 * np.linalg.norm(p_goal - plant.tool_position)
            print(f"  t = {plant.time:4.1f} s   position error {err_mm:7.2f} mm", flush=True)
    wall = time.perf_counter() - wall0

    p_final = plant.tool_position
    quat_true = quat_from_matrix(plant.tool_rotation)  # the plant's truth, not the model's
    ang = float(np.linalg.norm(quat_to_rotvec(quat_mul(quat_goal, quat_conj(quat_true)))))
    return {
        "plant": "perturbed" if args.perturb else "nominal",
        "frame": args.frame,
        "step_m": [args.dx, args.dy, args.dz],
        "step_deg": args.rot_deg,
        "duration_s": args.duration,
        "servo_period_s": loop.period,
        "physics_step_s": plant.timestep,
        "start_position_m": p0.tolist(),
        "goal_position_m": p_goal.tolist(),
        "final_position_m": p_final.tolist(),
        "final_position_error_mm": 1000 * float(np.linalg.norm(p_goal - p_final)),
        "final_orientation_error_deg": float(np.rad2deg(ang)),
        "peak_torque_fraction_of_limit": peak_ratio,
        "saturated_cycles": saturated_cycles,
        "servo_cycles": n,
        "wall_time_s": wall,
    }


def _print_demo(s: dict[str, Any]) -> None:
    print()
    print("jtservo demo: Jacobian-transpose servo, seed eq. (7), on the simulated K-1607")
    print(f"  plant               {s['plant']} (controller uses the nominal model)")
    print(f"  frame               {s['frame']}, seed free-space gains Kp 4000/700, Kv 200/30")
    print(f"  step                {s['step_m']} m and {s['step_deg']}°")
    servo_ms, physics_ms = 1000 * s["servo_period_s"], 1000 * s["physics_step_s"]
    print(f"  servo / physics     {servo_ms:.1f} ms / {physics_ms:.2f} ms")
    print(
        f"  final error         {s['final_position_error_mm']:.2f} mm, "
        f"{s['final_orientation_error_deg']:.3f}° after {s['duration_s']:.1f} s"
    )
    print(
        f"  peak torque         {100 * s['peak_torque_fraction_of_limit']:.0f} % of the limit, "
        f"saturated in {s['saturated_cycles']} of {s['servo_cycles']} cycles"
    )
    print(f"  wall time           {s['wall_time_s']:.2f} s")


def _progress(args: argparse.Namespace, label: str) -> Callable[[float, float], None] | None:
    if args.json:
        return None

    def show(done: float, total: float) -> None:
        print(f"  {label}: {done:5.2f} / {total:.2f} s", file=sys.stderr, flush=True)

    return show


def run_timing(args: argparse.Namespace) -> dict[str, Any]:
    """Lockstep run of the Servo processes: Table 1, around-the-loop time, Figure 3."""
    from pathlib import Path

    from jtservo.servo.scenarios import lockstep_timing
    from jtservo.servo.system import SystemConfig

    config = SystemConfig.load(args.config)
    out_dir = None if args.no_figures else Path(args.out)
    if out_dir is not None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise JtservoError(f"--out: cannot create {out_dir} ({exc.strerror})") from None
    return lockstep_timing(config, args.duration, out_dir, progress=_progress(args, "simulated"))


def _print_timing(s: dict[str, Any]) -> None:
    cfg = s["config"]
    print()
    print(f"jtservo timing: {cfg['name']} ({cfg['description']}), lockstep")
    print(f"  servo period        {cfg['servo_period_ms']:.1f} ms")
    print("  process                  processor   in the trace (ms)   this host (ms)")
    host = s.get("host_processes", {})
    for name, ms in s["processes"].items():
        board = next((b for b, ps in cfg["processors"].items() if name in ps), "?")
        h = host.get(name)
        hs = f"{h:10.3f}" if h is not None else "         -"
        print(f"  {name:24s} {board:10s} {ms:10.2f}      {hs}")
    print("  (RRC Communications' span includes its wait for the controller's reply)")
    atl = s["around_the_loop_ms"]
    if atl is None:
        print("  around the loop     none: no torque reached the arm")
    else:
        mx = s["around_the_loop_max_ms"]
        print(f"  around the loop     {atl:.2f} ms (median; max {mx:.2f} ms)")
    print(f"  hold error          {s['hold_error_max_mm']:.3f} mm max after settling")
    for f in s.get("figures", []):
        print(f"  figure              {f}")


def run_hold(args: argparse.Namespace) -> dict[str, Any]:
    """Holds the ready pose through the Servo processes, in lockstep or in real time."""
    from jtservo.servo.scenarios import lockstep_timing, realtime_hold
    from jtservo.servo.system import SystemConfig

    if args.realtime:
        config = SystemConfig.load(args.config or "realtime")
        return realtime_hold(
            config, args.duration, args.start_method, progress=_progress(args, "real time")
        )
    config = SystemConfig.load(args.config or "seed")
    return lockstep_timing(config, args.duration, None, progress=_progress(args, "simulated"))


def _print_hold(s: dict[str, Any]) -> None:
    print()
    print(f"jtservo run: hold the ready pose, {s['executor']}, {s['duration_s']:.1f} s")
    print(
        f"  hold error          {s['hold_error_max_mm']:.3f} mm max after settling, "
        f"{s['hold_error_final_mm']:.3f} mm at the end"
    )
    print(
        f"  from power-up       {s['hold_error_max_from_start_mm']:.3f} mm max (sag on the brakes)"
    )
    p50, p99 = s.get("around_the_loop_p50_ms"), s.get("around_the_loop_p99_ms")
    if p50 is not None:
        print(f"  around the loop     p50 {p50:.2f} ms, p99 {p99:.2f} ms")
    over = {k: v for k, v in s.get("overruns", {}).items() if v}
    print(f"  overruns            {over if over else 'none'}")
    for name, j in s.get("jitter", {}).items():
        print(f"  jitter {name:22s} p50 {j['p50_ms']:.3f} ms, p99 {j['p99_ms']:.3f} ms")
    if "controller" in s:
        c = s["controller"]
        print(f"  controller          {c['state']} ({c['hold_reason']})")
    if s.get("execution_fault", "none") != "none":
        print(f"  execution fault     {s['execution_fault']}")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``jtservo`` command."""
    parser = argparse.ArgumentParser(
        prog="jtservo",
        description="The NIST Jacobian-transpose servo on a simulated K-1607.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="move the simulated arm to a Cartesian goal and print the final error",
        description="Moves the simulated K-1607 from its ready pose by a Cartesian step "
        "with seed eq. (7) and the seed's largest free-space gains.",
        epilog="example: jtservo demo --dx 0.05 --dy 0.05 --rot-deg 20 --json",
    )
    demo.add_argument("--dx", type=_finite("--dx"), default=0.0577, help="step in x, m")
    demo.add_argument("--dy", type=_finite("--dy"), default=0.0577, help="step in y, m")
    demo.add_argument("--dz", type=_finite("--dz"), default=-0.0577, help="step in z, m")
    demo.add_argument("--rot-deg", type=_finite("--rot-deg"), default=20.0, help="rotation, deg")
    demo.add_argument(
        "--axis",
        type=_finite("--axis"),
        nargs=3,
        default=[1.0, 1.0, 0.0],
        help="rotation axis, world frame",
    )
    demo.add_argument("--frame", choices=["world", "tool"], default="world")
    demo.add_argument("--duration", type=_finite("--duration"), default=5.0, help="seconds")
    demo.add_argument("--seed", type=int, default=0, help="seed of the plant's mass errors")
    demo.add_argument(
        "--nominal-plant",
        dest="perturb",
        action="store_false",
        help="give the plant the controller's exact masses",
    )
    demo.add_argument(
        "--mass-error",
        type=_finite("--mass-error"),
        default=0.02,
        help="plant link-mass error, fraction",
    )
    demo.add_argument(
        "--com-error", type=_finite("--com-error"), default=0.002, help="plant CG error per axis, m"
    )
    demo.add_argument("--json", action="store_true", help="print JSON only")

    timing = sub.add_parser(
        "timing",
        help="the Servo processes' execution times and around-the-loop time (Table 1, Fig. 3)",
        description="Runs the Servo Level's processes in lockstep, holding the ready pose, and "
        "reports each process's execution time and the around-the-loop time measured from "
        "the trace (feedback sample to the torque computed from it reaching the plant). "
        "Draws the Figure 3 timing diagram.",
        epilog="examples: jtservo timing --json; jtservo timing --config fast; "
        "jtservo timing --config my_allocation.toml --out runs/timing",
    )
    timing.add_argument(
        "--config", default="seed", help="preset (seed, measured, fast, realtime) or a TOML file"
    )
    timing.add_argument("--duration", type=_finite("--duration"), default=1.0, help="seconds")
    timing.add_argument("--out", default="runs/timing", help="folder for the figures")
    timing.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    timing.add_argument("--json", action="store_true", help="print JSON only")

    run = sub.add_parser(
        "run",
        help="hold the ready pose through the Servo processes (lockstep or real time)",
        description="Holds the ready pose in world mode with the seed's free-space gains on a "
        "simulated arm whose masses differ from the controller's model. With --realtime, "
        "each processor and the plant are OS processes on shared memory, on the wall clock.",
        epilog="example: jtservo run --realtime --duration 10 --json",
    )
    run.add_argument("--realtime", action="store_true", help="OS processes on the wall clock")
    run.add_argument(
        "--config",
        default=None,
        help="preset or TOML file (default: realtime, or seed in lockstep)",
    )
    run.add_argument("--duration", type=_finite("--duration"), default=10.0, help="seconds")
    run.add_argument("--start-method", choices=["spawn", "fork", "forkserver"], default="spawn")
    run.add_argument("--json", action="store_true", help="print JSON only")
    return parser


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM (a CI timeout, systemd) stops like Ctrl-C: in order


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for bad input, without a traceback)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "demo":
            if not (0.1 <= args.duration <= 120.0):
                raise JtservoError("--duration: must be between 0.1 and 120 s")
            summary = run_demo(args)
            if args.json:
                print(json.dumps(summary, indent=2))
            else:
                _print_demo(summary)
            return 0
        if args.command in ("timing", "run"):
            if not (0.1 <= args.duration <= 600.0):
                raise JtservoError("--duration: must be between 0.1 and 600 s")
            summary = run_timing(args) if args.command == "timing" else run_hold(args)
            if args.json:
                print(json.dumps(summary, indent=2))
            else:
                (_print_timing if args.command == "timing" else _print_hold)(summary)
            return 0
    except RcsError as exc:
        if isinstance(exc, ConfigError):
            print(f"jtservo: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        last = str(exc).strip().splitlines()
        print(f"jtservo: failed: {last[0]} {last[-1] if len(last) > 1 else ''}", file=sys.stderr)
        return EXIT_FAILURE
    except JtservoError as exc:
        print(f"jtservo: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("jtservo: interrupted", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command}")
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
