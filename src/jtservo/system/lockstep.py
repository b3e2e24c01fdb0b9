"""The lockstep system: every process of a config, the emulated K-1607 and the MuJoCo
arm in simulated time, in one OS process, deterministically.

The processes run on simulated processors (:class:`jtservo.rcs.lockstep.
LockstepExecutor`) with the controller and, when the config runs the vision, the
camera's frame grabber as devices on the same clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.rcs import config as rcs_config
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.lockstep import LockstepExecutor
from jtservo.rcs.store import LocalStore
from jtservo.rcs.trace import APPLY, WRITE, Trace
from jtservo.robot import k1607
from jtservo.sensory.settings import VisionSettings
from jtservo.sensory.timing import vision_timing
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.sim.board import BOARD_CAMERA, BallReleaser, BallRolls
from jtservo.sim.camera import board_camera
from jtservo.sim.catching import board_of
from jtservo.sim.controller import ControllerDevice, K1607Controller
from jtservo.sim.framegrabber import FrameGrabber, Grab
from jtservo.sim.link import SerialLink
from jtservo.sim.plant import Plant
from jtservo.sim.plant_log import PlantLog
from jtservo.spatial import quat_from_matrix
from jtservo.system import registry
from jtservo.system.config import SystemConfig

Array = NDArray[np.float64]


#: A held arm is still below this tool speed, m/s.
STILL_M_S = 0.001
#: How long a safe hold may run on, past its settling time, for the arm to be still, s.
STILL_WAIT_S = 5.0
_STILL_WINDOW_S = 0.05  # the speed is measured over this window


class LockstepSystem:
    """Every process of a config, the emulated controller and the arm, in lockstep.

    Args:
        config: the system config (its execution times must be known: measure first
            with :func:`measure_exec_times` for ``exec_s = "measured"`` configs).
        plant: the simulated arm (default: the nominal K-1607 at its ready pose).
        log_plant: record the plant's truth every tick.
        grab: the camera (takes an image of the plant's scene now) when the config runs
            the vision; default: the scene's board camera, as the vision settings name it.
        rolls: when to release the ball from the top of the board (the plant's scene
            must have the board), or None.

    Raises:
        ConfigError: the plant's timestep is not the config's, or rolls without a board.
    """

    def __init__(
        self,
        config: SystemConfig,
        plant: Plant | None = None,
        log_plant: bool = True,
        grab: Grab | None = None,
        rolls: BallRolls | None = None,
    ):
        if config.measure:
            # Measured on the Servo and Primitive processes alone: the vision's times stay
            # modelled (they are its latency).
            probe = config if config.vision is None else SystemConfig.from_table(config.table)
            config = config.with_exec_times(measure_exec_times(probe))
        self.config = config
        self.plant = plant if plant is not None else Plant(k1607.spec(), config.rcs.step_s)
        if abs(self.plant.timestep - config.rcs.step_s) > 1e-12:
            raise ConfigError(
                "physics_step_s",
                f"{config.rcs.step_s} s",
                f"the plant's timestep, {self.plant.timestep} s",
            )
        iface = config.servo.interface()
        self.store = LocalStore(config.schemas())
        self.trace = Trace()
        self.link = SerialLink(
            self.store, iface.command_transfer_s, iface.feedback_transfer_s, self.trace.recorder()
        )
        self.controller = K1607Controller(self.plant, self.link, iface, on_apply=self._applied)
        self.log = PlantLog() if log_plant else None
        #: Called with (t s, plant) at every controller tick, before the physics step.
        self.recorders: list[Callable[[float, Plant], None]] = []
        self.releaser: BallReleaser | None = None
        if rolls is not None:
            board = board_of(self.plant.scene)
            if board is None:
                raise ConfigError("rolls", "balls to release", "a plant whose scene has the board")
            releaser = self.releaser = BallReleaser(board, rolls)
            self.recorders.append(lambda t, p: releaser.at(rcs_config.to_ns(t), p.model, p.data))
        self.processes = registry.build(config.rcs.processes, config.levels)
        devices: dict[str, Any] = {}
        self.framegrabber: FrameGrabber | None = None
        self._camera: object | None = None
        if config.vision is not None:
            if grab is None:
                grab = self._board_camera(config.vision)
            self.framegrabber = FrameGrabber(
                self.store, config.vision, grab, self._grabbed, start_s=0.0
            )
            # First at an instant: an exposure sees the plant before that tick's step.
            devices["camera"] = self.framegrabber
        devices["controller"] = ControllerDevice(self.controller, self._record)
        self.executor = LockstepExecutor(
            config.rcs,
            self.processes,
            self.store,
            registry.activation(self.store),
            devices=devices,
            endpoints={"serial_link": self.link},
            wake_hint=self.link.next_reply_ns,
        )
        self.trace.processor.update(self.executor.trace.processor)
        self.executor.trace = self.trace

    def _board_camera(self, vision: VisionSettings) -> Grab:
        """The plant's board camera, as the vision settings name it."""
        try:
            self.plant.model.camera(BOARD_CAMERA)
        except KeyError:
            raise ConfigError(
                "vision", "the config runs the vision", "a plant whose scene has the board"
            ) from None
        camera = board_camera(vision, self.plant.model, self.plant.data)
        self._camera = camera
        plant = self.plant
        return lambda: (camera.capture(plant.model, plant.data), plant.time)

    def close(self) -> None:
        """Frees the camera the system made (a renderer's GL context); safe to call twice."""
        camera, self._camera = self._camera, None
        close = getattr(camera, "close", None)
        if close is not None:
            close()

    def _record(self, t: float) -> None:
        if self.log is not None:
            self.log.record(t, self.plant)
        for r in self.recorders:
            r(t, self.plant)

    def _grabbed(self, name: str, seq: int, t_ns: int, t_sample: float) -> None:
        self.trace.add(t_ns, WRITE, name, seq, t_sample)

    def _applied(self, t_apply: float, t_sample: float) -> None:
        self.trace.add(rcs_config.to_ns(t_apply), APPLY, "k1607", 0, t_sample)

    @property
    def now(self) -> float:
        """Simulated time, s."""
        return self.executor.now_ns / rcs_config.NS

    def command(self, cmd: ServoCommand) -> None:
        """Sends a Servo command to the Job Assigner directly, as Primitive Execution does
        (while a Primitive motion runs, its next cycle overwrites this)."""
        self.write("servo_command", bufs.encode(cmd))

    def write(self, name: str, values: dict[str, Any]) -> None:
        """Writes a buffer from outside the processes (the operator), traced."""
        seq = self.store.write(name, values, self.now)
        self.trace.add(self.executor.now_ns, WRITE, name, seq)

    def run(self, duration: float) -> None:
        """Advances the whole system by ``duration`` s of simulated time."""
        self.executor.run_until(self.now + duration)

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """An operator's stop: the Primitive Level stops and the arm holds where it is.

        The Primitive processes are stopped (so that nothing overwrites the command), the
        Job Assigner gets a world-mode hold of the pose measured now, with the free-space
        gains, and the system runs ``settle_s`` more, and on until the tool is still
        (below :data:`STILL_M_S`, for at most :data:`STILL_WAIT_S` more). An arm that
        never left its brakes stays on them.
        """
        for name in ("primitive_planning", "primitive_execution"):
            if name in self.processes:
                self.kill_process(name)
        jf = self.read("joint_feedback")
        if not jf.empty:
            p, R = self.config.servo.model().pose(np.asarray(jf["q"], dtype=float))
            self.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE))
        self.run(settle_s)
        # Still: two windows running under half the bound (a margin for the small
        # shake of a held arm, measured over any shorter stretch after).
        deadline = self.now + STILL_WAIT_S
        before, calm = self.plant.tool_position.copy(), 0
        while self.now < deadline and calm < 2:
            self.run(_STILL_WINDOW_S)
            after = self.plant.tool_position.copy()
            slow = np.linalg.norm(after - before) < 0.5 * STILL_M_S * _STILL_WINDOW_S
            calm = calm + 1 if slow else 0
            before = after

    def kill_process(self, name: str) -> None:
        """Stops one process for good (failure injection)."""
        self.executor.kill_process(name)

    def kill_processor(self, name: str) -> None:
        """Stops one processor and every process on it (failure injection)."""
        self.executor.kill_processor(name)

    def read(self, buffer: str) -> Any:
        """The latest record of a common-memory buffer."""
        return self.store.read(buffer)

    def summary(self, since_s: float = 0.0) -> dict[str, Any]:
        """Trace figures (execution times, around-the-loop) and scheduling statistics."""
        out = self.trace.summary(rcs_config.to_ns(since_s))
        stats = self.executor.stats()
        out["overruns"] = {n: s["overruns"] for n, s in stats.items()}
        out["config"] = self.config.describe()
        if self.config.vision is not None:
            releases = 0 if self.releaser is None else self.releaser.released
            out["vision"] = {
                **vision_timing(self.trace, self.config.vision),
                "ball_releases": releases,
            }
        return out


def measure_exec_times(config: SystemConfig, duration_s: float = 0.5) -> dict[str, float]:
    """Each process's median wall-clock time per cycle on this host, s.

    Runs the system in lockstep for ``duration_s`` holding the ready pose in world mode
    (so that every Cartesian process runs), timing each process's own code.
    """
    probe = LockstepSystem(replace(config, measure=False), log_plant=False)
    model = config.servo.model()
    p, R = model.pose(k1607.spec().ready_q)
    probe.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE))
    probe.run(duration_s)
    probe.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE, frame="tool"))
    probe.run(duration_s)
    host = probe.trace.host_ns
    return {n: float(np.median(v)) / rcs_config.NS for n, v in host.items() if v}
