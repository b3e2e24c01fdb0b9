"""Sensory-interactive ball catching at the Primitive Level (seed §4.2).

The goal is on a line just off the board's bottom edge. Three strategies turn the ball
estimate into a Servo command every cycle:

* ``gain-schedule`` (the seed's method): the goal is the projection of the predicted
  ball position P_est = P_n + w(P_n − P_{n−1}) onto the line, sent directly to Servo;
  the gains rise linearly with the ball's travel down the board, from a minimum to a
  maximum; the position error is capped so that no more than a maximum Cartesian force
  and torque is asked for.
* ``accel-limit`` (the seed's first attempt): constant maximum gains, and the error
  scaled so that the motion stays within acceleration and velocity limits. The seed
  found that it stalls on stiction: from rest, the scaled error is too small to move.
* ``replan`` (the seed's future work, its ref. [27]): a quintic from the current
  reference state to the predicted catch state (where and when the ball will cross the
  cup's rim plane), replanned every cycle, at constant maximum gains.
* ``estimate`` (beyond the seed; the default): a state estimator for the ball
  (:mod:`.ball_estimator`: the known roll down the slope fitted to the samples since the
  last deflection) predicts where the ball will cross the rim plane, and that crossing
  is the goal, updated with every vision sample until the fitted ball is at the edge
  one update period past its newest sample (where the seed's P_est freezes); sent directly
  to Servo at constant gains (the highest tried that leave the wrist no limit cycle at
  its torque limits, at the seed's 15 ms loop), with no velocity feedforward (the
  crossing point does not move with the ball: sending the ball's velocity across as
  ẋ_d carried the cup past its goal).

In every strategy the orientation is the nominal one plus a pivot about the board normal,
proportional (up to a limit) to the lateral error; and the cup waits where the ball's
flight off the edge will cross its rim plane, further out for a faster ball (the seed's
pull-back, "a crude velocity matching").

Frames: world (w), the taught board frame (u across, v up the slope, n out of the
surface, origin at the bottom edge's centre), the tool frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo.primitive.ball_estimator import BallEstimator
from jtservo.primitive.catch_plan import CatchPlan
from jtservo.primitive.codes import Strategy
from jtservo.primitive.exceptions import PlanningFileError
from jtservo.sensory.world_model import predict
from jtservo.servo.gains import Gains
from jtservo.spatial import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec
from jtservo.workcell import workcell

Array = NDArray[np.float64]

STRATEGIES = tuple(Strategy)  # a catch_plan record's strategy code indexes it
GRAVITY = 9.80665
#: A thin spherical shell rolling: a = g sin θ / (1 + I/(m r²)), I = 2/3 m r².
ROLLING_FACTOR = 1.0 / (1.0 + 2.0 / 3.0)
#: Where a released ball starts: the top of the board (v, m), and the ball's radius (m),
#: from the work cell's data (the simulator builds the same board).
TOP_V = workcell().release_v_m
BALL_RADIUS = workcell().ball.radius_m
#: The ball centre's largest |u| on the board: the side rails' faces less its radius, m.
U_WALL = 0.5 * workcell().board.size_m - BALL_RADIUS

# --------------------------------------------------------------------------- helpers


def _rot(axis: Array, angle: float) -> Array:
    return quat_to_matrix(quat_from_rotvec(np.asarray(axis, float) * angle))


def quintic_coeffs(
    p0: Array, v0: Array, a0: Array, p1: Array, v1: Array, a1: Array, T: float
) -> Array:
    """Per-axis quintic coefficients (6, n) of x(t) = Σ c_k t^k meeting position, velocity
    and acceleration at t = 0 and t = T (s)."""
    h = p1 - p0
    c3 = (20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5)
    return np.stack([p0, v0, 0.5 * a0, c3, c4, c5])


def quintic_eval(c: Array, t: float) -> tuple[Array, Array, Array]:
    """Position, velocity and acceleration of :func:`quintic_coeffs` at ``t`` s."""
    k = np.arange(6)
    pos = (c * (t**k)[:, None]).sum(axis=0)
    vel = (c[1:] * (k[1:] * t ** (k[1:] - 1))[:, None]).sum(axis=0)
    acc = (c[2:] * (k[2:] * (k[2:] - 1) * t ** (k[2:] - 2))[:, None]).sum(axis=0)
    return pos, vel, acc


def flight_time(speed: float, tilt_rad: float, drop_m: float) -> float:
    """How long a ball leaving the edge at ``speed`` (m/s, along the slope) takes to fall
    ``drop_m`` (m) below its centre's height there, s."""
    vz = speed * math.sin(tilt_rad)
    return (-vz + math.sqrt(vz * vz + 2.0 * GRAVITY * drop_m)) / GRAVITY


