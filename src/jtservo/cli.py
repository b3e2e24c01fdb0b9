"""The jtservo command line.

Example:
    jtservo demo                      # the main job: the paper's results beside its numbers
    jtservo timing --json             # Table 1 and the around-the-loop time
    jtservo contact                   # Figures 4 and 5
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
from pathlib import Path
from typing import Any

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


def _out_dir(path: str) -> Path:
    """The ``--out`` folder, created now: an unwritable one fails before any simulation."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise JtservoError(f"--out: cannot create {out} ({exc.strerror})") from None
    return out


def run_demo(args: argparse.Namespace) -> dict[str, Any]:
    """The paper's results on the simulated K-1607, through every process."""
    from jtservo.experiments.demo import run_demo as demo

    def say(msg: str) -> None:
        if not args.json:
            print(f"  running: {msg} ...", file=sys.stderr, flush=True)

    out = _out_dir(args.out)
    wall0 = time.perf_counter()
    result = demo(out, say)
    result["wall_time_s"] = time.perf_counter() - wall0
    return result


def _print_demo(s: dict[str, Any]) -> None:
    print()
    print("jtservo demo: the NIST Jacobian-transpose servo on the simulated K-1607")
    print("(eight Servo processes and two Primitive processes, seed timing, lockstep)")
    print()
    print(f"  {'':44s} {'paper':>20s}   {'this run':>12s}")
    for row in s["comparison"]:
        print(f"  {row['quantity']:44s} {row['paper']!s:>20s}   {row['this_run']!s:>12s}")
    print()
    for f in s["figures"]:
        print(f"  figure: {f}")
    print(f"  wall time {s['wall_time_s']:.1f} s")


def _progress(args: argparse.Namespace, label: str) -> Callable[[float, float], None] | None:
    if args.json:
        return None

    def show(done: float, total: float) -> None:
        print(f"  {label}: {done:5.2f} / {total:.2f} s", file=sys.stderr, flush=True)

    return show


def run_timing(args: argparse.Namespace) -> dict[str, Any]:
    """Lockstep run of the Servo processes: Table 1, around-the-loop time, Figure 3."""
    from jtservo.servo.scenarios import lockstep_timing
    from jtservo.servo.system import SystemConfig

    config = SystemConfig.load(args.config)
    out_dir = None if args.no_figures else _out_dir(args.out)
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
    """Runs a task file, or holds the ready pose, through the processes."""
    from jtservo.servo.scenarios import lockstep_timing, realtime_hold
    from jtservo.servo.system import SystemConfig

    if args.taskfile is not None:
        from jtservo.experiments.task import run_task

        return run_task(
            args.taskfile,
            args.config or ("realtime" if args.realtime else "seed"),
            args.scene,
            args.realtime,
            args.start_method,
            progress=_progress(args, "task"),
        )

    if args.realtime:
        config = SystemConfig.load(args.config or "realtime")
        return realtime_hold(
            config, args.duration, args.start_method, progress=_progress(args, "real time")
        )
    config = SystemConfig.load(args.config or "seed")
    return lockstep_timing(config, args.duration, None, progress=_progress(args, "simulated"))


def _print_task(s: dict[str, Any]) -> None:
    print()
    print(f"jtservo run: task '{s['task']}' ({s['source']}), {s['executor']}, scene {s['scene']}")
    for i, st in enumerate(s["steps"]):
        err = ""
        if "error_at_end_mm" in st:
            err = f", {st['error_at_end_mm']:.2f} mm from its goal at the end"
        elif "error_at_end_deg" in st:
            err = f", {st['error_at_end_deg']:.2f}° from its joint goal at the end"
        print(f"  step {i}: {st['type']:5s} {st['t_start_s']:6.2f} → {st['t_end_s']:6.2f} s{err}")


def run_contact_cmd(args: argparse.Namespace) -> dict[str, Any]:
    """The table-contact experiment of seed Figures 4 and 5 (and the slide)."""
    from jtservo.experiments.contact import ContactSettings, run_contact

    settings = ContactSettings(
        config=args.config, slide_m=args.slide, command_velocity=not args.position_only
    )
    out = run_contact(settings, Path(args.out), progress=_progress(args, "contact"))
    if args.tracking:
        from jtservo.experiments.tracking import run_tracking

        out["free_space_tracking"] = [
            run_tracking(t, config=args.config) for t in ("trapezoid", "quintic")
        ]
    return out


