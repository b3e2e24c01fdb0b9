"""The Robotics Research K-1607, from its one data file (``data/k1607.toml``).

Example:
    >>> from jtservo.robot import k1607
    >>> model = k1607.nominal()
    >>> model.gravity(np.zeros(7))  # the spec's check value, N·m
"""

from __future__ import annotations

from functools import cache

from jtservo.robot.model import ArmModel, gripper_inertia
from jtservo.robot.spec import ArmSpec, load


@cache
def spec() -> ArmSpec:
    """The K-1607's nominal data in SI units (read once, immutable)."""
    return load()


def nominal(with_gripper: bool = False) -> ArmModel:
    """The controller's world model from the nominal data.

    Args:
        with_gripper: also lump the gripper's mass onto link 7. Off by default, so that
            ``gravity(zeros)`` is the bare arm's check value of the spec; the tool point
            is at the gripper tip either way.
    """
    s = spec()
    return ArmModel(s, gripper_inertia(s) if with_gripper else None)
