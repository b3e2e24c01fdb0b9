"""The Servo Level's common memory, as one schema (seed Figure 2's arrows).

Every buffer's layout is generated from these records; the lockstep store, the shared
memory segment and (later) network messages all use them.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

import numpy as np

from jtservo.exceptions import InvalidInputError
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import Record, Store
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.exceptions import InvalidCommandError
from jtservo.servo.gains import Gains
from jtservo.servo.link import SCHEMAS as LINK_SCHEMAS

MODES: tuple[Mode, ...] = tuple(Mode)  # a mode's code is its index here

#: Every servo process, in the seed's Figure 2 order (plus the end-effector Jacobian).
PROCESSES: tuple[str, ...] = (
    "rrc_communications",
    "joint_feedback",
    "execution",
    "job_assigner",
    "forward_kinematics",
    "gravity",
    "nullspace",
    "jacobian",
    "jacobian_tool",
)
_SERVO_PROCESSES = frozenset(PROCESSES)
#: Always active, whatever the mode.
ALWAYS_ACTIVE = frozenset({"rrc_communications", "joint_feedback", "execution", "job_assigner"})

_COMMAND_FIELDS = (
    Field("mode", (), "i8", "index into MODES"),
    Field("n", (), "i8", "gain size: 6 or 7 (0 in float mode)"),
    Field("Kp", (7, 7), "f8", "stiffness, seed units; top-left n×n used"),
    Field("Kv", (7, 7), "f8", "damping, seed units; top-left n×n used"),
    Field("p_desired", (3,), "f8", "goal position, m"),
    Field("R_desired", (3, 3), "f8", "goal orientation"),
    Field("v_desired", (6,), "f8", "reference twist [v; ω], m/s, rad/s"),
    Field("elbow", (2,), "f8", "ψ_d rad, ψ̇_d rad/s"),
    Field("q_desired", (7,), "f8", "joint goal, rad"),
    Field("qd_desired", (7,), "f8", "joint reference rate, rad/s"),
    Field("R_world_object", (3, 3), "f8", "object frame orientation"),
    Field("p_world_object", (3,), "f8", "object frame origin, m"),
)

RRC_FEEDBACK = RecordSchema(
    "rrc_feedback",
    (
        Field("counts", (7,), "i8", "encoder counts"),
        Field("volts", (7,), "f8", "tachometer volts"),
        Field("state", (), "u1", "controller state code"),
    ),
    "raw feedback as received by RRC Communications",
)
JOINT_FEEDBACK = RecordSchema(
    "joint_feedback",
    (
        Field("q", (7,), "f8", "joint angles, rad"),
        Field("qd", (7,), "f8", "joint velocities, rad/s"),
        Field("state", (), "u1", "controller state code"),
    ),
    "joint feedback in SI units",
)
CARTESIAN_FEEDBACK = RecordSchema(
    "cartesian_feedback",
    (
        Field("p", (3,), "f8", "p_world_tool, m"),
        Field("R", (3, 3), "f8", "R_world_tool"),
        Field("elbow", (), "f8", "elbow angle ψ, rad"),
        Field("q", (7,), "f8", "the q it was computed at, rad"),
    ),
    "Forward Kinematics output, seed eq. (2)",
)
JACOBIAN = RecordSchema(
    "jacobian",
    (
        Field("J", (6, 7), "f8", "J_world"),
        Field("J_elbow", (7,), "f8", "dψ/dq, seed eq. (8)"),
        Field("q", (7,), "f8", "rad"),
    ),
    "world Jacobian",
)
JACOBIAN_TOOL = RecordSchema(
    "jacobian_tool",
    (Field("J", (6, 7), "f8", "J_tool: tool twist in tool axes"), Field("q", (7,), "f8", "rad")),
    "end-effector Jacobian",
)
GRAVITY = RecordSchema(
    "gravity",
    (Field("tau", (7,), "f8", "τ_gravity, N·m"), Field("q", (7,), "f8", "rad")),
    "Gravity output",
)
NULLSPACE = RecordSchema(
    "nullspace",
    (
        Field("P", (7, 7), "f8", "I − J⁺J, seed eq. (6)"),
        Field("source_stamp", (), "f8", "stamp of the Jacobian it was computed from, s", True),
    ),
    "Nullspace output",
)
SERVO_COMMAND = RecordSchema("servo_command", _COMMAND_FIELDS, "Primitive → Job Assigner")
EXCMD = RecordSchema(
    "excmd",
    (*_COMMAND_FIELDS, Field("switch", (), "i8", "count of completed mode switches")),
    "Job Assigner → Execution (the seed's Excmd)",
)
ACTIVATION = RecordSchema(
    "activation",
    (Field("active", (len(PROCESSES),), "u1", "1 if the process in PROCESSES is active"),),
    "written by the Job Assigner",
)
ALIVE = RecordSchema(
    "alive",
    (Field("alive", (len(PROCESSES),), "u1", "1 if the process in PROCESSES is alive"),),
    "written by a deployment's node from the processes' liveliness tokens (never on one "
    "host, where the ages alone catch a dead process)",
)
JA_STATUS = RecordSchema(
    "ja_status",
    (
        Field("mode", (), "i8", "active mode code, −1 before the first"),
        Field("pending", (), "i8", "mode being switched to, −1 if none"),
        Field("rejected", (), "i8", "count of servo commands rejected as invalid"),
        Field("abandoned", (), "i8", "count of switches abandoned after max_switch_s"),
        Field("refused", (), "i8", "count of commands refused: a process they need is dead"),
    ),
    "Job Assigner state",
)
TORQUE = RecordSchema(
    "torque",
    (
        Field("tau", (7,), "f8", "command torque, saturated, N·m"),
        Field("terms", (6, 7), "f8", "rows τ, τ_task, τ_fric, τ_jl, τ_ns, τ_raw, N·m"),
        Field("gravity", (7,), "f8", "τ_gravity used, N·m"),
        Field("mode", (), "i8", "mode code"),
        Field("hold", (), "u1", "1: hold requested (fault)"),
        Field("fault", (), "i8", "0 none, else a FAULTS index"),
        Field("reset", (), "i8", "the operator's reset request seen last (0: none)"),
    ),
    "Execution output",
)
RESET = RecordSchema(
    "reset",
    (Field("request", (), "i8", "the operator's reset request number, counting up"),),
    "operator → Execution: clear a fault latch once its cause is gone",
)

SCHEMAS: tuple[RecordSchema, ...] = (
    RESET,
    RRC_FEEDBACK,
    JOINT_FEEDBACK,
    CARTESIAN_FEEDBACK,
    JACOBIAN,
    JACOBIAN_TOOL,
    GRAVITY,
    NULLSPACE,
    SERVO_COMMAND,
    EXCMD,
    ACTIVATION,
    ALIVE,
    JA_STATUS,
    TORQUE,
    *LINK_SCHEMAS,
)
BUFFERS = frozenset(s.name for s in SCHEMAS)


class Fault(StrEnum):
    """Why Execution holds the arm (the ``torque`` record's ``fault`` code indexes
    :data:`FAULTS`)."""

    NONE = "none"
    STALE_JOINT_FEEDBACK = "stale joint feedback"
    STALE_CARTESIAN_FEEDBACK = "stale cartesian feedback"
    STALE_JACOBIAN = "stale jacobian"
    STALE_GRAVITY = "stale gravity"
    STALE_NULLSPACE = "stale nullspace"
    NON_FINITE_TORQUE = "non-finite torque"
    INVALID_EXCMD = "invalid excmd"
    STALE_EXCMD = "stale excmd"
    LOST_PROCESS = "lost process"  # its liveliness token went: a dead process or node


#: The code table of :class:`Fault` (a member compares equal to its string).
FAULTS: tuple[Fault, ...] = tuple(Fault)


def encode(cmd: ServoCommand) -> dict[str, Any]:
    """A command as the fields of a servo_command / excmd record."""
    Kp, Kv, n = np.zeros((7, 7)), np.zeros((7, 7)), 0
    if cmd.gains is not None:
        n = cmd.gains.n
        Kp[:n, :n], Kv[:n, :n] = cmd.gains.Kp, cmd.gains.Kv
    return {
        "mode": MODES.index(cmd.mode),
        "n": n,
        "Kp": Kp,
        "Kv": Kv,
        "p_desired": cmd.p_desired,
        "R_desired": cmd.R_desired,
        "v_desired": cmd.v_desired,
        "elbow": (cmd.elbow_desired, cmd.elbow_rate_desired),
        "q_desired": cmd.q_desired,
        "qd_desired": cmd.qd_desired,
        "R_world_object": cmd.R_world_object,
        "p_world_object": cmd.p_world_object,
    }


class GainsCache:
    """Remembers the last decoded gains, so an unchanged Kp, Kv is not checked again."""

    def __init__(self) -> None:
        self._key: bytes = b""
        self._gains: Gains | None = None

    def __call__(self, Kp: np.ndarray, Kv: np.ndarray) -> Gains:
        key = Kp.tobytes() + Kv.tobytes()
        if key != self._key or self._gains is None:
            self._gains, self._key = Gains(Kp, Kv), key
        return self._gains


def decode(rec: Record, gains_cache: GainsCache | None = None) -> ServoCommand:
    """The command in a servo_command / excmd record, checked like a new one.

    Args:
        rec: the record.
        gains_cache: reuses the gains when Kp and Kv are unchanged (they were checked).

    Raises:
        InvalidInputError: a field is non-finite, the mode unknown or the gains not PSD.
    """
    code = int(rec["mode"])
    if not 0 <= code < len(MODES):
        raise InvalidCommandError("mode", str(code), f"0 to {len(MODES) - 1}")
    mode = MODES[code]
    if mode is Mode.FLOAT:
        return ServoCommand.float_mode()
    n = int(rec["n"])
    if n not in (6, 7):
        raise InvalidCommandError("n", str(n), "6 or 7")
    Kp, Kv = rec["Kp"][:n, :n], rec["Kv"][:n, :n]
    gains = Gains(Kp, Kv) if gains_cache is None else gains_cache(Kp, Kv)
    elbow = rec["elbow"]
    # The command checks the numbers itself (finite, rotations): as any new one.
    return ServoCommand(
        mode=mode,
        gains=gains,
        p_desired=rec["p_desired"],
        R_desired=rec["R_desired"],
        v_desired=rec["v_desired"],
        elbow_desired=float(elbow[0]),
        elbow_rate_desired=float(elbow[1]),
        q_desired=rec["q_desired"],
        qd_desired=rec["qd_desired"],
        R_world_object=rec["R_world_object"],
        p_world_object=rec["p_world_object"],
    )


def needed(cmd: ServoCommand) -> frozenset[str]:
    """The world-modelling processes a command's mode needs, beyond the always-active ones."""
    mode = cmd.mode
    if mode in (Mode.WORLD, Mode.OBJECT):
        return frozenset({"forward_kinematics", "jacobian", "gravity", "nullspace"})
    if mode is Mode.TOOL:  # its own Jacobian process replaces the world one (seed §3)
        return frozenset({"forward_kinematics", "jacobian_tool", "gravity", "nullspace"})
    if mode is Mode.ELBOW:  # J_a is square: no null space left
        return frozenset({"forward_kinematics", "jacobian", "gravity"})
    if mode is Mode.JOINT:
        assert cmd.gains is not None
        if cmd.gains.n == 6:  # K1 = JᵀKpJ and the self-motion term need J and P
            return frozenset({"jacobian", "gravity", "nullspace"})
        return frozenset({"gravity"})
    return frozenset({"gravity"})


