"""Catching the rolling ping-pong ball (seed §4.2): trials, outcomes and the catch rate.

A trial (:class:`CatchTrial`, an episode of :mod:`jtservo.experiments.runner`): a random
pin layout and a random release (both from the trial's seed), the arm holding the cup
at the start pose (the middle of the goal line), the camera, Image Processing and the
Ball World Model at the configured update period and latency, and a catch motion
through Primitive Planning and Execution with the chosen strategy. The evaluation reads
the simulated truth, never the controller; :mod:`jtservo.experiments.catch_judge`
judges it: caught, or missed by which cause. A ball that never leaves the board (stuck
between pins) is not a trial of the arm: it is counted as ``no exit`` and left out of
the rate.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from typing import Annotated, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from jtservo._json import json_safe
from jtservo.exceptions import InvalidInputError
from jtservo.experiments.catch_judge import CAUSES, CatchJudge, Outcome, wilson
from jtservo.experiments.results import Result
from jtservo.experiments.runner import Episode, Setup, run_episode, run_pool
from jtservo.primitive.buffers import REASONS, STATES
from jtservo.primitive.catch import STRATEGIES, CatchController
from jtservo.primitive.catch_plan import CatchPlan
from jtservo.primitive.codes import MotionState, Strategy
from jtservo.primitive.exceptions import InvalidMotionError, PrimitiveError
from jtservo.primitive.motion import CatchMotion, JointMotion
from jtservo.primitive.pour import ChuteGeometry, PourPlan, plan_pour
from jtservo.primitive.processes import catch_reach, reach_check
from jtservo.primitive.runner import Operator
from jtservo.rcs.store import Store
from jtservo.record.system import PathRecorder, RunRecord
from jtservo.robot import k1607
from jtservo.sensory.board_pose import BoardPose
from jtservo.sensory.processes import board_pose_path, load_calibration
from jtservo.sensory.settings import Camera, VisionSettings
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.settings import Allowed, Flag, Int, OptionalPath, Real, SettingsBase, Text, settings
from jtservo.sim.board import (
    BALL_RADIUS,
    CUP_INNER_DIAMETER,
    DEFAULT_PIN_COUNT,
    DEFAULT_TILT_DEG,
    BallPlacement,
    BoardScene,
    PinLayout,
)
from jtservo.sim.catching import CatchScene
from jtservo.sim.plant import Plant, real_arm
from jtservo.sim.video import VideoRecorder
from jtservo.spatial import quat_from_matrix
from jtservo.system import System, SystemConfig
from jtservo.system.deployment import Deployment
from jtservo.workcell import workcell

Array = NDArray[np.float64]
Progress = Callable[[int, int], None]  # (trials done, trials)


@settings
class CatchSettings(SettingsBase):
    """A catch experiment's settings (defaults: the seed's timing and the default board).

    Attributes:
        strategy: one of :data:`~jtservo.primitive.catch.STRATEGIES`.
        config: the process config (preset or file).
        camera: "raster" (fast, no GL) or "rendered" (MuJoCo's offscreen renderer);
            None: the vision file's (the packaged one: raster).
        vision_period_s, vision_latency_s: the vision's update period and latency, s
            (None: the vision file's; the packaged one has the seed's 66.7 and 103 ms).
        vision_file: the vision's settings (None: the packaged ``vision.toml``).
        tilt_deg: the board's tilt (the default gives a 1 s roll without pins).
        pins: pins per random layout; layout_file: a fixed layout instead.
        hold_s: the arm holds the start pose this long before the release, s.
        roll_timeout_s: a ball not off the board by then is stuck, s.
        settle_s: a catch is the ball inside the cup and resting on its base (no longer
            bouncing; it may roll around the bottom) for this long, s.
        dump: after a catch, dump the ball into the chute and return to the start with
            joint quintics and high-gain joint PD (seed §4.2).
        record_paths: keep the ball and cup paths of each trial (for figures).
        catch_file: the catch plan (None: the packaged ``catch.toml``).
        video_file: write an MP4 of the trial here (``run_trial`` only).
        record_file: record the trial in this MCAP file (``run_trial`` only;
            :func:`run_catch` records each trial in a file of its own and merges them).

    Raises:
        InvalidMotionError: a value out of its range (``field`` names it).
    """

    error = InvalidMotionError
    strategy: Annotated[Strategy, Allowed(", ".join(Strategy))] = Strategy.ESTIMATE
    config: Text = "seed"
    camera: Annotated[Camera | None, Allowed(" or ".join(Camera))] = None
    vision_period_s: Annotated[float | None, Real(0.005, 1.0, "s")] = None
    vision_latency_s: Annotated[float | None, Real(0.001, 2.0, "s")] = None
    vision_file: OptionalPath = None
    tilt_deg: Annotated[float, Real(1.0, 45.0, "deg")] = DEFAULT_TILT_DEG
    pins: Annotated[int, Int(0, 500)] = DEFAULT_PIN_COUNT
    layout_file: OptionalPath = None
    hold_s: Annotated[float, Real(0.05, 10.0, "s")] = 0.4
    roll_timeout_s: Annotated[float, Real(0.5, 60.0, "s")] = 5.0
    settle_s: Annotated[float, Real(0.01, 5.0, "s")] = 0.3
    dump: Flag = False
    record_paths: Flag = False
    catch_file: OptionalPath = None
    video_file: OptionalPath = None
    record_file: OptionalPath = None

    def vision(self) -> VisionSettings:
        """The vision's settings for this experiment."""
        extra = {} if self.camera is None else {"camera": self.camera}
        return VisionSettings.load(self.vision_file, **extra).with_timing(
            self.vision_period_s, self.vision_latency_s
        )

    def system_config(self) -> SystemConfig:
        """The process config with the vision (and the catch file, if one is named)."""
        config = SystemConfig.load(self.config)
        if self.catch_file is not None:
            prim = {**config.table.get("primitive", {}), "catch_file": self.catch_file}
            config = SystemConfig.from_table({**config.table, "primitive": prim}, config.source)
        return config.with_vision(self.vision())


@dataclass(frozen=True)
class TrialResult(Result):
    """One trial.

    Attributes:
        index: the trial's number; seed: the experiment's seed.
        outcome: "caught", one of :data:`~jtservo.experiments.catch_judge.CAUSES`, or
            "no exit".
        detail: a line on why.
        exit_u, exit_speed, exit_t: where (board u, m), how fast (m/s) and when (s
            after the release) the ball left the board.
        miss_m: the ball's horizontal distance from the mouth's centre as it crossed the
            rim plane, m; miss_u_m, miss_out_m: its parts along the edge (board u) and
            out from it (toward the arm), m.
        wall_s, sim_s: wall-clock and simulated time of the trial, s.
        dumped, back_before_ball: after a catch with ``dump``: the ball went into the
            chute; the arm was back at the start before the ball came back onto the board.
        paths: the recorded paths (``record_paths``), else None; not in the summary.
    """

    index: int
    seed: int
    outcome: str
    detail: str
    exit_u: float
    exit_speed: float
    exit_t: float
    miss_m: float
    miss_u_m: float
    miss_out_m: float
    wall_s: float
    sim_s: float
    dumped: bool | None = None
    back_before_ball: bool | None = None
    paths: dict[str, Array] | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-ready, without the paths."""
        d = asdict(self)
        d.pop("paths")
        return d


@dataclass(frozen=True)
class CatchReport(Result):
    """A series of trials of one strategy: the catch rate with its Wilson 95 % interval,
    the misses by cause, the vision's timing, the real-time factor and every trial's
    result (non-finite values are None in the summary). With ``dump``: ``back_in_play``
    counts the caught balls that went back onto the board through the chute,
    ``back_before_ball`` those with the arm back at the start first."""

    optional: ClassVar[frozenset[str]] = frozenset({"back_in_play", "back_before_ball"})
    strategy: str
    trials: int
    requested: int
    seed: int | None
    caught: int
    catch_rate: float
    ci95: list[float]
    misses: Mapping[str, int]
    no_exit: int
    vision_period_ms: float
    vision_latency_ms: float
    camera: str
    config: str
    layout_file: str | None
    vision_file: str | None
    catch_file: str | None
    pins: int
    tilt_deg: float
    prediction_w: float
    cup_tilt_deg: float
    real_time_factor: float
    simulated_s: float
    wall_s: float
    workers: int
    exit_u_std_m: float
    cup_inner_diameter_m: float
    results: tuple[TrialResult, ...]
    back_in_play: int | None = None
    back_before_ball: int | None = None

    def summary(self) -> dict[str, Any]:
        return json_safe(super().summary())


def trial_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of one trial (its layout, release and arm errors)."""
    return np.random.default_rng([int(seed), int(index)])


def check_settings(settings: CatchSettings) -> tuple[SystemConfig, CatchPlan, BoardPose]:
    """Everything a trial reads, loaded and checked before anything moves.

    Raises:
        JtservoError: a bad config, vision, calibration, catch plan or board pose file,
            a board tilt other than the taught one, or a board out of the cup's reach.
    """
    config = settings.system_config()
    vision = config.vision
    assert vision is not None
    load_calibration(vision)
    plan = CatchPlan.load(config.primitive.catch_file)
    pose = BoardPose.load(board_pose_path(vision))
    if abs(pose.tilt_deg - settings.tilt_deg) > 0.5:
        raise InvalidInputError(
            "tilt_deg",
            f"{settings.tilt_deg}° but the taught board pose is {pose.tilt_deg:.2f}°",
            "the tilt the board pose was taught at (teach it again for another tilt)",
        )
    catch_reach(
        reach_check(k1607.nominal(with_gripper=True)), plan, pose.origin, pose.R_world_board
    )
    return config, plan, pose


def trial_layout(settings: CatchSettings, seed: int, index: int) -> PinLayout:
    """The pin layout of trial ``index`` (the settings' file, or a random one)."""
    layout_seed = int(trial_rng(seed, index).integers(0, 2**31, size=2)[0])
    if settings.layout_file is not None:
        return PinLayout.load(settings.layout_file)
    return PinLayout.random(layout_seed, settings.pins)


def start_pose(plan: CatchPlan, pose: BoardPose) -> tuple[Array, Array, Array]:
    """The start: the cup at the middle of the goal line (tool p, R, and joint q)."""
    ctl = CatchController(plan, STRATEGIES[0], pose.origin, pose.R_world_board, 0.0, np.zeros(3))
    p = ctl.tool_goal(ctl.start_goal())
    model = k1607.nominal(with_gripper=True)
    q = reach_check(model).pose(p, ctl.R_nom, k1607.spec().ready_q)
    return p, ctl.R_nom, q


class CatchTrial(Episode):
    """One trial (deterministic for its settings, seed and index; see the module)."""

    kind = "catch_trial"

    def __init__(self, settings: CatchSettings, seed: int, index: int) -> None:
        self.settings, self.seed, self.index = settings, seed, index
        self.name = f"catch_{settings.strategy}_{index:03d}"
        self.label = f"trial {index}"
        self.layout = trial_layout(settings, seed, index)
        self.board = BoardScene(tilt_deg=settings.tilt_deg, pins=self.layout)
        self.video: VideoRecorder | None = None
        self.phase = "rolling"
        self.verdict: tuple[Outcome, str, float] | None = None
        self.dumped: bool | None = None
        self.back: bool | None = None
        self._waiting: BallPlacement | None = None  # the ball's state while it is held

    def identity(self) -> dict[str, Any]:
        """What names the trial in a record's marks."""
        return {"index": self.index, "seed": self.seed}

    def info(self) -> dict[str, Any]:
        board = self.board
        return {
            "strategy": self.settings.strategy,
            "seed": self.seed,
            "index": self.index,
            "board": {
                "tilt_deg": board.tilt_deg,
                "edge_centre": list(board.edge_centre),
                "yaw_deg": board.yaw_deg,
                "pin_height": board.pin_height,
                "pins": np.asarray(board.pins.positions).tolist(),
                "pin_radius": board.pins.radius,
                "layout": board.pins.name,
            },
        }

    def setup(self) -> Setup:
        self.wall0 = time.perf_counter()
        s = self.settings
        self.rng = trial_rng(self.seed, self.index)
        arm_seed = int(self.rng.integers(0, 2**31, size=2)[1])
        config, self.plan, pose = check_settings(s)  # before anything moves
        self.p0, self.R0, self.q0 = start_pose(self.plan, pose)
        self.pour = pour_plan(self.plan, pose) if s.dump else None
        return Setup(
            config,
            real_arm(arm_seed),
            CatchScene(self.board),
            start_q=tuple(self.q0),
            log_plant=False,
        )

    def initialize(self, system: System) -> None:
        s, board = self.settings, self.board
        plant: Plant = system.plant  # type: ignore[attr-defined]
        self.system = system
        self.keep_paths = s.record_paths or s.record_file is not None or self.recorded
        self.judge = CatchJudge(plant, board, self.keep_paths)
        self.release = board.release(plant.model, plant.data, self.rng)
        self.held = True
        if s.video_file is not None:
            self.video = VideoRecorder(plant.model, plant.data, s.video_file)
        system.command(ServoCommand.cartesian(self.p0, quat_from_matrix(self.R0), FREE_SPACE))
        system.run(s.hold_s)
        self.operator = Operator(system)
        motion = CatchMotion(s.strategy, s.roll_timeout_s + 2.0)
        self.operator.check([motion])
        mid = self.operator.send(motion)
        system.run(0.02)
        status = system.read("primitive_status")
        if (
            status.empty
            or int(status["motion_id"]) != mid
            or STATES[int(status["state"])] != MotionState.RUNNING
        ):
            why = "" if status.empty else REASONS[int(status["reason"])]
            raise PrimitiveError(f"the catch motion did not start ({why or 'no status'})")
        self.held = False
        r = self.release
        board.place_ball(plant.model, plant.data, r.u, r.v, r.velocity)
        self.judge.released = True
        self.t_release = system.now

    def after_tick(self, t: float, plant: Plant) -> None:
        if self.held:  # the ball waits at the top until it is let go
            if self._waiting is None:  # (the same state every tick: computed once)
                r = self.release
                self._waiting = self.board.ball_placement(r.u, r.v)
            self.board.put_ball(plant.model, plant.data, self._waiting)
        self.judge(t, plant)
        if self.video is not None:
            self.video(t, plant)

    def step(self, system: System) -> None:
        if self.phase == "dump":
            assert self.pour is not None
            self.dumped, self.back = _dump_and_return(
                system, self.operator, self.board, self.judge, self.pour
            )
            self.phase = "done"
            return
        system.run(0.01)

    def should_end(self, system: System) -> bool:
        if self.phase != "rolling":
            return self.phase == "done"
        mon, s = self.judge, self.settings
        t = system.now - self.t_release
        caught = False
        if mon.settled_for(system.now) >= s.settle_s:
            caught = True
        elif mon.t_exit is None and t <= s.roll_timeout_s:
            return False
        elif mon.t_exit is not None:
            p, _ = mon.ball()
            mouth, _ = mon.mouth()
            if not (p[2] < mouth[2] - 0.15 or system.now - mon.t_exit > 1.5):
                return False
        # The roll is over: judge it, then dump the ball if asked.
        execution = system.processes["primitive_execution"]  # type: ignore[attr-defined]
        if self.keep_paths:
            mon.paths.goal = [(tt, g) for tt, _, g in getattr(execution, "catch_log", [])]
        self.verdict = mon.outcome(caught)
        if caught and s.dump:
            self.phase = "dump"
            return False
        self.phase = "done"
        return True

    def result(self, system: System) -> TrialResult:
        mon = self.judge
        assert self.verdict is not None
        outcome, detail, miss = self.verdict
        return TrialResult(
            self.index,
            self.seed,
            outcome,
            detail,
            mon.exit_u,
            mon.exit_speed,
            (mon.t_exit - self.t_release) if mon.t_exit is not None else math.nan,
            miss,
            *mon.miss_parts(),
            time.perf_counter() - self.wall0,
            system.now,
            self.dumped,
            self.back,
            mon.paths.arrays() if self.keep_paths else None,
        )

    def record_extra(self, recorder: PathRecorder) -> None:
        """The paths: the ball and the cup mouth from the release, and the catch goal."""
        paths = self.judge.paths.arrays()
        recorder.write_points("/truth/ball", paths["t"], paths["ball"])
        recorder.write_points("/truth/cup_mouth", paths["t"], paths["mouth"])
        recorder.write_points("/catch/goal", paths["goal_t"], paths["goal"])

    def close(self) -> None:
        if self.video is not None:
            self.video.close()


class CatchReferee:
    """A real-time trial's judge, in the plant's OS process (where the truth is): it
    holds the ball at the top of the board until the catch motion is seen running in
    ``primitive_status``, lets it go with the trial's release, and judges every tick as
    :class:`CatchTrial` does in lockstep. Picklable (it travels to the plant's process,
    on this host or a deployment's node).

    Args:
        board: the trial's board.
        rng: the trial's generator, after the arm's draw (so the release is the one the
            lockstep trial draws).
        settle_s: a catch is the ball resting in the cup this long, s.
    """

    def __init__(self, board: BoardScene, rng: np.random.Generator, settle_s: float) -> None:
        self.board, self.rng, self.settle_s = board, rng, settle_s
        self.judge: CatchJudge | None = None
        self.release: Any = None
        self.t_release: float | None = None
        self.caught = False

    def tick(self, t_s: float, plant: Plant, store: Store) -> None:
        if self.judge is None:
            self.judge = CatchJudge(plant, self.board, False)
            self.release = self.board.release(plant.model, plant.data, self.rng)
        r, judge = self.release, self.judge
        if self.t_release is None:
            status = store.read("primitive_status")
            if status.empty or STATES[int(status["state"])] != MotionState.RUNNING:
                self.board.place_ball(plant.model, plant.data, r.u, r.v)  # waits at the top
                return
            self.board.place_ball(plant.model, plant.data, r.u, r.v, r.velocity)
            judge.released, self.t_release = True, t_s
        judge(t_s, plant)
        self.caught |= judge.settled_for(t_s) >= self.settle_s

    def result(self) -> dict[str, Any]:
        judge = self.judge
        if judge is None or self.t_release is None:
            return {"released": False}
        outcome, detail, miss = judge.outcome(self.caught)
        miss_u, miss_out = judge.miss_parts()
        exit_t = judge.t_exit - self.t_release if judge.t_exit is not None else math.nan
        return {
            "released": True,
            "t_release": self.t_release,
            "outcome": str(outcome),
            "detail": detail,
            "exit_u": judge.exit_u,
            "exit_speed": judge.exit_speed,
            "exit_t": exit_t,
            "miss_m": miss,
            "miss_u_m": miss_u,
            "miss_out_m": miss_out,
        }


class RealtimeCatchTrial(CatchTrial):
    """One trial in real time (each processor and the plant an OS process; on a
    deployment's nodes with ``run_episode(..., deployment=...)``): the same board,
    layout, arm and release as :class:`CatchTrial` for its seed and index, judged in the
    plant's process by a :class:`CatchReferee`. The trial ends when the catch motion
    does. No dump, paths or video (those need the plant in this process)."""

    kind = "catch_trial_realtime"

    def setup(self) -> Setup:
        base = super().setup()
        self.referee = CatchReferee(self.board, self.rng, self.settings.settle_s)
        return replace(base, referee=self.referee, log_plant=True)

    def initialize(self, system: System) -> None:
        s = self.settings
        self.system = system
        system.command(ServoCommand.cartesian(self.p0, quat_from_matrix(self.R0), FREE_SPACE))
        system.run(s.hold_s)
        self.operator = Operator(system)
        motion = CatchMotion(s.strategy, s.roll_timeout_s + 2.0)
        self.operator.check([motion])
        self.mid = self.operator.send(motion)
        deadline = system.now + 1.0
        while True:
            system.run(0.01)
            status = system.read("primitive_status")
            if (
                not status.empty
                and int(status["motion_id"]) == self.mid
                and STATES[int(status["state"])] == MotionState.RUNNING
            ):
                break
            if system.now > deadline:
                why = "" if status.empty else REASONS[int(status["reason"])]
                raise PrimitiveError(f"the catch motion did not start ({why or 'no status'})")
        self.t_release = system.now

    def step(self, system: System) -> None:
        system.run(0.05)

    def should_end(self, system: System) -> bool:
        status = system.read("primitive_status")
        over = int(status["motion_id"]) == self.mid and STATES[int(status["state"])] not in (
            MotionState.RUNNING,
        )
        return over or system.now - self.t_release > self.settings.roll_timeout_s + 3.0

    def result(self, system: System) -> TrialResult:
        r = system.results["plant"]["referee"]  # type: ignore[attr-defined]
        if not r.get("released"):
            raise PrimitiveError("the ball was never let go (the catch motion was not seen)")
        return TrialResult(
            self.index,
            self.seed,
            r["outcome"],
            r["detail"],
            r["exit_u"],
            r["exit_speed"],
            r["exit_t"],
            r["miss_m"],
            r["miss_u_m"],
            r["miss_out_m"],
            time.perf_counter() - self.wall0,
            system.now,
        )

    def record_extra(self, recorder: PathRecorder) -> None:
        pass


def run_catch_realtime(
    settings: CatchSettings,
    trials: int,
    seed: int = 0,
    deployment: Deployment | None = None,
    progress: Progress | None = None,
    record: RunRecord | None = None,
    first: int = 0,
) -> CatchReport:
    """Runs trials ``first`` … ``first + trials − 1`` one after the other in real time
    (a fresh system for each: every processor and the plant as OS processes, on
    ``deployment``'s nodes if given) and reports as :func:`run_catch` does."""
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise InvalidInputError("trials", repr(trials), "an integer ≥ 1")
    config, plan, _ = check_settings(settings)
    if settings.dump:
        raise InvalidInputError("dump", "True", "False in real time (not implemented there)")
    wall0 = time.perf_counter()
    if record is not None:
        record.add_system_config(f"catch_{settings.strategy}", config)
        record.add_config(f"catch_plan_{settings.strategy}", asdict(plan))
    results: list[TrialResult] = []
    for k, i in enumerate(range(first, first + trials)):
        episode = RealtimeCatchTrial(settings, seed, i)
        results.append(run_episode(episode, record, realtime=True, deployment=deployment))
        if progress is not None:
            progress(k + 1, trials)
    report = summarize(settings, results, time.perf_counter() - wall0, 1, config, plan)
    if record is not None:
        info = {"seed": seed, "realtime": True, "deployment": deployment and deployment.name}
        seg = record.begin(f"catch_{settings.strategy}", "catch_series", info)
        record.end(seg, report.summary())
    return report


def run_trial(settings: CatchSettings, seed: int, index: int) -> TrialResult:
    """One trial (deterministic for a given ``settings``, ``seed`` and ``index``), recorded
    in ``settings.record_file`` if it names one."""
    episode = CatchTrial(settings, seed, index)
    return run_episode(episode, record_file=settings.record_file)


#: Fractions of the joint speed limits: the carry with the ball in the cup, the turn that
#: pours it, and the seed's "high-speed motion back to the start" (just inside the limit
#: Primitive Execution checks).
CARRY_MARGIN = 0.4
TIP_MARGIN = 0.6
BACK_MARGIN = 0.95


def _joint_time(q0: Array, q1: Array, margin: float = 0.8) -> float:
    """The shortest quintic from q0 to q1 within ``margin`` of the joint speed limits, s
    (a quintic's peak speed is 15/8 of its mean)."""
    vmax = np.asarray(k1607.spec().limits.velocity) * margin
    return max(0.3, float(np.max(1.875 * np.abs(np.subtract(q1, q0)) / vmax)))


def pour_plan(plan: CatchPlan, pose: BoardPose) -> PourPlan:
    """The after-catch pour into the work cell's chute on the taught board, from the
    catch start (what the controller knows: the taught pose, not the simulator's board).

    Raises:
        UnreachableGoalError: the chute is out of the cup's reach.
    """
    cell = workcell()
    chute = ChuteGeometry.on_board(
        cell.chute.inlet_m,
        cell.chute.outlet_m,
        cell.chute.width_m,
        cell.chute.wall_height_m,
        cell.chute.wall_m,
        pose.origin,
        pose.R_world_board,
    )
    _, _, q_start = start_pose(plan, pose)
    radius = 0.5 * cell.cup.inner_diameter_m + cell.cup.wall_m
    model = k1607.nominal(with_gripper=True)
    return plan_pour(reach_check(model), chute, radius, plan.mouth_in_tool, q_start)


def _dump_and_return(
    system: System, operator: Operator, board: BoardScene, mon: CatchJudge, pour: PourPlan
) -> tuple[bool, bool]:
    """The seed's after-catch (§4.2): joint quintics with high-gain joint PD carry the
    cup beside the chute, pour the ball in (:mod:`jtservo.primitive.pour`), and return
    fast to the start.

    Returns (the ball went back into play through the chute, the arm was back at the
    start before the ball reached the board again).
    """
    back: dict[str, float] = {}

    def watch(t: float, plant: Plant) -> None:
        # The first tick the ball rolls on the board again, below the chute's outlet.
        if "t" in back:
            return
        uvn = board.to_board(mon.ball()[0])
        on_board = abs(float(uvn[2]) - BALL_RADIUS) < 0.005 and abs(float(uvn[0])) < 0.3
        if on_board and 0.0 < float(uvn[1]) < board.chute_outlet[1]:
            back["t"] = t

    system.recorders.append(watch)  # type: ignore[attr-defined]
    t0 = system.now
    q_prev = np.asarray(system.read("joint_feedback")["q"], dtype=np.float64)
    steps = [(q, CARRY_MARGIN) for q in pour.carry] + [(q, TIP_MARGIN) for q in pour.tip]
    steps += [(q, BACK_MARGIN) for q in pour.back]
    try:
        for q, margin in steps:
            operator.execute(JointMotion(q, _joint_time(q_prev, q, margin)))
            q_prev = q
    except (PrimitiveError, InvalidInputError):
        return False, False
    t_home = system.now
    while "t" not in back and system.now - t0 < 12.0:
        system.run(0.02)
    if "t" not in back:
        return False, False
    return True, t_home <= back["t"]


def run_catch(
    settings: CatchSettings,
    trials: int,
    seed: int = 0,
    workers: int | None = None,
    progress: Progress | None = None,
    record: RunRecord | None = None,
) -> CatchReport:
    """Runs ``trials`` trials and reports the catch rate (Wilson 95 % interval), the misses
    by cause, and the real-time factor (simulated / wall-clock time, per worker).

    With ``record``, each trial is a ``catch_trial`` segment of it (each worker records
    its trial to a file of its own, merged here in trial order), followed by a
    ``catch_series`` segment carrying the report. After Ctrl-C the trials that finished
    are still recorded.
    """
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise InvalidInputError("trials", repr(trials), "an integer ≥ 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidInputError("seed", repr(seed), "an integer ≥ 0")
    config, plan, pose = check_settings(settings)  # bad settings fail here, before any trial
    if settings.layout_file is not None:
        trial_layout(settings, seed, 0)  # and so does a bad layout file
    if settings.dump:
        pour_plan(plan, pose)  # and a chute out of the cup's reach
    n_workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    n_workers = max(1, min(n_workers, trials))
    wall0 = time.perf_counter()
    if record is not None:
        record.add_system_config(f"catch_{settings.strategy}", config)
        record.add_config(f"catch_plan_{settings.strategy}", asdict(plan))
    episodes = [CatchTrial(settings, seed, i) for i in range(trials)]
    results = run_pool(episodes, n_workers, record, progress)
    report = summarize(settings, results, time.perf_counter() - wall0, n_workers, config, plan)
    if record is not None:
        seg = record.begin(f"catch_{settings.strategy}", "catch_series", {"seed": seed})
        record.end(seg, report.summary())
    return report


def summarize(
    settings: CatchSettings,
    results: list[TrialResult],
    wall_s: float,
    workers: int,
    config: SystemConfig,
    plan: CatchPlan,
) -> CatchReport:
    """The experiment's report. ``trials`` counts the balls that left the board (the
    rate's denominator); ``requested`` all of them. ``config`` and ``plan`` are the ones
    :func:`check_settings` gave for ``settings``."""
    vision = config.vision
    assert vision is not None
    rolled = [r for r in results if r.outcome != "no exit"]
    caught = sum(r.outcome == "caught" for r in rolled)
    n = len(rolled)
    misses = {c: sum(r.outcome == c for r in rolled) for c in CAUSES}
    sim = sum(r.sim_s for r in results)
    trial_wall = sum(r.wall_s for r in results)
    exits = np.array([r.exit_u for r in rolled if math.isfinite(r.exit_u)])
    return CatchReport(
        strategy=settings.strategy,
        trials=n,
        requested=len(results),
        seed=results[0].seed if results else None,
        caught=caught,
        catch_rate=caught / n if n else math.nan,
        ci95=list(wilson(caught, n)),
        misses=dict(sorted(misses.items(), key=lambda kv: -kv[1])),
        no_exit=len(results) - n,
        vision_period_ms=vision.update_period_s * 1e3,
        vision_latency_ms=vision.latency_s * 1e3,
        camera=vision.camera,
        config=settings.config,
        layout_file=settings.layout_file,
        vision_file=settings.vision_file,
        catch_file=settings.catch_file,
        pins=settings.pins,
        tilt_deg=settings.tilt_deg,
        prediction_w=plan.w,
        cup_tilt_deg=plan.cup_tilt_deg,
        real_time_factor=sim / trial_wall if trial_wall > 0 else math.nan,
        simulated_s=sim,
        wall_s=wall_s,
        workers=workers,
        exit_u_std_m=float(exits.std(ddof=1)) if exits.size > 1 else math.nan,
        cup_inner_diameter_m=CUP_INNER_DIAMETER,
        results=tuple(results),
        back_in_play=sum(bool(r.dumped) for r in results) if settings.dump else None,
        back_before_ball=sum(bool(r.back_before_ball) for r in results) if settings.dump else None,
    )
