"""The Servo Level's processes (seed §3, Figure 2), written once for every executor.

Each process reads common memory, computes one piece of eq. (7), and writes its output
buffer; the executor decides when it runs and when its output appears. The Nullspace
process publishes the projector P of eq. (6): applying it to the self-motion vector
needs the fresh q̇ (for its damping), so Execution does that last product.
"""

from __future__ import annotations

import functools
from collections.abc import Generator, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from jtservo import _kernels
from jtservo.exceptions import InvalidInputError
from jtservo.rcs.process import Await, CyclicProcess, Io
from jtservo.rcs.store import LocalStore, Record
from jtservo.robot import k1607
from jtservo.robot.model import nullspace_projector_of
from jtservo.servo import buffers as bufs
from jtservo.servo.command import Mode, ServoCommand
from jtservo.servo.exceptions import NonFiniteTorqueError
from jtservo.servo.gains import FREE_SPACE
from jtservo.servo.law import JacobianTransposeServo, WorldModel
from jtservo.servo.link import LinkEnd
from jtservo.servo.settings import ServoSettings

Array = NDArray[np.float64]

#: The output buffer of each world-modelling process (what "fresh output" refers to).
OUTPUT = {
    "forward_kinematics": "cartesian_feedback",
    "jacobian": "jacobian",
    "jacobian_tool": "jacobian_tool",
    "gravity": "gravity",
    "nullspace": "nullspace",
}


_STALE = {
    "forward_kinematics": "stale cartesian feedback",
    "jacobian": "stale jacobian",
    "jacobian_tool": "stale jacobian",
    "gravity": "stale gravity",
    "nullspace": "stale nullspace",
}


