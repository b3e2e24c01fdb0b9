"""The stability map: the largest stable Cartesian gains against the around-the-loop time,
with the lag-lead compensation of the velocity feedback off and on (seed §2, §4.1).

The seed (NIST, "Implementation of a Jacobian-Transpose Algorithm") reports that its
largest free-space gains, Kp = diag(4000, 4000, 4000, 700, 700, 700) and
Kv = diag(200, 200, 200, 30, 30, 30) (:data:`~jtservo.servo.gains.FREE_SPACE`), are
limited by its 15 ms around-the-loop time, and expects that "considerably higher gains
could be used if the around-the-loop time were decreased and lag-lead compensation were
implemented" (§4.1; §2: "Lag compensation in the velocity feedback path may remove some
high-frequency excitation from the loop"). This module measures both on the simulated
K-1607, in lockstep.

**The loop-time axis.** Each point is a system config; its around-the-loop time is the
one *measured* in the run (the trace's median, feedback sample to the torque computed from
it reaching the plant), never the label. A point is named ``PRESET`` (a packaged preset
as it is) or ``PRESET*S`` (:func:`scaled_config`): the preset with every time of its loop
multiplied by S — the servo period, the torque interface's tick, watchdog and the two
serial transfer times, and each process's execution time, period and phase. The
allocation (which process runs on which board, and on what trigger) is unchanged, so the
loop's structure is the seed's and only its length changes. The physics step (0.5 ms)
is not scaled, so S must keep the tick a multiple of it: ``seed*S`` for S in 0.2, 0.4,
0.6, 0.8 (ticks of 0.5 to 2 ms, loops of 3 to 12 ms). The age limits and the reply
timeout are not scaled either: they are fault thresholds, and a shorter loop only makes
them looser. :data:`DEFAULT_POINTS` runs from the seed's 15 ms through 12, 9 and 6 ms
(``seed*0.8``, ``*0.6``, ``*0.4``) down to the ``fast`` preset (1 ms servo period,
Forward Kinematics on the Execution board: 2 ms around the loop, the shortest preset).
``seed*0.2`` (3 ms) is left out of the default only for time: a run at a 1 ms servo
period costs about four times one at 5 ms, and the default grid must finish in 10
minutes on a shared 2-core machine.

**The gain axes.** Four one-at-a-time sweeps from the seed's free-space gains: the
translational Kp (N/m) or Kv (N·s/m), the three world x, y, z diagonal entries together,
or the rotational Kp (N·m/rad) or Kv (N·m·s/rad), the three entries about world x, y, z
together; the other three quantities stay at the seed's values. Each is swept over the
seed's value times :data:`DEFAULT_MULTIPLIERS` (⅛× to 16×, steps of 1.33× to 2×), from
the seed's value up, or down if the seed's value is already unstable there
(:func:`sweep_axis`).

**The lag-lead rule** (:class:`LeadLagRule`), one for every point and gain: with
lag-lead on, the servo filters the Cartesian velocity J q̇ of eq. (7)'s Kv term by
C(s) = (τ_z s + 1)/(τ_p s + 1) (:class:`~jtservo.servo.leadlag.LeadLag`, Tustin at the
servo period T), with τ_z = ``zero_periods`` × T and τ_p = ``pole_periods`` × T. The
default, τ_z = 0 and τ_p = 0.8 T, is the seed's "lag compensation in the velocity
feedback path": a first-order low-pass whose corner is a fixed fraction of the sampling
rate, the packaged ``servo.toml``'s τ_p = 4 ms at the seed's 5 ms. It scales with the
servo period, so that it removes the same part of the spectrum, relative to the sampling
rate, at every point. It is not tuned per point.

**Each run** (:func:`run_step`): a fresh nominal plant at ``k1607.spec().ready_q``;
world-frame Cartesian hold of the start pose for 0.3 s with the seed's FREE_SPACE gains
(so that every run starts from the same settled state; the lag-lead, when on, is on
already); then a step of the goal by 2 cm along world x and 5° about the world axis
(1, 1, 0)/√2 with the gains under test, simulated for ``duration`` s (default 3 s).
Recorded at every torque-interface tick: joint angles and applied torques
(``LockstepSystem.log``); every 10 ms: the true tool position and orientation.

**Stable** (:func:`classify`), on the interval after the step. Joint velocities are
differentiated from the logged joint angles; "amplitude" is the peak-to-peak joint
velocity, the largest over the seven joints, in a 0.5 s window. A run is STABLE only if
every one of these holds, and UNSTABLE otherwise (the failed criteria are reported):

1. ``finite``: the simulation did not diverge (no exception, every sample finite);
2. ``no hold``: the controller never braked (fault hold) after the step;
3. ``decays``: the amplitude in the last 0.5 s window is at most 0.5× the amplitude in
   the first 0.5 s window after the step, or below 0.01 rad/s (a settled arm): no
   sustained oscillation;
4. ``no saturation``: in the last 0.5 s window, at most 1 % of the ticks have any joint's
   applied torque at or above 99 % of its torque limit (a limit cycle chatters between
   the limits);
5. ``converged``: in the last 0.5 s window the orientation error to the goal stays
   below 1° (a fifth of the rotation step) and the position error below 10 mm (half
   the translation step: the translational mode is lightly damped at the seed's Kv, and
   its decay, not its stability, sets how close it is after 3 s).

These are the criteria of ``benchmarks/gain_margin.py``, taken over all seven joints
instead of the wrist's three, with the position bound added. The "largest stable" value
of a sweep is the top of its stable range from the seed's value: going up from the
seed's value, the last stable value before the first unstable one (``censored``, a lower
bound, if the top of the grid is stable); if the seed's value is itself unstable, going
down, the first stable value (None if even the smallest is unstable).
"""

