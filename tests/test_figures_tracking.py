"""The tracking-error and joint-torque figures: valid PNGs, NaN rows left out, bad shapes
refused naming the argument, and a torque over its limit reported."""

from __future__ import annotations

import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError
from jtservo.figures.torques import SATURATED, joint_titles, joint_torques, peak_fraction
from jtservo.figures.tracking import tracking_errors, tracking_summary
from jtservo.robot import k1607

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return data[:8] == PNG_MAGIC and 20_000 < len(data) < 5_000_000


def _track(n: int = 400):
    t = np.linspace(0.0, 4.0, n)
    p_d = np.column_stack([0.5 + 0.1 * t, 0.1 * np.ones(n), 1.0 - 0.05 * t])
    e = 1e-3 * np.column_stack([np.sin(t), 2 * np.cos(t), -np.sin(2 * t)])
    p_a = p_d + e
    p_d[:40] = np.nan  # no goal active before the first motion
    return t, p_d, p_a, e


def _torque_log(n: int = 300):
    lim = k1607.spec().limits.torque
    t = np.linspace(0.0, 3.0, n)
    frac = np.linspace(0.1, 0.7, 7)
    tau = np.sin(2 * np.pi * t)[:, None] * (frac * lim)[None, :]
    return t, tau, lim, frac


# -- tracking ------------------------------------------------------------------------------


def test_tracking_errors_writes_a_png(tmp_path):
    t, p_d, p_a, _ = _track()
    ang = np.radians(0.5) * np.abs(np.sin(t))
    ang[:40] = np.nan
    out = tracking_errors(
        t,
        p_d,
        p_a,
        tmp_path / "track.png",
        title="free-space move",
        angle_error=ang,
        phases=[(0.4, 2.0, "move 1"), (2.0, 4.0, "move 2")],
    )
    assert out == tmp_path / "track.png"
    assert _is_png(out)


def test_tracking_errors_accepts_a_str_path_and_no_extras(tmp_path):
    t, p_d, p_a, _ = _track()
    assert _is_png(tracking_errors(t, p_d, p_a, str(tmp_path / "plain.png")))


def test_nan_rows_are_left_out_of_the_statistics():
    t, p_d, p_a, e = _track()
    s = tracking_summary(p_d, p_a)
    norm = np.linalg.norm(e[40:], axis=1) * 1e3
    assert s["samples"] == len(t) - 40
    assert s["rms_mm"] == pytest.approx(np.sqrt(np.mean(norm**2)))
    assert s["max_mm"] == pytest.approx(norm.max())
    assert s["max_xyz_mm"][1] == pytest.approx(np.abs(e[40:, 1]).max() * 1e3)
    # A NaN row in the actual positions counts as missing too.
    p_a2 = p_a.copy()
    p_a2[100] = np.nan
    assert tracking_summary(p_d, p_a2)["samples"] == len(t) - 41


def test_angle_statistics_in_degrees():
    _, p_d, p_a, _ = _track(100)
    ang = np.full(100, np.radians(2.0))
    ang[:50] = np.nan
    s = tracking_summary(p_d, p_a, ang)
    assert s["rms_deg"] == pytest.approx(2.0) and s["max_deg"] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("arg", "bad"),
    [
        ("p_desired", np.zeros((400, 2))),
        ("p_actual", np.zeros((399, 3))),
        ("angle_error", np.zeros((400, 1))),
        ("t", np.zeros((400, 2))),
    ],
)
def test_tracking_bad_shapes_name_the_argument(tmp_path, arg, bad):
    t, p_d, p_a, _ = _track()
    kwargs = {"t": t, "p_desired": p_d, "p_actual": p_a} | {arg: bad}
    with pytest.raises(InvalidInputError, match=rf"^{arg}: shape") as exc:
        tracking_errors(path=tmp_path / "bad.png", **kwargs)
    assert exc.value.field == arg
    assert not (tmp_path / "bad.png").exists()


