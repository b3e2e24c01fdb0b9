"""Catching the rolling ping-pong ball (seed §4.2): trials, outcomes and the catch rate.

A trial: a random pin layout and a random release (both from the trial's seed), the arm
holding the cup at the start pose (the middle of the goal line), the camera, Image
Processing and the Ball World Model at the configured update period and latency, and a
catch motion through Primitive Planning and Execution with the chosen strategy. The
evaluation reads the simulated truth, never the controller: a catch is the ball inside
the cup's bore and settled there.

Misses, by cause, decided when the ball's centre crosses the cup's rim plane (or when it
first touches the cup):

* ``bounced out``: the ball touched the cup or entered it, but did not stay;
* ``late``: the ball passed the rim plane beside the cup while the cup was still moving
  toward it;
* ``overshoot``: the cup had gone past the ball (moving away from it);
* ``other``: anything else: the cup still, in the wrong place (a bad prediction), or
  stalled where it started (the seed's acceleration-limiting failure; the detail says).

A ball that never leaves the board (stuck between pins) is not a trial of the arm: it is
counted as ``no exit`` and left out of the rate.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from jtservo._json import json_safe
from jtservo.primitive.buffers import REASONS, STATES
from jtservo.primitive.catch import STRATEGIES, CatchController
from jtservo.primitive.catch_plan import CatchPlan
from jtservo.primitive.motion import CatchMotion, JointMotion
from jtservo.primitive.processes import reach_check
from jtservo.primitive.runner import Operator
from jtservo.robot import k1607
from jtservo.sensory.board_pose import BoardPose
from jtservo.sensory.processes import board_pose_path
from jtservo.sensory.settings import VisionSettings
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.sim.board import (
    BALL,
    BALL_RADIUS,
    CUP,
    CUP_INNER_DIAMETER,
    DEFAULT_PIN_COUNT,
    DEFAULT_TILT_DEG,
    BoardScene,
    PinLayout,
    ball_in_cup,
)
from jtservo.sim.camera import board_camera
from jtservo.sim.catching import CatchScene
from jtservo.sim.plant import Plant, real_arm
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_to_matrix
from jtservo.system import LockstepSystem, SystemConfig, held_on_interrupt

if TYPE_CHECKING:
    from jtservo.record.system import RunRecord

Array = NDArray[np.float64]
Progress = Callable[[int, int], None]  # (trials done, trials)
CAUSES = ("late", "overshoot", "bounced out", "other")


@dataclass(frozen=True)
class CatchSettings:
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
            :func:`run_catch` sets it per trial and merges the files into its record).
    """

    strategy: str = "gain-schedule"
    config: str = "seed"
    camera: str | None = None
    vision_period_s: float | None = None
    vision_latency_s: float | None = None
    vision_file: str | None = None
    tilt_deg: float = DEFAULT_TILT_DEG
    pins: int = DEFAULT_PIN_COUNT
    layout_file: str | None = None
    hold_s: float = 0.4
    roll_timeout_s: float = 5.0
    settle_s: float = 0.3
    dump: bool = False
    record_paths: bool = False
    catch_file: str | None = None
    video_file: str | None = None
    record_file: str | None = None

    def __post_init__(self) -> None:
        from jtservo.primitive.exceptions import InvalidMotionError

        if self.strategy not in STRATEGIES:
            raise InvalidMotionError("strategy", repr(self.strategy), ", ".join(STRATEGIES))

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


@dataclass
class Paths:
    """Truth recorded every controller tick (world frame, m)."""

    t: list[float] = field(default_factory=list)
    ball: list[Array] = field(default_factory=list)
    mouth: list[Array] = field(default_factory=list)
    goal: list[tuple[float, Array]] = field(default_factory=list)

    def arrays(self) -> dict[str, Array]:
        """t (N,), ball (N, 3), mouth (N, 3); goal_t (M,), goal (M, 3) (the catch goal)."""
        g_t = np.array([g[0] for g in self.goal])
        g = np.array([g[1] for g in self.goal]).reshape(-1, 3)
        return {
            "t": np.asarray(self.t),
            "ball": np.asarray(self.ball).reshape(-1, 3),
            "mouth": np.asarray(self.mouth).reshape(-1, 3),
            "goal_t": g_t,
            "goal": g,
        }


