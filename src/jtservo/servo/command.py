"""The Servo command (the seed's "Excmd"): mode, goal, reference velocity and gains.

A command is checked once, when it is built; the law then uses it without checks, so
gains may change every cycle at the cost of building a new command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import finite_array, rotation_matrix
from jtservo.servo.exceptions import InvalidCommandError
from jtservo.servo.gains import Gains
from jtservo.spatial import quat_to_matrix, unit_quaternion

Array = NDArray[np.float64]


class Mode(StrEnum):
    """Servo algorithms the Job Assigner can select."""

    WORLD = "world"  # eq. (7), error and gains in world axes
    TOOL = "tool"  # eq. (7) with the end-effector error and Jacobian
    OBJECT = "object"  # eq. (7) with goal, error and gains in an object frame
    ELBOW = "elbow"  # eq. (8), augmented Jacobian with the elbow angle
    JOINT = "joint"  # joint-space PD, K1 (θ_d − θ) + K2 (θ̇_d − θ̇) + τ_gravity
    FLOAT = "float"  # gravity compensation only (teaching)


_CARTESIAN = (Mode.WORLD, Mode.TOOL, Mode.OBJECT, Mode.ELBOW)


#: The command's vector fields and their shapes (checked finite when it is built).
_VECTORS = {
    "p_desired": (3,),
    "v_desired": (6,),
    "q_desired": (7,),
    "qd_desired": (7,),
    "p_world_object": (3,),
}


@dataclass(frozen=True)
class ServoCommand:
    """One servo command. Use the constructors :meth:`cartesian`, :meth:`elbow`,
    :meth:`joint` and :meth:`float_mode` rather than the raw fields.

    Attributes:
        mode: the algorithm.
        gains: Kp, Kv. 6×6 for world/tool/object; 7×7 for elbow; for joint mode either
            7×7 joint gains (N·m/rad, N·m·s/rad) or 6×6 Cartesian gains turned into
            K1 = JᵀKpJ, K2 = JᵀKvJ each cycle.
        p_desired: (3,) goal position, m: world frame, or object frame in object mode.
        R_desired: (3, 3) goal orientation, same frame.
        v_desired: (6,) reference twist [v; ω] in that frame's axes (eq. 3).
        elbow_desired: elbow angle goal ψ_d, rad (elbow mode).
        elbow_rate_desired: ψ̇_d, rad/s.
        q_desired, qd_desired: (7,) joint goal and reference rate (joint mode).
        R_world_object, p_world_object: the object frame (object mode).
    """

    mode: Mode
    gains: Gains | None = None
    p_desired: Array = field(default_factory=lambda: np.zeros(3))
    R_desired: Array = field(default_factory=lambda: np.eye(3))
    v_desired: Array = field(default_factory=lambda: np.zeros(6))
    elbow_desired: float = 0.0
    elbow_rate_desired: float = 0.0
    q_desired: Array = field(default_factory=lambda: np.zeros(7))
    qd_desired: Array = field(default_factory=lambda: np.zeros(7))
    R_world_object: Array = field(default_factory=lambda: np.eye(3))
    p_world_object: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        # The raw constructor is checked like a command from common memory: a NaN goal
        # or a sheared "rotation" would drive the arm somewhere wild.
        try:
            mode = Mode(self.mode)
        except ValueError:
            raise InvalidCommandError(
                "mode", repr(self.mode)[:40], "one of " + ", ".join(m.value for m in Mode)
            ) from None
        object.__setattr__(self, "mode", mode)
        for name, shape in _VECTORS.items():
            value = finite_array(name, getattr(self, name), shape)
            object.__setattr__(self, name, value)
        for name in ("R_desired", "R_world_object"):
            value = rotation_matrix(name, getattr(self, name), error=InvalidCommandError)
            object.__setattr__(self, name, value)
        for name in ("elbow_desired", "elbow_rate_desired"):
            value = getattr(self, name)
            if not isinstance(value, int | float | np.floating) or not math.isfinite(value):
                raise InvalidCommandError(name, repr(value)[:40], "a finite number")
        if mode is Mode.FLOAT:
            return
        if not isinstance(self.gains, Gains):
            raise InvalidCommandError("gains", "missing", f"Gains for mode '{mode}'")
        need = 7 if mode is Mode.ELBOW else 6
        if mode is Mode.JOINT:
            need = self.gains.n
        if self.gains.n != need:
            raise InvalidCommandError(
                "gains", f"{self.gains.n}×{self.gains.n}", f"{need}×{need} for mode '{mode}'"
            )

    @property
    def is_cartesian(self) -> bool:
        """True for the modes that servo a Cartesian pose."""
        return self.mode in _CARTESIAN

    @classmethod
    def cartesian(
        cls,
        position: ArrayLike,
        quaternion: ArrayLike,
        gains: Gains,
        velocity: ArrayLike | None = None,
        frame: str = "world",
        object_pose: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> ServoCommand:
        """A Cartesian goal for eq. (7).

        Args:
            position: (3,) goal position, m.
            quaternion: (4,) goal orientation (w, x, y, z), unit.
            gains: 6×6 gains, in the axes of ``frame``.
            velocity: (6,) reference twist [v; ω] (eq. 3), default zero; world axes for
                the world and tool frames, object axes for the object frame.
            frame: "world", "tool" (error and Jacobian in end-effector axes) or
                "object" (goal, error and gains in the object frame).
            object_pose: (position (3,), quaternion (4,)) of the object in the world,
                for frame "object".

        Raises:
            InvalidInputError: a value is non-finite, misshapen or out of range.
        """
        try:
            mode = Mode(frame)
        except ValueError:
            raise InvalidCommandError(
                "frame", f"'{frame}'", "'world', 'tool' or 'object'"
            ) from None
        if mode not in (Mode.WORLD, Mode.TOOL, Mode.OBJECT):
            raise InvalidCommandError("frame", f"'{frame}'", "'world', 'tool' or 'object'")
        p_world_object, R_world_object = np.zeros(3), np.eye(3)
        if mode is Mode.OBJECT:
            if object_pose is None:
                raise InvalidCommandError("object_pose", "missing", "(position, quaternion)")
            p_world_object = finite_array("object_pose.position", object_pose[0], (3,))
            R_world_object = quat_to_matrix(
                unit_quaternion("object_pose.quaternion", object_pose[1])
            )
        return cls(
            mode=mode,
            gains=gains,
            p_desired=finite_array("position", position, (3,)),
            R_desired=quat_to_matrix(unit_quaternion("quaternion", quaternion)),
            v_desired=np.zeros(6) if velocity is None else finite_array("velocity", velocity, (6,)),
            R_world_object=R_world_object,
            p_world_object=p_world_object,
        )

    @classmethod
    def elbow(
        cls,
        position: ArrayLike,
        quaternion: ArrayLike,
        elbow_angle: float,
        gains: Gains,
        velocity: ArrayLike | None = None,
        elbow_rate: float = 0.0,
    ) -> ServoCommand:
        """A 7-D goal [pose; elbow angle ψ] for the augmented law, eq. (8)."""
        psi = finite_array("elbow_angle", [elbow_angle, elbow_rate], (2,))
        return cls(
            mode=Mode.ELBOW,
            gains=gains,
            p_desired=finite_array("position", position, (3,)),
            R_desired=quat_to_matrix(unit_quaternion("quaternion", quaternion)),
            v_desired=np.zeros(6) if velocity is None else finite_array("velocity", velocity, (6,)),
            elbow_desired=float(psi[0]),
            elbow_rate_desired=float(psi[1]),
        )

    @classmethod
    def joint(
        cls, q_desired: ArrayLike, gains: Gains, qd_desired: ArrayLike | None = None
    ) -> ServoCommand:
        """A joint-space goal: 7×7 joint gains, or 6×6 Cartesian ones mapped by J."""
        return cls(
            mode=Mode.JOINT,
            gains=gains,
            q_desired=finite_array("q_desired", q_desired, (7,)),
            qd_desired=np.zeros(7)
            if qd_desired is None
            else finite_array("qd_desired", qd_desired, (7,)),
        )

    @classmethod
    def float_mode(cls) -> ServoCommand:
        """Gravity compensation only: the arm floats and can be pushed around."""
        return cls(mode=Mode.FLOAT)
