"""The Primitive Level's common memory: operator command, plan, and execution status.

Same schema machinery as the Servo Level (:mod:`jtservo.servo.buffers`); the Primitive
processes write ``servo_command`` every cycle, as the seed's Primitive Execution does.
"""

from __future__ import annotations

import numpy as np

from jtservo.exceptions import InvalidInputError
from jtservo.primitive.catch_plan import record_fields
from jtservo.primitive.codes import MotionKind, MotionState, Reason, Trajectory
from jtservo.rcs.schema import Field, RecordSchema

NAME_BYTES = 32  # a contact-object name, UTF-8, zero padded
#: Code tables: a record's code is the member's index (:mod:`jtservo.primitive.codes`).
KINDS = tuple(MotionKind)
TRAJECTORIES = tuple(Trajectory)
STATES = tuple(MotionState)
#: Why Planning or Execution rejected a motion (the status's ``reason`` indexes it).
REASONS = tuple(Reason)

_MOTION = (
    Field("motion_id", (), "i8", "operator's id of the motion, > 0"),
    Field("kind", (), "i8", "index into KINDS"),
    Field("trajectory", (), "i8", "index into TRAJECTORIES"),
    Field("duration_s", (), "f8", "execution time, s"),
    Field("p_goal", (3,), "f8", "goal tool position, world, m"),
    Field("R_goal", (3, 3), "f8", "goal tool orientation, world"),
    Field("q_goal", (7,), "f8", "joint goal, rad (joint motions)"),
    Field("contact", (NAME_BYTES,), "u1", "name of the object to be contacted"),
    Field("strategy", (), "i8", "catch motions: index into jtservo.primitive.catch.STRATEGIES"),
)

PRIMITIVE_COMMAND = RecordSchema("primitive_command", _MOTION, "operator → Primitive Planning")
PRIMITIVE_PLAN = RecordSchema(
    "primitive_plan",
    (
        *_MOTION,
        Field("accel_fraction", (), "f8", "trapezoid: acceleration time / total time"),
        Field("n", (), "i8", "gain size, 6 (Cartesian) or 7 (joint)"),
        Field("Kp", (7, 7), "f8", "stiffness, seed units"),
        Field("Kv", (7, 7), "f8", "damping, seed units"),
        Field("reason", (), "i8", "REASONS index if rejected (n = 0)"),
    ),
    "Primitive Planning → Primitive Execution",
)
PRIMITIVE_STATUS = RecordSchema(
    "primitive_status",
    (
        Field("motion_id", (), "i8", "the motion being executed, 0 before the first"),
        Field("state", (), "i8", "index into STATES"),
        Field("elapsed_s", (), "f8", "time since the motion started, s"),
        Field("p_desired", (3,), "f8", "x_d sent this cycle, m"),
        Field("R_desired", (3, 3), "f8", "orientation sent this cycle"),
        Field("v_desired", (6,), "f8", "ẋ_d sent this cycle, m/s and rad/s"),
        Field("q_desired", (7,), "f8", "θ_d sent this cycle (joint motions), rad"),
        Field("rejected", (), "i8", "count of motions rejected"),
        Field("reason", (), "i8", "index into REASONS of the last rejection"),
    ),
    "Primitive Execution → operator",
)


CATCH_PLAN = RecordSchema(
    "catch_plan",
    (
        Field("motion_id", (), "i8", "the catch motion"),
        Field("strategy", (), "i8", "index into jtservo.primitive.catch.STRATEGIES"),
        Field("duration_s", (), "f8", "the longest the catch may run, s"),
        *(Field(name, shape, "f8", "see catch.toml") for name, shape in record_fields()),
        Field("board_origin", (3,), "f8", "taught board origin, world, m"),
        Field("board_R", (3, 3), "f8", "taught R_world_board"),
    ),
    "Primitive Planning → Primitive Execution: the catch plan and the taught board pose",
)
SCHEMAS = (PRIMITIVE_COMMAND, PRIMITIVE_PLAN, PRIMITIVE_STATUS, CATCH_PLAN)
PROCESSES = ("primitive_planning", "primitive_execution")


def encode_name(name: str | None) -> np.ndarray:
    """A contact-object name as the fixed-size field ('' for none)."""
    raw = (name or "").encode()
    if len(raw) > NAME_BYTES:
        raise InvalidInputError("contact", f"'{name}' is {len(raw)} bytes", f"≤ {NAME_BYTES}")
    out = np.zeros(NAME_BYTES, dtype=np.uint8)
    out[: len(raw)] = np.frombuffer(raw, dtype=np.uint8)
    return out


def decode_name(field: np.ndarray) -> str:
    """The name in a contact field."""
    return bytes(field).rstrip(b"\0").decode(errors="replace")