from __future__ import annotations

import math
import os
import platform
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo._json import json_safe
from jtservo.exceptions import InvalidInputError, JtservoError
from jtservo.rcs.exceptions import ConfigError
from jtservo.robot import k1607
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE, Gains
from jtservo.sim.plant import Plant
from jtservo.spatial import quat_conj, quat_from_matrix, quat_from_rotvec, quat_mul, quat_to_rotvec
from jtservo.system import LockstepSystem, SystemConfig, measure_exec_times

Array = NDArray[np.float64]

#: Called as ``progress(runs_done, runs_at_most)`` (the commands' progress convention).
Progress = Callable[[float, float], None]


# -- the gains ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One swept gain: three diagonal entries of Kp or Kv set together.

    Attributes:
        key: short name (``kp_trans``, ``kv_trans``, ``kp_rot``, ``kv_rot``).
        label: for tables and figures.
        matrix: ``"Kp"`` or ``"Kv"``.
        rows: the diagonal entries, 0–2 translation (world x, y, z), 3–5 rotation.
        unit: the gain's unit.
    """

    key: str
    label: str
    matrix: str
    rows: tuple[int, int, int]
    unit: str

    @property
    def seed_value(self) -> float:
        """The seed's free-space value (§4.1), in :attr:`unit`."""
        K = FREE_SPACE.Kp if self.matrix == "Kp" else FREE_SPACE.Kv
        return float(K[self.rows[0], self.rows[0]])


AXES: dict[str, Axis] = {
    a.key: a
    for a in (
        Axis("kp_trans", "Kp translational", "Kp", (0, 1, 2), "N/m"),
        Axis("kv_trans", "Kv translational", "Kv", (0, 1, 2), "N·s/m"),
        Axis("kp_rot", "Kp rotational", "Kp", (3, 4, 5), "N·m/rad"),
        Axis("kv_rot", "Kv rotational", "Kv", (3, 4, 5), "N·m·s/rad"),
    )
}


def gains_with(axis: str, value: float) -> Gains:
    """The seed's FREE_SPACE gains with one axis's three diagonal entries set to ``value``.

    Raises:
        InvalidInputError: unknown axis.
    """
    if axis not in AXES:
        raise InvalidInputError("axis", repr(axis), ", ".join(AXES))
    a = AXES[axis]
    kp, kv = np.diag(FREE_SPACE.Kp).copy(), np.diag(FREE_SPACE.Kv).copy()
    target = kp if a.matrix == "Kp" else kv
    target[list(a.rows)] = value
    return Gains.diagonal(kp, kv)


# -- the loop-time points ----------------------------------------------------------------

