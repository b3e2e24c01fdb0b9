"""The emulated K-1607 controller: torque interface, serial-link end, raw feedback, hold.

Every tick (2.5 ms) the controller takes the newest command packet that has arrived.
If it carries a new torque, the torque is applied (held until the next one) and the
joint feedback is latched and sent back in raw units. If no new torque arrives within
the watchdog time, or Execution asks for a hold, the controller engages the brakes and
stays held until it is reset, as a real controller would.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum

import numpy as np

from jtservo.rcs.config import NS, to_ns
from jtservo.robot.interface import Interface
from jtservo.sim.link import SerialLink
from jtservo.sim.plant import Plant


class ControllerState(IntEnum):
    """What the controller is doing; sent back in every feedback packet."""

    BRAKED = 0  # at power-up: brakes on until the first torque command
    RUNNING = 1  # applying torque commands
    HELD = 2  # fault hold: watchdog expired or hold requested; needs a reset


class K1607Controller:
    """The controller side of the link, driving the plant.

    Args:
        plant: the simulated arm.
        link: the serial link.
        interface: timing, raw units and the hold.
        on_apply: called with (t_apply s, t_sample s) when a new torque reaches the arm.
    """

    def __init__(
        self,
        plant: Plant,
        link: SerialLink,
        interface: Interface,
        on_apply: Callable[[float, float], None] | None = None,
    ) -> None:
        self.plant = plant
        self.link = link
        self.interface = interface
        self.on_apply = on_apply
        self.state = ControllerState.BRAKED
        self.hold_reason = "power-up"
        self.hold_time: float | None = None
        self._packet = 0
        self._cmd_seq = 0
        self._reset = 0  # the newest reset request seen in a packet
        self._last_new = -np.inf
        self.substeps = round(interface.tick_s / plant.timestep)
        self._limit = plant.arm.limits.torque  # the amplifiers' limits
        self._neg_limit = -self._limit  # (negated once, not at every command)
        plant.engage_brake(interface.brake_stiffness, interface.brake_damping)

    def _hold(self, now: float, reason: str) -> None:
        self.state = ControllerState.HELD
        self.hold_reason = reason
        self.hold_time = now
        self.plant.set_torque(np.zeros(7))
        self.plant.engage_brake(self.interface.brake_stiffness, self.interface.brake_damping)

    def reset(self) -> None:
        """Clears a fault hold; the brakes stay on until the next torque command."""
        if self.state is ControllerState.HELD:
            self.state = ControllerState.BRAKED
            self.hold_reason = "reset"

    def tick(self, now: float) -> None:
        """One torque-interface cycle at time ``now`` (s), before the physics advances."""
        pkt = self.link.command(self._packet, now)
        if pkt is not None:
            self._packet = pkt.seq
            cmd_seq = int(pkt["cmd_seq"])
            if int(pkt["reset"]) > self._reset:  # the operator's reset, through Execution
                self._reset = int(pkt["reset"])
                self.reset()
            if pkt["hold"] and self.state is not ControllerState.HELD:
                self._hold(now, "hold requested by the servo")
            elif cmd_seq > self._cmd_seq and self.state is not ControllerState.HELD:
                tau = pkt["tau"]
                if not np.isfinite(tau).all():  # a corrupt packet: trust nothing after it
                    self._hold(now, "non-finite torque in a command packet")
                else:
                    self._cmd_seq = cmd_seq
                    self._last_new = now
                    if self.state is ControllerState.BRAKED:
                        self.plant.release_brake()
                        self.state = ControllerState.RUNNING
                        self.hold_reason = ""
                    self.plant.set_torque(np.clip(tau, self._neg_limit, self._limit))
                    if self.on_apply is not None:
                        self.on_apply(now, pkt.t_sample)
            counts, volts = self.interface.raw.to_raw(self.plant.q, self.plant.qd)
            self.link.send_feedback(now, pkt.seq, counts, volts, int(self.state))
        if (
            self.state is ControllerState.RUNNING
            and now - self._last_new > self.interface.watchdog_s
        ):
            self._hold(now, f"watchdog: no new torque for {self.interface.watchdog_s * 1e3:.0f} ms")

    def step(self, now: float, after_tick: Callable[[float], None] | None = None) -> None:
        """A tick, then ``after_tick(now)`` (a recorder), then one tick's worth of physics."""
        self.tick(now)
        if after_tick is not None:
            after_tick(now)
        self.plant.step(self.substeps)


class ControllerDevice:
    """The controller and plant as a lockstep device: ticks at multiples of the tick.

    Args:
        controller: the emulated controller.
        after_tick: called after each tick, before the physics step (to record the plant).
    """

    def __init__(
        self, controller: K1607Controller, after_tick: Callable[[float], None] | None = None
    ) -> None:
        self.controller = controller
        self.after_tick = after_tick
        self.tick_ns = to_ns(controller.interface.tick_s)
        self._next = 0

    def next_event_ns(self, now_ns: int) -> int | None:
        return self._next  # advance() leaves it after the last time it was given

    def advance(self, t_ns: int) -> None:
        while self._next <= t_ns:
            self.controller.step(self._next / NS, self.after_tick)
            self._next += self.tick_ns
