"""One node of a deployment: its boards as OS processes on the node's shared memory,
bridged to the other nodes over Zenoh, under the operator's control.

A node is started by ``jtservo run --deployment`` (its ``host = "here"`` nodes) or by
``jtservo node`` on another host; either way it is this loop. It opens its Zenoh
session, declares a liveliness token for itself, and answers the operator's queries on
``jtservo/<system>/node/<name>/control``:

``prepare`` (a :class:`RunSpec`)
    makes the node's shared memory and its :class:`~jtservo.rcs.network.ZenohStore`
    bridge (the records it exports and imports), spawns its boards (and the plant if it
    has it) and waits until each is set up; then a liveliness token per process;
``start`` (the lead, s)
    releases the boards on the node's own clock, ``lead`` from when the start arrives
    (hosts do not share a clock; the operator measures each node's offset afterwards
    with ``clock`` queries);
``clock``
    the node's clock now, ns;
``kill`` (a board)
    SIGKILLs one of its boards (failure injection);
``cut`` (s)
    closes the node's session for that long, then opens it again (a link cut and
    restored: the boards run on, on the node's shared memory);
``stop``
    stops the boards and answers with their results (traces, statistics, the plant's
    log) and the node's record files, then the node exits.

While running it watches its boards: a board that fails takes the node's processes down
(their tokens go with them, which every other node sees at once), and the failure, with
its type, is published on ``jtservo/<system>/node/<name>/event``. If the operator's token
goes, the node stops its boards (the arm's watchdog then sets the brakes) and exits.

The node's session authenticates (its credentials file) and applies the deployment's
access-control list (:mod:`jtservo.system.security`): only the operator may query it,
and each peer may write only what it owns. The payloads are pickles, which only
authenticated peers (the operator, for the control key) can send.
"""

from __future__ import annotations

import os
import pickle
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import zenoh

from jtservo.rcs.clock import NS
from jtservo.rcs.config import to_ns
from jtservo.rcs.exceptions import ConfigError, ProcessFailedError, RcsError
from jtservo.rcs.network import (
    Credentials,
    Liveliness,
    ZenohStore,
    control_key,
    declare_alive,
    event_key,
    node_token_key,
    operator_key,
    session_id,
    undeclare_all,
)
from jtservo.rcs.realtime import RealtimeExecutor
from jtservo.rcs.store import SharedMemoryTransport, SharedStore
from jtservo.rcs.supervisor import Failure, PipeSupervisor
from jtservo.servo import buffers as bufs
from jtservo.sim.scenes import has_force_sensor
from jtservo.system.config import SystemConfig
from jtservo.system.deployment import PLANT, Deployment, Flows
from jtservo.system.realtime import PlantSpec, SystemFactory, brake_wait_s, plant_main
from jtservo.system.ros2 import Ros2Publisher, ros_node_name, topics_of
from jtservo.system.security import access_control, check_within


@dataclass(frozen=True)
class RunSpec:
    """What a run asks of every node (picklable).

    Attributes:
        config: the system config.
        plant: the plant's spec (used by the node that runs it).
        record: whether each board records its common-memory writes.
        start_method: how the boards' OS processes start.
        start_timeout_s: how long the boards may take to set up.
    """

    config: SystemConfig
    plant: PlantSpec
    record: bool = True
    start_method: str = "spawn"
    start_timeout_s: float = 120.0


