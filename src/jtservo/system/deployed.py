"""The real-time system spread over a deployment's nodes, driven by the operator.

:class:`DeployedSystem` offers what :class:`~jtservo.system.realtime.RealtimeSystem`
does (the :class:`~jtservo.system.interface.System` interface, the report, the plant's
log, the merged trace), so every real-time episode runs on a deployment unchanged. This
process is the operator: a node of its own with its own Zenoh session, which writes the
operator's commands and reads the status records over Zenoh, starts the deployment's
``host = "here"`` nodes as OS processes (``python -m jtservo node``), waits for the
others (started by ``jtservo node`` on their hosts), and drives them through their
control queries (:mod:`jtservo.system.node`).

One clock for the run: each node runs on its own clock (hosts do not share one), so
after the start the operator measures each node's offset from its own clock, from the
round trip of a ``clock`` query (the least of several; its error is at most half that
round trip, reported), and puts every node's trace, log and record on the plant node's
clock. The processes themselves never compare clocks (:mod:`jtservo.rcs.network`).

A node that dies is seen at once by its liveliness token; the servo's processes hold at
once if it ran one they need (the ``alive`` record). :meth:`DeployedSystem.run` lets the
hold reach the record, then raises :class:`NodeLostError`; :meth:`DeployedSystem.stop`
gathers what the surviving nodes kept.
"""

from __future__ import annotations

import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import AbstractContextManager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from jtservo.primitive.runner import Operator
from jtservo.rcs.clock import NS, Clock
from jtservo.rcs.config import to_ns
from jtservo.rcs.exceptions import ProcessFailedError, RcsError, StartTimeoutError
from jtservo.rcs.network import (
    Credentials,
    Liveliness,
    ZenohStore,
    control_key,
    event_key,
    node_token_key,
    operator_key,
    session_id,
)
from jtservo.rcs.store import LocalStore, Record
from jtservo.rcs.supervisor import Failure, failed
from jtservo.rcs.trace import WRITE, Trace
from jtservo.record.system import store_recording
from jtservo.robot.spec import ArmSpec
from jtservo.servo import buffers as bufs
from jtservo.servo.command import ServoCommand
from jtservo.sim.board import BallRolls
from jtservo.sim.plant import Scene
from jtservo.system import security
from jtservo.system.config import SystemConfig
from jtservo.system.deployment import OPERATOR, PLANT, Deployment
from jtservo.system.node import RunSpec
from jtservo.system.realtime import PlantSpec, Referee, realtime_report, servo_last_word
from jtservo.system.remote import RELAYED, RemoteRelay
from jtservo.system.ros2 import GoalSubscriber


class NodeLostError(ProcessFailedError):
    """A node of the deployment died or failed during the run."""


#: How long a lost node's hold is left to reach the record before the run stops, s.
HOLD_GRACE_S = 0.5
#: Clock queries per node for its offset (the one with the least round trip is kept).
CLOCK_PINGS = 7


