"""The ball-catching scene: the pinned board (:class:`~jtservo.sim.board.BoardScene`) and
the 8 oz measuring cup held by the gripper (seed §4.2, Figure 6).

The gripper holds the cup by its side: the cup stands beside the gripper's tip, on the
board's side of it when the tool points down (the ready orientation), with its mouth up
(along the tool's −z). The controller's world model does not know the cup (50 g); the
catch primitive knows where the cup is on the tool (:attr:`CatchScene.cup_in_tool`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from jtservo.robot import k1607
from jtservo.sim.board import (
    CUP,
    CUP_DEPTH,
    CUP_INNER_DIAMETER,
    CUP_WALL,
    BoardScene,
    add_cup,
)
from jtservo.workcell import workcell

Array = NDArray[np.float64]

#: The gap between the gripper's side and the cup's wall, m.
CUP_GAP = workcell().cup.gap_m


def _cup_offset() -> tuple[float, float, float]:
    g = k1607.spec().gripper
    # Beside the tip along the tool's −x (world +x, toward the board, at the ready pose),
    # the base level with the tool point.
    return (-(g.radius + CUP_GAP + CUP_WALL + 0.5 * CUP_INNER_DIAMETER), 0.0, 0.0)


@dataclass(frozen=True)
class CatchScene:
    """The board, ball, chute and camera, and the cup on the gripper.

    Attributes:
        board: the board scene.
        cup_in_tool: the cup frame's origin (centre of the inside of its base) in the
            tool frame, m. Its axis (out of the mouth) is the tool's −z.
    """

    board: BoardScene = field(default_factory=BoardScene)
    cup_in_tool: tuple[float, float, float] = field(default_factory=_cup_offset)

    @property
    def mouth_in_tool(self) -> Array:
        """The centre of the cup's mouth (the rim's plane), tool frame (3,) m."""
        return np.array(self.cup_in_tool) + np.array([0.0, 0.0, -CUP_DEPTH])

    def __call__(self, spec: mujoco.MjSpec) -> None:
        """Adds the board scene and the cup (on the ``gripper`` body) to ``spec``."""
        self.board(spec)
        tool_length = k1607.spec().tool_length
        pos = np.array(self.cup_in_tool) + np.array([0.0, 0.0, tool_length])
        # Mouth along the tool's −z: a half turn about the tool's x.
        add_cup(spec, spec.body("gripper"), pos=pos, quat=(0.0, 1.0, 0.0, 0.0), name=CUP)


def board_of(scene: object) -> BoardScene | None:
    """The board of a scene (the catching scene's, or the board scene itself), or None."""
    if isinstance(scene, CatchScene):
        return scene.board
    return scene if isinstance(scene, BoardScene) else None
