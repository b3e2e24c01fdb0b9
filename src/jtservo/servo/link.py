"""The serial link protocol between RRC Communications and the K-1607 controller.

RRC Communications sends the newest torque in a command packet and waits for the
controller's reply, a feedback packet answering that command (seed §3: the board is
dedicated to the link, and the controller's torque interface paces it). This module is
the protocol: the two packets' layouts and what RRC Communications needs of the link's
end (:class:`LinkEnd`). The emulated link of the simulator
(:class:`jtservo.sim.link.SerialLink`) implements it over common memory with the link's
transfer times; a driver for a real serial port would implement the same two calls.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import Record

COMMAND = RecordSchema(
    "link_command",
    (
        Field("cmd_seq", (), "i8", "seq of the torque record sent (0: none yet)"),
        Field("tau", (7,), "f8", "joint torques, N·m"),
        Field("hold", (), "u1", "1: Execution asks the controller to hold the arm"),
        Field("reset", (), "i8", "reset request: the controller clears a fault hold as it grows"),
    ),
    "RRC → controller packet",
)
FEEDBACK = RecordSchema(
    "link_feedback",
    (
        Field("reply_to", (), "i8", "seq of the command packet this answers"),
        Field("counts", (7,), "i8", "encoder counts"),
        Field("volts", (7,), "f8", "tachometer volts"),
        Field("state", (), "u1", "controller state code"),
    ),
    "controller → RRC packet; t_sample is when the feedback was latched",
)
SCHEMAS = (COMMAND, FEEDBACK)


class LinkEnd(Protocol):
    """The RRC Communications end of the link (the device ``serial_link``)."""

    def send_command(
        self,
        now: float,
        cmd_seq: int,
        tau: NDArray[np.float64],
        hold: bool,
        t_sample: float,
        reset: int = 0,
    ) -> int:
        """Sends a command packet at ``now`` (s); returns its packet number, to match the
        reply. ``t_sample`` is the sample time of the feedback the torque derives from;
        ``reset`` the newest reset request Execution honoured."""
        ...

    def reply(self, packet: int, now: float) -> Record | None:
        """The controller's feedback packet answering ``packet``, once it has arrived at
        ``now`` (s); None before. Its ``t_sample`` is when the feedback was latched."""
        ...
