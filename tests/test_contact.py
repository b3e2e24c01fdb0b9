"""The table-contact experiment (seed §4.1, Figures 4 and 5) through every process."""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.experiments.contact import ContactSettings, low_pass, run_contact
from jtservo.experiments.tracking import run_tracking

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def contact():
    return run_contact(ContactSettings())


def test_the_steady_force_is_kp_z_times_the_final_error(contact):
    """seed: the remaining force is "very close to" Kp_z × d, d = 0.137 m."""
    assert contact["final_error_m"] == pytest.approx(0.137, abs=0.002)
    assert contact["steady_force_n"] == pytest.approx(contact["expected_force_n"], rel=0.05)
    assert contact["steady_below_fragile"]
    assert contact["released"]  # back up, off the table


def test_contact_happens_near_the_expected_time_with_an_impact(contact):
    assert abs(contact["contact_delay_s"]) < 0.2
    assert contact["peak_impact_force_n"] > 2 * contact["steady_force_n"]


def test_position_only_commands_lag_and_arrive_later(contact):
    """The seed commanded only x_d; with ẋ_d the arm follows the trajectory closer."""
    seed_like = run_contact(ContactSettings(command_velocity=False))
    assert seed_like["contact_delay_s"] > contact["contact_delay_s"] + 0.02
    assert seed_like["ratio"] == pytest.approx(1.0, abs=0.05)


def test_the_run_is_deterministic(contact):
    again = run_contact(ContactSettings())
    assert again == contact


def test_the_slide_keeps_contact_without_chatter_below_the_fragile_threshold():
    out = run_contact(ContactSettings(slide_m=0.2))
    sl = out["slide"]
    assert sl["travel_m"] == pytest.approx(0.2, abs=0.01)
    # Unfiltered: the contact never opens, and the force stays near Kp_z·d.
    assert sl["raw_open_ticks_fraction"] == 0.0
    assert sl["raw_force_std_n"] < 5.0
    assert sl["raw_force_max_n"] < out["fragile_force_n"]
    assert sl["tool_lift_max_um"] < 20.0
    assert sl["contact_lost_ticks"] == 0 and sl["below_fragile"]
    assert sl["normal_force_mean_n"] == pytest.approx(out["expected_force_n"], rel=0.1)


def test_low_pass_has_unit_gain_and_the_right_time_constant():
    dt, fc = 0.0025, 20.0
    y = low_pass(np.ones(400), dt, fc)
    assert y[-1] == pytest.approx(1.0, abs=1e-6)
    tau = 1.0 / (2 * np.pi * fc)
    i = round(tau / dt)
    assert y[i] == pytest.approx(1 - np.exp(-1), abs=0.05)


@pytest.mark.parametrize("trajectory", ["trapezoid", "quintic"])
def test_free_space_tracking_of_half_a_metre_in_two_seconds(trajectory):
    out = run_tracking(trajectory)
    assert out["distance_m"] == 0.5 and out["duration_s"] == 2.0
    assert out["rms_error_mm"] < 15.0
    assert out["max_error_mm"] < 30.0
    assert out["max_error_mm"] >= out["rms_error_mm"]
