"""Time-scaling profiles of seed §4.1: boundary conditions, symmetry, rates, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jtservo.exceptions import InvalidInputError
from jtservo.primitive import InvalidMotionError, Profile, QuinticProfile, TrapezoidProfile

SETTINGS = settings(max_examples=40, deadline=None)
durations = st.floats(0.05, 20.0)
fractions = st.floats(0.01, 0.5)
unit = st.floats(0.0, 1.0)


def _profiles(T: float) -> list[Profile]:
    return [
        TrapezoidProfile(T),
        TrapezoidProfile(T, 0.2),
        TrapezoidProfile(T, 0.5),
        QuinticProfile(T),
    ]


# -- boundary conditions -------------------------------------------------------------------


@pytest.mark.parametrize("T", [0.3, 1.0, 4.0])
def test_rest_at_both_ends(T: float) -> None:
    for prof in _profiles(T):
        assert prof(0.0)[:2] == (0.0, 0.0)
        s, sd, _ = prof(T)
        assert s == pytest.approx(1.0, abs=1e-15)
        assert sd == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("T", [0.3, 1.0, 4.0])
def test_quintic_has_zero_acceleration_at_both_ends(T: float) -> None:
    prof = QuinticProfile(T)
    assert prof(0.0)[2] == 0.0
    assert prof(T)[2] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("T,f", [(1.0, 0.05), (4.0, 0.05), (2.0, 0.3)])
def test_trapezoid_acceleration_at_the_ends_is_one_sided(T: float, f: float) -> None:
    # The trapezoid's acceleration is discontinuous at the ends: +a leaving, −a arriving.
    prof = TrapezoidProfile(T, f)
    assert prof(0.0)[2] == pytest.approx(prof.accel)
    assert prof(T)[2] == pytest.approx(-prof.accel)


@pytest.mark.parametrize("T", [0.5, 3.0])
def test_clamps_outside_the_motion(T: float) -> None:
    for prof in _profiles(T):
        assert prof(-1.0) == (0.0, 0.0, 0.0)
        s, sd, sdd = prof(T + 0.5)
        assert (s, sd, sdd) == pytest.approx((1.0, 0.0, 0.0), abs=1e-15)
        assert prof(1e6) == prof(T + 0.5)


# -- trapezoid shape -----------------------------------------------------------------------


@SETTINGS
@given(durations, fractions, unit)
def test_trapezoid_is_symmetric(T: float, f: float, u: float) -> None:
    prof = TrapezoidProfile(T, f)
    t = u * T
    s, sd, sdd = prof(t)
    s2, sd2, sdd2 = prof(T - t)
    assert s + s2 == pytest.approx(1.0, abs=1e-12)
    assert sd == pytest.approx(sd2, rel=1e-9, abs=1e-12)
    if abs(t - prof.accel_time_s) > 1e-9 * T and abs(T - t - prof.accel_time_s) > 1e-9 * T:
        assert sdd == pytest.approx(-sdd2, rel=1e-9, abs=1e-12)


@SETTINGS
@given(durations, fractions)
def test_trapezoid_constant_rate_is_average_over_one_minus_f(T: float, f: float) -> None:
    prof = TrapezoidProfile(T, f)
    average = 1.0 / T
    assert prof.peak_rate == pytest.approx(average / (1.0 - f), rel=1e-12)
    assert prof(0.5 * T)[1] == pytest.approx(prof.peak_rate, rel=1e-12)
    assert prof.accel_time_s == pytest.approx(f * T)
    assert prof.accel == pytest.approx(prof.peak_rate / (f * T), rel=1e-12)
    assert max(prof(t)[1] for t in np.linspace(0.0, T, 201)) <= prof.peak_rate * (1 + 1e-12)


def test_seed_five_percent_gives_about_five_percent_faster() -> None:
    # Seed §4.1: a 5 % acceleration period gives a constant velocity "about 5 %" above the
    # average; exactly 1/(1 − 0.05) − 1 = 5.26 %.
    prof = TrapezoidProfile(10.0)
    assert prof.accel_fraction == 0.05
    assert prof.peak_rate * prof.duration_s - 1.0 == pytest.approx(0.05263157894736836)


@pytest.mark.parametrize("f", [0.05, 0.25, 0.5])
def test_trapezoid_area_under_rate_is_one(f: float) -> None:
    T = 2.0
    prof = TrapezoidProfile(T, f)
    t = np.linspace(0.0, T, 40001)
    sd = np.array([prof(x)[1] for x in t])
    area = float(np.sum(0.5 * (sd[1:] + sd[:-1]) * np.diff(t)))
    assert area == pytest.approx(1.0, abs=1e-6)
    # and s itself is the integral of ṡ
    assert prof(1.3)[0] == pytest.approx(
        float(np.sum((0.5 * (sd[1:] + sd[:-1]) * np.diff(t))[t[1:] <= 1.3])), abs=1e-6
    )


@pytest.mark.parametrize("prof", [TrapezoidProfile(1.7, 0.1), QuinticProfile(1.7)])
def test_rates_match_finite_differences(prof: Profile) -> None:
    T, h = prof.duration_s, 1e-6
    for t in np.linspace(0.01, T - 0.01, 37):
        s_m, sd_m, _ = prof(t - h)
        s_p, sd_p, _ = prof(t + h)
        _, sd, sdd = prof(t)
        assert (s_p - s_m) / (2 * h) == pytest.approx(sd, rel=1e-6, abs=1e-6)
        if (
            isinstance(prof, TrapezoidProfile)
            and min(abs(t - prof.accel_time_s), abs(T - t - prof.accel_time_s)) < 2 * h
        ):
            continue  # s̈ jumps at the phase boundaries
        assert (sd_p - sd_m) / (2 * h) == pytest.approx(sdd, rel=1e-5, abs=1e-5)


def test_trapezoid_position_is_continuous_at_phase_changes() -> None:
    prof = TrapezoidProfile(3.0, 0.2)
    for tb in (prof.accel_time_s, 3.0 - prof.accel_time_s):
        assert prof(tb - 1e-12)[0] == pytest.approx(prof(tb + 1e-12)[0], abs=1e-10)
        assert prof(tb - 1e-12)[1] == pytest.approx(prof(tb + 1e-12)[1], abs=1e-9)


def test_triangle_at_half() -> None:
    prof = TrapezoidProfile(2.0, 0.5)
    assert prof(1.0) == pytest.approx((0.5, 1.0, 0.0))  # peak rate 1/(T/2) = 1


# -- quintic -------------------------------------------------------------------------------


@SETTINGS
@given(durations, unit)
def test_quintic_is_the_seed_form(T: float, u: float) -> None:
    t = u * T
    h = (T - t) / T
    s, sd, sdd = QuinticProfile(T)(t)
    assert s == pytest.approx(1.0 - (10 * h**3 - 15 * h**4 + 6 * h**5), abs=1e-12)
    # the same polynomial in t/T, by the quintic's symmetry
    assert s == pytest.approx(10 * u**3 - 15 * u**4 + 6 * u**5, abs=1e-12)
    assert sd == pytest.approx((30 * u**2 - 60 * u**3 + 30 * u**4) / T, rel=1e-9, abs=1e-12)
    assert sdd == pytest.approx((60 * u - 180 * u**2 + 120 * u**3) / T**2, rel=1e-9, abs=1e-9)


def test_quintic_peaks() -> None:
    T = 2.5
    prof = QuinticProfile(T)
    t = np.linspace(0.0, T, 100001)
    vals = np.array([prof(x) for x in t])
    assert vals[:, 1].max() == pytest.approx(prof.peak_rate, rel=1e-8)
    assert np.abs(vals[:, 2]).max() == pytest.approx(prof.peak_accel, rel=1e-6)
    assert prof(0.5 * T)[0] == pytest.approx(0.5)


# -- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize("T", [0.0, -1.0, math.nan, math.inf, "2", True, None])
@pytest.mark.parametrize("cls", [TrapezoidProfile, QuinticProfile])
def test_bad_durations_refused(cls: type, T: object) -> None:
    with pytest.raises(InvalidMotionError) as info:
        cls(T)
    assert info.value.field == "duration_s"
    assert isinstance(info.value, InvalidInputError)


@pytest.mark.parametrize("f", [0.0, -0.1, 0.5000001, 1.0, math.nan, "0.05"])
def test_bad_fractions_refused(f: object) -> None:
    with pytest.raises(InvalidMotionError) as info:
        TrapezoidProfile(1.0, f)  # type: ignore[arg-type]
    assert info.value.field == "accel_fraction"


def test_non_finite_time_refused() -> None:
    with pytest.raises(InvalidMotionError):
        QuinticProfile(1.0)(math.nan)
    with pytest.raises(InvalidMotionError):
        TrapezoidProfile(1.0)(math.inf)


def test_profiles_are_frozen_and_are_profiles() -> None:
    prof = TrapezoidProfile(1)
    assert isinstance(prof.duration_s, float)
    assert isinstance(prof, Profile) and isinstance(QuinticProfile(1.0), Profile)
    with pytest.raises(AttributeError):
        prof.duration_s = 2.0  # type: ignore[misc]