@dataclass(frozen=True)
class TrialResult:
    """One trial.

    Attributes:
        index: the trial's number; seed: the experiment's seed.
        outcome: "caught", one of :data:`CAUSES`, or "no exit".
        detail: a line on why.
        exit_u, exit_speed, exit_t: where (board u, m), how fast (m/s) and when (s
            after the release) the ball left the board.
        miss_m: the ball's horizontal distance from the mouth's centre as it crossed the
            rim plane, m; miss_u_m, miss_out_m: its parts along the edge (board u) and
            out from it (toward the arm), m.
        wall_s, sim_s: wall-clock and simulated time of the trial, s.
        dumped, back_before_ball: after a catch with ``dump``: the ball went into the
            chute; the arm was back at the start before the ball came back onto the board.
        paths: the recorded paths (``record_paths``), else None.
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


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % for z = 1.96)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def trial_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of one trial (its layout, release and arm errors)."""
    return np.random.default_rng([int(seed), int(index)])


def check_settings(settings: CatchSettings) -> tuple[SystemConfig, CatchPlan, BoardPose]:
    """Everything a trial reads, loaded and checked before anything moves.

    Raises:
        JtservoError: a bad config, vision, calibration, catch plan or board pose file,
            a board tilt other than the taught one, or a board out of the cup's reach.
    """
    from jtservo.exceptions import InvalidInputError
    from jtservo.primitive.processes import catch_reach
    from jtservo.sensory.processes import load_calibration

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