class Node:
    """One node's life (see the module).

    Args:
        deployment: the deployment.
        name: this node's name in it.
        credentials: the node's credentials (its user must be its name); None only for
            tests of an open network.
        idle_timeout_s: how long it waits for a run before it exits.

    Raises:
        ConfigError: the credentials are another node's.
    """

    def __init__(
        self,
        deployment: Deployment,
        name: str,
        credentials: Credentials | None,
        idle_timeout_s: float = 600.0,
    ) -> None:
        if credentials is not None and credentials.user != name:
            raise ConfigError("credentials", f"user '{credentials.user}'", f"node '{name}'s own")
        self.credentials = credentials
        self.acl = access_control(deployment, name) if credentials is not None else None
        self.deployment = deployment
        self.entry = deployment.node(name)
        self.name = name
        self.system = deployment.system
        self.idle_timeout_s = idle_timeout_s
        self.executor: RealtimeExecutor | None = None
        self.store: SharedStore | None = None
        self.bridge: ZenohStore | None = None
        self.boards: tuple[str, ...] = ()
        self.record_dir: str | None = None
        self.failure: ProcessFailedError | None = None
        self._tokens: dict[str, Any] = {}
        self._liveliness: Liveliness | None = None
        self._alive_lock = threading.Lock()
        self._operator_gone = threading.Event()
        self._idle_until = 0.0
        self._running = False
        self.session: zenoh.Session | None = None
        self.queries: Any = None
        self.events: Any = None
        self._net: list[Any] = []
        self._flows: Flows | None = None
        self._processes: tuple[str, ...] = ()
        self.ros2: Ros2Publisher | None = None
        self._force_sensor = False  # the plant's scene has the force/torque sensor
        self._brake_wait_s = 0.0

    # -- the loop ------------------------------------------------------------------------

    def serve(self) -> int:
        """Serves one run; returns the exit status (0: stopped as asked)."""
        self._open()
        try:
            return self._loop()
        finally:
            if self.executor is not None and self.executor.state.value in ("running", "ready"):
                self.executor.teardown()
            self._close()
            self._free()

    def _open(self) -> None:
        """The node's network side: its session, its token, its control and events, and
        (once prepared) its bridge and its processes' tokens."""
        session = self.session = self.deployment.endpoints(self.name).open(
            credentials=self.credentials,
            access_control=self.acl,
            zid=session_id(self.system, self.name),
        )
        self._net = [
            session.liveliness().declare_token(node_token_key(self.system, self.name)),
            session.liveliness().declare_subscriber(operator_key(self.system), self._on_operator),
        ]
        self.events = session.declare_publisher(event_key(self.system, self.name))
        self.queries = session.declare_queryable(control_key(self.system, self.name))
        if self.store is not None and self._flows is not None:
            f = self._flows
            self.bridge = ZenohStore(self.store, session, self.system, f.exports, f.imports)
            if self.executor is not None and self.executor.clock is not None:
                self.bridge.clock, self.bridge.timer = (
                    self.executor.clock.domain,
                    self.executor.clock,
                )
            if self._running:
                self._tokens = declare_alive(session, self.system, self.name, self._processes)
            self._liveliness = Liveliness(session, self.system, self._write_alive)
            self._publish_ros2(session, f)

    def _publish_ros2(self, session: zenoh.Session, flows: Flows) -> None:
        """The ROS 2 topics of what is written here: the arm's state on the servo node
        (the one that writes the joint feedback), the force/torque sensor's on the
        plant's."""
        topics = topics_of(flows.exports, self.boards, self._force_sensor)
        if topics and self.store is not None:
            self.ros2 = Ros2Publisher(self.store, session, topics, ros_node_name(self.name))

    def _close(self) -> None:
        """Closes the network side (the boards run on, on the node's shared memory)."""
        if self.ros2 is not None:
            self.ros2.close()
            self.ros2 = None
        if self._liveliness is not None:
            self._liveliness.close()
            self._liveliness = None
        self._drop_tokens()
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None
        undeclare_all([*self._net, self.queries, self.events])
        self._net = []
        if self.session is not None:
            self.session.close()
            self.session = None

    def _loop(self) -> int:
        self._idle_until = time.monotonic() + self.idle_timeout_s
        next_check = 0.0
        while True:
            q = self.queries.try_recv()
            if q is None:
                now = time.monotonic()
                if self._running and now >= next_check:
                    next_check = now + 0.02
                    self._check(self.events)
                if self._operator_gone.is_set():  # nobody to answer, or to start a run
                    if self._running:
                        self._stop(brake=True)  # the boards stop, the brakes set
                    return 1
                # Not running (not yet, or its boards failed): no operator's word for the
                # idle time, and it goes (an orphan never lingers).
                if not self._running and now > self._idle_until:
                    return 1
                time.sleep(0.002)
                continue
            payload = q.payload
            try:
                op, arg = pickle.loads(payload.to_bytes()) if payload is not None else ("", None)
                value = self._handle(op, arg)
                answer: tuple[str, Any] = ("ok", value)
            except Exception as exc:
                answer = ("error", Failure.of(exc))
                op = locals().get("op", "")
            q.reply(q.key_expr, pickle.dumps(answer))
            q.drop()
            if op == "stop":
                return 0
            if op == "prepare":  # set up: the start may come up to the idle time later
                self._idle_until = time.monotonic() + self.idle_timeout_s
            if op == "cut" and answer[0] == "ok":  # answered first; the link goes, then returns
                self._close()
                time.sleep(float(arg or 0.0))
                self._open()

    def _handle(self, op: str, arg: Any) -> Any:
        if op == "prepare":
            return self._prepare(arg)
        if op == "start":
            return self._start(float(arg))
        if op == "clock":
            if self.executor is None or self.executor.clock is None:
                raise RcsError(f"node {self.name} has not started")
            return self.executor.clock.ns()
        if op == "kill":
            if self.executor is None:
                raise RcsError(f"node {self.name} has no boards")
            self.executor.kill(str(arg))
            return None
        if op == "stop":
            return self._stop(bool(arg))
        if op == "cut":
            if not 0.0 < float(arg) <= 60.0:
                raise RcsError(f"node {self.name}: a cut of {arg} s (0 to 60 s)")
            return None
        raise RcsError(f"node {self.name}: unknown request '{op}'")

    # -- the run -------------------------------------------------------------------------

    def _prepare(self, spec: RunSpec) -> dict[str, Any]:
        session = self.session
        assert session is not None
        config = spec.config
        self.deployment.check(config)
        if self.acl is not None:
            check_within(self.deployment, config)
        self.boards = self.deployment.boards(self.name, config)
        flows = self._flows = self.deployment.flows(config)[self.name]
        self._force_sensor = has_force_sensor(spec.plant.scene)
        # The plant's node stops its processors before the plant, when it stops safely.
        self._brake_wait_s = brake_wait_s(config) if PLANT in self.boards else 0.0
        self.store = SharedStore.create(config.schemas())
        self.bridge = ZenohStore(self.store, session, self.system, flows.exports, flows.imports)
        self.record_dir = tempfile.mkdtemp(prefix=f"jtservo-{self.name}-") if spec.record else None
        procs = tuple(p for p in config.rcs.processors if p.name in self.boards)
        extra = {}
        if PLANT in self.boards:
            plant_args = (spec.plant, config.servo, self.record_dir, config.hardening(PLANT))
            extra[PLANT] = (plant_main, plant_args)
        self.executor = RealtimeExecutor(
            replace(config.rcs, processors=procs),
            SharedMemoryTransport(self.store.layout),
            SystemFactory(config.levels, self.record_dir),
            extra,
            PipeSupervisor(spec.start_method),
            spec.start_timeout_s,
        )
        self.executor.prepare()
        processes = [n for p in procs for n in p.processes]
        if PLANT in self.boards:
            processes.append(PLANT)
        self._processes = tuple(processes)
        self._tokens = declare_alive(session, self.system, self.name, processes)
        self._liveliness = Liveliness(session, self.system, self._write_alive)
        self._publish_ros2(session, flows)
        sup = self.executor.supervisor
        pids = {n: c.pid for n, c in getattr(sup, "children", {}).items()}
        return {
            "pid": os.getpid(),
            "boards": list(self.boards),
            "pids": pids,
            "exports": sorted(flows.exports),
            "imports": sorted(flows.imports),
        }

    def _write_alive(self, alive: frozenset[str]) -> None:
        """The ``alive`` record of this node's common memory, from the tokens."""
        store = self.store
        if store is None:
            return
        with self._alive_lock:
            ex = self.executor
            now = ex.clock.now() if ex is not None and ex.clock is not None else 0.0
            store.write(
                bufs.ALIVE.name, {"alive": bufs.activation_mask(alive & set(bufs.PROCESSES))}, now
            )

    def _start(self, lead_s: float) -> int:
        assert self.executor is not None and self.bridge is not None
        epoch = time.monotonic_ns() + to_ns(lead_s)
        self.executor.release(epoch, round(self.entry.clock_offset_s * NS))
        clock = self.executor.clock
        assert clock is not None
        self.bridge.clock = clock.domain
        self.bridge.timer = clock
        self._running = True
        if self._liveliness is not None:
            self._write_alive(self._liveliness.processes())
        return clock.ns()

    def _check(self, events: Any) -> None:
        assert self.executor is not None
        try:
            self.executor.check()
        except ProcessFailedError as exc:  # the node's boards stop now
            self.failure = ProcessFailedError(
                f"{self.name}/{exc.who}", exc.remote_traceback, exc.error_type, exc.message
            )
            self._drop_tokens()
            events.put(pickle.dumps(self.failure))
            self._stop_boards(brake=True)  # what the others kept is gathered at the stop
            self._idle_until = time.monotonic() + self.idle_timeout_s

    def _stop_boards(self, brake: bool = False) -> ProcessFailedError | None:
        """Stops this node's boards (their results stay in the executor's); returns a
        board's failure at the stop, named on this node. With ``brake``, on the plant's
        node, the plant stops last, once the controller has set the brakes."""
        assert self.executor is not None
        self._running = False
        try:
            self.executor.stop(hold_s=self._brake_wait_s if brake else 0.0)
        except ProcessFailedError as exc:
            return ProcessFailedError(
                f"{self.name}/{exc.who}", exc.remote_traceback, exc.error_type, exc.message
            )
        return None

    def _drop_tokens(self) -> None:
        for t in self._tokens.values():
            t.undeclare()
        self._tokens = {}

    def _stop(self, brake: bool = False) -> dict[str, Any]:
        """Stops the boards (``brake``: the plant last, on its brakes); their results, the
        bridge's statistics, the record files."""
        results: dict[str, Any] = {}
        error = self.failure
        bridge = self.bridge
        # The links' figures up to the stop (the stop itself stalls this process's
        # receiving for ~0.1 s while its boards are torn down: not the run's latency).
        links = bridge.link_latency() if bridge is not None else {}
        if self.executor is not None and self._running:
            error = error or self._stop_boards(brake)
        if self.executor is not None:
            results = self.executor.results
        self._running = False
        self._drop_tokens()
        files: dict[str, bytes] = {}
        if self.record_dir is not None:
            for f in sorted(Path(self.record_dir).glob("*.mcap")):
                files[f.name] = f.read_bytes()
        return {
            "node": self.name,
            "pid": os.getpid(),
            "boards": list(self.boards),
            "results": results,
            "error": error,
            "files": files,
            "links": links,
            "sent": dict(bridge.sent) if bridge is not None else {},
            "cpu_s": time.process_time(),
        }

    def _on_operator(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._operator_gone.set()

    def _free(self) -> None:
        """Frees the node's shared memory and its record folder (after the stop)."""
        if self.store is not None:
            self.store.close()
            self.store = None
        if self.record_dir is not None:
            shutil.rmtree(self.record_dir, ignore_errors=True)
            self.record_dir = None


def serve(
    deployment: Deployment,
    name: str,
    credentials: Credentials | None,
    idle_timeout_s: float = 600.0,
) -> int:
    """Runs node ``name`` of ``deployment`` for one run (``jtservo node``); its exit
    status."""
    return Node(deployment, name, credentials, idle_timeout_s).serve()


__all__ = ["Node", "RunSpec", "serve"]