def test_tracking_refuses_no_goal_inf_unsorted_time_and_bad_phases(tmp_path):
    t, p_d, p_a, _ = _track()
    with pytest.raises(InvalidInputError, match="no row"):
        tracking_errors(t, np.full_like(p_d, np.nan), p_a, tmp_path / "x.png")
    p_inf = p_a.copy()
    p_inf[50, 0] = np.inf
    with pytest.raises(InvalidInputError, match="p_actual: contains Inf"):
        tracking_errors(t, p_d, p_inf, tmp_path / "x.png")
    with pytest.raises(InvalidInputError, match=r"^t: "):
        tracking_errors(t[::-1], p_d, p_a, tmp_path / "x.png")
    with pytest.raises(InvalidInputError, match=r"phases\[0\]"):
        tracking_errors(t, p_d, p_a, tmp_path / "x.png", phases=[(2.0, 1.0, "backwards")])
    assert not (tmp_path / "x.png").exists()


# -- torques -------------------------------------------------------------------------------


def test_peak_fraction_is_peak_abs_over_limit():
    _, tau, lim, frac = _torque_log()
    got = peak_fraction(tau, lim)
    assert got.shape == (7,)
    np.testing.assert_allclose(got, np.abs(tau).max(axis=0) / lim)
    np.testing.assert_allclose(got, frac, rtol=1e-3)  # the sine's peak is sampled


def test_peak_fraction_skips_nan_rows_and_sees_negative_peaks():
    lim = np.full(7, 100.0)
    tau = np.zeros((5, 7))
    tau[0] = np.nan
    tau[3, 2] = -150.0
    f = peak_fraction(tau, lim)
    assert f[2] == pytest.approx(1.5) and f[0] == 0.0


def test_a_torque_over_its_limit_is_reported(tmp_path):
    t, tau, lim, _ = _torque_log()
    tau[150, 4] = 1.2 * lim[4]  # joint 5 over its limit
    tau[160, 1] = -lim[1]  # joint 2 exactly at it (saturated)
    f = peak_fraction(tau, lim)
    assert f[4] == pytest.approx(1.2) and f[1] == pytest.approx(1.0)
    titles = joint_titles(f, lim)
    assert "joint 5: peak 120 %" in titles[4] and "OVER LIMIT" in titles[4]
    assert titles[1].endswith("(saturated)") and SATURATED <= 1.0
    assert not any(w in titles[0] for w in ("OVER", "saturated"))
    assert _is_png(joint_torques(t, tau, lim, tmp_path / "over.png"))


def test_joint_torques_writes_a_png_with_the_applied_torque(tmp_path):
    t, tau, lim, _ = _torque_log()
    tau[:10] = np.nan  # before the first command
    applied = np.clip(0.9 * tau, -lim, lim)
    out = joint_torques(t, tau, lim, tmp_path / "tau.png", title="hold", tau_applied=applied)
    assert out == tmp_path / "tau.png"
    assert _is_png(out)
    titles = joint_titles(peak_fraction(tau, lim), lim, peak_fraction(applied, lim))
    assert all("applied" in s for s in titles)


@pytest.mark.parametrize(
    ("arg", "bad"),
    [
        ("tau", np.zeros((300, 6))),
        ("limits", np.ones(6)),
        ("tau_applied", np.zeros((299, 7))),
        ("t", np.zeros((300, 1))),
    ],
)
def test_torque_bad_shapes_name_the_argument(tmp_path, arg, bad):
    t, tau, lim, _ = _torque_log()
    kwargs = {"t": t, "tau": tau, "limits": lim} | {arg: bad}
    with pytest.raises(InvalidInputError, match=rf"^{arg}: shape") as exc:
        joint_torques(path=tmp_path / "bad.png", **kwargs)
    assert exc.value.field == arg
    assert not (tmp_path / "bad.png").exists()


def test_torque_limits_must_be_positive_and_tau_finite():
    with pytest.raises(InvalidInputError, match=r"^limits: "):
        peak_fraction(np.zeros((3, 7)), np.zeros(7))
    with pytest.raises(InvalidInputError, match=r"^tau: no finite row"):
        peak_fraction(np.full((3, 7), np.nan), np.ones(7))
    with pytest.raises(InvalidInputError, match=r"^tau: contains Inf"):
        peak_fraction(np.full((3, 7), np.inf), np.ones(7))


def test_an_applied_torque_with_no_samples_is_not_drawn(tmp_path):
    t, tau, lim, _ = _torque_log(50)
    out = joint_torques(t, tau, lim, tmp_path / "x.png", tau_applied=np.full_like(tau, np.nan))
    assert _is_png(out)
    with pytest.raises(InvalidInputError, match=r"^tau_applied: contains Inf"):
        joint_torques(t, tau, lim, tmp_path / "y.png", tau_applied=np.full_like(tau, np.inf))
