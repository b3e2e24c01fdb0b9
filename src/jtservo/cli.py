"""The jtservo command line (Typer).

Every command prints a readable summary, or JSON with ``--json``; shows its progress on
stderr; writes a run record (``run.mcap`` in its ``--out`` folder) and draws its
figures from that record, as ``jtservo plot`` would. Bad input exits 2 with one line
naming what is wrong; a run that fails exits 1; Ctrl-C brings the arm to a safe hold,
writes the record and exits 130.

Example:
    jtservo demo                      # the main job: the paper's results beside its numbers
    jtservo timing --json             # Table 1 and the around-the-loop time
    jtservo plot runs/demo/run.mcap --out figs
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from jtservo.exceptions import InvalidInputError, JtservoError
from jtservo.primitive.codes import Strategy, Trajectory
from jtservo.rcs.supervisor import StartMethod
from jtservo.sensory.settings import Camera
from jtservo.workcell.scenes import SceneName

EXIT_BAD_INPUT = 2
EXIT_FAILURE = 1  # the run itself failed (a child process died, a start timed out)
EXIT_INTERRUPTED = 130


class OptionError(JtservoError):
    """A command-line option is out of its range (exit 2)."""


app = typer.Typer(
    name="jtservo",
    help="The NIST Jacobian-transpose servo on a simulated Robotics Research K-1607.",
    no_args_is_help=True,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish)
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from jtservo import __version__

        print(f"jtservo {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="print the version, exit"
        ),
    ] = False,
) -> None:
    """The NIST Jacobian-transpose servo on a simulated Robotics Research K-1607."""


#: The argv of the command being run (kept in its record).
_ARGV: list[str] = []

JsonOpt = Annotated[bool, typer.Option("--json", help="print JSON only (no progress)")]
ViewerOpt = Annotated[
    bool,
    typer.Option("--viewer", help="show the arm live in MuJoCo's viewer, paced to real time"),
]


def _live(viewer: bool, remote: bool = False) -> None:
    """``--viewer``: every episode shows its arm (checked before anything runs);
    ``remote``: the arm is a running system's, elsewhere (``--connect``)."""
    if not viewer:
        return
    if remote:
        raise OptionError(
            "--viewer: not with --connect (the arm is the running system's: start that "
            "one with --viewer)"
        )
    from jtservo.experiments.runner import show_live
    from jtservo.sim.viewer import ViewerUnavailableError, check_display

    try:
        check_display()
    except ViewerUnavailableError as exc:
        raise OptionError(str(exc)) from None
    show_live()


# -- shared pieces ---------------------------------------------------------------------


def _examples(*lines: str) -> str:
    """A command's examples, one per line, for its ``--help``."""
    return "**Examples**\n\n" + "\n\n".join(f"`{line}`" for line in lines)