#: From the seed's 15 ms down to the shortest preset's 2 ms (see the module docstring).
DEFAULT_POINTS: tuple[str, ...] = ("seed", "seed*0.8", "seed*0.6", "seed*0.4", "fast")
#: The quick grid's (for tests): two loop times, 15 and 6 ms.
QUICK_POINTS: tuple[str, ...] = ("seed", "seed*0.4")
#: Swept values as multiples of the seed's value, from the smallest up.
DEFAULT_MULTIPLIERS: tuple[float, ...] = (0.125, 0.25, 0.5, 0.75, 1, 1.5, 2, 3, 4, 6, 8, 12, 16)
QUICK_MULTIPLIERS: tuple[float, ...] = (0.5, 1, 2, 4)
QUICK_AXES: tuple[str, ...] = ("kv_rot",)
QUICK_DURATION_S = 2.0

_POINT = re.compile(r"^(?P<preset>[A-Za-z0-9_-]+)(\*(?P<scale>[0-9]*\.?[0-9]+))?$")
_PROCESS_TIMES = ("exec_s", "period_s", "phase_s")


def _ns_round(seconds: float) -> float:
    """To the nanosecond: 0.0025 × 0.6 is 0.0015000000000000002, not a tick multiple."""
    return round(seconds, 9)


def scaled_config(preset: str, scale: float) -> SystemConfig:
    """A packaged preset with every time of its loop multiplied by ``scale``.

    Scaled: ``servo_period_s``; the interface's ``tick_s``, ``watchdog_s``,
    ``command_transfer_s`` and ``feedback_transfer_s`` (the preset's own or the K-1607
    interface data's); each process's ``exec_s``, ``period_s`` and ``phase_s``. Not
    scaled: the physics step, the allocation and triggers, the age limits and the reply
    timeout. A preset whose execution times are measured on this host is measured first,
    and the measured times are scaled.

    Raises:
        ConfigError: unknown preset, or a scale that makes a bad config (a tick that is
            not a multiple of the physics step, say); ``field`` names the point.
    """
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ConfigError("point", f"{preset}*{scale:g}", "a scale S with 0 < S <= 1")
    base = prepared_config(preset)
    table: dict[str, Any] = {k: v for k, v in base.table.items()}
    table["name"] = f"{preset}*{scale:g}"
    table["description"] = f"{preset} with every loop time × {scale:g}"
    table["servo_period_s"] = _ns_round(base.period_s * scale)
    iface = base.servo.interface()
    table["interface"] = {
        k: _ns_round(getattr(iface, k) * scale)
        for k in ("tick_s", "watchdog_s", "command_transfer_s", "feedback_transfer_s")
    }
    procs: dict[str, Any] = {}
    for name, entry in table["processes"].items():
        e = dict(entry)
        for k in _PROCESS_TIMES:
            if e.get(k) is not None:
                e[k] = _ns_round(float(e[k]) * scale)
        # The measured times (if any), not the file's placeholders.
        e["exec_s"] = _ns_round(base.rcs.processes[name].exec_s * scale)
        procs[name] = e
    table["processes"] = procs
    table.pop("exec_s", None)  # already measured above
    return SystemConfig.from_table(table, source=str(table["name"]))


def prepared_config(name: str) -> SystemConfig:
    """A packaged preset with its execution times fixed (measured once here if it says so)."""
    cfg = SystemConfig.load(name)
    if cfg.measure:
        cfg = cfg.with_exec_times(measure_exec_times(cfg))
    return cfg


def point_config(point: str) -> SystemConfig:
    """The config of a loop-time point: ``PRESET`` or ``PRESET*S`` (:func:`scaled_config`).

    Raises:
        ConfigError: a malformed point, an unknown preset or a bad scale.
    """
    m = _POINT.match(point)
    if m is None:
        raise ConfigError("point", repr(point), "PRESET or PRESET*S, e.g. seed or seed*0.4")
    if m["scale"] is None:
        return prepared_config(m["preset"])
    return scaled_config(m["preset"], float(m["scale"]))


# -- the lag-lead rule -------------------------------------------------------------------


