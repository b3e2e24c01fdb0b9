"""The system config: the allocation of every level's processes to processors, their
triggers and execution times, and each level's settings, composed.

A config file (a packaged preset, ``seed``, ``measured``, ``fast``, ``realtime``, or a
TOML file) is checked whole when it is loaded, before anything starts: the processes and
processors (:func:`jtservo.rcs.config.parse`), the servo period against the serial
link's exchange time, the settings of each level. The composed :class:`LevelSettings`
is what every process is built from, in lockstep or in a spawned OS process.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from jtservo.exceptions import InvalidInputError
from jtservo.primitive.settings import PrimitiveSettings
from jtservo.rcs import config as rcs_config
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.process import Period
from jtservo.rcs.schema import RecordSchema
from jtservo.robot.exceptions import ArmDataError
from jtservo.sensory import buffers as vision_buffers
from jtservo.sensory.exceptions import InvalidVisionError
from jtservo.sensory.settings import PROCESSORS as VISION_PROCESSORS
from jtservo.sensory.settings import VisionSettings
from jtservo.servo import buffers as servo_buffers
from jtservo.servo.settings import ServoSettings
from jtservo.system import registry
from jtservo.system.registry import LevelSettings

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
        """A packaged preset (``seed``, ``measured``, ``fast``, ``realtime``) or a TOML file.

        Raises:
            ConfigError: unknown preset, missing or malformed file, or a bad entry.
        """
        text_name = str(name_or_path)
        if text_name in PRESETS:
            ref = resources.files("jtservo.system").joinpath(f"data/{text_name}.toml")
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
        rc = rcs_config.parse(table, tuple(registry.LEVEL_OF), registry.BUFFERS, float(step))
        missing = sorted(set(servo_buffers.PROCESSES) - set(rc.processes))
        if missing:
            raise ConfigError(
                "processes", f"{missing} not configured", "all of " + str(servo_buffers.PROCESSES)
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
        try:
            settings = ServoSettings(
                period_s=float(period), interface_overrides=tuple(itf.items()), **ex
            )
        except InvalidInputError as exc:
            key = "servo_period_s" if exc.field == "period_s" else f"execution.{exc.field}"
            raise ConfigError(key, exc.problem, exc.allowed) from None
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
        try:
            primitive = PrimitiveSettings(
                **prim,
                max_kinematics_age_s=settings.max_kinematics_age_s,
                catches=vision is not None,
                board_file=None if vision is None else vision.board_file,
            )
        except InvalidInputError as exc:
            raise ConfigError(f"primitive.{exc.field}", exc.problem, exc.allowed) from None
        return cls(
            str(table.get("name", "custom")),
            str(table.get("description", "")),
            rc,
            settings,
            primitive,
            vision,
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
        i = self.servo.interface()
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
    return frozenset(VISION_PROCESSORS)