class DeployedSystem:
    """Every processor as an OS process on the nodes of a deployment, the plant in real
    time on one of them.

    Args:
        config: the system config.
        deployment: the nodes and their boards (checked against ``config``).
        arm: the "real" arm (default: the nominal K-1607).
        start_method: how each node's boards start.
        record_dir: where the nodes' record files are put after the stop, a file per
            board (``<node>.<board>.mcap``), and the operator's own.
        scene, start_q, rolls, referee: as for
            :class:`~jtservo.system.realtime.RealtimeSystem`.
        listen: endpoints the operator's session listens on (a remote node can connect).
        node_log_dir: where the output of the nodes started here goes (default: beside
            the records, or a temporary folder).
        start_timeout_s: how long nodes may take to appear and to set up.
        credentials_dir: where the run's credentials are (made there if missing: a file
            per node, one for the operator); None: a private temporary folder.
        viewer: show the arm in MuJoCo's viewer, from the plant's process (on the
            servo node's host).

    Raises:
        ConfigError: the deployment cannot run the config, or the config runs the
            vision and the scene has no board.
    """

    def __init__(
        self,
        config: SystemConfig,
        deployment: Deployment,
        arm: ArmSpec | None = None,
        start_method: str = "spawn",
        record_dir: str | Path | None = None,
        scene: Scene | None = None,
        start_q: tuple[float, ...] | None = None,
        rolls: BallRolls | None = None,
        referee: Referee | None = None,
        listen: tuple[str, ...] = (),
        node_log_dir: str | Path | None = None,
        start_timeout_s: float = 120.0,
        credentials_dir: str | Path | None = None,
        viewer: bool = False,
    ) -> None:
        deployment.check(config)
        self.config = config
        self.deployment = deployment
        plant = PlantSpec.of(config, arm, scene, start_q, rolls, referee, viewer)
        self.spec = RunSpec(config, plant, record_dir is not None, start_method, start_timeout_s)
        self.record_dir = None if record_dir is None else Path(record_dir)
        self.listen = tuple(listen)
        self.flows = deployment.flows(config)
        self.node_of = deployment.node_of(config)
        self.start_timeout_s = start_timeout_s
        self.node_log_dir = Path(node_log_dir) if node_log_dir is not None else None
        self.credentials_dir = Path(credentials_dir) if credentials_dir is not None else None
        self.credentials: dict[str, Path] = {}
        self._own_credentials: str | None = None
        self.session: zenoh.Session | None = None
        self.store: ZenohStore | None = None
        self.clock: Clock | None = None
        self.liveliness: Liveliness | None = None
        self.started: dict[str, subprocess.Popen[bytes]] = {}
        self.prepared: dict[str, dict[str, Any]] = {}
        self.offsets_ns: dict[str, int] = {}
        self.offset_error_ns: dict[str, int] = {}
        self.node_results: dict[str, dict[str, Any]] = {}
        self.results: dict[str, Any] = {}
        self.final: dict[str, Any] = {}
        self.lost: list[dict[str, Any]] = []
        self.alive_at_stop: dict[str, str] = {}
        #: Nodes seen again after they were lost (a link restored), with the time.
        self.restored: list[dict[str, Any]] = []
        self.failures: list[ProcessFailedError] = []
        #: When the stop was asked, s on the run's clock (what the plant log ends after).
        self.stop_requested_s: float | None = None
        self.running = False
        self._token: Any = None
        self._nodes_seen: set[str] = set()
        self._lock = threading.Lock()
        self._watch: Any = None
        self._events: list[Any] = []
        self._trace = Trace()
        self._write_lock = threading.Lock()  # the episode and the goals write commands
        self._recording: AbstractContextManager[None] | None = None
        #: Where the operator listens, while the system runs: ``/jtservo/goal``, and the
        #: remote operators' commands; what became of them, after the stop.
        self.goals: GoalSubscriber | None = None
        self.relay: RemoteRelay | None = None
        self.goal_summary: dict[str, Any] | None = None
        self.remote_summary: dict[str, int] | None = None

    # -- start ---------------------------------------------------------------------------

    def __enter__(self) -> DeployedSystem:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.running:
            self.stop()

    @property
    def names(self) -> tuple[str, ...]:
        """The deployment's nodes."""
        return tuple(n.name for n in self.deployment.nodes)

    def start(self, lead_s: float = 0.3) -> None:
        """Starts the nodes here, waits for all, has each set up its boards, then starts
        them together ``lead_s`` from now and measures each node's clock offset.

        Raises:
            StartTimeoutError: a node did not appear or set up in time.
            ProcessFailedError: a node failed while setting up.
        """
        system = self.deployment.system
        if self.credentials_dir is None:
            self._own_credentials = tempfile.mkdtemp(prefix="jtservo-credentials-")
            self.credentials_dir = Path(self._own_credentials)
        self.credentials = security.credentials_in(self.deployment, self.credentials_dir)
        endpoints = self.deployment.operator_endpoints(self.listen)
        if self.listen:  # a remote operator's commands are relayed to the nodes
            endpoints = replace(endpoints, mode="router")
        self.session = endpoints.open(
            credentials=Credentials.load(self.credentials[OPERATOR]),
            access_control=security.access_control(self.deployment, OPERATOR),
            zid=session_id(system, OPERATOR),
        )
        self._token = self.session.liveliness().declare_token(operator_key(system))
        self._watch = self.session.liveliness().declare_subscriber(
            node_token_key(system, "*"), self._on_node, history=True
        )
        self._events = [
            self.session.declare_subscriber(event_key(system, n), self._on_event)
            for n in self.names
        ]
        try:
            self._launch()
            self._wait_nodes()
            flows = self.flows[OPERATOR]
            self.store = ZenohStore(
                LocalStore(self.config.schemas()),
                self.session,
                system,
                flows.exports,
                flows.imports,
            )
            self.liveliness = Liveliness(self.session, system)
            replies = self._ask_all("prepare", self.spec, self.start_timeout_s)
            self.prepared = replies
            self.store.wait_matched(10.0)  # the operator's commands have their readers
            self._ask_all("start", lead_s, 10.0)
            self.clock = Clock(time.monotonic_ns() + to_ns(lead_s))
            self.store.clock = self.clock.domain
            self.store.timer = self.clock
            self.running = True
            if self.record_dir is not None:  # the operator's own writes (its commands)
                self.record_dir.mkdir(parents=True, exist_ok=True)
                path = self.record_dir / f"{OPERATOR}.{OPERATOR}.mcap"
                self._recording = store_recording(self.store, path)
                self._recording.__enter__()
            self._measure_offsets()
            if self.listen:  # where a remote operator or a ROS 2 node may connect
                schemas = {n: self.store.schema(n) for n in RELAYED}
                self.relay = RemoteRelay(self.session, system, schemas, self.write)
                self.goals = GoalSubscriber(self.session, Operator(self))
        except BaseException:
            self._shutdown()
            raise

    def _launch(self) -> None:
        """Starts this host's nodes (``host = "here"``) as OS processes."""
        src = self.deployment.source
        where = self.deployment.name if src.startswith("preset '") else src
        log_dir = self.node_log_dir or self.record_dir
        for n in self.deployment.nodes:
            if n.host != "here":
                continue
            cmd = [
                sys.executable,
                "-m",
                "jtservo",
                "node",
                "--deployment",
                where,
                "--node",
                n.name,
                "--credentials",
                str(self.credentials[n.name]),
                "--idle-timeout",
                str(self.start_timeout_s),
            ]
            out = None
            if log_dir is not None:
                Path(log_dir).mkdir(parents=True, exist_ok=True)
                out = open(Path(log_dir) / f"{n.name}.log", "wb")
            self.started[n.name] = subprocess.Popen(
                cmd,
                stdout=out or subprocess.DEVNULL,
                stderr=subprocess.STDOUT if out else subprocess.DEVNULL,
                start_new_session=True,  # Ctrl-C reaches the operator, which stops them in order
            )
            if out is not None:
                out.close()

    def _on_node(self, sample: zenoh.Sample) -> None:
        node = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if self.running and any(x["node"] == node for x in self.lost):
                    self.restored.append({"node": node, "t_s": self.now})
                self._nodes_seen.add(node)
            else:
                self._nodes_seen.discard(node)
                if self.running:
                    self.lost.append({"node": node, "t_s": self.now, "why": "its token went"})

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            exc = pickle.loads(sample.payload.to_bytes())
        except Exception:
            exc = ProcessFailedError("?", "a malformed failure event")
        with self._lock:
            self.failures.append(exc)
            if self.running:
                self.lost.append(
                    {
                        "node": exc.who.split("/")[0],
                        "t_s": self.now,
                        "why": str(exc.message or exc.error_type or "failed"),
                    }
                )

    def _wait_nodes(self) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            with self._lock:
                missing = [n for n in self.names if n not in self._nodes_seen]
            if not missing:
                return
            for name, proc in self.started.items():
                if proc.poll() is not None:
                    raise failed(
                        name, f"the node exited with code {proc.returncode} before it was up"
                    )
            if time.monotonic() > deadline:
                raise StartTimeoutError(
                    f"nodes {missing} did not appear within {self.start_timeout_s} s "
                    "(start the remote ones with `jtservo node --deployment ... --node NAME`)"
                )
            time.sleep(0.02)

    def _ask_all(
        self, op: str, arg: Any, timeout_s: float, nodes: tuple[str, ...] | None = None
    ) -> dict[str, Any]:
        """Asks every node (at once) and gathers the answers.

        Raises:
            ProcessFailedError: a node answered with an error, or did not answer.
        """
        assert self.session is not None
        system = self.deployment.system
        payload = pickle.dumps((op, arg))
        pending = {
            n: self.session.get(control_key(system, n), payload=payload, timeout=timeout_s)
            for n in (nodes or self.names)
        }
        out: dict[str, Any] = {}
        error: ProcessFailedError | None = None
        for n, replies in pending.items():
            answer = None
            for r in replies:
                if r.ok is not None:
                    answer = pickle.loads(r.ok.payload.to_bytes())
            if answer is None:
                error = error or failed(n, f"no answer to '{op}' within {timeout_s} s")
                continue
            status, value = answer
            if status == "ok":
                out[n] = value
            else:
                assert isinstance(value, Failure)
                error = error or failed(n, value)
        if error is not None:
            raise error
        return out

    def _ask(self, node: str, op: str, arg: Any = None, timeout_s: float = 5.0) -> Any:
        return self._ask_all(op, arg, timeout_s, (node,))[node]

    def _measure_offsets(self) -> None:
        """Each node's clock minus the operator's, ns, from clock queries (NTP-style:
        the reading is taken at the middle of the round trip)."""
        assert self.clock is not None
        for n in self.names:
            best: tuple[int, int] | None = None
            for _ in range(CLOCK_PINGS):
                t0 = self.clock.ns()
                reading = int(self._ask(n, "clock"))
                t1 = self.clock.ns()
                rtt = t1 - t0
                if best is None or rtt < best[0]:
                    best = (rtt, reading - (t0 + t1) // 2)
            assert best is not None
            self.offset_error_ns[n], self.offsets_ns[n] = best[0] // 2, best[1]

    # -- the System interface ------------------------------------------------------------

    @property
    def now(self) -> float:
        """The operator's clock, s since its start."""
        if self.clock is None:
            raise RcsError("the system has not started")
        return self.clock.now()

    def read(self, name: str) -> Record:
        """The latest value of a record, as it reached the operator."""
        if self.store is None:
            raise RcsError("the system is not running")
        return self.store.read(name)

    def write(self, name: str, values: dict[str, Any]) -> None:
        """Writes an operator record (a command), traced."""
        if self.store is None:
            raise RcsError("the system is not running")
        with self._write_lock:
            now = self.now
            seq = self.store.write(name, values, now)
            self._trace.add(to_ns(now), WRITE, name, seq)

    def command(self, cmd: ServoCommand) -> None:
        """Sends a Servo command to the Job Assigner."""
        self.write("servo_command", bufs.encode(cmd))

    def alive(self) -> dict[str, str]:
        """The processes alive now, each with its node (from their liveliness tokens)."""
        return dict(self.liveliness.alive) if self.liveliness is not None else {}

    def run(self, duration: float) -> None:
        """Lets the system run; a lost node raises :class:`NodeLostError` after the hold
        it causes had :data:`HOLD_GRACE_S` to reach the record."""
        end = time.monotonic() + duration
        while (left := end - time.monotonic()) > 0:
            time.sleep(min(left, 0.05))
            with self._lock:
                lost = list(self.lost)
            if lost:
                time.sleep(HOLD_GRACE_S)
                first = lost[0]
                raise NodeLostError(first["node"], f"lost at {first['t_s']:.3f} s: {first['why']}")

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """Stops every node, the plant last: the controller sets the brakes first."""
        if self.running:
            self.stop(brake=True)

    def kill_node(self, name: str) -> None:
        """SIGKILLs a node started here (failure injection: its host loses power)."""
        self.started[name].kill()

    def pause_node(self, name: str, duration_s: float) -> None:
        """SIGSTOPs a node started here (and its boards) for ``duration_s``, then resumes
        it (a host that stalls)."""
        pids = [self.started[name].pid, *self.prepared.get(name, {}).get("pids", {}).values()]
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        time.sleep(duration_s)
        for pid in pids:
            os.kill(pid, signal.SIGCONT)

    def cut_link(self, name: str, duration_s: float) -> None:
        """Has a node close its Zenoh session for ``duration_s`` and open it again (its
        link cut and restored; its boards run on, on its shared memory)."""
        self._ask(name, "cut", duration_s)

    def kill_board(self, name: str) -> None:
        """SIGKILLs one board's OS process on its node."""
        self._ask(self.node_of[name], "kill", name)

    # -- stop ----------------------------------------------------------------------------

    def stop(self, brake: bool = False) -> dict[str, Any]:
        """Stops every node that is still up and gathers what each kept, on one clock.
        With ``brake`` (a lost node, an interrupt) the plant's node stops its processors
        first and the plant once the controller has set the brakes."""
        if self.store is not None:
            self.final = servo_last_word(self.store)
        if self.clock is not None:  # on the run's clock (the plant node's)
            self.stop_requested_s = self.now + self._shift_ns(OPERATOR) / NS
        self.alive_at_stop = self.alive()  # what the operator saw alive, at the end
        self._close_listeners()
        self.running = False
        if self._recording is not None:
            self._recording.__exit__(None, None, None)
            self._recording = None
        with self._lock:
            up = tuple(n for n in self.names if n in self._nodes_seen)
        try:
            answers: dict[str, Any] = {}
            for n in up:
                try:
                    answers.update(self._ask_all("stop", brake, 30.0, (n,)))
                except ProcessFailedError as exc:
                    self.failures.append(exc)
            self.node_results = answers
            self._gather()
        finally:
            self._shutdown()
        return self.results

    def _shift_ns(self, node: str) -> int:
        """What puts a node's times on the plant node's clock, ns."""
        ref = self.node_of[PLANT]
        if node == OPERATOR:
            return self.offsets_ns.get(ref, 0)
        return self.offsets_ns.get(ref, 0) - self.offsets_ns.get(node, 0)

    def _gather(self) -> None:
        results: dict[str, Any] = {}
        for node, ans in self.node_results.items():
            shift = self._shift_ns(node)
            for child, r in ans["results"].items():
                r = dict(r)
                r["trace"] = _shifted(r["trace"], shift)
                if "log" in r:
                    log = r["log"]
                    r["log"] = {
                        **log,
                        **{k: np.asarray(log[k]) + shift / NS for k in ("t", "t_run") if k in log},
                    }
                r["node"] = node
                results[child] = r
            if ans.get("error") is not None:
                self.failures.append(ans["error"])
            if self.record_dir is not None:
                self.record_dir.mkdir(parents=True, exist_ok=True)
                for fname, data in ans["files"].items():
                    (self.record_dir / f"{node}.{fname}").write_bytes(data)
        self.results = results

    def _close_listeners(self) -> None:
        """Stops taking goals and remote commands, and keeps what became of them."""
        if self.goals is not None:
            self.goals.close()
            self.goal_summary = self.goals.log.summary()
            self.goals = None
        if self.relay is not None:
            self.relay.close()
            self.remote_summary = self.relay.summary()
            self.relay = None

    def _shutdown(self) -> None:
        """Closes the operator's session and reaps the nodes started here."""
        self._close_listeners()
        if self.store is not None:
            self.store.close()
            self.store = None
        if self.liveliness is not None:
            self.liveliness.close()
            self.liveliness = None
        if self.session is not None:
            if self._token is not None:
                self._token.undeclare()
            self.session.close()
            self.session = None
        for proc in self.started.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        if self._own_credentials is not None:
            shutil.rmtree(self._own_credentials, ignore_errors=True)
            self._own_credentials = None

    # -- what the run gives ---------------------------------------------------------------

    @property
    def trace(self) -> Trace:
        """Every node's trace events on the plant node's clock, merged (after the stop)."""
        out = Trace()
        out.merge(_shifted(self._trace, self._shift_ns(OPERATOR)))
        for r in self.results.values():
            out.merge(r["trace"])
        return out

    def shifts_ns(self) -> dict[str, int]:
        """Per node (and the operator), what puts its times on the run's clock, ns."""
        return {n: self._shift_ns(n) for n in (*self.names, OPERATOR)}

    def plant_log(self) -> dict[str, np.ndarray]:
        """The plant's truth at every tick: t, q, tool, tau, braked."""
        return self.results[PLANT]["log"]

    def report(self, since_s: float = 0.0) -> dict[str, Any]:
        """The real-time report (:func:`~jtservo.system.realtime.realtime_report`), with
        the transport, the nodes, each link's latency and the clock offsets."""
        out = realtime_report(self.config, self.results, self.trace, self.final, since_s)
        nodes = []
        for n in self.names:
            ans = self.node_results.get(n, {})
            prep = self.prepared.get(n, {})
            nodes.append(
                {
                    "name": n,
                    "pid": ans.get("pid", prep.get("pid")),
                    "boards": list(ans.get("boards", prep.get("boards", []))),
                    "exports": prep.get("exports", []),
                    "clock_offset_ms": self.offsets_ns.get(n, 0) / 1e6,
                    "clock_offset_error_ms": self.offset_error_ns.get(n, 0) / 1e6,
                    "cpu_s": ans.get("cpu_s"),
                    "stopped": n in self.node_results,
                }
            )
        links = {
            f"{b} → {n}": stats
            for n, ans in self.node_results.items()
            for b, stats in ans.get("links", {}).items()
        }
        return {
            **out,
            "transport": "zenoh",
            "deployment": self.deployment.name,
            "nodes": nodes,
            "links": links,
            "lost_nodes": list(self.lost),
            "restored_nodes": list(self.restored),
            "alive_at_stop": dict(sorted(self.alive_at_stop.items())),
            "failures": [f"{e.who}: {e.message or e.error_type or 'died'}" for e in self.failures],
            **({"ros2_goals": self.goal_summary} if self.goal_summary is not None else {}),
            **({"remote_commands": self.remote_summary} if self.remote_summary is not None else {}),
        }


def _shifted(trace: Trace, shift_ns: int) -> Trace:
    """A copy of ``trace`` with every time moved by ``shift_ns``."""
    if shift_ns == 0:
        return trace
    out = Trace(
        [
            (t + shift_ns, k, n, s, ts + shift_ns if ts >= 0 else ts)
            for t, k, n, s, ts in trace.events
        ],
        dict(trace.processor),
    )
    for k, v in trace.host_ns.items():
        out.host_ns[k].extend(v)
    return out


__all__ = ["DeployedSystem", "NodeLostError"]