@dataclass(frozen=True)
class LeadLagRule:
    """The lag-lead's time constants as multiples of the servo period T (seed §2).

    τ_z = ``zero_periods`` × T, τ_p = ``pole_periods`` × T; τ_p > τ_z is a lag (a
    low-pass on the velocity feedback), τ_z > τ_p a lead.
    """

    zero_periods: float = 0.0
    pole_periods: float = 0.8

    def __post_init__(self) -> None:
        for name in ("zero_periods", "pole_periods"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 20.0):
                raise InvalidInputError(name, repr(v), "0 to 20 servo periods")

    def taus(self, period_s: float) -> tuple[float, float]:
        """(τ_z, τ_p) in s at servo period ``period_s``."""
        return self.zero_periods * period_s, self.pole_periods * period_s

    def describe(self) -> str:
        """One line: the rule."""
        return f"tau_zero = {self.zero_periods:g} T, tau_pole = {self.pole_periods:g} T"


def with_leadlag(config: SystemConfig, rule: LeadLagRule | None) -> SystemConfig:
    """``config`` with the lag-lead on by ``rule`` (None: as it is, off by default)."""
    if rule is None:
        return config
    taus = rule.taus(config.period_s)
    over = (*[o for o in config.servo.servo_overrides if o[0] != "leadlag"], ("leadlag", taus))
    return replace(config, servo=replace(config.servo, servo_overrides=over))


# -- one run -----------------------------------------------------------------------------

HOLD_S = 0.3
STEP_M = np.array([0.02, 0.0, 0.0])
STEP_DEG = 5.0
STEP_AXIS = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
SAMPLE_S = 0.01
DEFAULT_DURATION_S = 3.0
WRIST = slice(4, 7)  # joints 5, 6, 7

# Classification thresholds (see the module docstring).
WINDOW_S = 0.5
DECAY_RATIO_MAX = 0.5
SETTLED_AMPLITUDE_RAD_S = 0.01
SATURATION_LEVEL = 0.99
SATURATED_FRACTION_MAX = 0.01
ORIENTATION_ERROR_MAX_DEG = 1.0
POSITION_ERROR_MAX_MM = 10.0


@dataclass
class StepResponse:
    """What one run measured, from the step command on (t = 0 at the step).

    Attributes:
        config: config name.
        gains: the gains under test (world frame, translation first).
        t: (N,) tick times, s.
        q: (N, 7) joint angles, rad.
        tau: (N, 7) applied joint torques, N·m.
        braked: (N,) brake engaged.
        torque_limit: (7,) joint torque limits, N·m.
        t_sample: (M,) tool-pose sample times, s.
        orientation_error_deg: (M,) angle between true and goal tool orientation, °.
        position_error_m: (M,) distance of the true tool point to the goal, m.
        around_the_loop_ms: median measured around-the-loop time after the step, ms.
        leadlag: the lag-lead's (τ_z, τ_p) in s, or None when off.
        error: the exception text if the simulation stopped, else None.
        wall_s: wall-clock time of the run, s.
    """

    config: str
    gains: Gains
    t: Array
    q: Array
    tau: Array
    braked: Array
    torque_limit: Array
    t_sample: Array
    orientation_error_deg: Array
    position_error_m: Array
    around_the_loop_ms: float | None = None
    leadlag: tuple[float, float] | None = None
    error: str | None = None
    wall_s: float = 0.0

    @property
    def q_wrist(self) -> Array:
        """(N, 3) joint 5–7 angles, rad."""
        return self.q[:, WRIST]

    @property
    def tau_wrist(self) -> Array:
        """(N, 3) applied joint 5–7 torques, N·m."""
        return self.tau[:, WRIST]


@dataclass(frozen=True)
class Verdict:
    """The classification of one run and the figures it rests on (velocities rad/s,
    torques N·m, errors ° and mm)."""

    stable: bool
    failed: tuple[str, ...]
    first_amplitude_rad_s: float
    last_amplitude_rad_s: float
    decay_ratio: float
    saturated_fraction: float
    final_orientation_error_deg: float
    last_window_max_orientation_error_deg: float
    final_position_error_mm: float
    last_window_max_position_error_mm: float
    peak_wrist_torque_Nm: float
    last_window_peak_wrist_torque_Nm: float
    criteria: dict[str, bool] = field(default_factory=dict)