def gain_fraction(v_board: float, top_v: float = TOP_V) -> float:
    """The ball's travel down the board as a fraction, 0 at the top, 1 at the edge."""
    return float(min(1.0, max(0.0, (top_v - v_board) / top_v)))


def scheduled_gains(plan: CatchPlan, fraction: float) -> tuple[Array, Array]:
    """The seed's linear gain schedule (6, 6) Kp and Kv at a travel ``fraction``."""
    lam = min(1.0, max(0.0, float(fraction)))
    kp = np.add(plan.Kp_min, lam * np.subtract(plan.Kp_max, plan.Kp_min))
    kv = np.add(plan.Kv_min, lam * np.subtract(plan.Kv_max, plan.Kv_min))
    return np.diag(kp), np.diag(kv)


@dataclass(frozen=True)
class BallObservation:
    """What the Ball World Model last wrote (board frame of the taught pose).

    Attributes:
        t: sample time of P_n, s.
        p: P_n (u, v, n) m.
        p_prev: P_{n−1} (u, v, n) m.
        dt: between them, s (0: only one sample yet).
        count: samples accepted in this track.
        seen: whether the latest update saw the ball (False: none, or rejected).
        period_s: the vision's update period, s (P_est extrapolates one period).
    """

    t: float
    p: Array
    p_prev: Array
    dt: float
    count: int
    seen: bool = True
    period_s: float = 0.0667


def _lost_near_edge(ball: BallObservation) -> bool:
    """An update without the ball when it was last seen near the edge (the region of
    interest ends 3 cm above it): it has left the camera's view there."""
    return ball.count >= 2 and not ball.seen and float(ball.p[1]) < 0.08


@dataclass
class CatchCommand:
    """One cycle's Servo command from the catch: tool goal and gains (world)."""

    p: Array
    R: Array
    v: Array
    Kp: Array
    Kv: Array
    mouth_goal: Array
    phase: str


