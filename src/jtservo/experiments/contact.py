"""Compliant contact with a stiff table: the seed's Figures 4 and 5, and the slide (§4.1).

The arm starts 0.1 m above a six-axis force/torque sensor lying on a rigid table, holds,
moves straight down on a trapezoid to a goal 0.137 m below the sensor's top (the seed's
d, which counts the sensor's thickness) with the ``table`` gains, dwells, and moves back
up. Everything runs through the Primitive and Servo processes with the seed's timing,
on a "real" arm whose masses differ from the controller's model.

The fragile-object threshold (``fragile_force_n``, 60 N): the seed's styrofoam cup,
placed upside down under the gripper, was not crushed with these gains "even though the
resulting position error is increased further" by the cup's height; an 8 oz cup stands
about 9 cm, so it bore at least 300 N/m × (0.137 + 0.09) m ≈ 68 N. The seed's light bulb
was slid at the same gains, so its steady load was the same order. 60 N stays 12 % under
the load the seed shows those objects bearing; it is a bound on the steady and sliding
forces, not on the brief impact spike, which the seed also shows as large.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Annotated, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from jtservo.experiments.results import Result
from jtservo.experiments.runner import Episode, Progress, Setup, run_episode
from jtservo.experiments.scenes import ready_table
from jtservo.primitive.exceptions import PrimitiveError
from jtservo.primitive.motion import Dwell, Motion
from jtservo.primitive.planning import GainsTable
from jtservo.primitive.runner import Operator, StepResult
from jtservo.record.system import RunRecord
from jtservo.robot import k1607
from jtservo.settings import Flag, Int, Real, SettingsBase, Text, settings
from jtservo.sim.plant import Plant, real_arm
from jtservo.sim.scenes import FT_FORCE
from jtservo.spatial import quat_from_matrix
from jtservo.system import System, SystemConfig

Array = NDArray[np.float64]


MAX_SLIDE_M = 0.25  # the sensor plate is 0.6 m across, centred under the start
_S = Annotated[float, Real(0.05, 60.0, "s")]


@settings
class ContactSettings(SettingsBase):
    """The experiment's settings (defaults: the seed's numbers where it gives them).

    Attributes:
        config: the Servo/Primitive process config (preset or file).
        d_m: goal depth below the sensor's top, m (the seed's final error d).
        clearance_m: start height above the sensor's top, m.
        hold_s, down_s, dwell_s, up_s: durations of the phases, s. The seed gives no
            time for the descent, only the impact speed, about 0.07 m/s: 3.5 s makes the
            trapezoid's constant speed 0.237 m / (0.95 × 3.5 s) = 0.071 m/s.
        sensor_thickness_m: the force sensor plate's thickness, m.
        slide_m: length of the slide along y (0: no slide), m; slide_s its duration.
        contact_threshold_n: force that counts as contact, N.
        sensor_cutoff_hz: the force sensor's output low-pass (a typical F/T acquisition
            filter), Hz; applied to the slide's statistics, reported beside the raw ones.
        fragile_force_n: the fragile-object threshold (see the module docstring), N.
        command_velocity: send ẋ_d with x_d (False: as the seed did, position only).
        seed, mass_error, com_error: the "real" arm's errors from the nominal data.

    Raises:
        InvalidInputError: a value out of its range (``field`` names it).
    """

    config: Text = "seed"
    d_m: Annotated[float, Real(0.0, 0.3, "m")] = 0.137
    clearance_m: Annotated[float, Real(0.01, 0.3, "m")] = 0.10
    hold_s: _S = 0.5
    down_s: _S = 3.5
    dwell_s: _S = 3.0
    up_s: _S = 4.0
    sensor_thickness_m: Annotated[float, Real(0.001, 0.1, "m")] = 0.025
    slide_m: Annotated[float, Real(0.0, MAX_SLIDE_M, "m")] = 0.0
    slide_s: _S = 5.0
    contact_threshold_n: Annotated[float, Real(0.01, 100.0, "N")] = 2.0
    sensor_cutoff_hz: Annotated[float, Real(0.1, 1000.0, "Hz")] = 20.0
    fragile_force_n: Annotated[float, Real(0.1, 1000.0, "N")] = 60.0
    command_velocity: Flag = True
    seed: Annotated[int, Int(0, 2**31 - 1)] = 0
    mass_error: Annotated[float, Real(0.0, 0.5)] = 0.02
    com_error: Annotated[float, Real(0.0, 0.05, "m")] = 0.002


@dataclass(frozen=True)
class SlideResult(Result):
    """The slide along the table in contact (the seed's light bulb), from the sensor:
    filtered (its acquisition filter) and raw normal force, N; travel and lift, m/µm."""

    normal_force_mean_n: float
    normal_force_min_n: float
    normal_force_max_n: float
    normal_force_std_n: float
    contact_lost_ticks: int
    sensor_cutoff_hz: float
    raw_force_std_n: float
    raw_force_max_n: float
    raw_open_ticks_fraction: float
    tool_lift_max_um: float
    tick_s: float
    travel_m: float
    below_fragile: bool


@dataclass(frozen=True)
class ContactResult(Result):
    """Figures 4 and 5: the steady force against Kp_z·d, the impact, the contact delay
    (forces N, lengths m, speeds m/s, times s); the slide's and free-space tracking's
    figures when they ran."""

    optional: ClassVar[frozenset[str]] = frozenset({"slide", "free_space_tracking"})
    steady_force_n: float
    expected_force_n: float
    ratio: float
    expected_force_nominal_n: float
    final_error_m: float
    kp_z_n_per_m: float
    peak_impact_force_n: float
    impact_speed_m_s: float
    contact_delay_s: float
    expected_contact_s: float
    actual_contact_s: float
    fragile_force_n: float
    steady_below_fragile: bool
    released: bool
    settings: Mapping[str, Any]
    slide: SlideResult | None = None
    free_space_tracking: tuple[Any, ...] | None = None


class ContactEpisode(Episode):
    """The arm onto the table and back: a hold off the brakes, the descent with the
    ``table`` gains, the dwell, the slide (if any) and the lift, each a Primitive
    motion; the sensor read every tick."""

    name = kind = "contact"

    def __init__(self, settings: ContactSettings) -> None:
        s = self.settings = settings
        config = SystemConfig.load(s.config)
        if not s.command_velocity:
            config = replace(config, primitive=replace(config.primitive, command_velocity=False))
        self.config = config
        spec = k1607.spec()
        self.model = k1607.nominal(with_gripper=True)
        p_start, R_start = self.model.pose(spec.ready_q)
        self.table = ready_table(s.clearance_m, s.sensor_thickness_m)
        quat = quat_from_matrix(R_start)
        self.goal = p_start - np.array([0.0, 0.0, s.clearance_m + s.d_m])
        steps: list[Any] = [
            Motion(p_start, quat, s.hold_s),  # take the arm off its brakes, free space
            Motion(self.goal, quat, s.down_s, contact="table"),
            Dwell(s.dwell_s),
        ]
        if s.slide_m > 0:
            slide_goal = self.goal + np.array([0.0, s.slide_m, 0.0])
            steps += [Motion(slide_goal, quat, s.slide_s, contact="table"), Dwell(0.5)]
            up_goal = p_start + np.array([0.0, s.slide_m, 0.0])
        else:
            up_goal = p_start
        steps.append(Motion(up_goal, quat, s.up_s, contact="table"))
        self.steps = steps
        self.total = sum(st.duration_s for st in steps)
        self.kp_z = float(GainsTable.load(config.primitive.gains_file).lookup("table").Kp[2, 2])
        self.log = _Log([], [], [], [], [])
        self.done: list[StepResult] = []
        self._now = 0.0

    def setup(self) -> Setup:
        s = self.settings
        arm = real_arm(s.seed, s.mass_error, s.com_error)
        return Setup(self.config, arm, self.table)

    def info(self) -> dict[str, Any]:
        return {
            "settings": dataclasses.asdict(self.settings),
            "config": self.config.describe(),
            "kp_z_n_per_m": self.kp_z,
            "surface_z_m": self.table.surface_z,
            "goal_m": self.goal.tolist(),
        }

    def initialize(self, system: System) -> None:
        self.system = system
        self.operator = Operator(system, self.model)
        system.run(0.05)  # first feedback, so the operator knows the pose
        self.operator.check(self.steps)

    def after_tick(self, t: float, plant: Plant) -> None:
        st = self.system.read("primitive_status")
        log = self.log
        log.t.append(t)
        p = plant.tool_position
        log.z.append(float(p[2]))
        log.y.append(float(p[1]))
        log.fz.append(float(plant.sensor_mean(FT_FORCE)[2]))  # over the tick just ended
        log.z_d.append(float(st["p_desired"][2]) if not st.empty else float("nan"))

    def step(self, system: System) -> None:
        self.done.append(self.operator.execute(self.steps[len(self.done)]))
        self._now = system.now

    def should_end(self, system: System) -> bool:
        return len(self.done) == len(self.steps)

    def progress(self) -> tuple[float, float]:
        return min(self._now, self.total), self.total

    def result(self, system: System) -> ContactResult:
        return _measure(
            self.settings, self.log.arrays(), self.done, self.kp_z, self.table.surface_z, self.goal
        )


@dataclass
class _Log:
    t: list[float]
    z: list[float]
    y: list[float]
    fz: list[float]
    z_d: list[float]

    def arrays(self) -> dict[str, Array]:
        return {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}


def low_pass(x: Array, dt: float, cutoff_hz: float) -> Array:
    """A first-order low-pass filter (the force sensor's output filter), zero state."""
    alpha = dt / (dt + 1.0 / (2.0 * np.pi * cutoff_hz))
    out = np.empty_like(x)
    acc = 0.0
    for i, v in enumerate(x):
        acc += alpha * (v - acc)
        out[i] = acc
    return out


def _first(mask: NDArray[np.bool_]) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if len(idx) else None


def run_contact(
    settings: ContactSettings | None = None,
    progress: Progress | None = None,
    record: RunRecord | None = None,
) -> ContactResult:
    """Runs the contact experiment (and the slide, if ``slide_m`` > 0); returns its
    figures. With ``record``, the run is the ``contact`` segment of it (Figure 5 is drawn
    from the record). Ctrl-C brings the arm to a safe hold.
    """
    episode = ContactEpisode(settings or ContactSettings())
    return run_episode(episode, record, progress)


def _measure(
    s: ContactSettings,
    a: dict[str, Array],
    results: list[Any],
    kp_z: float,
    surface_z: float,
    goal: Array,
) -> ContactResult:
    """The experiment's numbers from its log (t, z, y, fz, z_d at each tick)."""
    down, dwell = results[1], results[2]
    # Expected contact: the goal crosses the surface; actual: the sensor feels it.
    in_down = (a["t"] >= down.t_start) & (a["t"] <= dwell.t_end)
    i_exp = _first(in_down & (a["z_d"] <= surface_z))
    i_act = _first(in_down & (a["fz"] > s.contact_threshold_n))
    if i_exp is None or i_act is None:
        raise PrimitiveError("the gripper never reached the table")
    # The approach speed just before the touch: over the 10 ms before the first force.
    before = (a["t"] < a["t"][i_act]) & (a["t"] >= a["t"][i_act] - 0.0101)
    t_b, z_b = a["t"][before], a["z"][before]
    impact_speed = float(-(z_b[-1] - z_b[0]) / (t_b[-1] - t_b[0]))
    after = (a["t"] >= a["t"][i_act]) & (a["t"] < a["t"][i_act] + 0.5)
    steady = (a["t"] >= dwell.t_end - 1.0) & (a["t"] < dwell.t_end)
    z_goal = float(goal[2])
    d_final = float(np.mean(a["z"][steady]) - z_goal)
    f_steady = float(np.mean(a["fz"][steady]))
    slide = None
    if s.slide_m > 0:
        sl = results[3]
        sel = (a["t"] >= sl.t_start + 0.3) & (a["t"] <= sl.t_end)
        f_raw = a["fz"][sel]
        f = low_pass(a["fz"], dt_tick := float(np.median(np.diff(a["t"]))), s.sensor_cutoff_hz)
        f = f[sel]
        z_rest = float(np.mean(a["z"][steady]))
        slide = SlideResult(
            normal_force_mean_n=float(f.mean()),
            normal_force_min_n=float(f.min()),
            normal_force_max_n=float(f.max()),
            normal_force_std_n=float(f.std()),
            contact_lost_ticks=int(np.sum(f < s.contact_threshold_n)),
            sensor_cutoff_hz=s.sensor_cutoff_hz,
            # The unfiltered contact: a friction-excited micro-vibration (see the docs).
            raw_force_std_n=float(f_raw.std()),
            raw_force_max_n=float(f_raw.max()),
            raw_open_ticks_fraction=float(np.mean(f_raw < s.contact_threshold_n)),
            tool_lift_max_um=float((a["z"][sel].max() - z_rest) * 1e6),
            tick_s=dt_tick,
            travel_m=float(a["y"][sel][-1] - a["y"][sel][0]),
            below_fragile=bool(f.max() < s.fragile_force_n),
        )
    return ContactResult(
        steady_force_n=f_steady,
        expected_force_n=kp_z * d_final,
        ratio=f_steady / (kp_z * d_final),
        expected_force_nominal_n=kp_z * s.d_m,
        final_error_m=d_final,
        kp_z_n_per_m=kp_z,
        peak_impact_force_n=float(a["fz"][after].max()),
        impact_speed_m_s=impact_speed,
        contact_delay_s=float(a["t"][i_act] - a["t"][i_exp]),
        expected_contact_s=float(a["t"][i_exp]),
        actual_contact_s=float(a["t"][i_act]),
        fragile_force_n=s.fragile_force_n,
        steady_below_fragile=bool(f_steady < s.fragile_force_n),
        released=bool(a["fz"][-1] < s.contact_threshold_n),
        settings=dataclasses.asdict(s),
        slide=slide,
    )