class ActivationTable:
    """Reads which processes are active from the activation buffer (cached by seq).

    Before the Job Assigner first writes it, only :data:`ALWAYS_ACTIVE` run.
    """

    def __init__(self, store: Store) -> None:
        self.store = store
        self._seq = -1
        self._active: frozenset[str] = ALWAYS_ACTIVE

    def __call__(self, name: str) -> bool:
        if name not in _SERVO_PROCESSES:  # other levels' processes are always on
            return True
        seq = self.store.seq(ACTIVATION.name)
        if seq != self._seq:
            self._seq = seq
            if seq:
                mask = self.store.read(ACTIVATION.name)["active"]
                self._active = frozenset(p for p, a in zip(PROCESSES, mask, strict=True) if a)
        return name in self._active


def alive_of(store_or_io: Any) -> frozenset[str] | None:
    """The servo processes alive per the ``alive`` record, or None if it was never
    written (no liveliness there: one host)."""
    rec = store_or_io.read(ALIVE.name)
    if rec.empty:
        return None
    return frozenset(p for p, a in zip(PROCESSES, rec["alive"], strict=True) if a)


def activation_mask(active: frozenset[str]) -> np.ndarray:
    """The activation field for a set of active processes."""
    unknown = active - set(PROCESSES)
    if unknown:
        raise InvalidInputError("active", f"unknown processes {sorted(unknown)}", str(PROCESSES))
    return np.array([p in active for p in PROCESSES], dtype=np.uint8)