class CatchController:
    """Turns the ball estimate into a Servo command every cycle (see the module).

    Args:
        plan: the catch parameters.
        strategy: one of :data:`STRATEGIES`.
        origin: the taught board origin, world (3,) m.
        R_world_board: the taught board orientation (3, 3).
        t0: start time, s; p0: the tool position then (world, m): the replanned
            reference starts there.
    """

    def __init__(
        self,
        plan: CatchPlan,
        strategy: str,
        origin: ArrayLike,
        R_world_board: ArrayLike,
        t0: float,
        p0: ArrayLike,
    ) -> None:
        if strategy not in STRATEGIES:
            raise PlanningFileError.at("catch", "strategy", repr(strategy), ", ".join(STRATEGIES))
        self.plan, self.strategy = plan, strategy
        self.o = np.asarray(origin, float)
        self.B = np.asarray(R_world_board, float)
        u, v, n = self.B[:, 0], self.B[:, 1], self.B[:, 2]
        z = np.array([0.0, 0.0, 1.0])
        h = -(v - (v @ z) * z)
        self.e_h = h / np.linalg.norm(h)  # horizontal, from the edge toward the arm
        self.tilt = math.atan2(float(v @ z), float(np.linalg.norm(v - (v @ z) * z)))
        self.u_dir, self.n_dir = u, n
        a = math.radians(plan.cup_tilt_deg)
        mouth_dir = math.cos(a) * z - math.sin(a) * self.e_h
        x_t = math.cos(a) * self.e_h + math.sin(a) * z
        z_t = -mouth_dir
        self.R_nom = np.column_stack((x_t, np.cross(z_t, x_t), z_t))
        self.mouth = np.asarray(plan.mouth_in_tool, float)
        # Which way a positive pivot moves the mouth along u: the pivot leads the cup.
        swing = np.cross(n, self.R_nom @ self.mouth)
        self.pivot_sign = 1.0 if float(swing @ u) >= 0.0 else -1.0
        self.t0 = t0
        p0 = np.asarray(p0, float)
        self.mouth_goal = self.start_goal()
        self.match: tuple[float, Array, Array, float] | None = None
        self.t_catch = math.nan
        self.speed = math.nan
        # The replanned reference (replan) and the last command (accel-limit).
        self.ref = (p0.copy(), np.zeros(3), np.zeros(3))
        self._coef: tuple[Array, float, float] | None = None
        self.p_fb_prev: tuple[float, Array] | None = None
        self._last_accel: Array | None = None
        self.estimator = BallEstimator(
            ROLLING_FACTOR * GRAVITY * math.sin(self.tilt),
            plan.gate_m,
            int(plan.window),
            U_WALL,
            int(plan.slide_from),
        )
        self._track_count = 0
        # The constant gains, built and checked once (each step used to build them anew).
        self._K_min = Gains.diagonal(plan.Kp_min, plan.Kv_min)
        self._K_max = Gains.diagonal(plan.Kp_max, plan.Kv_max)
        self._K_estimate = Gains.diagonal(plan.estimate_Kp, plan.estimate_Kv)

    @property
    def passed_t(self) -> float | None:
        """When the goal became final (the predicted ball at the edge), s, or None."""
        return None if self.match is None else self.match[0]

    # -- geometry ----------------------------------------------------------------------
    def edge_point(self, u: float) -> Array:
        """The ball centre's position as it leaves the edge at ``u``, world (3,) m."""
        return self.o + u * self.u_dir + BALL_RADIUS * self.n_dir

    def mouth_at(self, u: float, out_m: float) -> Array:
        """The mouth centre goal for a ball leaving at ``u``, ``out_m`` out from the
        edge (horizontally), on the rim plane, world (3,) m."""
        lim = self.plan.u_limit_m
        e = self.edge_point(min(lim, max(-lim, u)))
        out = out_m + self.plan.aim_out_m
        return e + out * self.e_h - np.array([0.0, 0.0, self.plan.drop_m])

    def start_goal(self) -> Array:
        """Where the cup waits: the middle of the line, back_m out (world (3,) m)."""
        return self.mouth_at(0.0, self.plan.back_m)

    def tool_goal(self, mouth: Array) -> Array:
        """The tool position that puts the mouth at ``mouth`` at the nominal orientation."""
        return mouth - self.R_nom @ self.mouth

    def out_distance(self, speed: float) -> float:
        """How far out the ball's flight crosses the rim plane, m (the pull-back)."""
        if not self.plan.pullback or not math.isfinite(speed):
            return self.plan.back_m
        t = flight_time(speed, self.tilt, self.plan.drop_m)
        return speed * math.cos(self.tilt) * t

    # -- the ball ----------------------------------------------------------------------
    def _estimate(self, ball: BallObservation) -> tuple[Array, Array, float]:
        """(P_est board, velocity board m/s, speed at the edge m/s)."""
        vel = (ball.p - ball.p_prev) / ball.dt if ball.dt > 0 and ball.count >= 2 else None
        if vel is None:
            return ball.p.copy(), np.zeros(3), math.nan
        # seed §4.2: w = 1 extrapolates one update period; after a missed update P_{n−1}
        # is two periods old, so w is scaled to keep the reach one period.
        w = self.plan.w * min(1.0, ball.period_s / ball.dt)
        p_est = predict(ball.p, ball.p_prev, w)
        # The mean velocity is the ball's at the midpoint of the two samples; from there
        # to the edge the slope speeds it up (rolling, a = 3/5 g sin θ).
        a = ROLLING_FACTOR * GRAVITY * math.sin(self.tilt)
        down = max(0.0, -float(vel[1]))
        v_mid = 0.5 * (float(ball.p[1]) + float(ball.p_prev[1]))
        speed = math.sqrt(down * down + 2.0 * a * max(0.0, v_mid))
        return p_est, vel, speed

    def _catch_time(self, ball: BallObservation, vel: Array, speed: float) -> float:
        """When the ball will cross the rim plane (replan's prediction), s."""
        a = ROLLING_FACTOR * GRAVITY * math.sin(self.tilt)
        down = max(0.0, -float(vel[1]))
        v_n = max(0.0, float(ball.p[1]))
        tau = (-down + math.sqrt(down * down + 2.0 * a * v_n)) / a
        return ball.t + tau + flight_time(speed, self.tilt, self.plan.drop_m)

    # -- the command -------------------------------------------------------------------
    def _cap(self, e: Array, Kp: Array, limit: float) -> Array:
        """The error scaled so that Kp e stays within ``limit`` (N or N·m)."""
        f = Kp @ e
        m = float(np.max(np.abs(f))) if f.size else 0.0
        return e * (limit / m) if m > limit else e

    def step(
        self,
        now: float,
        ball: BallObservation | None,
        p_fb: Array,
        R_fb: Array,
        t_fb: float | None = None,
    ) -> CatchCommand:
        """The command for this cycle from the latest ball state and tool feedback
        (sampled at ``t_fb``, s; default now)."""
        plan = self.plan
        Kp_max, Kv_max = self._K_max.Kp, self._K_max.Kv
        Kp, Kv = self._K_min.Kp, self._K_min.Kv
        phase = "waiting"
        t_catch = math.nan
        v_ff = np.zeros(3)
        if ball is not None and ball.t < self.t0:
            ball = None  # seen before this catch began: not this roll
        if self.strategy == "estimate":
            Kp, Kv, phase = self._estimated_goal(now, ball)
        elif ball is not None and ball.count >= 1 and self.match is None:
            p_est, vel, speed = self._estimate(ball)
            if math.isfinite(speed):
                self.speed = speed
            if self.strategy == "replan" and ball.count >= 2:
                t_catch = self._catch_time(ball, vel, speed)
                u_goal = float(ball.p[0] + vel[0] * (t_catch - ball.t))
            else:
                u_goal = float(p_est[0])  # the projection of P_est onto the line
            s = self.speed if math.isfinite(self.speed) else 0.0
            tf = flight_time(s, self.tilt, plan.drop_m)
            if self.strategy != "replan":
                # The line is where the flight crosses the rim plane: the ball drifts
                # across on the way (replan's catch time already includes the flight).
                u_goal += float(vel[0]) * tf
            v_h = plan.fraction * (s * math.cos(self.tilt) * self.e_h + float(vel[0]) * self.u_dir)
            # Wait short of the crossing by the pull-back to come (seed: "a start
            # position and a goal pose line that were close to the board").
            g_cross = self.mouth_at(u_goal, self.out_distance(self.speed))
            self.mouth_goal = g_cross - v_h * tf
            Kp, Kv = scheduled_gains(plan, gain_fraction(float(p_est[1])))
            phase = "tracking"
            if plan.feedforward and self.strategy == "gain-schedule":
                # The goal moves with the ball across the board: ẋ_d is its rate.
                v_ff = float(vel[0]) * self.u_dir
            if float(p_est[1]) <= 0.0 or _lost_near_edge(ball):
                # The predicted ball is at the edge: the goal is final (and, with a
                # match fraction, the cup moves with the ball through it).
                self.match = (now, g_cross, v_h, tf)
                self.t_catch = t_catch
        if self.match is not None and self.strategy != "estimate":
            t_m, g_cross, v_h, tf = self.match
            tau = now - t_m
            self.mouth_goal = g_cross + v_h * (min(tau, plan.time_s) - tf)
            moving = tau < plan.time_s
            v_ff = v_h if moving else np.zeros(3)
            Kp, Kv, phase = Kp_max, Kv_max, "at the edge"
        if self.strategy in ("accel-limit", "replan"):
            Kp, Kv = Kp_max, Kv_max
        goal = self.tool_goal(self.mouth_goal)
        mouth_now = p_fb + R_fb @ self.mouth
        e_u = float((self.mouth_goal - mouth_now) @ self.u_dir)
        phi = max(
            -math.radians(plan.max_deg), min(math.radians(plan.max_deg), plan.gain_rad_per_m * e_u)
        )
        R_goal = _rot(self.n_dir, self.pivot_sign * phi) @ self.R_nom
        v_d = v_ff
        if self.strategy == "gain-schedule":
            p_d = p_fb + self._cap(goal - p_fb, Kp[:3, :3], plan.force_max_n)
        elif self.strategy == "estimate":
            p_d = p_fb + self._cap(goal - p_fb, Kp[:3, :3], plan.estimate_force_max_n)
        elif self.strategy == "accel-limit":
            p_d = self._accel_limited(now if t_fb is None else t_fb, goal, p_fb)
        else:  # replan: to the final goal at the predicted catch time, once frozen
            t_x = t_catch if self.match is None else self.t_catch
            p_d, v_d = self._replanned(now, goal, t_x)
            p_d = p_fb + self._cap(p_d - p_fb, Kp[:3, :3], plan.force_max_n)
        # The orientation error is capped the same way (the torque limit).
        r = quat_to_rotvec(quat_from_matrix(R_goal @ R_fb.T))
        r = self._cap(r, Kp[3:, 3:], plan.torque_max_nm)
        R_d = quat_to_matrix(quat_from_rotvec(r)) @ R_fb
        self.p_fb_prev = (now if t_fb is None else t_fb, p_fb.copy())
        return CatchCommand(
            p_d, R_d, np.concatenate((v_d, np.zeros(3))), Kp, Kv, self.mouth_goal.copy(), phase
        )

    def _estimated_goal(self, now: float, ball: BallObservation | None) -> tuple[Array, Array, str]:
        """The ``estimate`` strategy: the mouth goal at the estimator's predicted crossing
        of the rim plane, updated with every sample until the fitted ball is at the
        edge one horizon (``horizon_periods`` of the vision's update period) past its
        newest sample (or lost near the edge); its gains; the phase."""
        plan = self.plan
        Kp, Kv = self._K_estimate.Kp, self._K_estimate.Kv
        if self.match is not None:
            return Kp, Kv, "at the edge"
        if ball is None or ball.count < 1:
            return Kp, Kv, "waiting"
        est = self.estimator
        if ball.count < self._track_count:
            est.reset()  # the world model started a new track
        self._track_count = ball.count
        if ball.dt > 0.0 and ball.count >= 2:
            est.add(ball.t - ball.dt, float(ball.p_prev[0]), float(ball.p_prev[1]))
        est.add(ball.t, float(ball.p[0]), float(ball.p[1]))
        horizon = plan.horizon_periods * ball.period_s  # the seed's P_est: one period
        pred = est.predict_edge(horizon)
        if pred is None or len(est.samples) < 2:
            # One sample: its place across, at the waiting distance out.
            self.mouth_goal = self.mouth_at(float(ball.p[0]), self.plan.back_m)
            return Kp, Kv, "tracking"
        self.speed = pred.speed
        tf = flight_time(pred.speed, self.tilt, plan.drop_m)
        # Across, the ball keeps its speed in flight (no pins off the board).
        self.mouth_goal = self.mouth_at(pred.u + pred.du * tf, self.out_distance(pred.speed))
        self.t_catch = pred.t + tf
        if est.reaches_edge(ball.t + horizon) or _lost_near_edge(ball):
            # The ball is at the edge one horizon after its newest sample (or left the
            # camera's view near it): the goal is final, as the seed's P_est's is.
            self.match = (now, self.mouth_goal.copy(), np.zeros(3), tf)
            return Kp, Kv, "at the edge"
        return Kp, Kv, "tracking"

    def _accel_limited(self, now: float, goal: Array, p_fb: Array) -> Array:
        """The seed's first approach: the error scaled to what the acceleration and
        velocity limits allow in one cycle from the measured motion."""
        plan = self.plan
        e = goal - p_fb
        dist = float(np.linalg.norm(e))
        if dist < 1e-9:
            return p_fb.copy()
        v_fb = np.zeros(3)
        dt = 0.005
        if self.p_fb_prev is not None and now > self.p_fb_prev[0]:
            dt = now - self.p_fb_prev[0]
            v_fb = (p_fb - self.p_fb_prev[1]) / dt
        elif self.p_fb_prev is not None:
            return self._last_accel if self._last_accel is not None else p_fb.copy()
        along = float(v_fb @ (e / dist))
        v_next = min(plan.speed_max, max(0.0, along) + plan.accel_max * dt)
        step = min(dist, v_next * dt + 0.5 * plan.accel_max * dt * dt)
        self._last_accel = p_fb + e * (step / dist)
        return self._last_accel

    def _replanned(self, now: float, goal: Array, t_catch: float) -> tuple[Array, Array]:
        """A quintic from the reference state now to the goal at the predicted catch
        (replanned every cycle: x_d, ẋ_d and ẍ_d stay continuous)."""
        if self._coef is None:
            p, v, a = self.ref
        else:
            c, t0, T0 = self._coef
            tau = now - t0
            if tau >= T0:
                p, v, a = quintic_eval(c, T0)
                v, a = np.zeros(3), np.zeros(3)
            else:
                p, v, a = quintic_eval(c, tau)
        T = max(self.plan.min_time_s, (t_catch - now) if math.isfinite(t_catch) else 0.5)
        self._coef = (quintic_coeffs(p, v, a, goal, np.zeros(3), np.zeros(3), T), now, T)
        self.ref = (p, v, a)
        return p, v