def _print_contact(s: dict[str, Any]) -> None:
    print()
    print("jtservo contact: the gripper onto a stiff table with the 'table' gains (seed §4.1)")
    print(
        f"  steady force        {s['steady_force_n']:.2f} N; expected Kp_z·d = "
        f"{s['kp_z_n_per_m']:.0f} N/m × {s['final_error_m']:.4f} m = "
        f"{s['expected_force_n']:.2f} N (ratio {s['ratio']:.3f}; seed: 'very close')"
    )
    print(
        f"  impact              {s['impact_speed_m_s']:.3f} m/s (seed: about 0.07 m/s), "
        f"peak {s['peak_impact_force_n']:.0f} N"
    )
    print(f"  contact delay       {1e3 * s['contact_delay_s']:.1f} ms after the expected contact")
    print(
        f"  fragile threshold   {s['fragile_force_n']:.0f} N: steady force "
        f"{'below' if s['steady_below_fragile'] else 'ABOVE'} it"
    )
    if "slide" in s:
        sl = s["slide"]
        verdict = "below" if sl["below_fragile"] else "ABOVE"
        print(
            f"  slide               {sl['travel_m']:.3f} m; normal force through the sensor's "
            f"{sl['sensor_cutoff_hz']:.0f} Hz filter {sl['normal_force_min_n']:.1f}–"
            f"{sl['normal_force_max_n']:.1f} N (mean {sl['normal_force_mean_n']:.1f}), "
            f"{verdict} the fragile threshold"
        )
        print(
            f"  slide, unfiltered   up to {sl['raw_force_max_n']:.1f} N (std "
            f"{sl['raw_force_std_n']:.1f} N), contact open in "
            f"{100 * sl['raw_open_ticks_fraction']:.0f} % of ticks"
        )
    for tr in s.get("free_space_tracking", []):
        print(
            f"  free space {tr['trajectory']:9s} {tr['distance_m']} m in {tr['duration_s']} s: "
            f"RMS {tr['rms_error_mm']:.2f} mm, max {tr['max_error_mm']:.2f} mm"
        )
    print(f"  figure              {s['figure']}")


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
        help="the paper's results beside its numbers (the main job)",
        description="Runs the Servo Level's processes with the seed's timing (Table 1, the "
        "around-the-loop time, Figure 3) and the table-contact experiment (Figures 4 and 5) "
        "on the simulated K-1607, and prints them beside the paper's numbers.",
        epilog="example: jtservo demo --json --out runs/demo",
    )
    demo.add_argument("--out", default="runs/demo", help="folder for the figures")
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
        help="run a task file, or hold the ready pose, through the processes",
        description="Runs a TOML task file of Primitive motions and dwells (checked before "
        "anything moves), or without one holds the ready pose in world mode with the seed's "
        "free-space gains, on a simulated arm whose masses differ from the controller's "
        "model. With --realtime, each processor and the plant are OS processes on shared "
        "memory, on the wall clock.",
        epilog="examples: jtservo run --realtime --duration 10 --json; "
        "jtservo run configs/tasks/table_contact.toml --scene table",
    )
    run.add_argument("taskfile", nargs="?", default=None, help="a task file (TOML)")
    run.add_argument(
        "--scene",
        choices=["none", "table"],
        default="none",
        help="what is around the arm (task files)",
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

    contact = sub.add_parser(
        "contact",
        help="the table-contact experiment of seed Figures 4 and 5",
        description="Moves the gripper straight down onto a six-axis force/torque sensor on a "
        "stiff table with the seed's 'table' gains, to a goal 0.137 m past the surface, "
        "dwells and moves back up; reports the steady force against Kp_z·d, the impact, the "
        "contact delay, and draws the Figure 5 look-alike.",
        epilog="examples: jtservo contact --json; jtservo contact --slide 0.2 --tracking",
    )
    contact.add_argument("--config", default="seed", help="process preset or TOML file")
    contact.add_argument(
        "--slide",
        type=_finite("--slide"),
        default=0.0,
        help="also slide this far along y on the table, m",
    )
    contact.add_argument(
        "--position-only", action="store_true", help="send x_d only, no ẋ_d (as the seed did)"
    )
    contact.add_argument(
        "--tracking",
        action="store_true",
        help="also report free-space tracking: 0.5 m in 2 s, both trajectories",
    )
    contact.add_argument("--out", default="runs/contact", help="folder for the figure")
    contact.add_argument(
        "--seed", type=int, default=0, help="seed of the simulated arm's mass errors"
    )
    contact.add_argument("--json", action="store_true", help="print JSON only")

    catch = sub.add_parser(
        "catch",
        help="catch the rolling ping-pong ball (seed §4.2): trials and the catch rate",
        description="Rolls the ball down a randomly pinned board (a new layout and release "
        "per trial, from --seed) while the camera, Image Processing and the Ball World "
        "Model run at the vision's update period and latency, and the arm catches it in "
        "the cup with the chosen strategy, through every process. Reports the catch rate "
        "with its Wilson 95 % interval and the misses by cause.",
        epilog="examples: jtservo catch --trials 100 --seed 0 --json; "
        "jtservo catch --trials 30 --compare; "
        "jtservo catch --trials 10 --camera rendered --plot-trial 3 --video 3",
    )
    catch.add_argument("--trials", type=int, default=20, help="number of trials")
    catch.add_argument("--seed", type=int, default=0, help="seed of the layouts and releases")
    catch.add_argument(
        "--strategy",
        choices=["gain-schedule", "accel-limit", "replan"],
        default="gain-schedule",
        help="the catch strategy (gain-schedule: the seed's)",
    )
    catch.add_argument(
        "--compare", action="store_true", help="run all three strategies on the same trials"
    )
    catch.add_argument(
        "--camera",
        choices=["raster", "rendered"],
        default=None,
        help="raster: the fast mode (no GL); rendered: MuJoCo's offscreen renderer "
        "(default: the vision file's, raster)",
    )
    catch.add_argument(
        "--vision-period-ms",
        type=_finite("--vision-period-ms"),
        default=None,
        help="new ball position every this, ms (default: the vision file's; seed 66.7)",
    )
    catch.add_argument(
        "--vision-latency-ms",
        type=_finite("--vision-latency-ms"),
        default=None,
        help="first exposure to ball position, ms (default: the vision file's; seed 103)",
    )
    catch.add_argument("--vision", default=None, help="a vision settings file (TOML)")
    catch.add_argument(
        "--dump",
        action="store_true",
        help="after each catch, tip the ball into the chute and return to the start",
    )
    catch.add_argument("--layout", default=None, help="a pin layout file instead of random ones")
    catch.add_argument("--catch-file", default=None, help="a catch plan (default: catch.toml)")
    catch.add_argument("--config", default="seed", help="process preset or TOML file")
    catch.add_argument("--workers", type=int, default=None, help="parallel trials (default 2)")
    catch.add_argument("--plot-trial", type=int, default=None, help="draw this trial's paths")
    catch.add_argument("--video", type=int, default=None, help="write an MP4 of this trial")
    catch.add_argument("--out", default="runs/catch", help="folder for figures and video")
    catch.add_argument("--json", action="store_true", help="print JSON only")
    return parser


def run_catch_cmd(args: argparse.Namespace) -> dict[str, Any]:
    """Ball-catching trials (seed §4.2): the catch rate and the misses by cause."""
    from dataclasses import replace

    from jtservo.experiments.catch import CatchSettings, run_catch, run_trial, trial_layout
    from jtservo.primitive.catch import STRATEGIES

    if not 1 <= args.trials <= 10000:
        raise JtservoError("--trials: must be 1 to 10000")
    if args.seed < 0:
        raise JtservoError("--seed: must be ≥ 0")
    if args.workers is not None and not 1 <= args.workers <= 64:
        raise JtservoError("--workers: must be 1 to 64")
    for opt in ("plot_trial", "video"):
        k = getattr(args, opt)
        if k is not None and not 0 <= k < args.trials:
            raise JtservoError(
                f"--{opt.replace('_', '-')}: must be a trial index, 0 to {args.trials - 1}"
            )
    for opt in ("layout", "vision", "catch_file"):
        f = getattr(args, opt)
        if f is not None and not Path(f).is_file():
            raise JtservoError(f"--{opt.replace('_', '-')}: no file {f}")
    base = CatchSettings(
        strategy=args.strategy,
        config=args.config,
        camera=args.camera,
        vision_period_s=None if args.vision_period_ms is None else args.vision_period_ms * 1e-3,
        vision_latency_s=None if args.vision_latency_ms is None else args.vision_latency_ms * 1e-3,
        vision_file=args.vision,
        dump=args.dump,
        layout_file=args.layout,
        catch_file=args.catch_file,
    )
    base.system_config()  # a bad config, vision or catch file fails here, before any trial
    out = _out_dir(args.out)
    strategies = list(STRATEGIES) if args.compare else [args.strategy]

    def progress(label: str) -> Callable[[int, int], None] | None:
        if args.json:
            return None

        def show(done: int, total: int) -> None:
            print(f"  {label}: trial {done} / {total}", file=sys.stderr, flush=True)

        return show

    reports = []
    for strategy in strategies:
        settings = replace(base, strategy=strategy)
        rep = run_catch(settings, args.trials, args.seed, args.workers, progress(strategy))
        reports.append(rep)
    result: dict[str, Any] = dict(reports[0]) if len(reports) == 1 else {"strategies": reports}
    from jtservo.figures.catch import catch_paths, catch_summary
    from jtservo.sim.board import BoardScene

    figures = [str(catch_summary(reports, out / "catch_outcomes.png"))]
    for k in sorted({args.plot_trial, args.video} - {None}):
        # Run again with its paths (and its video): a trial is a function of its seed.
        video = str(out / f"catch_trial{k}_{base.strategy}.mp4") if k == args.video else None
        tr = run_trial(replace(base, record_paths=True, video_file=video), args.seed, k)
        assert tr.paths is not None
        fig = catch_paths(
            tr.paths,
            BoardScene(pins=trial_layout(base, args.seed, k)),
            out / f"catch_trial{k}_{base.strategy}.png",
            title=f"trial {k} (seed {args.seed}), {base.strategy}: {tr.outcome}",
        )
        figures.append(str(fig))
        if video is not None:
            figures.append(video)
    result["figures"] = figures
    return result


def _print_catch(s: dict[str, Any]) -> None:
    reports = s["strategies"] if "strategies" in s else [s]
    first = reports[0]
    print()
    print(
        f"jtservo catch: {first['trials']} trials, vision every {first['vision_period_ms']:.1f} "
        f"ms with {first['vision_latency_ms']:.0f} ms latency, {first['camera']} camera "
        "(seed: about 80 % caught)"
    )
    print(f"  {'strategy':15s} {'caught':>8s} {'rate':>7s} {'95 % interval':>16s}   misses")
    for r in reports:
        lo, hi = r["ci95"]
        miss = ", ".join(f"{k} {v}" for k, v in r["misses"].items() if v) or "none"
        rate = "-" if r["catch_rate"] is None else f"{100 * r['catch_rate']:.1f}%"
        print(
            f"  {r['strategy']:15s} {r['caught']:4d}/{r['trials']:<3d} "
            f"{rate:>7s}   {100 * lo:5.1f}–{100 * hi:5.1f} %   {miss}"
        )
    for r in reports:
        if "dumped" in r:
            print(
                f"  {r['strategy']}: after {r['caught']} catches, {r['dumped']} balls back in "
                f"play through the chute, the arm back first {r['back_before_ball']} times"
            )
        if r.get("no_exit"):
            print(f"  ({r['strategy']}: {r['no_exit']} balls stuck on the board, not counted)")
    rtf = first["real_time_factor"]
    print(
        f"  real-time factor {'-' if rtf is None else f'{rtf:.2f}'} (simulated / wall time "
        f"per trial), {first['workers']} worker(s), {first['wall_s']:.0f} s in all"
    )
    for f in s.get("figures", []):
        print(f"  figure: {f}")


def _print_run(s: dict[str, Any]) -> None:
    (_print_task if "steps" in s else _print_hold)(s)


#: Each command: what it runs, and how its summary is printed without --json.
_COMMANDS: dict[
    str, tuple[Callable[[argparse.Namespace], dict[str, Any]], Callable[[dict[str, Any]], None]]
] = {
    "demo": (run_demo, _print_demo),
    "timing": (run_timing, _print_timing),
    "run": (run_hold, _print_run),
    "contact": (run_contact_cmd, _print_contact),
    "catch": (run_catch_cmd, _print_catch),
}


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM (a CI timeout, systemd) stops like Ctrl-C: in order


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for bad input, without a traceback)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command in ("timing", "run") and not (0.1 <= args.duration <= 600.0):
            raise JtservoError("--duration: must be between 0.1 and 600 s")
        if args.command == "contact" and not (0.0 <= args.slide <= 0.25):
            raise JtservoError("--slide: must be between 0 and 0.25 m (the sensor plate)")
        if args.command in _COMMANDS:
            run, show = _COMMANDS[args.command]
            summary = run(args)
            if args.json:
                print(json.dumps(summary, indent=2))
            else:
                show(summary)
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
