"""Where a catch is judged: the ball in the cup and settled, or a miss by its cause.

The judge reads the simulated truth every controller tick, never the controller. A
catch is the ball's centre inside the cup's bore (:func:`ball_in_cup`), resting on its
base for the trial's settle time. Misses, by cause, decided when the ball's centre
crosses the cup's rim plane (or when it first touches the cup):

* ``bounced out``: the ball touched the cup or entered it, but did not stay;
* ``late``: the ball passed the rim plane beside the cup while the cup was still moving
  toward it;
* ``overshoot``: the cup had gone past the ball (moving away from it);
* ``other``: anything else: the cup still, in the wrong place (a bad prediction), or
  stalled where it started (the seed's acceleration-limiting failure; the detail says).

A ball that never leaves the board (stuck between pins) is ``no exit``: not a trial of
the arm, left out of the rate. :func:`wilson` gives a rate's confidence interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import mujoco
import numpy as np
from numpy.typing import NDArray

from jtservo.sim.board import BALL, BALL_RADIUS, CUP, BoardScene
from jtservo.sim.plant import Plant

Array = NDArray[np.float64]


class Outcome(StrEnum):
    """How a trial ended."""

    CAUGHT = "caught"
    LATE = "late"
    OVERSHOOT = "overshoot"
    BOUNCED_OUT = "bounced out"
    OTHER = "other"
    NO_EXIT = "no exit"


#: The causes of a miss, in the order the reports and figures list them.
CAUSES: tuple[Outcome, ...] = (Outcome.LATE, Outcome.OVERSHOOT, Outcome.BOUNCED_OUT, Outcome.OTHER)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % for z = 1.96)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def ball_in_cup(model: mujoco.MjModel, data: mujoco.MjData, cup: str = CUP) -> bool:
    """True when the ball's centre is inside the cup's bore, below the rim.

    Geometry only, at ``data``'s last kinematics (``mj_forward`` or a step): whether the
    ball has settled is the caller's test (its speed).
    """
    site = model.site(f"{cup}_bore")
    r, half_h = float(site.size[0]), float(site.size[1])
    return _in_bore(data, site.id, model.body(BALL).id, r, half_h)


def _in_bore(data: mujoco.MjData, site: int, ball: int, r: float, half_h: float) -> bool:
    # ball_in_cup's test, given the model's ids and sizes (the judge looks them up once).
    R = data.site_xmat[site].reshape(3, 3)
    local = R.T @ (data.xpos[ball] - data.site_xpos[site])
    return bool(np.hypot(local[0], local[1]) < r and abs(local[2]) < half_h)


def _norm(x: Array) -> float:
    # np.linalg.norm's own arithmetic for a real vector, sqrt(x · x), without its
    # argument handling (the judge takes a norm every tick).
    return float(np.sqrt(x.dot(x)))


@dataclass
class Paths:
    """Truth recorded every controller tick (world frame, m)."""

    t: list[float] = field(default_factory=list)
    ball: list[Array] = field(default_factory=list)
    mouth: list[Array] = field(default_factory=list)
    goal: list[tuple[float, Array]] = field(default_factory=list)

    def arrays(self) -> dict[str, Array]:
        """t (N,), ball (N, 3), mouth (N, 3); goal_t (M,), goal (M, 3) (the catch goal)."""
        g_t = np.array([g[0] for g in self.goal])
        g = np.array([g[1] for g in self.goal]).reshape(-1, 3)
        return {
            "t": np.asarray(self.t),
            "ball": np.asarray(self.ball).reshape(-1, 3),
            "mouth": np.asarray(self.mouth).reshape(-1, 3),
            "goal_t": g_t,
            "goal": g,
        }


class CatchJudge:
    """Watches the truth every controller tick (the ball, the cup, their contact) and
    judges the trial: caught, or missed by which cause (see the module).

    Args:
        plant: the simulated arm with the catching scene (the cup on the gripper).
        board: the board scene.
        record: keep the ball's and the cup mouth's paths (for figures and the record).
    """

    def __init__(self, plant: Plant, board: BoardScene, record: bool) -> None:
        m, self.d = plant.model, plant.data
        self.m = m
        j = m.joint(BALL)
        self.qa, self.da = int(j.qposadr[0]), int(j.dofadr[0])
        self.ball_geom = m.geom(BALL).id
        self.cup_body = m.body(CUP).id
        self.cup_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == self.cup_body}
        self.mouth_site = m.site(f"{CUP}_bore").id
        self.depth = 2.0 * float(m.site_size[self.mouth_site][1])
        # Model constants the judge needs every tick, looked up once: the bore's radius
        # and half height (ball_in_cup's), the ball's body, and the height above the
        # mouth under which the ball rests on the base.
        self._half = float(m.site_size[self.mouth_site][1])
        self._bore_r = float(m.site_size[self.mouth_site][0])
        self._ball_body = m.body(BALL).id
        self._base_level = -self.depth + BALL_RADIUS + 0.008
        self.board = board
        self.record = record
        self.paths = Paths()
        self.t_exit: float | None = None
        self.exit_u = math.nan
        self.exit_speed = math.nan
        self.prev_v: float | None = None
        self.touched = False
        self.entered = False
        self.cross: tuple[Array, Array, Array] | None = None  # ball, mouth, mouth velocity
        self.prev_mouth: tuple[float, Array] | None = None
        self.settled_since: float | None = None
        self.released = False
        self.start_mouth: Array | None = None
        self.moved_m = 0.0  # the farthest the mouth got from where it was at the release

    def ball(self) -> tuple[Array, Array]:
        """The ball's centre and velocity, world (3,) m, m/s."""
        return self.d.qpos[self.qa : self.qa + 3].copy(), self.d.qvel[self.da : self.da + 3].copy()

    def mouth(self) -> tuple[Array, Array]:
        """The mouth's centre (the rim plane's) and the cup's axis, world."""
        R = self.d.site_xmat[self.mouth_site].reshape(3, 3)
        return self.d.site_xpos[self.mouth_site] + self._half * R[:, 2], R[:, 2]

    def __call__(self, t: float, plant: Plant) -> None:
        if not self.released:
            return
        p, v = self.ball()
        # p, mouth and vm are this call's own arrays (not views of the data) and nothing
        # changes them after, so the paths and the crossing keep them without copies.
        mouth, axis = self.mouth()
        if self.start_mouth is None:
            self.start_mouth = mouth
        self.moved_m = max(self.moved_m, _norm(mouth - self.start_mouth))
        vm = np.zeros(3)
        if self.prev_mouth is not None and t > self.prev_mouth[0]:
            vm = (mouth - self.prev_mouth[1]) / (t - self.prev_mouth[0])
        self.prev_mouth = (t, mouth)
        if self.record:
            self.paths.t.append(t)
            self.paths.ball.append(p)
            self.paths.mouth.append(mouth)
        uvn = self.board.to_board(p)
        bv = float(uvn[1])
        if self.t_exit is None and self.prev_v is not None and bv < 0.0 <= self.prev_v:
            self.t_exit = t
            self.exit_u = float(uvn[0])
            self.exit_speed = _norm(v)
        self.prev_v = bv
        if self.t_exit is None:
            return  # on the board: nothing to judge yet
        ncon = self.d.ncon
        if ncon and not self.touched:
            # (The contact list's columns, not its items: an item costs about 90 µs here.)
            con, ball, cup = self.d.contact, self.ball_geom, self.cup_geoms
            for g1, g2 in zip(con.geom1[:ncon].tolist(), con.geom2[:ncon].tolist(), strict=True):
                if (g1 == ball and g2 in cup) or (g2 == ball and g1 in cup):
                    self.touched = True
                    break
        inside = _in_bore(self.d, self.mouth_site, self._ball_body, self._bore_r, self._half)
        self.entered |= inside
        height = float((p - mouth) @ axis)  # the ball's centre above the rim plane
        if self.cross is None and (height < 0.0 or self.touched):
            self.cross = (p, mouth, vm)
        # Settled: inside and resting on the base (bouncing has stopped; it may still
        # roll around the bottom).
        on_base = height < self._base_level
        if inside and on_base:
            self.settled_since = t if self.settled_since is None else self.settled_since
        else:
            self.settled_since = None

    def settled_for(self, t: float) -> float:
        """How long the ball has rested in the cup at ``t``, s (0: not settled)."""
        return 0.0 if self.settled_since is None else t - self.settled_since

    def miss_parts(self) -> tuple[float, float]:
        """The miss along the edge (board u) and out from it (toward the arm), m."""
        if self.cross is None:
            return math.nan, math.nan
        ball, mouth, _ = self.cross
        d = ball - mouth
        R = self.board.rotation
        out = -R[:, 1].copy()
        out[2] = 0.0
        out /= np.linalg.norm(out)
        return float(d @ R[:, 0]), float(d @ out)

    def outcome(self, caught: bool) -> tuple[Outcome, str, float]:
        """(outcome, a line on why, the miss distance m) once the trial is over."""
        if self.t_exit is None:
            return (
                Outcome.NO_EXIT,
                "the ball did not leave the board (stuck between pins)",
                math.nan,
            )
        miss = math.nan
        if self.cross is not None:
            ball, mouth, vm = self.cross
            d = (ball - mouth)[:2]
            miss = float(np.hypot(*d))
        if caught:
            return Outcome.CAUGHT, "in the cup and settled", miss
        if self.touched or self.entered:
            return Outcome.BOUNCED_OUT, "touched the cup but did not stay in it", miss
        if self.cross is None:
            return Outcome.OTHER, "the ball never reached the cup's rim plane", miss
        ball, mouth, vm = self.cross
        d = (ball - mouth)[:2]
        speed = float(np.hypot(*vm[:2]))
        off = f"{1e3 * miss:.0f} mm off"
        if speed < 0.05:
            if self.moved_m < 0.005:
                return Outcome.OTHER, f"the cup stalled where it started, {off}", miss
            return Outcome.OTHER, f"the cup was still, {off} (a bad goal)", miss
        if float(vm[:2] @ d) > 0.0:
            return Outcome.LATE, f"the cup was still moving toward the ball, {off}", miss
        return Outcome.OVERSHOOT, f"the cup had passed the ball, {off}", miss
