"""A state estimator for the ball rolling down the board (the ``estimate`` catch strategy).

The seed's P_est (§4.2) uses the last two vision samples and extrapolates one update
period. The ball's dynamics on the board are known, though: down the slope it speeds up
at a = g sin θ / (1 + I/(m r²)) (a thin shell rolling, 3/5 g sin θ), across it keeps its
speed, and a pin or a side rail deflects it. :class:`BallEstimator` keeps the samples of
the current track since the last deflection and fits that motion to them by least
squares (noise falls with every sample of a straight stretch; across, once there are
enough samples, with a steady slowing as well: a ball knocked by a pin slides before it
rolls again); a sample that misses the
fit's prediction by more than a gate is a deflection, and the fit restarts from it and
the sample before. :meth:`BallEstimator.predict_edge` carries the fitted state to the
bottom edge (v = 0), reflecting at the side rails: where, when and how fast the ball
will leave the board.

Frame: the taught board frame (u across, v up the slope from the bottom edge), m, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jtservo.exceptions import InvalidInputError


@dataclass(frozen=True)
class BallFit:
    """The fitted ball state at the newest sample.

    Attributes:
        t: the newest sample's time, s.
        u, v: its fitted position (board), m.
        du, dv: its fitted velocity (board), m/s (dv < 0: down the slope).
        samples: how many samples the fit used (1: position only, velocity 0).
    """

    t: float
    u: float
    v: float
    du: float
    dv: float
    samples: int


@dataclass(frozen=True)
class EdgePrediction:
    """Where the fitted ball leaves the bottom edge.

    Attributes:
        t: when, s; u: where along the edge (board), m; du: its speed across then, m/s;
        speed: its speed along the slope then, m/s.
    """

    t: float
    u: float
    du: float
    speed: float


class BallEstimator:
    """The ball's state from the vision's samples (see the module).

    Args:
        accel_m_s2: the ball's acceleration down the slope, m/s² (> 0).
        gate_m: a sample further than this from the fit's prediction is a deflection, m.
        window: the most samples a fit uses (≥ 2).
        u_wall_m: the ball centre's largest |u| (a side rail's face minus the ball's
            radius), m: the prediction reflects there.
        slide_from: from this many samples, the fit across has a constant acceleration
            as well (0: never; at least 3). A pin's knock leaves the ball spinning for its
            old path: it slides, and friction slows its motion across at a steady rate
            until it rolls again (a thin shell ends at 3/5 of the knock's new velocity
            plus 2/5 of its old one). A constant rate fitted to those samples is their
            mean, above the rate at the newest one, and carried through the flight it
            put the cup tens of millimetres too far across. The rate at the newest
            sample is carried on without the acceleration (the sliding ends when the
            ball rolls).

    Raises:
        InvalidInputError: an acceleration or gate not finite and positive, a
            non-finite wall, or ``slide_from`` 1 or 2 (``field`` names it).
    """

    def __init__(
        self,
        accel_m_s2: float,
        gate_m: float,
        window: int,
        u_wall_m: float,
        slide_from: int = 0,
    ) -> None:
        for name, value, lo in (("accel_m_s2", accel_m_s2, 1e-6), ("gate_m", gate_m, 0.0)):
            if not (math.isfinite(value) and value > lo):
                raise InvalidInputError(name, repr(value), f"a finite number > {lo:g}")
        if not math.isfinite(u_wall_m):
            raise InvalidInputError("u_wall_m", repr(u_wall_m), "a finite number, m")
        if isinstance(slide_from, bool) or slide_from in (1, 2) or not 0 <= slide_from <= 1000:
            raise InvalidInputError(
                "slide_from", repr(slide_from), "0 (never), or 3 to 1000 samples"
            )
        self.slide_from = int(slide_from)
        self.a = float(accel_m_s2)
        self.gate = float(gate_m)
        self.window = max(2, int(window))
        self.u_wall = float(u_wall_m)
        self.samples: list[tuple[float, float, float]] = []  # (t, u, v) since a deflection
        self.deflections = 0
        self._fit: BallFit | None = None  # of the samples as they are (None: not yet fitted)

    def add(self, t: float, u: float, v: float) -> bool:
        """Offers a sample (a repeated time is ignored); True if it was new."""
        if self.samples and t <= self.samples[-1][0]:
            return False
        if len(self.samples) >= 2:
            fit = self.fit()
            assert fit is not None
            du, dv = self._carry(fit, t)
            if math.hypot(u - du, v - dv) > self.gate:
                # Deflected between the last sample and this one: the fit restarts from
                # the two (their difference is the best velocity there is until the next).
                self.samples = [self.samples[-1]]
                self.deflections += 1
        self.samples.append((float(t), float(u), float(v)))
        del self.samples[: -self.window]
        self._fit = None
        return True

    def reset(self) -> None:
        """A new track (the ball came back, or a new roll)."""
        self.samples.clear()
        self._fit = None

    def _carry(self, fit: BallFit, t: float) -> tuple[float, float]:
        """The fitted position at ``t`` (no rails), board m."""
        dt = t - fit.t
        return fit.u + fit.du * dt, fit.v + fit.dv * dt - 0.5 * self.a * dt * dt

    def fit(self) -> BallFit | None:
        """The least-squares state at the newest sample, or None without samples (fitted
        once per new sample: a cycle asks for it several times)."""
        if not self.samples:
            return None
        if self._fit is None:
            self._fit = self._solve()
        return self._fit

    def _solve(self) -> BallFit:
        s = np.asarray(self.samples)
        t_n = float(s[-1, 0])
        if len(s) == 1:
            return BallFit(t_n, float(s[0, 1]), float(s[0, 2]), 0.0, 0.0, 1)
        dt = s[:, 0] - t_n
        A = np.column_stack((np.ones_like(dt), dt))
        # Down: v + a dt²/2 = v0 + dv dt (a known). Across: u = u0 + du dt, or with a
        # constant acceleration too (a ball sliding after a pin; see the class), whose
        # position and rate at the newest sample are the same first two coefficients.
        sliding = bool(self.slide_from) and len(s) >= self.slide_from
        A_u = np.column_stack((A, 0.5 * dt * dt)) if sliding else A
        (v0, dv), *_ = np.linalg.lstsq(A, s[:, 2] + 0.5 * self.a * dt * dt, rcond=None)
        (u0, du, *_), *_ = np.linalg.lstsq(A_u, s[:, 1], rcond=None)
        return BallFit(t_n, float(u0), float(v0), float(du), float(dv), len(s))

    def predict_edge(self, horizon_s: float = math.inf) -> EdgePrediction | None:
        """Where the fitted ball leaves the bottom edge (v = 0), or None without samples.

        Args:
            horizon_s: the motion across is carried at most this long past the newest
                sample, s (pins below the ball may deflect it before the edge: the
                seed's P_est carries it one update period); the rest of the way to the
                edge the prediction keeps the newest fitted u.
        """
        fit = self.fit()
        if fit is None:
            return None
        down = max(0.0, -fit.dv)
        v0 = max(0.0, fit.v)
        # v(τ) = v0 − down τ − a τ²/2 = 0.
        tau = (-down + math.sqrt(down * down + 2.0 * self.a * v0)) / self.a
        u, du = self._across(fit.u, fit.du, min(tau, max(0.0, horizon_s)))
        return EdgePrediction(fit.t + tau, u, du, down + self.a * tau)

    def reaches_edge(self, t: float) -> bool:
        """Whether the fitted ball is at or past the edge at ``t`` s."""
        fit = self.fit()
        return fit is not None and self._carry(fit, t)[1] <= 0.0

    def _across(self, u0: float, du: float, tau: float) -> tuple[float, float]:
        """u and its rate after ``tau`` s at ``du`` from ``u0``, reflected at the rails."""
        w = self.u_wall
        if w <= 0.0:
            return u0, du
        # Unfold the reflections: a period of 4 w, mirrored on its second half.
        x = (u0 + du * tau + w) % (4.0 * w)
        if x <= 2.0 * w:
            return x - w, du
        return 3.0 * w - x, -du
