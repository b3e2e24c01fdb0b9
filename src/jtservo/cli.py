"""The jtservo command line.

Example:
    jtservo demo                      # the main job: a Cartesian step on the simulated K-1607
    jtservo demo --dx 0.05 --rot-deg 10 --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from jtservo.exceptions import JtservoError

EXIT_BAD_INPUT = 2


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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for bad input, without a traceback)."""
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