class RrcCommunications(CyclicProcess):
    """Sends the newest torque to the K-1607, then writes its raw feedback (seed §3).

    The wait for the reply is part of the cycle: the board is dedicated to the link, and
    run back to back the cycles follow the controller's ticks. With no reply in time the
    cycle ends without feedback, so everything downstream ages and Execution holds.
    """

    name = "rrc_communications"
    reads = ("torque",)
    writes = ("rrc_feedback",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings
        self.timeouts = 0

    def run(self, io: Io) -> Generator[Await, Any, None]:
        link: LinkEnd = io.device("serial_link")
        tq = io.read("torque")
        packet = link.send_command(
            io.now, tq.seq, tq["tau"], bool(tq["hold"]), tq.t_sample, int(tq["reset"])
        )
        reply = yield Await(lambda now: link.reply(packet, now), self.settings.reply_timeout_s)
        if reply is None:
            self.timeouts += 1
            return
        io.write(
            "rrc_feedback",
            t_sample=reply.t_sample,
            counts=reply["counts"],
            volts=reply["volts"],
            state=reply["state"],
        )


class JointFeedback(CyclicProcess):
    """Converts the raw feedback to joint angles and rates in SI units."""

    name = "joint_feedback"
    reads = ("rrc_feedback",)
    writes = ("joint_feedback",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings

    def setup(self) -> None:
        self.raw = self.settings.interface().raw

    def run(self, io: Io) -> None:
        fb = io.read("rrc_feedback")
        q, qd = self.raw.to_si(fb["counts"], fb["volts"])
        io.write("joint_feedback", t_sample=fb.t_sample, q=q, qd=qd, state=fb["state"])


class _Modelling(CyclicProcess):
    """A world-modelling process: the controller's own kinematic and dynamic model."""

    reads = ("joint_feedback",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings

    def setup(self) -> None:
        self.model = self.settings.model()
        self.model.cartesian(k1607.spec().ready_q)  # first calls are slow: not in a cycle
        self.run(_WarmIo(_ready_feedback()))  # and on arrays read from a record

    @staticmethod
    def feedback(io: Io) -> Record | None:
        """The joint feedback, or None before the first (a model of q = 0 is no model)."""
        jf = io.read("joint_feedback")
        return None if jf.empty else jf


class ForwardKinematics(_Modelling):
    """Cartesian feedback, seed eq. (2), and the elbow angle of eq. (8)."""

    name = "forward_kinematics"
    writes = ("cartesian_feedback",)

    def run(self, io: Io) -> None:
        if (jf := self.feedback(io)) is None:
            return
        q = jf["q"]
        p, R, _ = self.model.cartesian(q)
        p, R = p.copy(), R.copy()
        psi = self.model.elbow_angle_after_cartesian()
        io.write("cartesian_feedback", t_sample=jf.t_sample, p=p, R=R, elbow=psi, q=q)


class Jacobian(_Modelling):
    """The world Jacobian and the elbow-angle row."""

    name = "jacobian"
    writes = ("jacobian",)

    def run(self, io: Io) -> None:
        if (jf := self.feedback(io)) is None:
            return
        q = jf["q"]
        _, _, J = self.model.cartesian(q)
        _, row = self.model.elbow_after_cartesian()
        io.write("jacobian", t_sample=jf.t_sample, J=J, J_elbow=row, q=q)


class JacobianTool(_Modelling):
    """The end-effector Jacobian, active in place of the world one in tool mode (§3)."""

    name = "jacobian_tool"
    writes = ("jacobian_tool",)

    def run(self, io: Io) -> None:
        if (jf := self.feedback(io)) is None:
            return
        q = jf["q"]
        io.write("jacobian_tool", t_sample=jf.t_sample, J=self.model.jacobian_tool(q), q=q)


class Gravity(_Modelling):
    """τ_gravity from the controller's lumped-mass model."""

    name = "gravity"
    writes = ("gravity",)

    def run(self, io: Io) -> None:
        if (jf := self.feedback(io)) is None:
            return
        q = jf["q"]
        io.write("gravity", t_sample=jf.t_sample, tau=self.model.gravity_unchecked(q), q=q)


class Nullspace(CyclicProcess):
    """The projector I − J⁺J of eq. (6), from the newest active Jacobian."""

    name = "nullspace"
    reads = ("jacobian", "jacobian_tool")
    writes = ("nullspace",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings

    def setup(self) -> None:
        # Load the compiled projector now: its first call in a new OS process took 0.5
        # to 2.5 s, longer than the Job Assigner waits for a new mode's processes, which
        # then abandoned the first command and left the arm on its brakes.
        nullspace_projector_of(self.settings.model().jacobian(k1607.spec().ready_q))

    def run(self, io: Io) -> None:
        recs = [r for r in (io.read("jacobian"), io.read("jacobian_tool")) if not r.empty]
        if not recs:
            return
        rec = max(recs, key=lambda r: r.stamp)  # J_tool = D J_world: the same null space
        P = nullspace_projector_of(rec["J"])
        io.write("nullspace", t_sample=rec.t_sample, P=P, source_stamp=rec.stamp)


class JobAssigner(CyclicProcess):
    """Takes Servo commands, switches modes, and issues the Excmd every cycle (§3).

    A new mode activates the processes it needs (keeping the old ones on meanwhile) and
    starts only once each of them has written output after that activation; until then
    the old mode's last command is issued. Invalid commands are counted and ignored.
    """

    name = "job_assigner"
    reads = ("servo_command", "activation", "alive", *OUTPUT.values())
    writes = ("excmd", "activation", "ja_status")

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings
        self._cmd_seq = 0
        self._gains = bufs.GainsCache()  # a new goal with the same gains: not checked again
        self._target: ServoCommand | None = None
        self._issued: ServoCommand | None = None
        self._mode: Mode | None = None
        self._need: frozenset[str] = frozenset()
        self._pending: tuple[Mode, frozenset[str]] | None = None
        self._switches = 0
        self._rejected = 0
        self._abandoned = 0
        self._refused = 0
        self._pending_since = 0.0

    def _fresh(self, io: Io, need: frozenset[str]) -> bool:
        act = io.read("activation")
        if act.empty:
            return False
        for p in need:
            rec = io.read(OUTPUT[p])
            if rec.empty or not rec.written_after(act):
                return False
            # The Jacobian behind it (on the Nullspace process's clock, checked above).
            if p == "nullspace" and rec["source_stamp"] <= act.stamp:
                return False
        return True

    def run(self, io: Io) -> None:
        rec = io.read("servo_command")
        if rec.seq != self._cmd_seq:
            self._cmd_seq = rec.seq
            try:
                self._target = bufs.decode(rec, self._gains)
            except InvalidInputError:
                self._rejected += 1
            else:
                alive = bufs.alive_of(io)
                if alive is not None and not bufs.needed(self._target) <= alive:
                    self._refused += 1  # a mode whose processes are dead: keep the old one
                    self._target = self._issued
        tgt = self._target
        if tgt is not None:
            need = bufs.needed(tgt)
            if tgt.mode is self._mode and need == self._need:
                if self._pending is not None:  # back to the current mode mid-switch
                    io.write("activation", active=bufs.activation_mask(bufs.ALWAYS_ACTIVE | need))
                self._issued, self._pending = tgt, None  # same mode: follow the goal
            elif self._pending != (tgt.mode, need):
                self._pending, self._pending_since = (tgt.mode, need), io.now
                io.write(
                    "activation",
                    active=bufs.activation_mask(bufs.ALWAYS_ACTIVE | self._need | need),
                )
            elif io.now - self._pending_since > self.settings.max_switch_s:
                # A needed process never answered (it is dead): keep the old mode.
                self._abandoned += 1
                self._pending, self._target = None, self._issued
                io.write("activation", active=bufs.activation_mask(bufs.ALWAYS_ACTIVE | self._need))
            elif self._fresh(io, need):
                self._mode, self._need, self._pending = tgt.mode, need, None
                self._issued = tgt
                self._switches += 1
                io.write("activation", active=bufs.activation_mask(bufs.ALWAYS_ACTIVE | need))
        if self._issued is not None:
            io.write("excmd", **bufs.encode(self._issued), switch=self._switches)
        io.write(
            "ja_status",
            mode=-1 if self._mode is None else bufs.MODES.index(self._mode),
            pending=-1 if self._pending is None else bufs.MODES.index(self._pending[0]),
            rejected=self._rejected,
            abandoned=self._abandoned,
            refused=self._refused,
        )


class Execution(CyclicProcess):
    """Seed eq. (7) and its variants, with τ_fric and τ_jl computed inside (§3).

    It checks the age of everything it uses; stale inputs, an invalid Excmd or a
    non-finite result latch a fault and a hold request instead of a torque. A switch
    completed by the Job Assigner fades the step between the old and the new law's
    torque over ``switch_blend_s`` (bumpless transfer), so the torque does not jump.
    """

    name = "execution"
    reads = ("joint_feedback", "excmd", "alive", "reset", *OUTPUT.values())
    writes = ("torque",)

    def __init__(self, settings: ServoSettings) -> None:
        self.settings = settings
        self.fault = 0
        self._ex_key = b""
        self._gains = bufs.GainsCache()
        self._cmd: ServoCommand | None = None
        self._switch: int | None = None
        self._last_tau: Array | None = None
        self._offset: Array | None = None
        self._t_switch = 0.0
        self._alive_seq = 0  # the `alive` record's write count when last read (0: never)
        self._alive: frozenset[str] | None = None
        # The operator's reset (the `reset` record): the last request seen (written with
        # every torque: the controller lets go of its own hold when it grows, and the
        # operator numbers its next one after it) and the one being tried (a latched
        # fault cleared, for the checks of one cycle to say whether its cause is gone).
        self._reset_seq = 0
        self._reset_seen = 0
        self._reset_trying = 0

    def setup(self) -> None:
        self.servo = JacobianTransposeServo(self.settings.model(), self.settings.servo_params())
        self._limit = self.servo.params.torque_limit
        self._eye = np.eye(7)
        # Load the compiled kernels now, not in the first cycle (that takes ~0.1 s).
        q = k1607.spec().ready_q
        p, R = self.servo.model.pose(q)
        warm = ServoCommand(Mode.WORLD, FREE_SPACE, p, R)
        self.servo.cycle(q, np.zeros(7), warm)
        # And one whole cycle on values read back from common-memory records: their
        # arrays (read-only, from every store) are other types to the compiled
        # kernels, and the first cycle on them took 15 ms here, 20 to 150 ms on a busy
        # machine (the watchdog's own scale).
        store = _ready_feedback()
        store.write("excmd", {**bufs.encode(warm), "switch": 0}, 0.0, 0.0)
        io = _WarmIo(store)
        for model in (ForwardKinematics, Jacobian, Gravity, Nullspace):
            proc = model(self.settings)
            proc.setup()
            proc.run(io)
        self.run(io)
        self.fault, self._ex_key, self._cmd = 0, b"", None
        self._switch = self._last_tau = self._offset = None
        self._alive_seq, self._alive = 0, None
        self._reset_seq = self._reset_seen = self._reset_trying = 0
        self.servo.reset()

    def _hold(self, io: Io, code: int, t_sample: float) -> None:
        self.fault = self.fault or code
        self._reset_trying = 0  # a reset that finds a cause still there is refused
        io.write(
            "torque",
            t_sample=t_sample,
            tau=np.zeros(7),
            hold=1,
            fault=self.fault,
            mode=-1,
            reset=self._reset_seen,
        )

    def _new_reset(self, io: Io) -> int:
        """The operator's reset request if a new one came (requests count up), else 0."""
        seq = io.seq(bufs.RESET.name)
        if seq == self._reset_seq:
            return 0
        self._reset_seq = seq
        request = int(io.read(bufs.RESET.name)["request"])
        if request <= self._reset_seen:
            return 0
        self._reset_seen = request
        return request

    def run(self, io: Io) -> None:
        jf, ex = io.read("joint_feedback"), io.read("excmd")
        if ex.empty or jf.empty:
            return  # nothing commanded yet: no torque, so the brakes stay on
        now, s = io.now, self.settings
        reset = self._new_reset(io)  # (one while nothing is latched is spent for nothing)
        if self.fault:
            if not reset:
                return self._hold(io, self.fault, jf.t_sample)
            # Try it: the checks below latch the fault again if its cause is still there.
            self.fault, self._reset_trying = 0, reset
        key = ex.content()
        if key != self._ex_key:  # the Job Assigner reissues the same Excmd every cycle
            self._ex_key = key
            try:
                self._cmd = bufs.decode(ex, self._gains)
            except InvalidInputError:
                return self._hold(io, bufs.FAULTS.index("invalid excmd"), jf.t_sample)
        cmd = self._cmd
        assert cmd is not None
        if ex.age(now, io.clock) > s.max_excmd_age_s:
            return self._hold(io, bufs.FAULTS.index("stale excmd"), jf.t_sample)
        if jf.sample_age(now, io.clock) > s.max_feedback_age_s:
            return self._hold(io, bufs.FAULTS.index("stale joint feedback"), jf.t_sample)
        need = bufs.needed(cmd)
        alive_seq = io.seq(bufs.ALIVE.name)  # read again only when a node rewrote it
        if alive_seq != self._alive_seq:
            self._alive_seq, self._alive = alive_seq, bufs.alive_of(io)
        alive = self._alive
        if alive is not None and not need <= alive:  # a needed process is gone: hold now
            return self._hold(io, bufs.FAULTS.index(bufs.Fault.LOST_PROCESS), jf.t_sample)
        recs: dict[str, Any] = {}
        for p in need:
            rec = io.read(OUTPUT[p])
            limit = s.max_kinematics_age_s if p == "forward_kinematics" else s.max_model_age_s
            age = (
                rec.sample_age(now, io.clock)
                if p == "forward_kinematics"
                else rec.age(now, io.clock)
            )
            if not age <= limit:
                return self._hold(io, bufs.FAULTS.index(_STALE[p]), jf.t_sample)
            recs[p] = rec
        q, qd = jf["q"], jf["qd"]
        t_sample = jf.t_sample
        p_tool, R_tool, psi = np.zeros(3), self._eye[:3, :3], 0.0
        if "forward_kinematics" in recs:
            fk = recs["forward_kinematics"]
            p_tool, R_tool, psi = fk["p"], fk["R"], float(fk["elbow"])
            t_sample = fk.t_sample  # the Cartesian error is as old as this feedback
        J, row, J_tool = np.zeros((6, 7)), None, None
        if "jacobian" in recs:
            J, row = recs["jacobian"]["J"], recs["jacobian"]["J_elbow"]
        if "jacobian_tool" in recs:
            J_tool = recs["jacobian_tool"]["J"]
        P = recs["nullspace"]["P"] if "nullspace" in recs else self._eye
        g = recs["gravity"]["tau"]
        wm = WorldModel(q, p_tool, R_tool, J, g, P, psi, row, J_tool)
        try:
            out = self.servo.execute(q, qd, wm, cmd)
        except NonFiniteTorqueError:
            return self._hold(io, bufs.FAULTS.index("non-finite torque"), t_sample)
        terms = out.terms
        raw = terms[_kernels.RAW]
        # Any switch the Job Assigner completed (a new mode, or new processes within one,
        # such as joint gains that now need J) fades from the last torque sent.
        switch = int(ex["switch"])
        if self._switch is not None and switch != self._switch and self._last_tau is not None:
            self._offset, self._t_switch = self._last_tau - raw, now  # bumpless transfer
        self._switch = switch
        if self._reset_trying:  # resumed: from the float-mode torque (gravity alone)
            self._reset_trying = 0
            self._offset, self._t_switch = g - raw, now
        if self._offset is not None:
            w = 1.0 - (now - self._t_switch) / s.switch_blend_s if s.switch_blend_s > 0 else 0.0
            if w <= 0.0:
                self._offset = None
            else:
                raw = raw + w * self._offset
                terms[_kernels.TAU] = np.minimum(np.maximum(raw, -self._limit), self._limit)
        tau = terms[_kernels.TAU].copy()
        self._last_tau = tau
        io.write(
            "torque",
            t_sample=t_sample,
            tau=tau,
            terms=terms,
            gravity=g,
            mode=bufs.MODES.index(cmd.mode),
            hold=0,
            fault=0,
            reset=self._reset_seen,
        )


class _WarmIo:
    """A private common memory for a warm-up cycle in ``setup`` (never the system's)."""

    now = 0.0

    def __init__(self, store: LocalStore) -> None:
        self._store = store
        self.clock = store.clock

    def read(self, name: str) -> Record:
        return self._store.read(name)

    def seq(self, name: str) -> int:
        return self._store.seq(name)

    def write(self, name: str, t_sample: float = float("nan"), **values: Any) -> None:
        self._store.write(name, values, 0.0, t_sample)

    def device(self, name: str) -> Any:
        raise RuntimeError(f"no device '{name}' in a warm-up cycle")


@functools.cache
def warm_up() -> None:
    """Loads the servo's compiled kernels into this OS process (from numba's cache, or
    compiled the first time): about 0.4 s, once per process, which the first Execution
    set up would otherwise spend inside the first episode (a pool worker calls it
    before its first). Once per process: later calls return at once."""
    Execution(ServoSettings()).setup()


def _ready_feedback() -> LocalStore:
    """A private common memory holding joint feedback at the ready pose, at rest."""
    store = LocalStore(bufs.SCHEMAS)
    q = np.asarray(k1607.spec().ready_q, dtype=float)
    store.write("joint_feedback", {"q": q, "qd": np.zeros(7), "state": 1}, 0.0, 0.0)
    return store


FACTORIES: Mapping[str, type[CyclicProcess]] = {
    c.name: c
    for c in (
        RrcCommunications,
        JointFeedback,
        Execution,
        JobAssigner,
        ForwardKinematics,
        Gravity,
        Nullspace,
        Jacobian,
        JacobianTool,
    )
}
assert tuple(sorted(FACTORIES)) == tuple(sorted(bufs.PROCESSES))
