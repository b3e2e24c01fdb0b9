"""The system config: the allocation of every level's processes to processors, their
triggers and execution times, and each level's settings, composed.

A config file (a packaged preset, ``seed``, ``measured``, ``fast``, ``realtime``,
``realtime-1khz``, or a TOML file) is checked whole when it is loaded, before anything
starts: the processes and processors (:func:`jtservo.rcs.config.parse`), the servo
period against the serial link's exchange time, the settings of each level. The
composed :class:`LevelSettings` is what every process is built from, in lockstep or
in a spawned OS process.

For real time a config may also harden its OS processes (:mod:`jtservo.rcs.hardening`):
a SCHED_FIFO ``priority`` and a ``cpu`` in a processor's entry and in the ``[plant]``
table (the plant's OS process, the emulated controller's), and the ``[realtime]``
table (memory locking, the garbage collector, and ``harden = false`` to ask for none
of it).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field

from jtservo.exceptions import InvalidInputError
from jtservo.primitive.settings import PrimitiveSettings
from jtservo.rcs import config as rcs_config
from jtservo.rcs.config import Placement, ProcessEntry, ProcessorEntry, RcsTable, RealtimeTable
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.hardening import Hardening
from jtservo.rcs.process import Period
from jtservo.rcs.schema import RecordSchema
from jtservo.robot.exceptions import ArmDataError
from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.settings import VisionSettings
from jtservo.servo import buffers as servo_buffers
from jtservo.servo.settings import ServoSettings
from jtservo.settings import (
    Allowed,
    Real,
    SettingsBase,
    Text,
    settings,
    table_of_preset_or_file,
)
from jtservo.system import registry
from jtservo.system.registry import LevelSettings

PRESETS = ("seed", "measured", "fast", "realtime", "realtime-1khz")
_LINK_S = Annotated[float | None, Real(0.0, 1.0, "s", gt=True)]


@settings
class InterfaceTable(SettingsBase):
    """A config's ``[interface]`` table: changes to the K-1607 interface's timing, s."""

    error = ConfigError
    tick_s: _LINK_S = None
    watchdog_s: _LINK_S = None
    command_transfer_s: _LINK_S = None
    feedback_transfer_s: _LINK_S = None

    def overrides(self) -> dict[str, float]:
        """The times given, by name."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@settings
class ConfigFile(SettingsBase):
    """A system config file, typed: the top-level keys and each table's type. The
    ``[execution]``, ``[primitive]`` and ``[vision]`` tables are each level's own
    settings (:class:`ServoSettings`, :class:`PrimitiveSettings`,
    :class:`VisionSettings`), checked by them; ``[realtime]`` and ``[plant]`` say how the
    real-time OS processes are hardened."""

    error = ConfigError
    processes: Annotated[
        dict[str, ProcessEntry], Field(min_length=1), Allowed("a table of process entries")
    ]
    processors: Annotated[
        tuple[ProcessorEntry, ...], Field(min_length=1), Allowed("a list of {name, processes}")
    ]
    name: Text = "custom"
    description: Text = ""
    physics_step_s: Annotated[float, Real(1e-5, 0.005, "s")] = 0.0005
    servo_period_s: Annotated[float, Real(0.0, 0.1, "s", gt=True)] = 0.005
    exec_s: Annotated[Literal["measured"] | None, Allowed("'measured' or absent")] = None
    execution: Annotated[dict[str, Any], Allowed("a table")] = dataclasses.field(
        default_factory=dict
    )
    interface: InterfaceTable = dataclasses.field(default_factory=InterfaceTable)
    primitive: Annotated[dict[str, Any], Allowed("a table")] = dataclasses.field(
        default_factory=dict
    )
    vision: Annotated[dict[str, Any] | None, Allowed("a table of vision settings")] = None
    realtime: RealtimeTable = dataclasses.field(default_factory=RealtimeTable)
    plant: Placement = dataclasses.field(default_factory=Placement)


#: Settings a level gets from the system, not from its table in the file.
_DERIVED = {
    "execution": ("period_s", "interface_overrides", "servo_overrides"),
    "primitive": ("max_kinematics_age_s", "catches", "board_file"),
}


def _level(table: str, values: Mapping[str, Any], cls: Any, **derived: Any) -> Any:
    """A level's settings from its table in the file and what the system gives it."""
    for key in values:
        if key in _DERIVED[table]:
            known = [f for f in cls.__pydantic_fields__ if f not in _DERIVED[table]]
            raise ConfigError(f"{table}.{key}", "unknown key", ", ".join(known))
    try:
        return cls(**values, **derived)
    except InvalidInputError as exc:
        key = "servo_period_s" if exc.field == "period_s" else f"{table}.{exc.field}"
        raise ConfigError(key, exc.problem, exc.allowed) from None


