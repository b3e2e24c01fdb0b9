"""The emulated serial link between RRC Communications and the K-1607 controller.

It implements the link protocol (:mod:`jtservo.servo.link`: the packets, and the RRC
end's two calls) for the simulator. Each direction is a latest-value packet record in a
:class:`~jtservo.rcs.store.Store` (local in lockstep, shared memory in real time). A
packet is delivered when the receiver's clock passes its send stamp plus the link's
transfer time, so the link's bandwidth shows up as delay on either executor, without
sleeping.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo.rcs.clock import ClockDomain
from jtservo.rcs.config import to_ns
from jtservo.rcs.store import Record, Store
from jtservo.servo.link import COMMAND, FEEDBACK


def _arrived(rec: Record, transfer_ns: int, now: float, clock: ClockDomain) -> bool:
    # In integer ns, so a packet due exactly at a tick is there at that tick; a packet
    # stamped on another clock than the receiver's is refused.
    rec.check_clock(clock)
    return to_ns(now) >= to_ns(rec.stamp) + transfer_ns


class SerialLink:
    """Both ends of the link over one store.

    Args:
        store: holds the two packet records.
        command_transfer_s: one-way time of a command packet, s.
        feedback_transfer_s: one-way time of a feedback packet, s.
        on_write: called with (buffer, seq, stamp s, t_sample s) after each packet is
            sent, so the timing trace has the link's writes too.
    """

    def __init__(
        self,
        store: Store,
        command_transfer_s: float,
        feedback_transfer_s: float,
        on_write: Callable[[str, int, float, float], None] | None = None,
    ):
        self.store = store
        self._command_transfer_s = command_transfer_s
        self._feedback_transfer_s = feedback_transfer_s
        # In ns once (the transfer times are fixed): every arrival test needs them.
        self._command_transfer_ns = to_ns(command_transfer_s)
        self._feedback_transfer_ns = to_ns(feedback_transfer_s)
        self.on_write = on_write
        # next_reply_ns()'s answer and the record it was computed from: a LocalStore
        # hands out the same Record until the next write, and the lockstep executor asks
        # at nearly every instant, between few writes.
        self._reply: tuple[Record | None, int | None] = (None, None)

    @property
    def command_transfer_s(self) -> float:
        """One-way time of a command packet, s."""
        return self._command_transfer_s

    @property
    def feedback_transfer_s(self) -> float:
        """One-way time of a feedback packet, s."""
        return self._feedback_transfer_s

    def _write(self, name: str, values: dict[str, Any], now: float, t_sample: float) -> int:
        seq = self.store.write(name, values, now, t_sample)
        if self.on_write is not None:
            self.on_write(name, seq, now, t_sample)
        return seq

    # -- the RRC side ------------------------------------------------------------------
    def send_command(
        self,
        now: float,
        cmd_seq: int,
        tau: NDArray[np.float64],
        hold: bool,
        t_sample: float,
        reset: int = 0,
    ) -> int:
        """Sends a command packet; returns its packet seq (to match the reply)."""
        values = {"cmd_seq": cmd_seq, "tau": tau, "hold": int(hold), "reset": reset}
        return self._write(COMMAND.name, values, now, t_sample)

    def reply(self, packet: int, now: float) -> Record | None:
        """The controller's reply to command packet ``packet``, once it has arrived."""
        rec = self.store.read(FEEDBACK.name)
        if (
            rec.seq
            and int(rec["reply_to"]) == packet
            and _arrived(rec, self._feedback_transfer_ns, now, self.store.clock)
        ):
            return rec
        return None

    # -- the controller side -----------------------------------------------------------
    def command(self, after_packet: int, now: float) -> Record | None:
        """The newest command packet after ``after_packet`` that has arrived, or None."""
        if self.store.seq(COMMAND.name) <= after_packet:
            return None
        rec = self.store.read(COMMAND.name)
        return rec if _arrived(rec, self._command_transfer_ns, now, self.store.clock) else None

    def send_feedback(
        self,
        now: float,
        reply_to: int,
        counts: NDArray[np.int64],
        volts: NDArray[np.float64],
        state: int,
    ) -> None:
        """Sends feedback latched at ``now``, answering packet ``reply_to``."""
        self._write(
            FEEDBACK.name,
            {"reply_to": reply_to, "counts": counts, "volts": volts, "state": state},
            now,
            now,
        )

    def next_reply_ns(self) -> int | None:
        """When the newest feedback packet reaches the RRC end, ns, or None: the lockstep
        executor's wake-up for RRC Communications' wait for its reply. A command's
        arrival is no reason to poll: the controller acts at its ticks (waking for it
        too was a fifth of a catch trial's instants)."""
        fb = self.store.read(FEEDBACK.name)
        last_fb, last = self._reply
        if fb is last_fb:
            return last  # the same record as last time (a record never changes)
        arrival = None
        if fb.seq and not math.isnan(fb.stamp):
            arrival = to_ns(fb.stamp + self.feedback_transfer_s)
        self._reply = (fb, arrival)
        return arrival
