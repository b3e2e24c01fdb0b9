"""The simulated K-1607 as a plant: torques in, joint positions and velocities out."""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo._validate import finite_array
from jtservo.robot import k1607
from jtservo.robot.spec import NJ, ArmSpec
from jtservo.sim.exceptions import SimulationError
from jtservo.sim.mjcf import arm_spec

Array = NDArray[np.float64]


def real_arm(seed: int = 0, mass_error: float = 0.02, com_error: float = 0.002) -> ArmSpec:
    """The simulated "real" arm: the nominal K-1607 data with seeded mass and CG errors
    (relative mass error, CG error m), so the controller is never handed the truth."""
    return k1607.spec().perturbed(seed, mass_error, com_error)


#: A scene adds bodies (a table, a board) to the arm's MjSpec before it is compiled.
Scene = Callable[[mujoco.MjSpec], None]


class Plant:
    """The MuJoCo arm, stepped at its physics rate.

    Friction: MuJoCo's frictionloss holds each joint up to the stiction level at rest.
    Once the joint slides, :meth:`step` adds a torque along the motion of
    (stiction − coulomb)·(1 − exp(−|q̇|/v_s)), so the sliding friction falls to the
    Coulomb level (a Stribeck curve) and the seed's stick–jump behaviour can appear.

    Args:
        arm: the "real" arm's data (use ``ArmSpec.perturbed`` for an inaccurate one).
        timestep: physics step, s.
        scene: optional function that adds scene elements to the MjSpec.
    """

    def __init__(self, arm: ArmSpec, timestep: float = 0.0005, scene: Scene | None = None) -> None:
        if not (1e-5 <= timestep <= 0.005):
            raise SimulationError(f"timestep: {timestep} s (allowed: 1e-5 to 5e-3 s)")
        self.arm = arm
        self.scene = scene  # what was added around the arm (the board: its releases)
        spec = arm_spec(arm, timestep)
        if scene is not None:
            scene(spec)
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.timestep = timestep
        self.tool_site = self.model.site("tool").id
        self._friction_drop = arm.drive.stiction - arm.drive.coulomb
        self._stribeck_v = arm.drive.stribeck_velocity
        self._tau_limit = arm.limits.torque
        self._brake: tuple[Array, Array, Array] | None = None
        self._sensor_mean = np.zeros(self.model.nsensordata)
        self._sensor_slices: dict[str, slice] = {}  # by name: the model never changes
        # Views into the MjData arrays that step() reads and writes every physics step,
        # made once (the arrays live as long as self.data; reset() keeps them), and the
        # scratch vectors of the friction, so that a step allocates nothing.
        d = self.data
        self._qpos, self._qvel = d.qpos[:NJ], d.qvel[:NJ]
        self._ctrl, self._qfrc = d.ctrl[:NJ], d.qfrc_applied[:NJ]
        self._sensordata = d.sensordata
        # −|q̇|/v_s is computed as |q̇|/(−v_s): the same number (IEEE division is
        # correctly rounded, so the sign can go on either side), one operation fewer.
        self._neg_stribeck_v = -self._stribeck_v
        self._sign, self._decay = np.empty(NJ), np.empty(NJ)
        self._brake_f, self._brake_tmp = np.empty(NJ), np.empty(NJ)
        self.reset(arm.ready_q)

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self.data.time)

    @property
    def q(self) -> Array:
        """Joint angles (7,), rad (a copy)."""
        return self.data.qpos[:NJ].copy()

    @property
    def qd(self) -> Array:
        """Joint velocities (7,), rad/s (a copy)."""
        return self.data.qvel[:NJ].copy()

    @property
    def tool_position(self) -> Array:
        """The true tool point in the world frame (3,), m (for evaluation, not control)."""
        return self.data.site_xpos[self.tool_site].copy()

    @property
    def tool_rotation(self) -> Array:
        """The true tool orientation R_world_tool (3, 3) (for evaluation, not control)."""
        return self.data.site_xmat[self.tool_site].reshape(3, 3).copy()

    @property
    def applied_torque(self) -> Array:
        """The actuator torque actually applied (7,), N·m, after the torque limits."""
        return self.data.actuator_force[:NJ].copy()

    @property
    def commanded_torque(self) -> Array:
        """The torque the actuators apply from now to the next step (7,), N·m, clamped."""
        return np.clip(self.data.ctrl[:NJ], -self._tau_limit, self._tau_limit)

    def sensor(self, name: str) -> Array:
        """The reading of the MuJoCo sensor ``name`` (a copy of its ``sensordata``).

        MuJoCo evaluates sensors, like contacts and :attr:`tool_position`, from the state
        a step starts from (then it integrates), so after :meth:`step` the reading is
        one physics step older than :attr:`q` and :attr:`qd`; after :meth:`reset` it is
        the reset state's. Force and torque sensors include the constraint (contact)
        forces of that step.

        Raises:
            SimulationError: the model has no sensor of that name.
        """
        return self.data.sensordata[self._sensor_slice(name)].copy()

    def has_sensor(self, name: str) -> bool:
        """True if the model has a MuJoCo sensor named ``name``."""
        try:
            self.model.sensor(name)
        except KeyError:
            return False
        return True

    def sensor_mean(self, name: str) -> Array:
        """The sensor ``name`` averaged over the physics steps of the last :meth:`step`.

        A contact's force lasts a few physics steps; sampled once a tick, its peak
        depends on where the samples fall. The average over the tick is what an
        integrating sensor sampled at the tick rate reads.
        """
        return self._sensor_mean[self._sensor_slice(name)].copy()

    def _sensor_slice(self, name: str) -> slice:
        sl = self._sensor_slices.get(name)
        if sl is None:  # looked up once per name (a recorder asks every tick)
            try:
                s = self.model.sensor(name)
            except KeyError:
                raise SimulationError(f"sensor: no sensor named {name!r} in the model") from None
            adr, dim = int(s.adr[0]), int(s.dim[0])
            sl = self._sensor_slices[name] = slice(adr, adr + dim)
        return sl

    def contact_force(self, geom: str) -> Array:
        """The total contact force on the geom ``geom``, world frame (3,), N.

        The sum over the active contacts that involve it (from ``mj_contactForce``), at the
        same instant as :meth:`sensor`. Zero when it touches nothing.

        Raises:
            SimulationError: the model has no geom of that name.
        """
        try:
            gid = self.model.geom(geom).id
        except KeyError:
            raise SimulationError(f"contact_force: no geom named {geom!r} in the model") from None
        total = np.zeros(3)
        f6 = np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.efc_address < 0 or gid not in (c.geom1, c.geom2):
                continue
            mujoco.mj_contactForce(self.model, self.data, i, f6)
            # The contact frame's rows are its axes, the normal first, from geom1 to geom2;
            # f6[:3] is the force geom1 exerts on geom2 in that frame.
            f = c.frame.reshape(3, 3).T @ f6[:3]
            total += f if c.geom2 == gid else -f
        return total

    def reset(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """Puts the arm at rest (or at ``qd``) at ``q``, time zero, no torque."""
        mujoco.mj_resetData(self.model, self.data)
        self._brake = None
        self.data.qpos[:NJ] = finite_array("q", q, (NJ,))
        if qd is not None:
            self.data.qvel[:NJ] = finite_array("qd", qd, (NJ,))
        mujoco.mj_forward(self.model, self.data)

    def set_torque(self, tau: ArrayLike) -> None:
        """Holds the joint torque command (7,), N·m, until the next call (zero-order hold).

        The actuators clamp it at the torque limits, as the amplifiers would.
        """
        self.data.ctrl[:NJ] = finite_array("tau", tau, (NJ,))

    @property
    def braked(self) -> bool:
        """True while the brakes hold the joints."""
        return self._brake is not None

    def engage_brake(self, stiffness: ArrayLike, damping: ArrayLike) -> None:
        """Locks every joint where it is now: a stiff spring-damper (7,) N·m/rad, N·m·s/rad.

        The motors are switched off (zero command) while the brakes hold.
        """
        k = finite_array("brake stiffness", stiffness, (NJ,))
        d = finite_array("brake damping", damping, (NJ,))
        if self._brake is None:
            self._brake = (self.q, k, d)
        else:
            self._brake = (self._brake[0], k, d)
        self.data.ctrl[:NJ] = 0.0

    def release_brake(self) -> None:
        """Frees the joints."""
        self._brake = None

    def step(self, n: int = 1) -> None:
        """Advances the physics by ``n`` steps.

        Raises:
            SimulationError: the state became non-finite.
        """
        model, data, step = self.model, self.data, mujoco.mj_step
        qvel, qpos, qfrc, sensordata = self._qvel, self._qpos, self._qfrc, self._sensordata
        drop, neg_vs = self._friction_drop, self._neg_stribeck_v
        sign, decay = self._sign, self._decay
        brake = self._brake
        # A scene without sensors (the catch's) has nothing to average.
        acc = np.zeros(self.model.nsensordata) if sensordata.size else None
        for _ in range(n):
            v = qvel  # a view: the velocity this physics step starts from
            # f = drop · sign(v) · (1 − exp(−|v|/v_s)), written into qfrc_applied through
            # scratch vectors: the same operations, in the same order, without temporaries.
            np.multiply(drop, np.sign(v, out=sign), out=sign)
            np.abs(v, out=decay)
            np.divide(decay, neg_vs, out=decay)
            np.exp(decay, out=decay)
            np.subtract(1.0, decay, out=decay)
            if brake is None:
                np.multiply(sign, decay, out=qfrc)
            else:
                q_lock, k, d = brake
                f, tmp = self._brake_f, self._brake_tmp
                np.multiply(sign, decay, out=f)
                # f + k·(q_lock − q) − d·v, in that order
                np.subtract(q_lock, qpos, out=tmp)
                np.multiply(k, tmp, out=tmp)
                np.add(f, tmp, out=f)
                np.multiply(d, v, out=tmp)
                np.subtract(f, tmp, out=qfrc)
                self._ctrl[:] = 0.0
            step(model, data)
            if acc is not None:
                acc += sensordata
        if acc is not None:
            self._sensor_mean = acc / max(n, 1)
        if not np.isfinite(data.qpos).all():
            raise SimulationError(f"simulation diverged at t = {data.time:.4f} s")