@dataclass(frozen=True)
class SystemConfig:
    """A whole system's configuration: processes, processors and every level's settings.

    Attributes:
        name: the config's name.
        description: one line.
        rcs: processes, triggers, execution times and processors.
        servo: the Servo Level's settings (ages, blend time, interface timing).
        primitive: the Primitive Level's (files, command velocity, the board pose).
        vision: the vision's, or None when the system does not run it.
        measure: True if execution times are to be measured on this host first.
        source: where it came from.
        table: the parsed table it was built from (to derive variants).
    """

    name: str
    description: str
    rcs: rcs_config.RcsConfig
    servo: ServoSettings
    primitive: PrimitiveSettings
    vision: VisionSettings | None = None
    measure: bool = False
    source: str = ""
    table: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    plant: Placement = field(default_factory=Placement)

    def hardening(self, child: str) -> Hardening:
        """What a real-time child (a processor, or ``"plant"``) asks of the OS."""
        if child == "plant":
            return self.rcs.realtime.request(self.plant.priority, self.plant.cpu)
        return self.rcs.hardening(child)

    @property
    def levels(self) -> LevelSettings:
        """Each level's settings, as the processes are built from them."""
        return LevelSettings(self.servo, self.primitive, self.vision)

    def schemas(self) -> tuple[RecordSchema, ...]:
        """Every common-memory record of this config (the vision's if it has one)."""
        return registry.schemas(self.vision)

    def with_vision(self, vision: VisionSettings) -> SystemConfig:
        """A copy that also runs the vision processes with these settings."""
        table = {**self.table, "vision": asdict(vision)}
        return replace(SystemConfig.from_table(table, self.source), measure=self.measure)

    @property
    def period_s(self) -> float:
        """The servo period: the RRC Communications cycle, s."""
        return self.servo.period_s

    @classmethod
    def load(cls, name_or_path: str | Path = "seed") -> SystemConfig:
        """A packaged preset (``seed``, ``measured``, ``fast``, ``realtime``,
        ``realtime-1khz``) or a TOML file.

        Raises:
            ConfigError: unknown preset, missing or malformed file, or a bad entry.
        """
        table, source = table_of_preset_or_file(
            name_or_path, PRESETS, "jtservo.system", "data", "config", ConfigError
        )
        return cls.from_table(table, source)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "") -> SystemConfig:
        """Builds and checks a config from a parsed TOML table.

        Raises:
            ConfigError: a bad key, value, process or allocation, or a servo period that
                is not the serial link's exchange time; ``field`` names ``source`` (if
                given) and the key.
        """
        try:
            return cls._from_file(ConfigFile.from_table(table), table, source)
        except ConfigError as exc:
            if not source:
                raise
            raise ConfigError(f"{source}: {exc.field}", exc.problem, exc.allowed) from None

    @classmethod
    def _from_file(cls, f: ConfigFile, table: Mapping[str, Any], source: str) -> SystemConfig:
        step = f.physics_step_s
        processes, processors = dict(f.processes), list(f.processors)
        vision = None
        if f.vision is not None:
            try:
                vision = VisionSettings.load(None, **f.vision)
            except InvalidVisionError as exc:
                raise ConfigError(f"vision.{exc.field}", exc.problem, exc.allowed) from None
            extra = RcsTable.from_table(vision.rcs_table())
            clash = set(extra.processes) & set(processes)
            if clash:
                raise ConfigError(
                    "processes", f"{sorted(clash)} set twice", "vision processes from [vision]"
                )
            processes.update(extra.processes)
            processors.extend(extra.processors)
        rc = rcs_config.parse(
            RcsTable(processes, tuple(processors), f.realtime),
            tuple(registry.LEVEL_OF),
            registry.BUFFERS,
            step,
        )
        registry.check_triggers(rc)
        missing = sorted(set(servo_buffers.PROCESSES) - set(rc.processes))
        if missing:
            raise ConfigError(
                "processes", f"{missing} not configured", "all of " + str(servo_buffers.PROCESSES)
            )
        period = f.servo_period_s
        overrides = f.interface.overrides()
        servo = _level(
            "execution",
            f.execution,
            ServoSettings,
            period_s=period,
            interface_overrides=tuple(overrides.items()),
        )
        try:
            iface = servo.interface()
        except ArmDataError as exc:  # the interface data with this config's changes
            key = f"interface.{exc.field.rpartition('.')[2]}"
            raise ConfigError(key, exc.problem, exc.allowed) from None
        try:  # here, not in a child process after the start
            servo.servo_params()
        except InvalidInputError as exc:
            key = f"execution.servo_file: {exc.field}"
            raise ConfigError(key, exc.problem, exc.allowed) from None
        rcs_config.multiple_of("interface.tick_s", iface.tick_s, step)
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
        if not servo.reply_timeout_s > round_trip:
            raise ConfigError(
                "execution.reply_timeout_s",
                f"{servo.reply_timeout_s} s",
                f"more than the link's round trip {round_trip} s",
            )
        primitive = _level(
            "primitive",
            f.primitive,
            PrimitiveSettings,
            max_kinematics_age_s=servo.max_kinematics_age_s,
            catches=vision is not None,
            board_file=None if vision is None else vision.board_file,
        )
        base = {k: v for k, v in table.items() if k != "vision"}  # without the vision's
        return cls(
            f.name,
            f.description,
            rc,
            servo,
            primitive,
            vision,
            f.exec_s == "measured",
            source,
            base,
            f.plant,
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
        """A JSON-ready summary of allocation, periods, execution times and interface
        (and, where the config hardens its real-time processes, ``realtime``)."""
        i = self.servo.interface()
        rcs = self.rcs.describe()
        if self.plant != Placement():
            rt = rcs.setdefault("realtime", self.rcs.describe_realtime())
            rt["plant"] = {"priority": self.plant.priority, "cpu": self.plant.cpu}
        return {
            "name": self.name,
            "description": self.description,
            "servo_period_ms": self.period_s * 1e3,
            **rcs,
            "interface": {
                "tick_ms": i.tick_s * 1e3,
                "watchdog_ms": i.watchdog_s * 1e3,
                "command_transfer_ms": i.command_transfer_s * 1e3,
                "feedback_transfer_ms": i.feedback_transfer_s * 1e3,
            },
        }
