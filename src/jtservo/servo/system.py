"""The Servo Level as a system: its config, and the lockstep simulation with the plant.

A :class:`SystemConfig` names the allocation, triggers and execution times (an
``rcs`` config), the servo settings and the interface timing. :class:`ServoSystem`
runs the processes of :mod:`jtservo.servo.processes` on simulated processors together
with the emulated K-1607 and the MuJoCo arm, deterministically.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.primitive import buffers as primitive_buffers
from jtservo.rcs import config as rcs_config
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.lockstep import LockstepExecutor
from jtservo.rcs.process import Period
from jtservo.rcs.store import LocalStore
from jtservo.rcs.trace import APPLY, WRITE, Trace
from jtservo.robot import k1607
from jtservo.robot.exceptions import ArmDataError
from jtservo.sensory import buffers as vision_buffers
from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.settings import VisionSettings
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.servo.processes import ServoSettings, build, factories
from jtservo.sim.controller import ControllerDevice, K1607Controller
from jtservo.sim.framegrabber import FrameGrabber, Grab
from jtservo.sim.link import SerialLink
from jtservo.sim.plant import Plant

Array = NDArray[np.float64]
#: Every common-memory record of the system: the Servo Level's, the link's, the Primitive's.
SCHEMAS = (*bufs.SCHEMAS, *primitive_buffers.SCHEMAS)
BUFFERS = frozenset(s.name for s in SCHEMAS) | frozenset(vision_buffers.NAMES)
PRESETS = ("seed", "measured", "fast", "realtime")
_SETTINGS_KEYS = {
    "max_feedback_age_s",
    "max_kinematics_age_s",
    "max_model_age_s",
    "max_excmd_age_s",
    "max_switch_s",
    "switch_blend_s",
    "reply_timeout_s",
    "servo_file",
}
_FILE_KEYS = ("servo_file", "gains_file", "planning_file", "catch_file", "command_velocity")
_INTERFACE_KEYS = {"tick_s", "watchdog_s", "command_transfer_s", "feedback_transfer_s"}


@dataclass(frozen=True)
class SystemConfig:
    """A whole Servo Level configuration.

    Attributes:
        name: the config's name.
        description: one line.
        rcs: processes, triggers, execution times and processors.
        settings: what the processes need (ages, blend time, interface timing).
        measure: True if execution times are to be measured on this host first.
        source: where it came from.
        table: the parsed table it was built from (to derive variants).
    """

    name: str
    description: str
    rcs: rcs_config.RcsConfig
    settings: ServoSettings
    measure: bool = False
    source: str = ""
    table: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def vision(self) -> VisionSettings | None:
        """The ball-catching vision, if this config runs it."""
        return self.settings.vision

    def schemas(self) -> tuple[Any, ...]:
        """Every common-memory record of this config (the vision's if it has one)."""
        v = self.settings.vision
        return SCHEMAS if v is None else (*SCHEMAS, *vision_buffers.schemas(v.width, v.height))

    def with_vision(self, vision: VisionSettings) -> SystemConfig:
        """A copy that also runs the vision processes with these settings."""
        from dataclasses import asdict

        table = {**self.table, "vision": asdict(vision)}
        return replace(SystemConfig.from_table(table, self.source), measure=self.measure)

    @property
    def period_s(self) -> float:
        """The servo period: the RRC Communications cycle, s."""
        return self.settings.period_s

    @classmethod
    def load(cls, name_or_path: str | Path = "seed") -> SystemConfig:
        """A packaged preset (``seed``, ``measured``, ``fast``, ``realtime``) or a TOML file.

        Raises:
            ConfigError: unknown preset, missing or malformed file, or a bad entry.
        """
        text_name = str(name_or_path)
        if text_name in PRESETS:
            ref = resources.files("jtservo.servo").joinpath(f"data/processes/{text_name}.toml")
            text, source = ref.read_text(), f"preset '{text_name}'"
        else:
            path = Path(text_name)
            if not path.is_file():
                raise ConfigError(
                    "config",
                    f"'{text_name}' is neither a preset nor a file",
                    f"one of {', '.join(PRESETS)}, or a TOML file",
                )
            try:
                text, source = path.read_text(encoding="utf-8"), str(path)
            except (OSError, UnicodeDecodeError) as exc:
                raise ConfigError(
                    "config", f"cannot read {path}: {exc}", "a UTF-8 TOML file"
                ) from None
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("config", f"{source} is not valid TOML ({exc})", "TOML") from None
        return cls.from_table(table, source)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "") -> SystemConfig:
        """Builds and checks a config from a parsed TOML table."""
        known_top = {
            "name",
            "description",
            "physics_step_s",
            "servo_period_s",
            "exec_s",
            "processes",
            "processors",
            "execution",
            "interface",
            "primitive",
            "vision",
        }
        extra = set(table) - known_top
        if extra:
            raise ConfigError("config", f"unknown keys {sorted(extra)}", str(sorted(known_top)))
        step = table.get("physics_step_s", 0.0005)
        if not isinstance(step, (int, float)) or not (1e-5 <= step <= 0.005):
            raise ConfigError("physics_step_s", repr(step), "1e-5 to 5e-3 s")
        vision = None
        if "vision" in table:
            vt = table["vision"]
            if not isinstance(vt, Mapping):
                raise ConfigError("vision", repr(vt), "a table of vision settings")
            try:
                vision = VisionSettings.load(None, **dict(vt))
            except InvalidVisionError as exc:
                raise ConfigError(f"vision.{exc.field}", exc.problem, exc.allowed) from None
            extra_rcs = vision.rcs_table()
            clash = set(extra_rcs["processes"]) & set(table.get("processes", {}))
            if clash:
                raise ConfigError(
                    "processes", f"{sorted(clash)} set twice", "vision processes from [vision]"
                )
            table = {
                **table,
                "processes": {**table.get("processes", {}), **extra_rcs["processes"]},
                "processors": [*table.get("processors", []), *extra_rcs["processors"]],
            }
        rc = rcs_config.parse(table, tuple(factories()), BUFFERS, float(step))
        missing = sorted(set(bufs.PROCESSES) - set(rc.processes))
        if missing:
            raise ConfigError(
                "processes", f"{missing} not configured", "all of " + str(bufs.PROCESSES)
            )
        measure = table.get("exec_s") == "measured"
        if "exec_s" in table and not measure:
            raise ConfigError("exec_s", repr(table["exec_s"]), "'measured' or absent")
        ex = dict(table.get("execution", {}))
        bad = set(ex) - _SETTINGS_KEYS
        if bad:
            raise ConfigError(
                "execution", f"unknown keys {sorted(bad)}", str(sorted(_SETTINGS_KEYS))
            )
        prim = dict(table.get("primitive", {}))
        bad = set(prim) - {"gains_file", "planning_file", "catch_file", "command_velocity"}
        if bad:
            raise ConfigError(
                "primitive",
                f"unknown keys {sorted(bad)}",
                "gains_file, planning_file, catch_file, command_velocity",
            )
        for key in ("gains_file", "planning_file", "catch_file", "servo_file"):
            value = {**ex, **prim}.get(key)
            if value is not None and not isinstance(value, str):
                raise ConfigError(key, repr(value), "a file path (a string)")
        if not isinstance(prim.get("command_velocity", True), bool):
            raise ConfigError(
                "primitive.command_velocity", repr(prim["command_velocity"]), "true or false"
            )
        ex.update(prim)
        itf = dict(table.get("interface", {}))
        bad = set(itf) - _INTERFACE_KEYS
        if bad:
            raise ConfigError(
                "interface", f"unknown keys {sorted(bad)}", str(sorted(_INTERFACE_KEYS))
            )
        for k, v in {**ex, **itf}.items():
            if k not in _FILE_KEYS and (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < 0
            ):
                raise ConfigError(k, repr(v), "a non-negative number of seconds")
        period = table.get("servo_period_s", 0.005)
        if (
            isinstance(period, bool)
            or not isinstance(period, (int, float))
            or not math.isfinite(period)
            or period <= 0
        ):
            raise ConfigError("servo_period_s", repr(period), "a positive number of seconds")
        settings = ServoSettings(
            period_s=float(period), interface_overrides=tuple(itf.items()), vision=vision, **ex
        )
        try:
            iface = settings.interface()
        except ArmDataError as exc:
            raise ConfigError("interface", str(exc), "positive times, watchdog ≥ tick") from None
        try:  # here, not in a child process after the start
            settings.servo_params()
        except InvalidInputError as exc:
            raise ConfigError("execution.servo_file", str(exc), "a valid servo file") from None
        rcs_config.multiple_of("interface.tick_s", iface.tick_s, float(step))
        # The link paces RRC Communications: an exchange takes the round trip, rounded up
        # to the next tick. That is the servo period; the config must say the same.
        round_trip = iface.command_transfer_s + iface.feedback_transfer_s
        ticks = math.ceil(round_trip / iface.tick_s - 1e-9)
        if abs(period - ticks * iface.tick_s) > 1e-9:
            raise ConfigError(
                "servo_period_s",
                f"{period} s",
                f"the link's exchange time, {ticks} tick(s) of {iface.tick_s} s "
                f"(round trip {round_trip} s)",
            )
        rrc = rc.processes["rrc_communications"].trigger
        if isinstance(rrc, Period) and rrc.period_s < round_trip:
            raise ConfigError(
                "processes.rrc_communications.period_s",
                f"{rrc.period_s} s",
                f"at least the link's round trip, {round_trip} s",
            )
        if not settings.reply_timeout_s > round_trip:
            raise ConfigError(
                "execution.reply_timeout_s",
                f"{settings.reply_timeout_s} s",
                f"more than the link's round trip {round_trip} s",
            )
        base = {k: v for k, v in table.items() if k != "vision"}
        if vision is not None:  # the table without the vision's generated entries
            base["processes"] = {
                k: v for k, v in table["processes"].items() if k not in vision_buffers.PROCESSES
            }
            base["processors"] = [
                b for b in table["processors"] if b.get("name") not in vision_settings_boards()
            ]
        return cls(
            str(table.get("name", "custom")),
            str(table.get("description", "")),
            rc,
            settings,
            measure,
            source,
            base,
        )

    def with_exec_times(self, exec_s: Mapping[str, float]) -> SystemConfig:
        """A copy with some modelled execution times replaced, s."""
        procs = dict(self.rcs.processes)
        for n, t in exec_s.items():
            if n not in procs:
                raise ConfigError("exec_s", f"unknown process '{n}'", str(sorted(procs)))
            if not (math.isfinite(t) and t > 0):
                raise ConfigError(f"exec_s.{n}", repr(t), "a positive number of s")
            procs[n] = replace(procs[n], exec_s=float(t))
        return replace(self, rcs=replace(self.rcs, processes=procs), measure=False)

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary of allocation, periods, execution times and interface."""
        i = self.settings.interface()
        return {
            "name": self.name,
            "description": self.description,
            "servo_period_ms": self.period_s * 1e3,
            **self.rcs.describe(),
            "interface": {
                "tick_ms": i.tick_s * 1e3,
                "watchdog_ms": i.watchdog_s * 1e3,
                "command_transfer_ms": i.command_transfer_s * 1e3,
                "feedback_transfer_ms": i.feedback_transfer_s * 1e3,
            },
        }


def vision_settings_boards() -> frozenset[str]:
    """The processors the vision adds to a config."""
    from jtservo.sensory.settings import PROCESSORS

    return frozenset(PROCESSORS)


@dataclass
class PlantLog:
    """The plant's truth at every controller tick (for evaluation, not control)."""

    t: list[float] = field(default_factory=list)
    q: list[Array] = field(default_factory=list)
    tool: list[Array] = field(default_factory=list)
    tau: list[Array] = field(default_factory=list)
    braked: list[bool] = field(default_factory=list)

    def record(self, t: float, plant: Plant) -> None:
        """Appends the plant's state at time ``t`` (s)."""
        self.t.append(t)
        self.q.append(plant.q)
        self.tool.append(plant.tool_position)
        self.tau.append(plant.commanded_torque)
        self.braked.append(plant.braked)

    def arrays(self) -> dict[str, Array]:
        """t (N,), q (N, 7), tool (N, 3), braked (N,) at each tick; tau (N, 7), the torque
        applied from that tick on (after the limits)."""
        return {k: np.asarray(getattr(self, k)) for k in ("t", "q", "tool", "tau", "braked")}