def _orientation_error_deg(goal: Array, R: Array) -> float:
    return math.degrees(
        float(np.linalg.norm(quat_to_rotvec(quat_mul(goal, quat_conj(quat_from_matrix(R))))))
    )


def run_step(
    config: SystemConfig, gains: Gains, duration: float = DEFAULT_DURATION_S
) -> StepResponse:
    """Hold, then a 2 cm / 5° step with ``gains``; the measured response (module docstring)."""
    spec = k1607.spec()
    p0, R0 = k1607.nominal(True).pose(spec.ready_q)
    quat0 = quat_from_matrix(R0)
    p_goal = p0 + STEP_M
    quat_goal = quat_mul(quat_from_rotvec(math.radians(STEP_DEG) * STEP_AXIS), quat0)
    wall = time.perf_counter()
    system = LockstepSystem(config, Plant(spec))
    system.command(ServoCommand.cartesian(p0, quat0, FREE_SPACE))
    system.run(HOLD_S)
    t_step = system.now
    system.command(ServoCommand.cartesian(p_goal, quat_goal, gains))
    ts: list[float] = []
    errs: list[float] = []
    perr: list[float] = []
    error = None
    try:
        for _ in range(round(duration / SAMPLE_S)):
            system.run(SAMPLE_S)
            ts.append(system.now - t_step)
            errs.append(_orientation_error_deg(quat_goal, system.plant.tool_rotation))
            perr.append(float(np.linalg.norm(system.plant.tool_position - p_goal)))
    except (JtservoError, FloatingPointError, ValueError) as exc:
        error = f"{type(exc).__name__}: {exc}"
    wall = time.perf_counter() - wall
    log = system.log.arrays() if system.log is not None else {}
    t = np.asarray(log.get("t", np.zeros(0)), dtype=np.float64)
    after = t >= t_step
    try:
        atl = system.summary(t_step).get("around_the_loop_ms")
    except (JtservoError, ValueError):
        atl = None
    any_after = bool(after.any())
    return StepResponse(
        config=config.name,
        gains=gains,
        t=t[after] - t_step,
        q=np.asarray(log["q"])[after] if any_after else np.zeros((0, 7)),
        tau=np.asarray(log["tau"])[after] if any_after else np.zeros((0, 7)),
        braked=np.asarray(log["braked"])[after] if any_after else np.zeros(0, dtype=bool),
        torque_limit=np.asarray(spec.limits.torque, dtype=np.float64),
        t_sample=np.asarray(ts),
        orientation_error_deg=np.asarray(errs),
        position_error_m=np.asarray(perr),
        around_the_loop_ms=None if atl is None else float(atl),
        leadlag=config.servo.servo_params().leadlag,
        error=error,
        wall_s=wall,
    )


def _amplitude(t: Array, qd: Array, lo: float, hi: float) -> float:
    s = (t >= lo) & (t < hi)
    if s.sum() < 2:
        return math.nan
    return float(np.ptp(qd[s], axis=0).max())


