"""Task files: a TOML list of motions and dwells for the Primitive Level.

Example::

    name = "table contact (seed Figure 4)"

    [[step]]            # down onto the table, 0.137 m past the surface
    type = "move"
    offset = [0.0, 0.0, -0.237]   # m, from the previous goal (or use position = [...])
    duration_s = 4.0
    contact = "table"             # gains from the gains file; omit for free space
    trajectory = "trapezoid"      # or "quintic"

    [[step]]
    type = "dwell"
    duration_s = 3.0

    [[step]]
    type = "joint"
    q_deg = [0, -30, 0, -50, 0, -100, 0]
    duration_s = 2.0

Orientation: ``quaternion = [w, x, y, z]`` (world), or nothing to keep the previous one.
The file is read by :mod:`jtservo.settings`, each step by the settings class of its type.
Every error names the step and the key (``step[2].duration_s``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import AfterValidator, BeforeValidator, Strict

from jtservo._validate import finite_array
from jtservo.exceptions import InvalidInputError
from jtservo.primitive.buffers import TRAJECTORIES
from jtservo.primitive.exceptions import TaskFileError
from jtservo.primitive.motion import (
    MAX_DURATION_S,
    MIN_DURATION_S,
    Dwell,
    JointMotion,
    Motion,
    Step,
)
from jtservo.robot import k1607
from jtservo.settings import Allowed, Real, SettingsBase, Text, read_toml, settings
from jtservo.spatial import quat_from_matrix

Array = NDArray[np.float64]

#: The largest coordinate of a goal position or an offset, m: well beyond the arm's
#: reach (about 1.6 m), so that a goal in millimetres is refused, not sent to the reach
#: check as metres.
POSITION_MAX_M = 5.0
#: The packaged example task files, by name (``jtservo run free_space``).
EXAMPLES = ("jtservo.primitive", "data/tasks")
#: The largest joint goal, rad (``q``) and deg (``q_deg``): two turns; the joint limits
#: (all within half a turn) are the reach check's, before anything moves.
Q_MAX_RAD = 4.0 * math.pi
Q_MAX_DEG = 720.0


def _vector(n: int, bound: float | None, unit: str) -> Callable[[Any], tuple[float, ...] | None]:
    """A check of an optional list of ``n`` finite numbers, each within ±``bound``."""
    allowed = f"{n} finite numbers" + (f", each within ±{bound:g} {unit}" if bound else "")

    def check(value: Any) -> tuple[float, ...] | None:
        if value is None:
            return None
        if not isinstance(value, list | tuple) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in value
        ):
            raise InvalidInputError("", repr(value), allowed)
        try:
            v = finite_array("", value, (n,))
        except InvalidInputError as exc:
            raise InvalidInputError("", exc.problem, allowed) from None
        if bound is not None and float(np.abs(v).max()) > bound:
            raise InvalidInputError("", f"{v.tolist()} {unit}", allowed)
        return tuple(v.tolist())

    return check


def _trajectory(name: str | None) -> str | None:
    if name is not None and name not in TRAJECTORIES:
        raise ValueError(name)
    return name


_DURATION = Annotated[float, Real(MIN_DURATION_S, MAX_DURATION_S, "s")]
_POSITION = Annotated[
    tuple[float, ...] | None,
    BeforeValidator(_vector(3, POSITION_MAX_M, "m")),
    Allowed(f"3 finite numbers, each within ±{POSITION_MAX_M:g} m", "m"),
]
#: Its norm is checked by the motion (a unit quaternion).
_QUATERNION = Annotated[
    tuple[float, ...] | None,
    BeforeValidator(_vector(4, None, "")),
    Allowed("4 finite numbers (w, x, y, z)"),
]
_Q_RAD = Annotated[
    tuple[float, ...] | None,
    BeforeValidator(_vector(7, Q_MAX_RAD, "rad")),
    Allowed(f"7 finite numbers, each within ±{Q_MAX_RAD:g} rad", "rad"),
]
_Q_DEG = Annotated[
    tuple[float, ...] | None,
    BeforeValidator(_vector(7, Q_MAX_DEG, "deg")),
    Allowed(f"7 finite numbers, each within ±{Q_MAX_DEG:g} deg", "deg"),
]
_TRAJECTORY = Annotated[
    str | None, Strict(), AfterValidator(_trajectory), Allowed(" or ".join(TRAJECTORIES))
]
_NAME = Annotated[str | None, Strict(), Allowed("an object name (an entry of the gains file)")]


@settings
class _MoveStep(SettingsBase):
    """A ``type = "move"`` step: a Cartesian motion to ``position`` or by ``offset``."""

    error = TaskFileError
    type: Text
    duration_s: _DURATION
    position: _POSITION = None
    offset: _POSITION = None
    quaternion: _QUATERNION = None
    contact: _NAME = None
    trajectory: _TRAJECTORY = None  # None: the planning file's default

    def __post_init__(self) -> None:
        if (self.position is None) == (self.offset is None):
            raise TaskFileError("", "needs exactly one of position, offset", "one of them")


@settings
class _JointStep(SettingsBase):
    """A ``type = "joint"`` step: a joint motion to ``q`` (rad) or ``q_deg``."""

    error = TaskFileError
    type: Text
    duration_s: _DURATION
    q: _Q_RAD = None
    q_deg: _Q_DEG = None
    gains: Annotated[str, Strict(), Allowed("a gains-file entry with 7×7 gains")] = "joint_high"
    trajectory: _TRAJECTORY = "quintic"

    def __post_init__(self) -> None:
        if (self.q is None) == (self.q_deg is None):
            raise TaskFileError("", "needs exactly one of q, q_deg", "one of them")


@settings
class _DwellStep(SettingsBase):
    """A ``type = "dwell"`` step: keep the last goal for ``duration_s``."""

    error = TaskFileError
    type: Text
    duration_s: _DURATION


_STEPS: dict[str, type[_MoveStep | _JointStep | _DwellStep]] = {
    "move": _MoveStep,
    "joint": _JointStep,
    "dwell": _DwellStep,
}


def _some_steps(value: Any) -> Any:
    if not isinstance(value, list | tuple) or not value:
        raise InvalidInputError("", "no [[step]] tables", "at least one step")
    return value


@settings
class _TaskFile(SettingsBase):
    """A task file's top level: its name and its steps (each checked by its type's class)."""

    error = TaskFileError
    name: Annotated[str | None, Strict(), Allowed("a string")] = None
    step: Annotated[
        tuple[dict[str, Any], ...], BeforeValidator(_some_steps), Allowed("[[step]] tables")
    ] = ()


def _checked(cls: type[SettingsBase], table: Mapping[str, Any], where: str) -> Any:
    """``cls`` from ``table``; an error names ``where`` (a step, or the task) and the key.

    Unknown keys (those that are not fields of ``cls``) are named together, at the
    table that holds them and before any other complaint: ``step[0]: unknown keys
    ['speed']``.
    """
    known = [f.name for f in dataclasses.fields(cls)]
    bad = sorted(k for k in table if k not in known)
    if bad:
        raise TaskFileError(where or "task", f"unknown keys {bad}", ", ".join(known))
    try:
        return cls.from_table(table)
    except TaskFileError as exc:
        key = ".".join(k for k in (where, exc.field) if k)
        raise TaskFileError(key, exc.problem, exc.allowed) from None


def _step(where: str, table: Mapping[str, Any]) -> _MoveStep | _JointStep | _DwellStep:
    """A step table checked by the settings class of its ``type``."""
    kind = table.get("type")
    cls = _STEPS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise TaskFileError(f"{where}.type", repr(kind), "move, joint or dwell")
    step: _MoveStep | _JointStep | _DwellStep = _checked(cls, table, where)
    return step


# A motion's own field names, as the task file calls them.
_FILE_KEY = {"q_goal": "q", "position": "position", "quaternion": "quaternion"}


@dataclass(frozen=True)
class Task:
    """A named sequence of steps as read from a file (positions may be relative).

    Attributes:
        name: the task's name.
        steps: the raw step tables, checked.
        source: the file.
    """

    name: str
    steps: tuple[dict[str, Any], ...]
    source: str = ""

    @classmethod
    def load(cls, path: str | Path) -> Task:
        """Reads and checks a task file, or the packaged example it names
        (:data:`EXAMPLES`: ``free_space``, ``table_contact``).

        Raises:
            TaskFileError: missing, not TOML, or a step with a bad key or value.
        """
        try:
            source, table = read_toml(path, None, TaskFileError, EXAMPLES)
        except TaskFileError as exc:
            raise TaskFileError("task file", f"{path}: {exc.problem}", exc.allowed) from None
        return cls.from_table(table, source)

    @classmethod
    def from_table(cls, table: dict[str, Any], source: str = "") -> Task:
        """Checks a parsed task table."""
        top: _TaskFile = _checked(_TaskFile, table, "")
        name = top.name if top.name is not None else Path(source).stem if source else "task"
        task = cls(name, tuple(table["step"]), source)
        # Resolve once from a neutral pose, so value errors surface at load time.
        task.resolve(np.zeros(3), np.eye(3))
        return task

    def resolve(
        self,
        p_start: Array,
        R_start: Array,
        pose_of: Callable[[Array], tuple[Array, Array]] | None = None,
        default_trajectory: str = "trapezoid",
    ) -> list[Step]:
        """The steps as motions, relative positions taken from the previous goal.

        Args:
            p_start, R_start: the tool pose the task starts from.
            pose_of: the tool pose (p, R) of a joint goal, so that an ``offset`` after a
                joint step counts from it (default: the nominal K-1607 model).
            default_trajectory: for moves that name none (the planning file's default).

        Raises:
            TaskFileError: a key or value is bad (with the step and key named).
        """
        if pose_of is None:
            pose_of = k1607.nominal(with_gripper=True).pose
        out: list[Step] = []
        p, quat = p_start.copy(), quat_from_matrix(R_start)
        for i, st in enumerate(self.steps):
            where = f"step[{i}]"
            if not isinstance(st, Mapping):
                raise TaskFileError(where, repr(st), "a table")
            s = _step(where, st)
            try:
                if isinstance(s, _DwellStep):
                    out.append(Dwell(s.duration_s))
                elif isinstance(s, _JointStep):
                    if s.q_deg is not None:
                        q = np.deg2rad(np.asarray(s.q_deg, dtype=float))
                    else:
                        q = np.asarray(s.q, dtype=float)
                    trajectory = s.trajectory if s.trajectory is not None else "quintic"
                    joint = JointMotion(q, s.duration_s, s.gains, trajectory)
                    out.append(joint)
                    # The next offset counts from the joint goal's pose.
                    pj, Rj = pose_of(joint.q_goal)
                    p, quat = pj.copy(), quat_from_matrix(Rj)
                else:
                    if s.offset is not None:
                        goal = p + np.asarray(s.offset, dtype=float)
                    else:
                        goal = np.asarray(s.position, dtype=float)
                    if s.quaternion is not None:
                        quat = np.asarray(s.quaternion, dtype=float)
                    m = Motion(
                        goal,
                        quat,
                        s.duration_s,
                        s.contact,
                        s.trajectory if s.trajectory is not None else default_trajectory,
                    )
                    p, quat = m.p_world_goal, m.quat_world_goal
                    out.append(m)
            except InvalidInputError as exc:
                field = _FILE_KEY.get(exc.field, exc.field)
                if field == "position" and "offset" in st:
                    field = "offset"
                if field == "q" and "q_deg" in st:
                    field = "q_deg"
                raise TaskFileError(f"{where}.{field}", exc.problem, exc.allowed) from None
        return out
