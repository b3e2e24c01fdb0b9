"""Every process the system can run, each level's, and the common memory they share.

Each level keeps its own registry of process classes (:data:`jtservo.servo.processes.
FACTORIES`, the Primitive's and the vision's) and its own settings; this module is where
they meet: which settings each level's processes are built from, and which records a
system with (or without) the vision holds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from jtservo.primitive import buffers as primitive_buffers
from jtservo.primitive.processes import FACTORIES as PRIMITIVE
from jtservo.primitive.settings import PrimitiveSettings
from jtservo.rcs.config import RcsConfig
from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.process import CyclicProcess, OnNew
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.store import Store
from jtservo.sensory import buffers as vision_buffers
from jtservo.sensory.processes import FACTORIES as VISION
from jtservo.sensory.settings import VisionSettings
from jtservo.servo import buffers as servo_buffers
from jtservo.servo import link
from jtservo.servo.processes import FACTORIES as SERVO
from jtservo.servo.settings import ServoSettings

#: The levels, and their process classes by name.
LEVELS: Mapping[str, Mapping[str, type[CyclicProcess]]] = {
    "servo": SERVO,
    "primitive": PRIMITIVE,
    "vision": VISION,
}
#: Every process name → its level.
LEVEL_OF: Mapping[str, str] = {n: lvl for lvl, procs in LEVELS.items() for n in procs}
#: Every common-memory record of a system without the vision: the Servo Level's (with
#: the link's packets), the Primitive Level's and the force/torque sensor's.
SCHEMAS: tuple[RecordSchema, ...] = (
    *servo_buffers.SCHEMAS,
    *primitive_buffers.SCHEMAS,
    vision_buffers.FT_SENSOR,
)
#: Every buffer a trigger may name (the vision's included).
BUFFERS = frozenset(s.name for s in SCHEMAS) | frozenset(vision_buffers.NAMES)
#: Records written from outside the processes: by the arm's hardware (the serial
#: link's feedback packet, the camera's image pairs) and by the operator (its commands).
HARDWARE_WRITES = frozenset({link.FEEDBACK.name, "camera_pair"})
OPERATOR_WRITES = frozenset({"servo_command", "primitive_command", "reset"})
#: RRC Communications' end of the serial link (reached as a device, not declared).
LINK_WRITES = {"rrc_communications": frozenset({link.COMMAND.name})}
LINK_READS = {"rrc_communications": frozenset({link.FEEDBACK.name})}


def writes_of(process: str) -> frozenset[str]:
    """The records a process writes (its class's, and the serial link's packet)."""
    cls = LEVELS[LEVEL_OF[process]][process]
    return frozenset(cls.writes) | LINK_WRITES.get(process, frozenset())


def reads_of(process: str) -> frozenset[str]:
    """The records a process reads (its class's, and the serial link's packet)."""
    cls = LEVELS[LEVEL_OF[process]][process]
    return frozenset(cls.reads) | LINK_READS.get(process, frozenset())


def check_triggers(rc: RcsConfig) -> None:
    """Every triggered process can fire: its buffer is written by the hardware, the
    operator, or a process that itself runs (a period, free, or a chain from those).
    A process waiting on a buffer written only by processes that wait, in turn, on it
    (a cycle), or by none, would never run.

    Raises:
        ConfigError: ``processes.<name>.on_new`` names such a buffer.
    """

    def waits_on(p: str) -> str | None:
        trig = rc.processes[p].trigger
        return trig.buffer if isinstance(trig, OnNew) else None

    firing = {p for p in rc.processes if waits_on(p) is None}
    written = set(HARDWARE_WRITES | OPERATOR_WRITES).union(*(writes_of(p) for p in firing))
    grew = True
    while grew:
        grew = False
        for p in rc.processes:
            if p not in firing and waits_on(p) in written:
                firing.add(p)
                written |= writes_of(p)
                grew = True

    def writers_of(buffer: str | None) -> list[str]:
        return sorted(q for q in rc.processes if buffer in writes_of(q))

    # The root first: a buffer nobody writes, before the processes that wait behind it.
    for p in sorted(set(rc.processes) - firing, key=lambda p: (bool(writers_of(waits_on(p))), p)):
        buffer = waits_on(p)
        writers = writers_of(buffer)
        why = (
            f"'{buffer}' is written only by {writers}, which never run either (a cycle of triggers)"
            if writers
            else f"no configured process writes '{buffer}'"
        )
        raise ConfigError(
            f"processes.{p}.on_new",
            why,
            "a buffer written by the hardware, the operator or a process that runs",
        )


@dataclass(frozen=True)
class LevelSettings:
    """Each level's settings, composed (picklable: a spawned child builds from it).

    Attributes:
        servo: the Servo Level's.
        primitive: the Primitive Level's.
        vision: the vision's, or None when the system does not run it.
    """

    servo: ServoSettings
    primitive: PrimitiveSettings
    vision: VisionSettings | None = None

    def of(self, level: str) -> Any:
        """The settings of ``level`` ("servo", "primitive", "vision")."""
        return getattr(self, level)


def schemas(vision: VisionSettings | None) -> tuple[RecordSchema, ...]:
    """Every record of a system, with the vision's for its camera when it runs one."""
    if vision is None:
        return SCHEMAS
    return (*SCHEMAS, *vision_buffers.schemas(vision.width, vision.height))


def build(names: Iterable[str], settings: LevelSettings) -> dict[str, CyclicProcess]:
    """The process objects for the configured names (not yet set up), each built from
    its level's settings."""
    out: dict[str, CyclicProcess] = {}
    for n in names:
        level = LEVEL_OF[n]
        out[n] = LEVELS[level][n](settings.of(level))  # type: ignore[call-arg]
    return out


def activation(store: Store) -> Callable[[str], bool]:
    """Which processes are active now: the Job Assigner's table for the servo's world
    modelling, always for the other levels' processes."""
    return servo_buffers.ActivationTable(store)