def classify(r: StepResponse) -> Verdict:
    """Stable or unstable, by the five criteria of the module docstring."""
    n = len(r.t)
    finite = (
        r.error is None
        and n > 2
        and len(r.orientation_error_deg) > 0
        and bool(np.isfinite(r.q).all() and np.isfinite(r.tau).all())
        and bool(np.isfinite(r.orientation_error_deg).all())
        and bool(np.isfinite(r.position_error_m).all())
    )
    end = float(r.t[-1]) if n else 0.0
    nan = math.nan
    first = last = ratio = sat = nan
    err_final = err_win = pos_final = pos_win = peak = peak_win = nan
    if n > 2:
        qd = np.gradient(r.q, r.t, axis=0)
        first = _amplitude(r.t, qd, 0.0, WINDOW_S)
        last = _amplitude(r.t, qd, end - WINDOW_S, end + 1e-9)
        ratio = last / first if first > 0 else nan
        win = r.t >= end - WINDOW_S
        at_limit = np.abs(r.tau[win]) >= SATURATION_LEVEL * r.torque_limit
        sat = float(at_limit.any(axis=1).mean())
        peak = float(np.nanmax(np.abs(r.tau_wrist)))
        peak_win = float(np.nanmax(np.abs(r.tau_wrist[win])))
    if len(r.t_sample):
        err_final = float(r.orientation_error_deg[-1])
        pos_final = 1e3 * float(r.position_error_m[-1])
        sw = r.t_sample >= r.t_sample[-1] - WINDOW_S
        err_win = float(np.nanmax(r.orientation_error_deg[sw]))
        pos_win = 1e3 * float(np.nanmax(r.position_error_m[sw]))
    criteria = {
        "finite": finite,
        "no hold": not bool(r.braked.any()),
        "decays": bool(ratio <= DECAY_RATIO_MAX or last < SETTLED_AMPLITUDE_RAD_S),
        "no saturation": bool(sat <= SATURATED_FRACTION_MAX),
        "converged": bool(err_win < ORIENTATION_ERROR_MAX_DEG and pos_win < POSITION_ERROR_MAX_MM),
    }
    failed = tuple(k for k, ok in criteria.items() if not ok)
    return Verdict(
        stable=not failed,
        failed=failed,
        first_amplitude_rad_s=first,
        last_amplitude_rad_s=last,
        decay_ratio=ratio,
        saturated_fraction=sat,
        final_orientation_error_deg=err_final,
        last_window_max_orientation_error_deg=err_win,
        final_position_error_mm=pos_final,
        last_window_max_position_error_mm=pos_win,
        peak_wrist_torque_Nm=peak,
        last_window_peak_wrist_torque_Nm=peak_win,
        criteria=criteria,
    )


def criteria() -> dict[str, float]:
    """The classification's thresholds, JSON-ready."""
    return {
        "window_s": WINDOW_S,
        "decay_ratio_max": DECAY_RATIO_MAX,
        "settled_amplitude_rad_s": SETTLED_AMPLITUDE_RAD_S,
        "saturation_level": SATURATION_LEVEL,
        "saturated_fraction_max": SATURATED_FRACTION_MAX,
        "orientation_error_max_deg": ORIENTATION_ERROR_MAX_DEG,
        "position_error_max_mm": POSITION_ERROR_MAX_MM,
    }


def step_description(duration: float) -> dict[str, Any]:
    """The step every run makes, JSON-ready."""
    return {
        "hold_s": HOLD_S,
        "position_m": STEP_M.tolist(),
        "angle_deg": STEP_DEG,
        "axis": STEP_AXIS.tolist(),
        "duration_s": duration,
    }


def largest_stable(values: Sequence[float], stable: Sequence[bool]) -> float | None:
    """The top of the stable range from the smallest swept value up."""
    best = None
    for v, ok in sorted(zip(values, stable, strict=True)):
        if not ok:
            break
        best = v
    return best


