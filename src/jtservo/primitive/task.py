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
Every error names the step and the key (``step[2].duration_s``).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.exceptions import InvalidInputError
from jtservo.primitive.exceptions import TaskFileError
from jtservo.primitive.motion import Dwell, JointMotion, Motion, Step
from jtservo.spatial import quat_from_matrix

Array = NDArray[np.float64]
_KEYS = {
    "move": {"type", "position", "offset", "quaternion", "duration_s", "contact", "trajectory"},
    "joint": {"type", "q", "q_deg", "duration_s", "gains", "trajectory"},
    "dwell": {"type", "duration_s"},
}


# A motion's own field names, as the task file calls them.
_FILE_KEY = {"q_goal": "q", "position": "position", "quaternion": "quaternion"}


def _numbers(where: str, key: str, value: Any, n: int) -> Array:
    """``value`` as n finite numbers, or a TaskFileError naming the step and key."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TaskFileError(f"{where}.{key}", repr(value), f"{n} numbers") from None
    if v.shape != (n,):
        raise TaskFileError(f"{where}.{key}", f"shape {v.shape}", f"{n} numbers")
    if not np.isfinite(v).all():
        raise TaskFileError(f"{where}.{key}", f"NaN or Inf in {v.tolist()}", "finite numbers")
    return v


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
        """Reads and checks a task file.

        Raises:
            TaskFileError: missing, not TOML, or a step with a bad key or value.
        """
        p = Path(path)
        try:
            table = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise TaskFileError("task file", f"'{p}' does not exist", "a TOML task file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise TaskFileError("task file", f"cannot read '{p}' ({exc})", "a UTF-8 file") from None
        except tomllib.TOMLDecodeError as exc:
            raise TaskFileError("task file", f"'{p}' is not TOML ({exc})", "valid TOML") from None
        return cls.from_table(table, str(p))

    @classmethod
    def from_table(cls, table: dict[str, Any], source: str = "") -> Task:
        """Checks a parsed task table."""
        extra = set(table) - {"name", "step"}
        if extra:
            raise TaskFileError("task", f"unknown keys {sorted(extra)}", "name, [[step]]")
        steps = table.get("step")
        if not isinstance(steps, list) or not steps:
            raise TaskFileError("step", "no [[step]] tables", "at least one step")
        for i, st in enumerate(steps):
            where = f"step[{i}]"
            if not isinstance(st, dict):
                raise TaskFileError(where, repr(st), "a table")
            kind = st.get("type")
            if not isinstance(kind, str) or kind not in _KEYS:
                raise TaskFileError(f"{where}.type", repr(kind), "move, joint or dwell")
            bad = set(st) - _KEYS[kind]
            if bad:
                raise TaskFileError(where, f"unknown keys {sorted(bad)}", str(sorted(_KEYS[kind])))
            if kind == "move" and ("position" in st) == ("offset" in st):
                raise TaskFileError(where, "needs exactly one of position, offset", "one of them")
            if kind == "joint" and ("q" in st) == ("q_deg" in st):
                raise TaskFileError(where, "needs exactly one of q, q_deg", "one of them")
        task = cls(
            str(table.get("name", Path(source).stem if source else "task")), tuple(steps), source
        )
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
            TaskFileError: a value is out of range (with the step and key named).
        """
        if pose_of is None:
            from jtservo.robot import k1607

            pose_of = k1607.nominal(with_gripper=True).pose
        out: list[Step] = []
        p, quat = p_start.copy(), quat_from_matrix(R_start)
        for i, st in enumerate(self.steps):
            where = f"step[{i}]"
            try:
                kind = st["type"]
                if kind == "dwell":
                    out.append(Dwell(st.get("duration_s", 0.0)))
                elif kind == "joint":
                    key = "q_deg" if "q_deg" in st else "q"
                    q = _numbers(where, key, st[key], 7)
                    q = np.deg2rad(q) if key == "q_deg" else q
                    out.append(
                        JointMotion(
                            np.asarray(q, float),
                            st.get("duration_s"),  # type: ignore[arg-type]
                            st.get("gains", "joint_high"),
                            st.get("trajectory", "quintic"),
                        )
                    )
                else:
                    key = "offset" if "offset" in st else "position"
                    v = _numbers(where, key, st[key], 3)
                    goal = p + v if key == "offset" else v
                    if "quaternion" in st:
                        quat = _numbers(where, "quaternion", st["quaternion"], 4)
                    m = Motion(
                        goal,
                        quat,
                        st.get("duration_s", 0.0),
                        st.get("contact"),
                        st.get("trajectory", default_trajectory),
                    )
                    p, quat = m.p_world_goal, m.quat_world_goal
                    out.append(m)
                if kind == "joint":  # the next offset counts from the joint goal's pose
                    pj, Rj = pose_of(out[-1].q_goal)  # type: ignore[union-attr]
                    p, quat = pj.copy(), quat_from_matrix(Rj)
            except TaskFileError:
                raise
            except InvalidInputError as exc:
                field = _FILE_KEY.get(exc.field, exc.field)
                if field == "position" and "offset" in st:
                    field = "offset"
                if field == "q" and "q_deg" in st:
                    field = "q_deg"
                raise TaskFileError(f"{where}.{field}", exc.problem, exc.allowed) from None
            except (TypeError, ValueError) as exc:
                raise TaskFileError(where, str(exc), "numbers of the documented shapes") from None
        return out