class CatchMonitor:
    """Reads the truth every tick: the ball, the cup, their contact."""

    def __init__(self, plant: Plant, board: BoardScene, record: bool) -> None:
        m, self.d = plant.model, plant.data
        self.m = m
        j = m.joint(BALL)
        self.qa, self.da = int(j.qposadr[0]), int(j.dofadr[0])
        self.ball_geom = m.geom(BALL).id
        self.cup_body = m.body(CUP).id
        self.cup_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == self.cup_body}
        self.mouth_site = m.site(f"{CUP}_bore").id
        self.depth = 2.0 * float(m.site_size[self.mouth_site][1])
        self.board = board
        self.record = record
        self.paths = Paths()
        self.t_exit: float | None = None
        self.exit_u = math.nan
        self.exit_speed = math.nan
        self.exit_down = math.nan
        self.prev_v: float | None = None
        self.touched = False
        self.entered = False
        self.cross: tuple[Array, Array, Array] | None = None  # ball, mouth, mouth velocity
        self.prev_mouth: tuple[float, Array] | None = None
        self.settled_since: float | None = None
        self.settled = False
        self.released = False
        self.start_mouth: Array | None = None
        self.moved_m = 0.0  # the farthest the mouth got from where it was at the release

    def ball(self) -> tuple[Array, Array]:
        return self.d.qpos[self.qa : self.qa + 3].copy(), self.d.qvel[self.da : self.da + 3].copy()

    def mouth(self) -> tuple[Array, Array]:
        """The mouth's centre (the rim plane's) and the cup's axis, world."""
        R = self.d.site_xmat[self.mouth_site].reshape(3, 3)
        half = float(self.m.site_size[self.mouth_site][1])
        return self.d.site_xpos[self.mouth_site] + half * R[:, 2], R[:, 2]

    def __call__(self, t: float, plant: Plant) -> None:
        if not self.released:
            return
        p, v = self.ball()
        mouth, axis = self.mouth()
        if self.start_mouth is None:
            self.start_mouth = mouth.copy()
        self.moved_m = max(self.moved_m, float(np.linalg.norm(mouth - self.start_mouth)))
        vm = np.zeros(3)
        if self.prev_mouth is not None and t > self.prev_mouth[0]:
            vm = (mouth - self.prev_mouth[1]) / (t - self.prev_mouth[0])
        self.prev_mouth = (t, mouth.copy())
        if self.record:
            self.paths.t.append(t)
            self.paths.ball.append(p)
            self.paths.mouth.append(mouth.copy())
        bv = float(self.board.to_board(p)[1])
        if self.t_exit is None and self.prev_v is not None and bv < 0.0 <= self.prev_v:
            self.t_exit = t
            self.exit_u = float(self.board.to_board(p)[0])
            self.exit_speed = float(np.linalg.norm(v))
            self.exit_down = float(-(self.board.rotation.T @ v)[1])
        self.prev_v = bv
        if self.t_exit is None:
            return  # on the board: nothing to judge yet
        for c in self.d.contact[: self.d.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if self.ball_geom in pair and pair & self.cup_geoms:
                self.touched = True
        inside = ball_in_cup(self.m, self.d)
        self.entered |= inside
        if self.cross is None and self.t_exit is not None:
            rel = p - mouth
            if float(rel @ axis) < 0.0 or self.touched:
                self.cross = (p.copy(), mouth.copy(), vm.copy())
        # Settled: inside and resting on the base (bouncing has stopped; it may still
        # roll around the bottom).
        on_base = float((p - mouth) @ axis) < -self.depth + BALL_RADIUS + 0.008
        if inside and on_base:
            self.settled_since = t if self.settled_since is None else self.settled_since
        else:
            self.settled_since = None

    def settled_for(self, t: float) -> float:
        return 0.0 if self.settled_since is None else t - self.settled_since


def _miss_parts(mon: CatchMonitor) -> tuple[float, float]:
    """The miss along the edge (u) and out from it (toward the arm), m."""
    if mon.cross is None:
        return math.nan, math.nan
    ball, mouth, _ = mon.cross
    d = ball - mouth
    R = mon.board.rotation
    out = -R[:, 1].copy()
    out[2] = 0.0
    out /= np.linalg.norm(out)
    return float(d @ R[:, 0]), float(d @ out)


def _classify(mon: CatchMonitor, caught: bool) -> tuple[str, str, float]:
    """(outcome, detail, miss distance m)."""
    if mon.t_exit is None:
        return "no exit", "the ball did not leave the board (stuck between pins)", math.nan
    miss = math.nan
    if mon.cross is not None:
        ball, mouth, vm = mon.cross
        d = (ball - mouth)[:2]
        miss = float(np.hypot(*d))
    if caught:
        return "caught", "in the cup and settled", miss
    if mon.touched or mon.entered:
        return "bounced out", "touched the cup but did not stay in it", miss
    if mon.cross is None:
        return "other", "the ball never reached the cup's rim plane", miss
    ball, mouth, vm = mon.cross
    d = (ball - mouth)[:2]
    speed = float(np.hypot(*vm[:2]))
    if speed < 0.05:
        if mon.moved_m < 0.005:
            return "other", f"the cup stalled where it started, {1e3 * miss:.0f} mm off", miss
        return "other", f"the cup was still, {1e3 * miss:.0f} mm off (a bad goal)", miss
    if float(vm[:2] @ d) > 0.0:
        return "late", f"the cup was still moving toward the ball, {1e3 * miss:.0f} mm off", miss
    return "overshoot", f"the cup had passed the ball, {1e3 * miss:.0f} mm off", miss


def run_trial(settings: CatchSettings, seed: int, index: int) -> TrialResult:
    """One trial (deterministic for a given ``settings``, ``seed`` and ``index``)."""
    wall0 = time.perf_counter()
    rng = trial_rng(seed, index)
    arm_seed = int(rng.integers(0, 2**31, size=2)[1])
    layout = trial_layout(settings, seed, index)
    board = BoardScene(tilt_deg=settings.tilt_deg, pins=layout)
    scene = CatchScene(board)
    config, plan, pose = check_settings(settings)  # before anything moves
    p0, R0, q0 = start_pose(plan, pose)
    plant = Plant(real_arm(arm_seed), config.rcs.step_s, scene=scene)
    plant.reset(q0)
    camera = board_camera(settings.vision(), plant.model, plant.data)
    system = LockstepSystem(
        config,
        plant,
        log_plant=False,
        grab=lambda: (camera.capture(plant.model, plant.data), plant.time),
    )
    keep_paths = settings.record_paths or settings.record_file is not None
    mon = CatchMonitor(plant, board, keep_paths)
    recorder = _trial_recorder(settings.record_file, system)
    try:
        with held_on_interrupt(system):
            release = board.release(plant.model, plant.data, rng)
            held = {"on": True}

            def hold_ball(t: float, pl: Plant) -> None:
                if held["on"]:  # the ball waits at the top until it is let go
                    board.place_ball(pl.model, pl.data, release.u, release.v)

            system.recorders.extend([hold_ball, mon])
            video = None
            if settings.video_file is not None:
                from jtservo.sim.video import VideoRecorder

                video = VideoRecorder(plant.model, plant.data, settings.video_file)
                system.recorders.append(video)
            system.command(ServoCommand.cartesian(p0, quat_from_matrix(R0), FREE_SPACE))
            system.run(settings.hold_s)
            operator = Operator(system)
            motion = CatchMotion(settings.strategy, settings.roll_timeout_s + 2.0)
            operator.check([motion])
            mid = operator.send(motion)
            system.run(0.02)
            status = system.read("primitive_status")
            if (
                status.empty
                or int(status["motion_id"]) != mid
                or STATES[int(status["state"])] != "running"
            ):
                from jtservo.primitive.exceptions import PrimitiveError

                why = "" if status.empty else REASONS[int(status["reason"])]
                raise PrimitiveError(f"the catch motion did not start ({why or 'no status'})")
            held["on"] = False
            board.place_ball(plant.model, plant.data, release.u, release.v, release.velocity)
            mon.released = True
            t_release = system.now
            caught = False
            while True:
                system.run(0.01)
                t = system.now - t_release
                if mon.settled_for(system.now) >= settings.settle_s:
                    caught = True
                    break
                if mon.t_exit is None and t > settings.roll_timeout_s:
                    break
                p, _ = mon.ball()
                mouth, _ = mon.mouth()
                if mon.t_exit is not None and (
                    p[2] < mouth[2] - 0.15 or system.now - mon.t_exit > 1.5
                ):
                    break
            execution = system.processes["primitive_execution"]
            if keep_paths:
                mon.paths.goal = [(t, g) for t, _, g in getattr(execution, "catch_log", [])]
            outcome, detail, miss = _classify(mon, caught)
            dumped = back = None
            if caught and settings.dump:
                dumped, back = _dump_and_return(system, operator, board, mon, q0)
            if hasattr(camera, "close"):
                camera.close()
            if video is not None:
                video.close()
    finally:
        if recorder is not None:
            _finish_trial_record(recorder, mon.paths.arrays())
    return TrialResult(
        index,
        seed,
        outcome,
        detail,
        mon.exit_u,
        mon.exit_speed,
        (mon.t_exit - t_release) if mon.t_exit is not None else math.nan,
        miss,
        *_miss_parts(mon),
        time.perf_counter() - wall0,
        system.now,
        dumped,
        back,
        mon.paths.arrays() if keep_paths else None,
    )


def _trial_recorder(path: str | None, system: LockstepSystem) -> Any:
    """A recorder of the trial into its own file (a worker's; the parent merges it)."""
    if path is None:
        return None
    from jtservo.record.system import Segment, SystemRecorder
    from jtservo.record.writer import RunWriter

    return SystemRecorder(RunWriter(path), Segment("trial", "catch_trial", 0), system)


def _finish_trial_record(recorder: Any, paths: dict[str, Array]) -> None:
    """The trace and the paths (ball and cup mouth from the release, the catch goal)."""
    try:
        recorder.finish()
        recorder.write_points("/truth/ball", paths["t"], paths["ball"])
        recorder.write_points("/truth/cup_mouth", paths["t"], paths["mouth"])
        recorder.write_points("/catch/goal", paths["goal_t"], paths["goal"])
    finally:
        recorder.writer.close()  # whatever came: a whole file for the parent to merge


#: The carry over the chute: waypoints, and its and the tip's fractions of the joint
#: speed limits.
CARRY_STEPS = 4
CARRY_MARGIN = 0.4
TIP_MARGIN = 0.4


def _joint_time(q0: Array, q1: Array, margin: float = 0.8) -> float:
    """The shortest quintic from q0 to q1 within ``margin`` of the joint speed limits, s
    (a quintic's peak speed is 15/8 of its mean)."""
    vmax = np.asarray(k1607.spec().limits.velocity) * margin
    return max(0.3, float(np.max(1.875 * np.abs(np.subtract(q1, q0)) / vmax)))


def _dump_and_return(
    system: LockstepSystem, operator: Operator, board: BoardScene, mon: CatchMonitor, q_start: Array
) -> tuple[bool, bool]:
    """The seed's after-catch (§4.2): joint quintics with high-gain joint PD carry the
    cup over the chute, tip the ball in, and return fast to the start.

    Returns (the ball went back into play through the chute, the arm was back at the
    start before the ball reached the board again).
    """
    model = k1607.nominal(with_gripper=True)
    reach = reach_check(model)
    plan = CatchPlan.load(system.config.primitive.catch_file)
    mouth = np.array(plan.mouth_in_tool)
    R = board.rotation
    e_h = -R[:, 1].copy()
    e_h[2] = 0.0
    e_h /= np.linalg.norm(e_h)
    down = np.array([0.0, 0.0, -1.0])
    R_level = np.column_stack((e_h, np.cross(down, e_h), down))  # the cup upright
    # Tip about the tool's x, which runs along the chute: the ball rolls out sideways.
    R_tip = quat_to_matrix(quat_from_rotvec(R_level[:, 0] * math.radians(110.0))) @ R_level
    over = board.chute_mouth + np.array([0.0, 0.0, 0.03])
    q_now = np.asarray(system.read("joint_feedback")["q"], dtype=np.float64)
    from jtservo.exceptions import InvalidInputError
    from jtservo.primitive.exceptions import PrimitiveError

    try:
        # Upright along the straight line from the cup to over the chute, in joint space
        # through waypoints: one joint quintic swings the cup wide and flings the ball.
        p_now, _ = model.pose(q_now)
        start = p_now + model.pose(q_now)[1] @ mouth
        carry, q = [], q_now
        for k in range(1, CARRY_STEPS + 1):
            m = start + (over - start) * k / CARRY_STEPS
            q = reach.pose(m - R_level @ mouth, R_level, q)
            carry.append(q)
        q_over = q
        q_tip = reach.pose(over - R_tip @ mouth, R_tip, q_over)
    except InvalidInputError:
        return False, False  # the chute is out of the upright cup's reach
    back: dict[str, float] = {}

    def watch(t: float, plant: Plant) -> None:
        # The first tick the ball rolls on the board again, below the chute's outlet.
        if "t" in back:
            return
        uvn = board.to_board(mon.ball()[0])
        on_board = abs(float(uvn[2]) - BALL_RADIUS) < 0.005 and abs(float(uvn[0])) < 0.3
        if on_board and 0.0 < float(uvn[1]) < board.chute_outlet[1]:
            back["t"] = t

    system.recorders.append(watch)
    t0 = system.now
    q_prev = q_now
    try:
        for q in carry:
            operator.execute(JointMotion(q, _joint_time(q_prev, q, CARRY_MARGIN)))
            q_prev = q
        operator.execute(JointMotion(q_tip, _joint_time(q_over, q_tip, TIP_MARGIN)))
        system.run(0.3)
        operator.execute(JointMotion(q_start, _joint_time(q_tip, q_start)))
    except (PrimitiveError, InvalidInputError):
        return False, False
    t_home = system.now
    while "t" not in back and system.now - t0 < 8.0:
        system.run(0.02)
    if "t" not in back:
        return False, False
    return True, t_home <= back["t"]


def _worker_init() -> None:
    """A pool worker's Ctrl-C (the terminal sends it to the whole group) lands between
    two instants of its trial, which then holds the arm; between trials it is ignored,
    and the parent stops the pool."""
    from jtservo.rcs import interrupt

    interrupt.install(idle_ignores=True)


def _run_one(args: tuple[CatchSettings, int, int]) -> TrialResult | str:
    # The project's exceptions do not survive pickling (they take several arguments):
    # a worker sends the message back instead, and the parent raises it.
    from jtservo.exceptions import JtservoError

    try:
        return run_trial(*args)
    except JtservoError as exc:
        return f"trial {args[2]}: {exc}"


def run_catch(
    settings: CatchSettings,
    trials: int,
    seed: int = 0,
    workers: int | None = None,
    progress: Progress | None = None,
    record: RunRecord | None = None,
) -> dict[str, Any]:
    """Runs ``trials`` trials and reports the catch rate (Wilson 95 % interval), the misses
    by cause, and the real-time factor (simulated / wall-clock time, per worker).

    With ``record``, each trial is a ``catch_trial`` segment of it (each worker records
    its trial to a file of its own, merged here in trial order), followed by a
    ``catch_series`` segment carrying the report. After Ctrl-C the trials that finished
    are still recorded.
    """
    from jtservo.exceptions import InvalidInputError

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise InvalidInputError("trials", repr(trials), "an integer ≥ 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidInputError("seed", repr(seed), "an integer ≥ 0")
    config, plan, _ = check_settings(settings)  # bad settings fail here, before any trial
    if settings.layout_file is not None:
        trial_layout(settings, seed, 0)  # and so does a bad layout file
    n_workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    n_workers = max(1, min(n_workers, trials))
    wall0 = time.perf_counter()
    tmp = None
    if record is not None:
        import tempfile

        tmp = Path(tempfile.mkdtemp(prefix=".catch-", dir=record.path.parent))
        record.add_system_config(f"catch_{settings.strategy}", config)
        record.add_config(f"catch_plan_{settings.strategy}", asdict(plan))
    jobs = [
        (
            settings
            if tmp is None
            else replace(settings, record_file=str(tmp / f"trial{i:05d}.mcap")),
            seed,
            i,
        )
        for i in range(trials)
    ]
    results: list[TrialResult] = []
    from jtservo.exceptions import JtservoError

    failed: dict[int, str] = {}

    def take(r: TrialResult | str) -> None:
        if isinstance(r, str):  # results come in trial order: this is the next one
            failed[len(results)] = r
            raise JtservoError(r)
        results.append(r)
        if record is not None and tmp is not None:  # into the record as it comes
            _merge_trial(record, settings, seed, r.index, tmp, r)
        if progress is not None:
            progress(len(results), trials)

    try:
        if n_workers == 1:
            for j in jobs:
                take(_run_one(j))
        else:
            import multiprocessing as mp
            from concurrent.futures.process import BrokenProcessPool

            from jtservo.rcs.exceptions import ProcessFailedError

            try:
                with ProcessPoolExecutor(
                    n_workers, mp_context=mp.get_context("spawn"), initializer=_worker_init
                ) as pool:
                    for r in pool.map(_run_one, jobs):
                        take(r)
            except BrokenProcessPool as exc:
                raise ProcessFailedError("a catch trial worker", str(exc)) from None
    finally:
        if record is not None and tmp is not None:
            import shutil

            # Trials stopped by Ctrl-C, or failed, left their files, closed, with the hold.
            try:
                for f in sorted(tmp.glob("trial*.mcap")):
                    k = int(f.stem[5:])
                    _merge_trial(record, settings, seed, k, tmp, None, failed.get(k))
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    wall = time.perf_counter() - wall0
    report = summarize(settings, results, wall, n_workers, config, plan)
    if record is not None:
        seg = record.begin(f"catch_{settings.strategy}", "catch_series", {"seed": seed})
        record.end(seg, report)
    return report


def _merge_trial(
    record: RunRecord,
    settings: CatchSettings,
    seed: int,
    index: int,
    tmp: Path,
    result: TrialResult | None,
    failure: str | None = None,
) -> None:
    """One trial's file as a segment of the run's record (then deleted); a trial without
    a result failed (``failure``) or was interrupted, or was not collected (the run was
    stopped while it finished)."""
    from jtservo.record.exceptions import RecordError

    f = tmp / f"trial{index:05d}.mcap"
    name = f"catch_{settings.strategy}_{index:03d}"
    stopped = {
        "outcome": "failed" if failure else "interrupted",
        "detail": failure or "stopped (Ctrl-C), or finished after the stop and not counted",
        "index": index,
        "seed": seed,
    }
    begun = [s for s in record.segments if s.name == name]
    if begun:  # Ctrl-C came while it was being merged: it stays as far as it got
        if not begun[0].ended:
            record.end(begun[0], {**stopped, "detail": "counted; its record is cut"})
        f.unlink(missing_ok=True)
        return
    if not f.is_file():
        return
    board = BoardScene(tilt_deg=settings.tilt_deg, pins=trial_layout(settings, seed, index))
    info = {
        "strategy": settings.strategy,
        "seed": seed,
        "index": index,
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
    seg = record.begin(name, "catch_trial", info)
    try:
        record.merge(seg, f, 0.0 if result is None else result.sim_s)
    except RecordError as exc:  # a worker killed mid-write: its file is cut
        record.end(seg, {"outcome": "lost", "detail": f"its record was unreadable ({exc})"})
    else:
        if result is None:
            record.end(seg, stopped)
        else:
            record.end(seg, result.summary())
    f.unlink(missing_ok=True)


def summarize(
    settings: CatchSettings,
    results: list[TrialResult],
    wall_s: float,
    workers: int,
    config: SystemConfig,
    plan: CatchPlan,
) -> dict[str, Any]:
    """The experiment's JSON-ready report (non-finite values are None). ``trials`` counts
    the balls that left the board (the rate's denominator); ``requested`` all of them.
    ``config`` and ``plan`` are the ones :func:`check_settings` gave for ``settings``."""
    vision = config.vision
    assert vision is not None
    rolled = [r for r in results if r.outcome != "no exit"]
    caught = sum(r.outcome == "caught" for r in rolled)
    n = len(rolled)
    misses = {c: sum(r.outcome == c for r in rolled) for c in CAUSES}
    sim = sum(r.sim_s for r in results)
    trial_wall = sum(r.wall_s for r in results)
    exits = np.array([r.exit_u for r in rolled if math.isfinite(r.exit_u)])
    out: dict[str, Any] = {
        "strategy": settings.strategy,
        "trials": n,
        "requested": len(results),
        "seed": results[0].seed if results else None,
        "caught": caught,
        "catch_rate": caught / n if n else math.nan,
        "ci95": list(wilson(caught, n)),
        "misses": dict(sorted(misses.items(), key=lambda kv: -kv[1])),
        "no_exit": len(results) - n,
        "vision_period_ms": vision.update_period_s * 1e3,
        "vision_latency_ms": vision.latency_s * 1e3,
        "camera": vision.camera,
        "config": settings.config,
        "layout_file": settings.layout_file,
        "vision_file": settings.vision_file,
        "catch_file": settings.catch_file,
        "pins": settings.pins,
        "tilt_deg": settings.tilt_deg,
        "prediction_w": plan.w,
        "cup_tilt_deg": plan.cup_tilt_deg,
        "real_time_factor": sim / trial_wall if trial_wall > 0 else math.nan,
        "simulated_s": sim,
        "wall_s": wall_s,
        "workers": workers,
        "exit_u_std_m": float(exits.std(ddof=1)) if exits.size > 1 else math.nan,
        "cup_inner_diameter_m": CUP_INNER_DIAMETER,
        "results": [r.summary() for r in results],
    }
    dumps = [r for r in results if r.dumped is not None]
    if dumps:
        out["dumped"] = sum(bool(r.dumped) for r in dumps)
        out["back_before_ball"] = sum(bool(r.back_before_ball) for r in dumps)
    return json_safe(out)