def sweep_axis(
    config: SystemConfig,
    axis: str,
    multipliers: Sequence[float],
    duration: float = DEFAULT_DURATION_S,
    on_run: Callable[[], None] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The largest stable value of one gain axis at one config (module docstring).

    The search starts at the multiplier nearest 1 (the seed's value) and goes up while
    stable: the largest stable value is the last stable one before the first unstable
    one (``censored`` if the top of the grid is stable). If the seed's value is itself
    unstable it goes down instead, to the first stable value (None if there is none).

    Returns:
        ({``value``, ``censored``, ``first_unstable``, ``failed``, ``searched``}, the
        runs in the order run, each a JSON-ready dict with its verdict).
    """
    seed_value = AXES[axis].seed_value
    ms = sorted(set(multipliers))
    start = min(range(len(ms)), key=lambda i: abs(math.log(ms[i])))
    records: list[dict[str, Any]] = []

    def run(m: float) -> dict[str, Any]:
        v = m * seed_value
        r = run_step(config, gains_with(axis, v), duration)
        rec = _run_record(r, axis, v, classify(r))
        records.append(rec)
        if on_run is not None:
            on_run()
        return rec

    first = run(ms[start])
    if first["stable"]:
        best, unstable = first, None
        for m in ms[start + 1 :]:
            rec = run(m)
            if not rec["stable"]:
                unstable = rec
                break
            best = rec
        found: dict[str, Any] = {
            "value": best["value"],
            "censored": unstable is None,
            "first_unstable": None if unstable is None else unstable["value"],
            "failed": None if unstable is None else list(unstable["failed"]),
            "searched": "up",
        }
    else:
        stable_rec = None
        lowest_unstable = first
        for m in reversed(ms[:start]):
            rec = run(m)
            if rec["stable"]:
                stable_rec = rec
                break
            lowest_unstable = rec
        found = {
            "value": None if stable_rec is None else stable_rec["value"],
            "censored": False,
            "first_unstable": lowest_unstable["value"],
            "failed": list(lowest_unstable["failed"]),
            "searched": "down",
        }
    return found, records


# -- the map -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """What a stability map sweeps.

    Attributes:
        points: loop-time points (``PRESET`` or ``PRESET*S``).
        axes: gain axes (keys of :data:`AXES`).
        multipliers: swept values as multiples of each axis's seed value, > 0.
        duration_s: simulated seconds after the step, at least 2 windows (1 s).
        rule: the lag-lead rule for the "on" runs.
    """

    points: tuple[str, ...] = DEFAULT_POINTS
    axes: tuple[str, ...] = tuple(AXES)
    multipliers: tuple[float, ...] = DEFAULT_MULTIPLIERS
    duration_s: float = DEFAULT_DURATION_S
    rule: LeadLagRule = field(default_factory=LeadLagRule)

    def __post_init__(self) -> None:
        if not self.points:
            raise InvalidInputError("points", "none", "at least one loop-time point")
        for a in self.axes:
            if a not in AXES:
                raise InvalidInputError("axes", repr(a), ", ".join(AXES))
        if not self.axes:
            raise InvalidInputError("axes", "none", "at least one of " + ", ".join(AXES))
        if not self.multipliers or any(
            not (math.isfinite(m) and 0.0 < m <= 1000.0) for m in self.multipliers
        ):
            raise InvalidInputError("multipliers", repr(self.multipliers), "0 < m <= 1000")
        d = self.duration_s
        if not (math.isfinite(d) and 2 * WINDOW_S <= d <= 60.0):
            raise InvalidInputError("duration_s", repr(d), f"{2 * WINDOW_S} to 60 s")
        object.__setattr__(self, "multipliers", tuple(sorted(set(self.multipliers))))

    @property
    def runs_at_most(self) -> int:
        """Runs if no sweep stops early (both lag-lead settings)."""
        return 2 * len(self.points) * len(self.axes) * len(self.multipliers)


QUICK_GRID = Grid(QUICK_POINTS, QUICK_AXES, QUICK_MULTIPLIERS, QUICK_DURATION_S)


def _run_record(r: StepResponse, axis: str, value: float, v: Verdict) -> dict[str, Any]:
    return {
        "config": r.config,
        "leadlag": r.leadlag,
        "axis": axis,
        "value": float(value),
        "around_the_loop_ms": r.around_the_loop_ms,
        "error": r.error,
        "wall_s": r.wall_s,
        **asdict(v),
    }


def stability_map(grid: Grid = Grid(), progress: Progress | None = None) -> dict[str, Any]:
    """Every point × lag-lead off/on × axis, each searched by :func:`sweep_axis`.

    Returns:
        A JSON-ready document: ``points`` (one per loop-time point: ``point``,
        ``around_the_loop_ms`` (measured, the median over its runs), ``servo_period_ms``,
        ``config`` (its description), and ``largest`` → ``off``/``on`` → axis →
        :func:`sweep_axis`'s result), ``runs`` (every run's
        verdict), ``axes``, ``grid``, ``leadlag_rule``, ``criteria``, ``step``, ``host``
        and ``wall_s``.

    Raises:
        ConfigError: a bad point.
    """
    wall = time.perf_counter()
    total = grid.runs_at_most
    done = 0
    if progress is not None:
        progress(done, total)

    def on_run() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    configs = {p: point_config(p) for p in grid.points}  # every point checked before any run
    runs: list[dict[str, Any]] = []
    points: list[dict[str, Any]] = []
    for p, base in configs.items():
        loop: list[float] = []
        largest: dict[str, dict[str, Any]] = {}
        for setting, rule in (("off", None), ("on", grid.rule)):
            cfg = with_leadlag(base, rule)
            per_axis: dict[str, Any] = {}
            for key in grid.axes:
                found, recs = sweep_axis(cfg, key, grid.multipliers, grid.duration_s, on_run)
                for rec in recs:
                    runs.append({"point": p, "setting": setting, **rec})
                    if rec["around_the_loop_ms"] is not None:
                        loop.append(rec["around_the_loop_ms"])
                done += len(grid.multipliers) - len(recs)  # the runs the search skipped
                if progress is not None:
                    progress(done, total)
                per_axis[key] = found
            largest[setting] = per_axis
        points.append(
            {
                "point": p,
                "around_the_loop_ms": float(np.median(loop)) if loop else None,
                "around_the_loop_range_ms": [min(loop), max(loop)] if loop else None,
                "servo_period_ms": base.period_s * 1e3,
                "leadlag_s": {"on": list(grid.rule.taus(base.period_s))},
                "config": base.describe(),
                "largest": largest,
            }
        )
    return json_safe(
        {
            "benchmark": "stability_map",
            "host": {
                "python": platform.python_version(),
                "machine": platform.machine(),
                "cpu_count": os.cpu_count(),
            },
            "axes": {
                k: {"label": AXES[k].label, "unit": AXES[k].unit, "seed": AXES[k].seed_value}
                for k in grid.axes
            },
            "grid": {
                "points": list(grid.points),
                "multipliers": list(grid.multipliers),
                "duration_s": grid.duration_s,
            },
            "leadlag_rule": {
                "zero_periods": grid.rule.zero_periods,
                "pole_periods": grid.rule.pole_periods,
                "text": grid.rule.describe(),
            },
            "criteria": criteria(),
            "step": step_description(grid.duration_s),
            "points": points,
            "runs": runs,
            "wall_s": time.perf_counter() - wall,
        }
    )


# -- the table ---------------------------------------------------------------------------


def _cell(entry: Mapping[str, Any]) -> str:
    v = entry["value"]
    if v is None:
        return f"< {entry['first_unstable']:g}"
    return f"≥ {v:g}" if entry["censored"] else f"{v:g}"


def markdown_table(doc: Mapping[str, Any]) -> str:
    """The largest stable gains per loop time, lag-lead off / on, as a Markdown table.

    ``≥ x``: every swept value was stable (x is the top of the grid); ``< x``: the seed's
    own value x was already unstable.
    """
    axes = list(doc["axes"])
    head = "| point | around the loop (ms) | " + " | ".join(
        f"{doc['axes'][a]['label']} ({doc['axes'][a]['unit']}) off / on" for a in axes
    )
    lines = [head + " |", "|---|---|" + "---|" * len(axes)]
    for p in doc["points"]:
        atl = p["around_the_loop_ms"]
        cells = [f"{_cell(p['largest']['off'][a])} / {_cell(p['largest']['on'][a])}" for a in axes]
        loop = "-" if atl is None else f"{atl:.1f}"
        lines.append(f"| {p['point']} | {loop} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_report(doc: Mapping[str, Any]) -> str:
    """The map as text: the grid, the rule, the criteria and the table."""
    g, c = doc["grid"], doc["criteria"]
    n_unstable = sum(1 for r in doc["runs"] if not r["stable"])
    out = [
        "Stability map: largest stable gains against the measured around-the-loop time",
        f"  step 2 cm along x and {doc['step']['angle_deg']:g}° after a {doc['step']['hold_s']}"
        f" s hold; {g['duration_s']:g} s after the step; values = seed × {g['multipliers']}",
        f"  lag-lead on: {doc['leadlag_rule']['text']} (T = the point's servo period)",
        f"  stable: finite, no hold, last/first {c['window_s']} s joint-velocity amplitude "
        f"<= {c['decay_ratio_max']} (or < {c['settled_amplitude_rad_s']} rad/s), "
        f"<= {100 * c['saturated_fraction_max']:g} % of ticks at the torque limit, "
        f"error < {c['orientation_error_max_deg']:g}° and < {c['position_error_max_mm']:g} mm "
        f"in the last {c['window_s']} s",
        "",
        markdown_table(doc),
        "",
        f"  {len(doc['runs'])} runs ({n_unstable} unstable), {doc['wall_s']:.0f} s wall",
    ]
    return "\n".join(out)