class ServoSystem:
    """The Servo Level processes, the emulated controller and the arm, in lockstep.

    Args:
        config: the system config (its execution times must be known: measure first
            with :func:`measure_exec_times` for ``exec_s = "measured"`` configs).
        plant: the simulated arm (default: the nominal K-1607 at its ready pose).
        log_plant: record the plant's truth every tick.
        grab: the camera (takes an image of the plant's scene now); required when the
            config runs the vision.
    """

    def __init__(
        self,
        config: SystemConfig,
        plant: Plant | None = None,
        log_plant: bool = True,
        grab: Grab | None = None,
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
        iface = config.settings.interface()
        self.store = LocalStore(config.schemas())
        self.trace = Trace()
        self.link = SerialLink(
            self.store, iface.command_transfer_s, iface.feedback_transfer_s, self.trace.recorder()
        )
        self.controller = K1607Controller(self.plant, self.link, iface, on_apply=self._applied)
        self.log = PlantLog() if log_plant else None
        #: Called with (t s, plant) at every controller tick, before the physics step.
        self.recorders: list[Callable[[float, Plant], None]] = []
        self.processes = build(list(config.rcs.processes), config.settings)
        devices: dict[str, Any] = {}
        self.framegrabber: FrameGrabber | None = None
        if config.vision is not None:
            if grab is None:
                raise ConfigError("vision", "the config runs the vision", "a camera (grab)")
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
            bufs.ActivationTable(self.store),
            devices=devices,
            endpoints={"serial_link": self.link},
            wake_hint=self.link.next_arrival_ns,
        )
        self.trace.processor.update(self.executor.trace.processor)
        self.executor.trace = self.trace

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
        gains, and the system runs ``settle_s`` more so that the arm comes to rest. An
        arm that never left its brakes stays on them.
        """
        from jtservo.servo.gains import FREE_SPACE
        from jtservo.spatial import quat_from_matrix

        for name in ("primitive_planning", "primitive_execution"):
            if name in self.processes:
                self.kill_process(name)
        jf = self.read("joint_feedback")
        if not jf.empty:
            p, R = self.config.settings.model().pose(np.asarray(jf["q"], dtype=float))
            self.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE))
        self.run(settle_s)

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
        return out


@contextmanager
def held_on_interrupt(system: ServoSystem, settle_s: float = 1.0) -> Iterator[None]:
    """Ctrl-C (or SIGTERM, which the command line turns into it) inside the block brings
    the arm to a safe hold (:meth:`ServoSystem.safe_hold`) before it propagates."""
    try:
        yield
    except KeyboardInterrupt:
        system.safe_hold(settle_s)
        raise


def measure_exec_times(config: SystemConfig, duration_s: float = 0.5) -> dict[str, float]:
    """Each process's median wall-clock time per cycle on this host, s.

    Runs the system in lockstep for ``duration_s`` holding the ready pose in world mode
    (so that every Cartesian process runs), timing each process's own code.
    """
    from jtservo.servo.gains import FREE_SPACE
    from jtservo.spatial import quat_from_matrix

    probe = ServoSystem(replace(config, measure=False), log_plant=False)
    model = config.settings.model()
    p, R = model.pose(k1607.spec().ready_q)
    probe.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE))
    probe.run(duration_s)
    probe.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE, frame="tool"))
    probe.run(duration_s)
    host = probe.trace.host_ns
    return {n: float(np.median(v)) / rcs_config.NS for n, v in host.items() if v}
