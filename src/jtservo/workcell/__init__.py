"""The work cell: the objects around the arm (board, pins, ball, cup, chute, table).

One data file, ``data/workcell.toml``, that the simulator and the controller both read
(as both read ``robot/data/k1607.toml`` for the arm). A leaf: it imports no other layer.
"""

from jtservo.workcell.exceptions import WorkcellError
from jtservo.workcell.geometry import Ball, Board, Chute, Cup, Pins, Table, Workcell, workcell

__all__ = [
    "Ball",
    "Board",
    "Chute",
    "Cup",
    "Pins",
    "Table",
    "Workcell",
    "WorkcellError",
    "workcell",
]
