"""Normalised time-scaling profiles s(t) for the seed's general-purpose trajectories (§4.1).

Each profile rises from s(0) = 0 to s(T) = 1 with zero rate at both ends; a trajectory
maps s onto its own path, e.g. x(t) = x0 + (x1 − x0) s(t). Calling a profile at t gives
(s, ṡ, s̈) in (1, 1/s, 1/s²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from jtservo.primitive.exceptions import InvalidMotionError


@runtime_checkable
class Profile(Protocol):
    """What a trajectory needs of a time-scaling profile."""

    @property
    def duration_s(self) -> float:
        """Motion time T, s."""
        ...

    @property
    def peak_rate(self) -> float:
        """Largest ṡ, 1/s."""
        ...

    @property
    def peak_accel(self) -> float:
        """Largest |s̈|, 1/s²."""
        ...

    def __call__(self, t: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at time t, s."""
        ...


def _duration(value: float) -> float:
    """``value`` as a finite duration > 0 s, or raises InvalidMotionError."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidMotionError("duration_s", f"{value!r}", "a finite number of seconds > 0")
    d = float(value)
    if not (math.isfinite(d) and d > 0.0):
        raise InvalidMotionError("duration_s", f"{d} s", "a finite number of seconds > 0")
    return d


def _time(t: float) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise InvalidMotionError("t", f"{t} s", "a finite time, s")
    return t


@dataclass(frozen=True)
class TrapezoidProfile:
    """Symmetric trapezoidal-velocity profile (seed §4.1).

    Constant acceleration for t_a = f·T, constant rate ṡ_max = 1/(T(1 − f)), then
    constant deceleration of the same magnitude a = ṡ_max / t_a to rest at T. The
    constant rate is 1/(1 − f) times the average 1/T: 5.3 % above it for the seed's
    f = 0.05 ("about 5 %"). f = 0.5 gives a triangle (no constant-rate phase).

    At the closed ends the acceleration is one-sided: s̈(0) = +a and s̈(T) = −a. Outside
    [0, T] the profile is at rest: s and ṡ are those at the clamped time, s̈ = 0.

    Attributes:
        duration_s: motion time T, s; finite, > 0.
        accel_fraction: f = t_a / T, in (0, 0.5].
    """

    duration_s: float
    accel_fraction: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration_s", _duration(self.duration_s))
        f = self.accel_fraction
        if isinstance(f, bool) or not isinstance(f, int | float):
            raise InvalidMotionError("accel_fraction", f"{f!r}", "a number in (0, 0.5]")
        f = float(f)
        if not (math.isfinite(f) and 0.0 < f <= 0.5):
            raise InvalidMotionError("accel_fraction", f"{f}", "a number in (0, 0.5]")
        object.__setattr__(self, "accel_fraction", f)

    @property
    def accel_time_s(self) -> float:
        """Acceleration (and deceleration) time t_a = f·T, s."""
        return self.accel_fraction * self.duration_s

    @property
    def peak_rate(self) -> float:
        """Constant-phase rate ṡ_max = 1/(T(1 − f)), 1/s."""
        return 1.0 / (self.duration_s * (1.0 - self.accel_fraction))

    @property
    def accel(self) -> float:
        """Acceleration magnitude a = ṡ_max / t_a = 1/(f(1 − f)T²), 1/s²."""
        return self.peak_rate / self.accel_time_s

    @property
    def peak_accel(self) -> float:
        """Largest |s̈|: :attr:`accel`, 1/s²."""
        return self.accel

    def __call__(self, t: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at time t, s (clamped to [0, T]; at rest outside)."""
        t = _time(t)
        T, ta, a = self.duration_s, self.accel_time_s, self.accel
        if t < 0.0:
            return 0.0, 0.0, 0.0
        if t > T:
            return 1.0, 0.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t, a
        tau = T - t
        if tau < ta:
            # Deceleration written from the goal so that s(T) = 1 exactly.
            return 1.0 - 0.5 * a * tau * tau, a * tau, -a
        return 0.5 * a * ta * ta + self.peak_rate * (t - ta), self.peak_rate, 0.0


@dataclass(frozen=True)
class QuinticProfile:
    """Quintic profile with zero rate and acceleration at both ends (seed §4.1).

    The seed's form, with the normalised time-to-go h = (T − t)/T:
    s = 1 − (10h³ − 15h⁴ + 6h⁵), so that x(t) = x0 + (x1 − x0)s is the seed's
    x(t) = x1 − (x1 − x0)(10h³ − 15h⁴ + 6h⁵). The seed prints h(t) = (traversal time − t)/t,
    which is infinite at t = 0 (x(0) ≠ x0) and equals 1 at t = T/2 (x back at x0 halfway),
    so it does not give the motion from x(0) = x0 to x(T) = x1 the seed describes;
    h = (T − t)/T, which does, is used here.

    Derivatives: ṡ = 30h²(1 − h)²/T, s̈ = −60h(1 − h)(1 − 2h)/T². Outside [0, T] the
    time is clamped, which leaves the profile at rest.

    Attributes:
        duration_s: traversal time T, s; finite, > 0.
    """

    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration_s", _duration(self.duration_s))

    @property
    def peak_rate(self) -> float:
        """Largest ṡ, at t = T/2: 15/(8T), 1/s."""
        return 1.875 / self.duration_s

    @property
    def peak_accel(self) -> float:
        """Largest |s̈|, at h = 1/2 ± √3/6: 10√3/(3T²), 1/s²."""
        return 10.0 * math.sqrt(3.0) / 3.0 / (self.duration_s * self.duration_s)

    def __call__(self, t: float) -> tuple[float, float, float]:
        """(s, ṡ, s̈) at time t, s (clamped to [0, T])."""
        T = self.duration_s
        t = min(max(_time(t), 0.0), T)
        h = (T - t) / T
        g = 1.0 - h
        s = 1.0 - h * h * h * (10.0 + h * (-15.0 + 6.0 * h))
        sd = 30.0 * h * h * g * g / T
        sdd = -60.0 * h * g * (1.0 - 2.0 * h) / (T * T)
        return s, sd, sdd
