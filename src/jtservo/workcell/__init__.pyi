"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .exceptions import WorkcellError
from .geometry import Ball, Board, Chute, Cup, Pins, Table, Workcell, workcell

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