def _finite(name: str, value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        raise OptionError(f"{name}: must be a finite number, got {value}")
    return value


def _out_dir(path: Path) -> Path:
    """The ``--out`` folder, created now: an unwritable one fails before any simulation."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OptionError(f"--out: cannot create {path} ({exc.strerror})") from None
    return path


class _Progress:
    """Rich progress bars on stderr, one per stage (nothing with --json). A stage's bar
    appears at its first update, so input refused before anything ran prints none."""

    def __init__(self, enabled: bool) -> None:
        self.bar: Any = None
        self.started = False
        if enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description:38s}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=False,
            )

    def __enter__(self) -> _Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.started:
            self.bar.stop()

    def stage(self, label: str, unit_scale: float = 1.0) -> Callable[[float, float], None] | None:
        """A (done, total) callback for one stage (``unit_scale``: e.g. 100 for 0.01 s)."""
        if self.bar is None:
            return None
        task: list[Any] = []

        def show(done: float, total: float) -> None:
            if not self.started:
                self.bar.start()
                self.started = True
            if not task:
                task.append(self.bar.add_task(label, total=None))
            self.bar.update(
                task[0], completed=round(done * unit_scale), total=round(total * unit_scale)
            )

        return show


#: A run refused by a check before it moved has simulated at most its first feedback.
_REFUSED_WITHIN_S = 0.2


@contextmanager
def _recorded(command: str, out: Path) -> Iterator[Any]:
    """The command's run record: written whatever happens (Ctrl-C, a failure), except
    when bad input refused the run before it moved; an earlier record stays then."""
    from jtservo.record.folder import FolderBusyError, FolderLock
    from jtservo.record.system import RunRecord

    target = out / "run.mcap"
    if target.exists() and not target.is_file():  # the record could not take its name
        raise OptionError(f"--out: {target} exists and is not a file (give another --out)")
    # One run at a time in a folder: a second is refused before it touches anything.
    lock = FolderLock(out)
    try:
        lock.acquire()
    except FolderBusyError as exc:
        raise OptionError(f"--out: {exc} (wait for it, or give another --out)") from None
    try:
        rec = RunRecord(target, command, _ARGV)
        try:
            yield rec
        except KeyboardInterrupt:
            if not rec.closed:
                rec.result({"interrupted": True})
                try:
                    rec.close()
                except KeyboardInterrupt:  # a second Ctrl-C: the file is whole anyway
                    pass
            _say_interrupted(f"the arm held, record written to {rec.path}")
            raise
        except InvalidInputError:
            if rec.simulated_s <= _REFUSED_WITHIN_S:
                rec.discard()
            else:
                rec.close()
            raise
        except BaseException:
            rec.close()
            raise
        else:
            rec.close()
    finally:
        lock.release()


_interrupt_said = False


def _say_interrupted(detail: str = "") -> None:
    global _interrupt_said
    if not _interrupt_said:
        print(f"jtservo: interrupted{'; ' + detail if detail else ''}", file=sys.stderr)
        _interrupt_said = True


def _finish(
    rec: Any,
    result: Any,
    out: Path,
    progress: _Progress,
    figures: bool = True,
    **plot: Any,
) -> dict[str, Any]:
    """Closes the record with the result's summary, and draws the figures from it (a
    record with no simulation in it has none); returns the summary."""
    from jtservo.experiments.runner import summary_of
    from jtservo.figures.replay import plot_record

    summary = summary_of(result)
    rec.result(summary)
    rec.close()
    drawn = (
        plot_record(rec.path, out, progress.stage("figures from the record"), workers=None, **plot)
        if figures and rec.segments
        else []
    )
    summary["record"] = str(rec.path)
    summary["figures"] = [str(f) for f in drawn]
    return summary


def _emit(summary: dict[str, Any], as_json: bool, show: Callable[[dict[str, Any]], None]) -> None:
    if as_json:
        from jtservo._json import json_safe

        print(json.dumps(json_safe(summary), indent=2))
    else:
        show(summary)


def _print_outputs(s: dict[str, Any]) -> None:
    if s.get("figures"):
        print(
            f"  figures             {len(s['figures'])} PNG files in {Path(s['figures'][0]).parent}"
        )
    if "record" in s:
        print(f"  record              {s['record']}")


# -- demo --------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo demo",
        "jtservo demo --quick --json",
        "jtservo demo --catches 50 --out runs/demo50",
    )
)
def demo(
    quick: Annotated[bool, typer.Option(help="a small version (three catches), for CI")] = False,
    catches: Annotated[
        int | None, typer.Option(help="ball-catching trials (default 20; 3 with --quick)")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the catch trials")] = 0,
    workers: Annotated[int | None, typer.Option(help="parallel catch trials")] = None,
    out: Annotated[Path, typer.Option(help="run folder: figures and run.mcap")] = Path("runs/demo"),
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """The main job: the paper's two demonstrations beside the paper's numbers.

    On the simulated K-1607, through the eight Servo processes, the two Primitive
    processes and the two vision processes with the seed's timing: the Servo timing
    (Table 1, Figure 3), the table contact (Figures 4 and 5) and a series of ball catches
    (§4.2). Prints the comparison table; writes the figures and one MCAP record.
    """
    _live(viewer)
    from jtservo.experiments.demo import DemoSettings, run_demo

    base = DemoSettings.quick() if quick else DemoSettings()
    if catches is not None and not 1 <= catches <= 1000:
        raise OptionError("--catches: must be 1 to 1000")
    if seed < 0:
        raise OptionError("--seed: must be ≥ 0")
    if workers is not None and not 1 <= workers <= 64:
        raise OptionError("--workers: must be 1 to 64")
    settings = DemoSettings(
        catches=base.catches if catches is None else catches,
        seed=seed,
        timing_s=base.timing_s,
        workers=1 if viewer else workers,  # the viewer shows this process's arm
    )
    out = _out_dir(out)
    wall0 = time.perf_counter()
    with _Progress(not as_json) as pr, _recorded("demo", out) as rec:
        scale = {"catch": 1.0}

        def stage(key: str, label: str) -> Callable[[float, float], None] | None:
            return pr.stage(label, scale.get(key, 100.0))

        result = run_demo(settings, rec, stage)
        summary = _finish(rec, result, out, pr)
    summary["wall_time_s"] = time.perf_counter() - wall0
    _emit(summary, as_json, _print_demo)


def _print_demo(s: dict[str, Any]) -> None:
    print()
    print("jtservo demo: the NIST Jacobian-transpose servo on the simulated K-1607")
    print("(eight Servo, two Primitive and two vision processes, seed timing, lockstep)")
    print()
    print(f"  {'':44s} {'paper':>20s}   this run")
    for row in s["comparison"]:
        print(f"  {row['quantity']:44s} {row['paper']!s:>20s}   {row['this_run']!s}")
    c = s["catch"]
    miss = ", ".join(f"{k} {v}" for k, v in c["misses"].items() if v) or "none"
    print(f"\n  catch misses        {miss}")
    _print_outputs(s)
    print(f"  wall time           {s['wall_time_s']:.0f} s")


# -- timing -------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo timing --json",
        "jtservo timing --config fast",
        "jtservo timing --config my_allocation.toml --out runs/timing",
    )
)
def timing(
    config: Annotated[
        str,
        typer.Option(help="preset (seed, measured, fast, realtime, realtime-1khz) or a TOML file"),
    ] = "seed",
    duration: Annotated[float, typer.Option(help="simulated seconds, 0.1 to 600")] = 1.0,
    out: Annotated[Path, typer.Option(help="run folder: figures and run.mcap")] = Path(
        "runs/timing"
    ),
    no_figures: Annotated[bool, typer.Option(help="record only, no PNG figures")] = False,
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """The Servo processes' execution times and around-the-loop time (Table 1, Figure 3).

    Runs the Servo Level's processes in lockstep holding the ready pose, and reports each
    process's execution time and the around-the-loop time measured from the trace
    (feedback sample to the torque computed from it reaching the plant).
    """
    _live(viewer)
    from jtservo.experiments.timing import lockstep_timing
    from jtservo.system import SystemConfig

    _check_duration(duration)
    cfg = SystemConfig.load(config)
    out = _out_dir(out)
    with _Progress(not as_json) as pr, _recorded("timing", out) as rec:
        s = lockstep_timing(cfg, duration, progress=pr.stage("simulated s", 100), record=rec)
        summary = _finish(rec, s, out, pr, figures=not no_figures)
    _emit(summary, as_json, _print_timing)
    _check_held(summary)


def _check_duration(duration: float) -> None:
    _finite("--duration", duration)
    if not 0.1 <= duration <= 600.0:
        raise OptionError("--duration: must be between 0.1 and 600 s")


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
    _print_outputs(s)


# -- run ----------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo run free_space",
        "jtservo run table_contact --scene table",
        "jtservo run my_task.toml",
        "jtservo run --realtime --duration 10 --json",
        "jtservo run --scene board --duration 6",
        "jtservo run --realtime --scene board --duration 10",
        "jtservo run --realtime --deployment loopback --duration 10",
        "jtservo run free_space --connect tcp/127.0.0.1:7470 "
        "--credentials runs/run/credentials/operator.toml",
    )
)
def run(
    taskfile: Annotated[
        Path | None,
        typer.Argument(
            help="a TOML task file of motions and dwells, or a packaged one: free_space, "
            "table_contact"
        ),
    ] = None,
    scene: Annotated[SceneName, typer.Option(help="what is around the arm")] = SceneName.NONE,
    realtime: Annotated[bool, typer.Option(help="OS processes on the wall clock")] = False,
    config: Annotated[
        str | None, typer.Option(help="preset or TOML file (default: realtime, or seed)")
    ] = None,
    duration: Annotated[float, typer.Option(help="hold duration without a task, s")] = 10.0,
    start_method: Annotated[StartMethod, typer.Option(help="real time")] = StartMethod.SPAWN,
    deployment: Annotated[
        str | None,
        typer.Option(
            help="real time on a deployment's nodes over Zenoh: 'loopback' or a TOML file"
        ),
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option(help="with --deployment: an endpoint the operator also listens on"),
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(help="run the task file on a running deployment: its --listen endpoint"),
    ] = None,
    credentials: Annotated[
        Path | None, typer.Option(help="with --connect: the operator's credentials file")
    ] = None,
    out: Annotated[Path, typer.Option(help="run folder: figures and run.mcap")] = Path("runs/run"),
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """Runs a task file of Primitive motions, or holds the ready pose, through the processes.

    A task file is checked whole before anything moves (reach, gains, objects). Without
    one, the arm holds the ready pose in world mode with the seed's free-space gains. With
    --realtime each processor and the plant are OS processes on shared memory. With
    --scene board the board's camera, Image Processing and the Ball World Model run
    too, and a ball rolls down the board every 3 s. With --deployment the boards run on
    the deployment's nodes (each its own OS process and Zenoh session; the embedded
    default is 'loopback', three nodes on this machine), and the report adds the
    transport, the nodes and each link's latency.
    """
    _live(viewer, connect is not None)
    from jtservo.experiments.timing import lockstep_timing, realtime_hold
    from jtservo.system import SystemConfig
    from jtservo.system.deployment import Deployment

    _check_duration(duration)
    if connect:
        if taskfile is None:
            raise OptionError("--connect: needs a task file (a remote operator runs motions)")
        from jtservo.primitive.task import Task

        summary = _remote_task(
            Task.load(taskfile), tuple(_endpoints(connect)), credentials, deployment or "loopback"
        )
        _emit(summary, as_json, _print_task)
        return
    if credentials is not None:
        raise OptionError("--credentials: only with --connect")
    dep = None
    if deployment is not None:
        dep = Deployment.load(deployment)
        realtime = True
        config = config or dep.config
    endpoints = tuple(_endpoints(listen or []))
    out = _out_dir(out)
    with _Progress(not as_json) as pr, _recorded("run", out) as rec:
        s: Any
        if taskfile is not None:
            from jtservo.experiments.task import run_task

            s = run_task(
                taskfile,
                config or ("realtime" if realtime else "seed"),
                scene.value,
                realtime,
                start_method.value,
                progress=pr.stage("task, simulated s", 100),
                record=rec,
                deployment=dep,
                listen=endpoints,
            )
        elif realtime:
            cfg = SystemConfig.load(config or "realtime")
            s = realtime_hold(
                cfg,
                duration,
                start_method.value,
                progress=pr.stage("real time, s", 100),
                record=rec,
                scene=scene.value,
                deployment=dep,
                listen=endpoints,
            )
        else:
            cfg = SystemConfig.load(config or "seed")
            s = lockstep_timing(
                cfg,
                duration,
                progress=pr.stage("simulated s", 100),
                record=rec,
                scene=scene.value,
            )
        summary = _finish(rec, s, out, pr)
    _emit(summary, as_json, _print_run)
    if taskfile is None:
        _check_held(summary)


def _check_held(summary: dict[str, Any]) -> None:
    """A hold that never held is a failure, said so (exit 1), not a success.

    Raises:
        RunFailedError: no torque reached the arm after the settling time, or the arm
            ended on its brakes (the record is written).
    """
    from jtservo.exceptions import RunFailedError

    ctl = summary.get("controller") or {}
    why = ctl.get("hold_reason") or summary.get("execution_fault") or "Execution held it"
    if summary.get("abandoned_switches"):
        why += (
            f"; the Job Assigner abandoned {summary['abandoned_switches']} mode switch(es): "
            "a process the mode needs gave no output within max_switch_s"
        )
    if summary.get("starved"):
        starved = ", ".join(f"{p} ({n})" for p, n in summary["starved"].items())
        why += f"; starved of CPU: {starved} (the host is too slow for this CPU plan)"
    if summary.get("around_the_loop_ms") is None:
        raise RunFailedError(
            f"no torque reached the arm after the settling time: it sat on its brakes ({why})"
        )
    if summary.get("braked_at_end"):
        raise RunFailedError(f"the arm ended the hold on its brakes ({why})")


def _endpoints(values: list[str]) -> Iterator[str]:
    """Zenoh endpoints from the command line, checked."""
    for v in values:
        if not re.fullmatch(r"(tcp|udp|tls|quic)/\S+:\d{1,5}", v):
            raise OptionError(
                f"--listen: {v!r} is not a Zenoh endpoint such as 'tcp/192.168.1.10:7460'"
            )
        yield v


@app.command(
    epilog=_examples(
        "jtservo node --deployment my_hosts.toml --node world --credentials world.toml",
    )
)
def node(
    deployment: Annotated[str, typer.Option(help="'loopback' or a deployment TOML file")],
    node: Annotated[str, typer.Option(help="the node of the deployment to run here")],
    credentials: Annotated[
        Path,
        typer.Option(help="the node's credentials file (from the run's <out>/credentials/)"),
    ],
    idle_timeout: Annotated[
        float, typer.Option(help="exit if no run comes within this many s")
    ] = 600.0,
) -> None:
    """Runs one node of a deployment on this host for one run: its boards on this
    host's shared memory, Zenoh to the other nodes, authenticated with its credentials
    and under the deployment's access-control list. Start it while `jtservo run
    --realtime --deployment FILE` waits for it on the operator's host (that run makes
    the credentials, in its --out folder's credentials/); it exits after the run.
    """
    from jtservo.rcs.network import Credentials
    from jtservo.system.deployment import Deployment
    from jtservo.system.node import serve

    if not (math.isfinite(idle_timeout) and 0 < idle_timeout <= 86400):
        raise OptionError(f"--idle-timeout: {idle_timeout} s, allowed more than 0 to 86400 s")
    dep = Deployment.load(deployment)
    dep.node(node)  # a bad name: exit 2 before anything opens
    creds = Credentials.load(credentials)
    if creds.user != node:
        raise OptionError(f"--credentials: {credentials} is user '{creds.user}', not '{node}'")
    raise typer.Exit(serve(dep, node, creds, idle_timeout))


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
    _print_outputs(s)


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
        top = s.get("around_the_loop_max_ms")
        most = f", max {top:.2f} ms" if top is not None else ""
        print(f"  around the loop     p50 {p50:.2f} ms, p99 {p99:.2f} ms{most}")
    over = {k: v for k, v in s.get("overruns", {}).items() if v}
    print(f"  overruns            {over if over else 'none'}")
    iface = s.get("interface")
    if iface:
        print(
            f"  torque interface    {iface['late_ticks']} late tick(s), "
            f"{iface['late_exchanges']} exchange(s) a tick late, "
            f"watchdog {'tripped' if iface['watchdog'] else 'never'}"
        )
    rt = s.get("realtime")
    if rt and rt.get("hardening"):
        fifo = {n: h.get("fifo") for n, h in rt["hardening"].items() if h.get("fifo")}
        print(f"  hardening           SCHED_FIFO {fifo if fifo else 'none'}")
        if rt.get("refused"):
            print(f"  refused by the OS   {rt['refused']}")
    for name, j in s.get("jitter", {}).items():
        print(f"  jitter {name:22s} p50 {j['p50_ms']:.3f} ms, p99 {j['p99_ms']:.3f} ms")
    if "controller" in s:
        c = s["controller"]
        print(f"  controller          {c['state']} ({c['hold_reason']})")
    if "vision" in s:
        v = s["vision"]
        period, p50, p99 = v["update_period_ms"], v["latency_p50_ms"], v["latency_p99_ms"]
        print(
            f"  vision              {v['camera_pairs']} image pairs, {v['ball_positions']} ball "
            f"positions from {v['ball_releases']} rolls"
        )
        if period is not None:
            print(
                f"  vision timing       a position every {period:.1f} ms, "
                f"{p50:.1f} ms (p99 {p99:.1f} ms) after the first exposure (seed: 66.7, 103)"
            )
    if s.get("execution_fault", "none") != "none":
        print(f"  execution fault     {s['execution_fault']}")
    for proc, n in (s.get("starved") or {}).items():
        print(f"  starved of CPU      {proc}: {n}")
    if s.get("network"):
        _print_network(s["network"])
    _print_outputs(s)


def _print_network(n: dict[str, Any]) -> None:
    print(f"  transport           {n['transport']}, deployment '{n['deployment']}'")
    for node in n["nodes"]:
        print(
            f"  node {node['name']:14s} pid {node['pid']}, boards {', '.join(node['boards'])}; "
            f"clock {node['clock_offset_ms']:+.3f} ms (± {node['clock_offset_error_ms']:.3f})"
        )
    for link, v in n["links"].items():
        if v["received"] and v["p50_ms"] is not None:
            print(
                f"  link {link:34s} p50 {v['p50_ms']:.2f} ms, p99 {v['p99_ms']:.2f} ms, "
                f"max {v['max_ms']:.2f} ms"
            )
    for lost in n.get("lost_nodes", []):
        print(f"  lost node           {lost['node']} at {lost['t_s']:.3f} s ({lost['why']})")


def _print_run(s: dict[str, Any]) -> None:
    (_print_task if "steps" in s else _print_hold)(s)


# -- move ---------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo move --offset 0 0.1 0 --duration 1.5",
        "jtservo move --to 0.5 0.2 0.9 --quat 0 1 0 0 --trajectory quintic",
        "jtservo move --joints-deg 10 -30 0 -50 0 -100 0 --gains joint_high",
        "jtservo move --offset 0 0 -0.2 --gains table --scene table --duration 4",
    )
)
def move(
    to: Annotated[
        tuple[float, float, float] | None,
        typer.Option(help="goal tool position, world, m", metavar="X Y Z"),
    ] = None,
    offset: Annotated[
        tuple[float, float, float] | None,
        typer.Option(help="goal relative to the start, world, m", metavar="DX DY DZ"),
    ] = None,
    quat: Annotated[
        tuple[float, float, float, float] | None,
        typer.Option(
            help="goal orientation, world, (w, x, y, z) (default: keep)", metavar="W X Y Z"
        ),
    ] = None,
    joints_deg: Annotated[
        tuple[float, float, float, float, float, float, float] | None,
        typer.Option(help="a joint-space move to these angles, deg", metavar="Q1 .. Q7"),
    ] = None,
    duration: Annotated[float, typer.Option(help="execution time, s")] = 2.0,
    trajectory: Annotated[
        Trajectory | None, typer.Option(help="trajectory shape (default: the planning file's)")
    ] = None,
    gains: Annotated[
        str | None,
        typer.Option(
            help="a gains object of the gains file: the contact object of a Cartesian move "
            "(free_space, table), or the joint gains (joint_high)"
        ),
    ] = None,
    scene: Annotated[SceneName, typer.Option(help="what is around the arm")] = SceneName.NONE,
    config: Annotated[str, typer.Option(help="process preset or TOML file")] = "seed",
    connect: Annotated[
        list[str] | None,
        typer.Option(help="command a running deployment: its operator's --listen endpoint"),
    ] = None,
    credentials: Annotated[
        Path | None,
        typer.Option(help="with --connect: the operator's credentials file"),
    ] = None,
    deployment: Annotated[
        str, typer.Option(help="with --connect: the running deployment ('loopback' or a file)")
    ] = "loopback",
    out: Annotated[Path, typer.Option(help="run folder: figures and run.mcap")] = Path("runs/move"),
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """One Cartesian or joint move from the ready pose, through every process.

    Give exactly one of --to, --offset or --joints-deg. The move is checked (reach,
    gains, the goal's numbers) before anything moves. With --connect and --credentials
    it commands a deployment running elsewhere (started with `jtservo run --realtime
    --deployment D --listen ENDPOINT`) from the arm's pose there, waits for the motion
    to end, and leaves the record to the running system.
    """
    _live(viewer, connect is not None)  # remote: the arm is on the running system
    from jtservo.experiments.task import run_task
    from jtservo.primitive.task import Task

    given = [k for k, v in (("--to", to), ("--offset", offset), ("--joints-deg", joints_deg)) if v]
    if len(given) != 1:
        raise OptionError("move: give exactly one of --to, --offset, --joints-deg")
    if joints_deg is not None and quat is not None:
        raise OptionError("--quat: only with --to or --offset (a Cartesian move)")
    step: dict[str, Any] = {"duration_s": duration}
    if joints_deg is not None:
        step.update(type="joint", q_deg=list(joints_deg))
        if gains is not None:
            step["gains"] = gains
    else:
        step["type"] = "move"
        if to is not None:
            step["position"] = list(to)
        else:
            step["offset"] = list(offset or ())
        if quat is not None:
            step["quaternion"] = list(quat)
        if gains is not None and gains != "free_space":
            step["contact"] = gains
    if trajectory is not None:
        step["trajectory"] = trajectory.value
    # A goal's position problems are the option's that set it (a joint goal's too).
    named = {**_MOVE_OPTIONS, "step[0].position": given[0], "step[0].q_goal": "--joints-deg"}
    if connect:
        with _options_named(named):
            task = Task.from_table({"name": "move", "step": [step]}, "command line")
        _emit(
            _remote_task(task, tuple(_endpoints(connect)), credentials, deployment),
            as_json,
            _print_task,
        )
        return
    if credentials is not None:
        raise OptionError("--credentials: only with --connect")
    out = _out_dir(out)
    with _options_named(named):
        task = Task.from_table({"name": "move", "step": [step]}, "command line")
        with _Progress(not as_json) as pr, _recorded("move", out) as rec:
            s = run_task(
                task,
                config,
                scene.value,
                progress=pr.stage("move, simulated s", 100),
                record=rec,
                kind="move",
            )
            summary = _finish(rec, s, out, pr)
    _emit(summary, as_json, _print_task)


def _remote_task(
    task: Any, connect: tuple[str, ...], credentials: Path | None, deployment: str
) -> dict[str, Any]:
    """A task (a move, a task file) run on a deployment running elsewhere (`--connect`)."""
    from jtservo.experiments.runner import summary_of
    from jtservo.experiments.task import run_remote_task
    from jtservo.rcs.network import Credentials
    from jtservo.system.deployment import Deployment
    from jtservo.system.remote import RemoteOperator

    if credentials is None:
        raise OptionError("--credentials: needed with --connect (the operator's file)")
    dep = Deployment.load(deployment)
    system = RemoteOperator(dep, connect, Credentials.load(credentials))
    system.start()
    try:
        summary = summary_of(run_remote_task(task, system, kind="task"))
    finally:
        system.close()
    summary.update(record="kept by the running system", figures=[])
    return summary


@app.command(
    epilog=_examples(
        "jtservo reset --connect tcp/127.0.0.1:7470 "
        "--credentials runs/run/credentials/operator.toml",
    )
)
def reset(
    connect: Annotated[
        list[str], typer.Option(help="the running deployment's operator --listen endpoint")
    ],
    credentials: Annotated[Path, typer.Option(help="the operator's credentials file")],
    deployment: Annotated[
        str, typer.Option(help="the running deployment ('loopback' or a file)")
    ] = "loopback",
    timeout: Annotated[float, typer.Option(help="how long to wait for Execution, s")] = 2.0,
    as_json: JsonOpt = False,
) -> None:
    """Clears a fault latch of a running deployment (started with `jtservo run
    --realtime --deployment D --listen ENDPOINT`): once the fault's cause is gone
    (fresh feedback, live processes, a valid command), Execution resumes from the
    float-mode torque and the controller releases the brakes; exits 0. With the cause
    still there the reset is refused: exit 1, the fault named. Nothing latched: exit 0,
    nothing changes.
    """
    from jtservo.primitive.runner import Operator
    from jtservo.rcs.network import Credentials
    from jtservo.system.deployment import Deployment
    from jtservo.system.remote import RemoteOperator

    if not 0.1 <= timeout <= 60.0:
        raise OptionError(f"--timeout: {timeout} s, allowed 0.1 to 60 s")
    dep = Deployment.load(deployment)
    system = RemoteOperator(dep, tuple(_endpoints(connect)), Credentials.load(credentials))
    system.start()
    try:
        t = Operator(system).reset(timeout)
    finally:
        system.close()
    summary = {"reset": "taken", "t_s": t}
    _emit(summary, as_json, lambda x: print(f"jtservo: reset taken at {x['t_s']:.3f} s"))


#: The task-file keys a `move` builds, by the option they came from.
_MOVE_OPTIONS = {
    "step[0].position": "--to",
    "step[0].offset": "--offset",
    "step[0].quaternion": "--quat",
    "step[0].q_deg": "--joints-deg",
    "step[0].q_goal": "--joints-deg",
    "step[0].q": "--joints-deg",
    "step[0].duration_s": "--duration",
    "step[0].contact": "--gains",
    "step[0].gains": "--gains",
    "step[0].trajectory": "--trajectory",
}


@contextmanager
def _options_named(options: dict[str, str]) -> Iterator[None]:
    """Bad input in what an option built is reported as the option's, with the key."""
    try:
        yield
    except InvalidInputError as exc:
        key = next(
            (k for k in sorted(options, key=len, reverse=True) if exc.field.startswith(k)), None
        )
        if key is None:
            raise
        raise OptionError(
            f"{options[key]} ({exc.field}): {exc.problem} (allowed: {exc.allowed})"
        ) from None


# -- contact ------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo contact",
        "jtservo contact --json",
        "jtservo contact --slide 0.2 --tracking",
    )
)
def contact(
    config: Annotated[str, typer.Option(help="process preset or TOML file")] = "seed",
    slide: Annotated[float, typer.Option(help="also slide this far along y on the table, m")] = 0.0,
    position_only: Annotated[
        bool, typer.Option(help="send x_d only, no ẋ_d (as the seed did)")
    ] = False,
    tracking: Annotated[
        bool, typer.Option(help="also report free-space tracking: 0.5 m in 2 s, both shapes")
    ] = False,
    seed: Annotated[int, typer.Option(help="seed of the simulated arm's mass errors")] = 0,
    out: Annotated[Path, typer.Option(help="run folder: figures and run.mcap")] = Path(
        "runs/contact"
    ),
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """The table-contact experiment of seed Figures 4 and 5 (and the slide).

    Moves the gripper straight down onto a six-axis force/torque sensor on a stiff table
    with the seed's 'table' gains, to a goal 0.137 m past the surface, dwells and moves
    back up; reports the steady force against Kp_z·d, the impact and the contact delay.
    """
    _live(viewer)
    from dataclasses import replace

    from jtservo.experiments.contact import MAX_SLIDE_M, ContactSettings, run_contact

    _finite("--slide", slide)
    if seed < 0:
        raise OptionError("--seed: must be ≥ 0")
    if not 0.0 <= slide <= MAX_SLIDE_M:
        raise OptionError(f"--slide: must be between 0 and {MAX_SLIDE_M} m (the sensor plate)")
    settings = ContactSettings(
        config=config, slide_m=slide, command_velocity=not position_only, seed=seed
    )
    out = _out_dir(out)
    with _Progress(not as_json) as pr, _recorded("contact", out) as rec:
        s = run_contact(settings, progress=pr.stage("contact, simulated s", 100), record=rec)
        if tracking:
            from jtservo.experiments.tracking import run_tracking

            tracked = tuple(
                run_tracking(t, config=config, record=rec) for t in ("trapezoid", "quintic")
            )
            s = replace(s, free_space_tracking=tracked)
        summary = _finish(rec, s, out, pr)
    _emit(summary, as_json, _print_contact)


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
    _print_outputs(s)


# -- catch --------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo catch --trials 100 --seed 0 --json",
        "jtservo catch --trials 30 --compare",
        "jtservo catch --trials 10 --camera rendered --video 3",
    )
)
def catch(
    trials: Annotated[int, typer.Option(help="number of trials, 1 to 10000")] = 20,
    seed: Annotated[int, typer.Option(help="seed of the layouts and releases")] = 0,
    strategy: Annotated[
        Strategy,
        typer.Option(help="the catch strategy (gain-schedule: the seed's; estimate: beyond it)"),
    ] = Strategy.ESTIMATE,
    compare: Annotated[bool, typer.Option(help="run every strategy on the same trials")] = False,
    camera: Annotated[
        Camera | None,
        typer.Option(
            help="raster: no GL; rendered: MuJoCo's renderer (default: the vision file's)"
        ),
    ] = None,
    vision_period_ms: Annotated[
        float | None, typer.Option(help="new ball position every this, ms (seed 66.7)")
    ] = None,
    vision_latency_ms: Annotated[
        float | None, typer.Option(help="first exposure to ball position, ms (seed 103)")
    ] = None,
    vision: Annotated[
        Path | None,
        typer.Option(help="a vision settings file (TOML), or a packaged one: fast_camera"),
    ] = None,
    dump: Annotated[
        bool, typer.Option(help="after each catch, tip the ball into the chute and return")
    ] = False,
    layout: Annotated[Path | None, typer.Option(help="a pin layout file")] = None,
    catch_file: Annotated[
        Path | None, typer.Option(help="a catch plan (default: catch.toml)")
    ] = None,
    config: Annotated[
        str | None,
        typer.Option(help="process preset or TOML file (default: seed, or realtime)"),
    ] = None,
    realtime: Annotated[
        bool, typer.Option(help="each trial on OS processes on the wall clock, one by one")
    ] = False,
    deployment: Annotated[
        str | None,
        typer.Option(help="real time on a deployment's nodes over Zenoh ('loopback', a file)"),
    ] = None,
    workers: Annotated[int | None, typer.Option(help="parallel trials (default 2)")] = None,
    plot_trial: Annotated[
        int | None, typer.Option(help="also draw this trial's paths (the first 10 always are)")
    ] = None,
    video: Annotated[int | None, typer.Option(help="write an MP4 of this trial")] = None,
    out: Annotated[Path, typer.Option(help="run folder: figures, video and run.mcap")] = Path(
        "runs/catch"
    ),
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """Catch the rolling ping-pong ball (seed §4.2): trials and the catch rate.

    Rolls the ball down a randomly pinned board (a new layout and release per trial)
    while the camera, Image Processing and the Ball World Model run at the vision's
    update period and latency, and the arm catches it in the cup, through every process.
    Reports the catch rate with its Wilson 95 % interval and the misses by cause.
    With --realtime (or --deployment, the vision on its own node: frames cross Zenoh)
    the trials run one by one on the wall clock, judged in the plant's process; the
    vision's latency is then the host's, not the modelled one.
    """
    _live(viewer)
    from dataclasses import replace

    from jtservo.experiments.catch import CatchSettings, run_catch, run_catch_realtime, run_trial
    from jtservo.primitive.catch import STRATEGIES
    from jtservo.system.deployment import Deployment

    dep = Deployment.load(deployment) if deployment is not None else None
    realtime = realtime or dep is not None
    if realtime and (dump or video is not None or plot_trial is not None):
        raise OptionError("--dump, --video and --plot-trial: lockstep only, not with --realtime")
    config = config or ("realtime" if realtime else "seed")

    _finite("--vision-period-ms", vision_period_ms)
    _finite("--vision-latency-ms", vision_latency_ms)
    if not 1 <= trials <= 10000:
        raise OptionError("--trials: must be 1 to 10000")
    if seed < 0:
        raise OptionError("--seed: must be ≥ 0")
    if workers is not None and not 1 <= workers <= 64:
        raise OptionError("--workers: must be 1 to 64")
    for opt, k in (("--plot-trial", plot_trial), ("--video", video)):
        if k is not None and not 0 <= k < trials:
            raise OptionError(f"{opt}: must be a trial index, 0 to {trials - 1}")
    if video is not None:
        import importlib.util

        if importlib.util.find_spec("imageio_ffmpeg") is None:  # before any trial runs
            raise OptionError(
                "--video: needs imageio-ffmpeg, which is not installed "
                "(pip install 'jtservo[video]')"
            )
    for opt, f in (("--layout", layout), ("--catch-file", catch_file)):
        if f is not None and not f.is_file():
            raise OptionError(f"{opt}: no file {f}")
    if vision is not None and not vision.is_file():
        from jtservo.sensory.settings import VisionSettings
        from jtservo.settings import example_file, example_names

        examples = VisionSettings.examples or ("", "")
        packaged = example_file(vision, examples)
        if packaged is None:
            names = ", ".join(example_names(examples))
            raise OptionError(f"--vision: no file {vision}, nor a packaged one ({names})")
        vision = packaged
    named = {
        "vision_period_s": "--vision-period-ms",
        "vision_latency_s": "--vision-latency-ms",
        "update_period_s": "--vision-period-ms",
        "latency_s": "--vision-latency-ms",
    }
    with _options_named(named):
        base = CatchSettings(
            strategy=strategy,
            config=config,
            camera=camera,
            vision_period_s=None if vision_period_ms is None else vision_period_ms * 1e-3,
            vision_latency_s=None if vision_latency_ms is None else vision_latency_ms * 1e-3,
            vision_file=None if vision is None else str(vision),
            dump=dump,
            layout_file=None if layout is None else str(layout),
            catch_file=None if catch_file is None else str(catch_file),
        )
        base.system_config()  # a bad config, vision or catch file fails here, before a trial
    out = _out_dir(out)
    strategies = list(STRATEGIES) if compare else [strategy]
    with _Progress(not as_json) as pr, _recorded("catch", out) as rec:
        for f in (vision, layout, catch_file):
            if f is not None:
                rec.add_file(f.name, f)
        reports = []
        for name in strategies:
            if realtime:
                rep = run_catch_realtime(
                    replace(base, strategy=name),
                    trials,
                    seed,
                    dep,
                    pr.stage(f"{name}, real-time trials"),
                    record=rec,
                )
            else:
                rep = run_catch(
                    replace(base, strategy=name),
                    trials,
                    seed,
                    1 if viewer else workers,  # the viewer shows this process's arm
                    pr.stage(f"{name}, trials"),
                    record=rec,
                )
            reports.append(rep)
        result: dict[str, Any] = (
            reports[0].summary()
            if len(reports) == 1
            else {"strategies": [r.summary() for r in reports]}
        )
        extra = () if plot_trial is None else (plot_trial,)
        summary = _finish(rec, result, out, pr, extra_trials=extra)
    if video is not None:
        # Run again with its video: a trial is a function of its seed.
        path = out / f"catch_trial{video}_{base.strategy}.mp4"
        run_trial(replace(base, video_file=str(path)), seed, video)
        summary["figures"].append(str(path))
    _emit(summary, as_json, _print_catch)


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
        if "back_in_play" in r:
            print(
                f"  {r['strategy']}: after {r['caught']} catches, {r['back_in_play']} balls "
                f"back in play through the chute, the arm back first {r['back_before_ball']} times"
            )
        if r.get("no_exit"):
            print(f"  ({r['strategy']}: {r['no_exit']} balls stuck on the board, not counted)")
    rtf = first["real_time_factor"]
    print(
        f"  real-time factor {'-' if rtf is None else f'{rtf:.2f}'} (simulated / wall time "
        f"per trial), {first['workers']} worker(s), {first['wall_s']:.0f} s in all"
    )
    _print_outputs(s)


# -- teach --------------------------------------------------------------------------------


@app.command(epilog="Examples:  jtservo teach   |   jtservo teach --seed 2 --out runs/teach --json")
def teach(
    seed: Annotated[int, typer.Option(help="the simulated arm's seed")] = 0,
    config: Annotated[str, typer.Option(help="process preset or TOML file")] = "seed",
    out: Annotated[
        Path, typer.Option(help="run folder: board_pose.toml, figures, run.mcap")
    ] = Path("runs/teach"),
    as_json: JsonOpt = False,
    viewer: ViewerOpt = False,
) -> None:
    """Teach the catching board's pose in float mode, recording three points (seed §4.2).

    The arm floats on gravity compensation alone; a simulated hand guides the gripper
    onto three marks on the board; at each, once the arm is still, the joint angles are
    read from common memory and recorded. Writes the fitted pose to board_pose.toml in
    the run folder (use it with `jtservo catch` by copying it over the packaged one).
    """
    _live(viewer)
    from jtservo.experiments.teach import teach_board
    from jtservo.sim.board import BoardScene

    if seed < 0:
        raise OptionError("--seed: must be ≥ 0")
    out = _out_dir(out)
    with _Progress(not as_json) as pr, _recorded("teach", out) as rec:
        res = teach_board(
            BoardScene(), seed=seed, config=config, progress=pr.stage("points"), record=rec
        )
        pose_file = res.write(out / "board_pose.toml")
        s = {"pose_file": str(pose_file), **res.summary()}
        summary = _finish(rec, s, out, pr)
    _emit(summary, as_json, _print_teach)


def _print_teach(s: dict[str, Any]) -> None:
    print()
    print("jtservo teach: the board pose, taught in float mode on three marks")
    for k, v in s.items():
        if k not in ("figures", "record", "points") and not isinstance(v, (dict, list)):
            print(f"  {k:28s} {v}")
    _print_outputs(s)


# -- plot ---------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo plot runs/demo/run.mcap --out figs",
        "jtservo plot runs/catch/run.mcap --out figs --catch-paths 100",
    )
)
def plot(
    record: Annotated[Path, typer.Argument(help="a run record (.mcap)")],
    out: Annotated[Path, typer.Option(help="folder for the figures")] = Path("runs/plot"),
    catch_paths: Annotated[
        int, typer.Option(help="catch-path figures per strategy (the first trials)")
    ] = 10,
    as_json: JsonOpt = False,
) -> None:
    """Draws every figure of a run again, from its MCAP record alone."""
    from jtservo.figures.replay import plot_record

    if not record.is_file():
        raise OptionError(f"RECORD: no file {record}")
    if catch_paths < 0:
        raise OptionError("--catch-paths: must be ≥ 0")
    out = _out_dir(out)
    from jtservo.record.exceptions import RecordError

    damaged: list[int] = []
    with _Progress(not as_json) as pr:
        try:  # past damage: what the whole chunks hold is drawn
            figures = plot_record(
                record,
                out,
                pr.stage("segments"),
                catch_paths=catch_paths,
                damaged=damaged,
                workers=None,
            )
        except RecordError as exc:  # the file given is not a readable run record
            raise OptionError(f"RECORD: {exc}") from None
    summary = {
        "record": str(record),
        "figures": [str(f) for f in figures],
        "damaged_chunks_at_bytes": damaged,
    }

    def show(s: dict[str, Any]) -> None:
        print(f"\njtservo plot: {len(s['figures'])} figures from {s['record']}")
        for f in s["figures"]:
            print(f"  {f}")

    _emit(summary, as_json, show)
    if damaged:
        from jtservo.record.exceptions import RecordError as _RecordError

        where = ", ".join(str(d) for d in damaged)
        raise _RecordError(
            f"{record}: damaged: the chunks at bytes {where} were skipped, and the "
            f"figures drawn without them"
        )


# -- layout -------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo layout --out jtservo_layout.json   # then in Foxglove: Import from file",
    )
)
def layout(
    out: Annotated[Path, typer.Option(help="the layout file to write")] = Path(
        "jtservo_layout.json"
    ),
) -> None:
    """Writes the Foxglove layout for a run record: the arm and its work cell in 3D, the
    board camera, the contact force and the joint torques (open run.mcap in Foxglove,
    then import this layout)."""
    from importlib import resources

    if out.is_dir():
        raise OptionError(f"--out: {out} is a folder, not a file name")
    text = resources.files("jtservo.record").joinpath("data/foxglove_layout.json").read_text()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    print(f"jtservo layout: wrote {out} (Foxglove: Layouts > Import from file)")


# -- ros2-msgs ----------------------------------------------------------------------------


@app.command(
    name="ros2-msgs",
    epilog=_examples(
        "jtservo ros2-msgs --out ~/ros2_ws/src   # then: colcon build --packages-select "
        "jtservo_msgs",
    ),
)
def ros2_msgs(
    out: Annotated[Path, typer.Option(help="the folder the package goes in")] = Path("."),
) -> None:
    """Writes the jtservo_msgs ROS 2 package (the record types of run records as .msg
    files), so that `ros2 bag play` of a run folder publishes the /rcs records too."""
    from jtservo.experiments.catch import CatchSettings
    from jtservo.record.ros2_package import write_ros2_package
    from jtservo.record.system import recorded_schemas
    from jtservo.system import SystemConfig
    from jtservo.system.config import PRESETS

    if out.exists() and not out.is_dir():
        raise OptionError(f"--out: {out} is a file, not a folder")
    configs = [SystemConfig.load(p) for p in PRESETS]
    configs.append(CatchSettings().system_config())  # with the vision's records
    schemas = {s.name: s for c in configs for s in recorded_schemas(c.schemas())}
    root = write_ros2_package(schemas.values(), out)
    n = len(list((root / "msg").glob("*.msg")))
    print(f"jtservo ros2-msgs: wrote {root} ({n} messages; colcon build it in a ROS 2 workspace)")


# -- bench --------------------------------------------------------------------------------


@app.command(
    epilog=_examples(
        "jtservo bench",
        "jtservo bench --samples 2000 --json",
        "jtservo bench --peer  # needs: pip install -e '.[bench]'",
        "jtservo bench --stability --out runs/stability  # 6 to 7 minutes on 2 cores",
        "jtservo bench --stability --quick --lag-zero 10 --lag-pole 20",
    )
)
def bench(
    samples: Annotated[int, typer.Option(help="timed calls per measurement")] = 5000,
    peer: Annotated[
        bool | None,
        typer.Option(
            "--peer/--no-peer", help="compare with the Robotics Toolbox (default: if installed)"
        ),
    ] = None,
    stability: Annotated[
        bool,
        typer.Option(
            "--stability",
            help="instead: the stability map, the largest stable gains against the "
            "around-the-loop time, lag-lead off and on (seed §2, §4.1)",
        ),
    ] = False,
    quick: Annotated[
        bool,
        typer.Option(help="with --stability: a small grid (15 and 6 ms, rotational Kv only)"),
    ] = False,
    lag_zero: Annotated[
        float,
        typer.Option(help="with --stability: the lag-lead's zero τ_z, servo periods, 0 to 20"),
    ] = 0.0,
    lag_pole: Annotated[
        float,
        typer.Option(help="with --stability: the lag-lead's pole τ_p, servo periods, 0 to 20"),
    ] = 0.8,
    out: Annotated[
        Path,
        typer.Option(help="with --stability: folder for the figure, the JSON and the table"),
    ] = Path("runs/stability"),
    as_json: JsonOpt = False,
) -> None:
    """Times one servo cycle (seed eq. 7) and each term beside the seed's Table 1; with
    ``--stability``, maps the largest stable gains against the around-the-loop time."""
    if stability:
        if peer is not None:
            raise OptionError("--peer: not with --stability")
        _bench_stability(quick, lag_zero, lag_pole, out, as_json)
        return
    if quick:
        raise OptionError("--quick: only with --stability")
    from jtservo.bench import run_bench

    if not 10 <= samples <= 1_000_000:
        raise OptionError("--samples: must be 10 to 1000000")
    with _Progress(not as_json) as pr:
        s = run_bench(samples=samples, peer=peer, progress=pr.stage("measurements"))
    _emit(s, as_json, _print_bench)


def _bench_stability(
    quick: bool, lag_zero: float, lag_pole: float, out: Path, as_json: bool
) -> None:
    from jtservo.bench import run_stability
    from jtservo.experiments.stability import QUICK_GRID, Grid, LeadLagRule

    for name, v in (("--lag-zero", lag_zero), ("--lag-pole", lag_pole)):
        _finite(name, v)
        if not 0.0 <= v <= 20.0:
            raise OptionError(f"{name}: {v:g}, allowed 0 to 20 servo periods")
    rule = LeadLagRule(lag_zero, lag_pole)
    base = QUICK_GRID if quick else Grid()
    grid = Grid(base.points, base.axes, base.multipliers, base.duration_s, rule)
    out = _out_dir(out)
    with _Progress(not as_json) as pr:
        doc = run_stability(out, grid=grid, progress=pr.stage("stability map runs"))
    _emit(doc, as_json, _print_stability)


def _print_stability(doc: dict[str, Any]) -> None:
    from jtservo.experiments.stability import format_report

    print(format_report(doc))
    print("  files: " + ", ".join(doc["files"]))


def _print_bench(s: dict[str, Any]) -> None:
    from jtservo.bench import format_report

    print(format_report(s))


# -- entry point --------------------------------------------------------------------------


def _one_line(exc: BaseException | str) -> str:
    return " ".join(str(exc).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code: 0, 1 (the run failed), 2 (bad input, one line,
    no traceback) or 130 (interrupted)."""
    global _ARGV
    from jtservo.rcs import interrupt

    restore = interrupt.install()  # Ctrl-C and SIGTERM: a safe hold, between two instants
    args = list(sys.argv[1:] if argv is None else argv)
    _ARGV = ["jtservo", *args]
    try:
        return _main(args)
    finally:
        restore()


def _main(args: list[str]) -> int:
    global _interrupt_said
    _interrupt_said = False
    try:
        # Without standalone mode Typer raises usage errors, and returns the exit code of
        # an Exit (Ctrl-C becomes Exit(130)) instead of raising it.
        rv = app(args=args, prog_name="jtservo", standalone_mode=False)
        if isinstance(rv, int) and rv:
            if rv == EXIT_INTERRUPTED:
                _say_interrupted()
            return rv
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        _say_interrupted()
        return EXIT_INTERRUPTED
    except typer.TyperException as exc:  # click's usage errors (Typer vendors click)
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            return 0  # a bare `jtservo`: Typer has printed the help
        msg = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        print(f"jtservo: error: {_one_line(msg)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (InvalidInputError, OptionError) as exc:
        print(f"jtservo: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except JtservoError as exc:  # the run itself failed: a dead process, a timeout
        last = str(exc).strip().splitlines()
        tail = f" {last[-1].strip()}" if len(last) > 1 else ""
        print(f"jtservo: failed: {last[0].strip()}{tail}", file=sys.stderr)
        return EXIT_FAILURE
    return 0


if __name__ == "__main__":
    sys.exit(main())
