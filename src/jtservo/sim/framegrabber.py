"""The camera and frame grabber as a lockstep device (seed §4.2).

Every update period it exposes two images of the same field, one frame apart, and once
the second is read out it writes the pair to common memory (``camera_pair``), stamped
with the mid time of the two exposures. Exposures happen at the plant's state at that
instant (the plant advances in controller ticks, so an exposure sees the state of the
last tick; its time stamp is the plant's time, so nothing is mis-timed).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from jtservo.rcs.config import NS, to_ns
from jtservo.rcs.store import Store
from jtservo.sensory.settings import VisionSettings

#: grab() → (grey image (H, W) uint8, the time it shows, s)
Grab = Callable[[], tuple[NDArray[np.uint8], float]]


class FrameGrabber:
    """Exposes image pairs on the lockstep clock and writes them to the store.

    Args:
        store: common memory with a ``camera_pair`` record.
        settings: the vision's timing.
        grab: takes one image of the scene now.
        on_write: called with (buffer, seq, t_ns, t_sample s) after each write (the trace).
        start_s: the first pair's first exposure, s.
    """

    def __init__(
        self,
        store: Store,
        settings: VisionSettings,
        grab: Grab,
        on_write: Callable[[str, int, int, float], None] | None = None,
        start_s: float = 0.0,
    ) -> None:
        self.store = store
        self.grab = grab
        self.on_write = on_write
        self.period_ns = to_ns(settings.update_period_s)
        self.frame_ns = to_ns(settings.frame_interval_s)
        self.readout_ns = to_ns(settings.readout_s)
        self._k = 0
        self._t0 = to_ns(start_s)
        self._a: tuple[NDArray[np.uint8], float] | None = None
        self._b: tuple[NDArray[np.uint8], float] | None = None
        self.pairs = 0
        # The next event (exposure a, exposure b or the write), kept up to date by
        # advance(): the executor asks for it and calls advance() at every instant.
        self._next_ns = self._times()[0]

    def _times(self) -> tuple[int, int, int]:
        t_a = self._t0 + self._k * self.period_ns
        return t_a, t_a + self.frame_ns, t_a + self.frame_ns + self.readout_ns

    def _next_event(self) -> int:
        t_a, t_b, t_w = self._times()
        if self._a is None:
            return t_a
        if self._b is None:
            return t_b
        return t_w

    def next_event_ns(self, now_ns: int) -> int | None:
        return self._next_ns

    def advance(self, t_ns: int) -> None:
        if t_ns < self._next_ns:
            return  # nothing due (most instants: the processes' and the controller's)
        while True:
            t_a, t_b, t_w = self._times()
            if self._a is None and t_a <= t_ns:
                self._a = self.grab()
            elif self._a is not None and self._b is None and t_b <= t_ns:
                self._b = self.grab()
            elif self._a is not None and self._b is not None and t_w <= t_ns:
                (img_a, ta), (img_b, tb) = self._a, self._b
                now = t_w / NS
                seq = self.store.write(
                    "camera_pair",
                    {"image_a": img_a, "image_b": img_b, "t_a": ta, "t_b": tb, "index": self._k},
                    now,
                    0.5 * (ta + tb),
                )
                if self.on_write is not None:
                    self.on_write("camera_pair", seq, t_w, 0.5 * (ta + tb))
                self.pairs += 1
                self._a = self._b = None
                self._k += 1
            else:
                self._next_ns = self._next_event()
                return
