"""A remote operator: commands a running deployment over Zenoh, from another process or
host, with the operator's credentials.

``jtservo run --realtime --deployment D --listen ENDPOINT`` makes the running operator's
session a Zenoh router on ENDPOINT; a :class:`RemoteOperator` connects to it as a
client with the operator's credentials (``<out>/credentials/operator.toml``) and the
remote operator's Zenoh id. It reads the records the nodes publish, and puts its
Primitive commands on the remote key (:func:`~jtservo.rcs.network.remote_key`), where
the running operator's :class:`RemoteRelay` takes each and writes it as its own
command: so the remote writes nothing on any node directly (the running operator's
access-control list lets it put only on that key; without the credentials, or with
wrong ones, it is not let in at all), and the running system's record holds the
remote's commands, traced, like a local one's. Its motions go through the same checks
as a local one: the Operator's (reach, gains, the numbers) here, then Primitive
Planning's on its node.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import zenoh

from jtservo.rcs.clock import Clock
from jtservo.rcs.config import to_ns
from jtservo.rcs.exceptions import RcsError
from jtservo.rcs.network import (
    ATTACHMENT,
    LEASE_MS,
    Credentials,
    Endpoints,
    ZenohStore,
    remote_key,
    session_id,
    undeclare_all,
)
from jtservo.rcs.schema import RecordSchema
from jtservo.rcs.store import LocalStore, Record
from jtservo.rcs.trace import WRITE, Trace
from jtservo.servo.command import ServoCommand
from jtservo.system.config import SystemConfig
from jtservo.system.deployment import OPERATOR, Deployment
from jtservo.system.security import REMOTE


class NotConnectedError(RcsError):
    """The running system did not answer (not running there, or the credentials were
    refused)."""


class RemoteOperator:
    """The :class:`~jtservo.system.interface.System` interface of a running deployment,
    seen from a remote operator (see the module).

    Args:
        deployment: the running deployment (its system name and config).
        connect: the running operator's ``--listen`` endpoints.
        credentials: the operator's credentials.
        config: the running system's config (default: the deployment's).
    """

    def __init__(
        self,
        deployment: Deployment,
        connect: tuple[str, ...],
        credentials: Credentials,
        config: SystemConfig | None = None,
    ) -> None:
        self.deployment = deployment
        self.config = config or SystemConfig.load(deployment.config)
        self.connect = connect
        self.credentials = credentials
        self.clock = Clock(time.monotonic_ns())
        self.store: ZenohStore | None = None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._trace = Trace()

    def start(self, timeout_s: float = 10.0) -> None:
        """Connects and waits until the running system is heard (its joint feedback)
        and its Primitive Level hears this session.

        Raises:
            NotConnectedError: nothing within ``timeout_s``.
        """
        system = self.deployment.system
        try:
            session = Endpoints((), self.connect, mode="client").open(
                credentials=self.credentials, zid=session_id(system, REMOTE)
            )
        except RcsError as exc:  # nobody there, or the credentials refused
            raise NotConnectedError(
                f"cannot reach a running system at {', '.join(self.connect)} with these "
                f"credentials ({exc})"
            ) from None
        flows = self.deployment.flows(self.config)[OPERATOR]
        local = LocalStore(self.config.schemas(), self.clock.domain)
        self.store = ZenohStore(local, session, system, (), flows.imports, self.clock, True)
        self._pubs = {r: session.declare_publisher(remote_key(system, r)) for r in RELAYED}
        try:
            if self.store.wait_new("joint_feedback", 0, timeout_s) == 0:
                raise NotConnectedError(
                    f"no joint feedback from {', '.join(self.connect)} within {timeout_s} s "
                    "(is the deployment running there with --listen, and are these its "
                    "operator's credentials?)"
                )
            deadline = time.monotonic() + timeout_s
            while not all(map(_matched, self._pubs.values())):  # the relay hears this one
                if time.monotonic() > deadline:
                    raise NotConnectedError(
                        f"the operator at {', '.join(self.connect)} takes no remote commands "
                        f"(no relay within {timeout_s} s)"
                    )
                time.sleep(0.01)
        except RcsError as exc:
            self.close()
            if isinstance(exc, NotConnectedError):
                raise
            raise NotConnectedError(str(exc)) from None

    @property
    def now(self) -> float:
        """This process's clock, s since it started."""
        return self.clock.now()

    def read(self, name: str) -> Record:
        if self.store is None:
            raise NotConnectedError("not connected")
        return self.store.read(name)

    def write(self, name: str, values: dict[str, Any]) -> None:
        """Sends a command record (:data:`RELAYED`) to the running operator, which
        writes it."""
        if self.store is None or not self._pubs:
            raise NotConnectedError("not connected")
        if name not in RELAYED:
            raise RcsError(f"a remote operator sends {' and '.join(RELAYED)} only, not {name}")
        now = self.now
        seq = self.store.write(name, values, now)  # kept here: the next id counts from it
        self._pubs[name].put(
            self.store.read(name).raw().tobytes(),
            attachment=ATTACHMENT.pack(self.clock.ns(), time.monotonic_ns(), 0),
        )
        self._trace.add(to_ns(now), WRITE, name, seq)

    def command(self, cmd: ServoCommand) -> None:
        """Not offered: a remote operator commands the Primitive Level only."""
        raise RcsError(f"a remote operator sends Primitive commands, not a {cmd.mode} command")

    def run(self, duration: float) -> None:
        """Waits ``duration`` s of this clock.

        Raises:
            NotConnectedError: the running system has gone silent (no joint feedback
                for :data:`SILENT_S`: it stopped, or the link is lost), so whatever
                this operator waits for will not come, and nothing it reads is fresh.
        """
        time.sleep(max(duration, 0.0))
        jf = self.read("joint_feedback")
        age = self.now - jf.stamp if not jf.empty else float("inf")
        if age > SILENT_S:
            raise NotConnectedError(
                f"the running system at {', '.join(self.connect)} went silent: no joint "
                f"feedback for {age:.1f} s (it stopped, or the link is lost)"
            )

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """Nothing to stop here: the running system holds the arm itself."""

    @property
    def trace(self) -> Trace:
        return self._trace

    def close(self) -> None:
        """Leaves the running system."""
        undeclare_all(self._pubs.values())
        self._pubs = {}
        if self.store is not None:
            self.store.close()
            self.store = None


#: How long the running system's joint feedback may be silent before a remote operator
#: takes it as gone, s: the links' liveliness lease (a 5 ms feedback arrives 200 times
#: in it).
SILENT_S = LEASE_MS / 1000

#: The records a remote operator sends: Primitive commands, and resets of a fault latch.
RELAYED = ("primitive_command", "reset")


def _matched(pub: zenoh.Publisher) -> bool:
    # A MatchingStatus at run time (its stub says bool): take either.
    return bool(getattr(pub.matching_status, "matching", pub.matching_status))


class RemoteRelay:
    """The running operator's end: takes each command a remote operator puts on the
    remote keys and hands its values to ``write`` (the running system's own command
    path: recorded and traced there, then checked by Primitive Planning or Execution).
    A sample that is not a whole record of :data:`RELAYED` is dropped and counted.

    Args:
        session: the running operator's session.
        system: the deployment's system name.
        schemas: the relayed records' schemas, by name.
        write: writes a command (``write(name, values)``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        system: str,
        schemas: Mapping[str, RecordSchema],
        write: Callable[[str, dict[str, Any]], None],
    ) -> None:
        self.schemas = {n: schemas[n] for n in RELAYED}
        self.write = write
        self.relayed = 0
        self.malformed = 0
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(remote_key(system), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        att = sample.attachment
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        schema = self.schemas.get(name)
        try:
            if schema is None or len(payload) != schema.nbytes or att is None:
                raise ValueError("not a whole record")
            ATTACHMENT.unpack(att.to_bytes())
            rec = np.frombuffer(payload, dtype=schema.dtype)
            values = {f.name: rec[f.name][0] for f in schema.fields}
            with self._lock:
                self.write(name, values)
                self.relayed += 1
        except (ValueError, struct.error, RcsError):
            with self._lock:
                self.malformed += 1

    def summary(self) -> dict[str, int]:
        """Commands relayed, samples dropped."""
        return {"relayed": self.relayed, "malformed": self.malformed}

    def close(self) -> None:
        """Stops relaying."""
        self._sub.undeclare()


__all__ = ["RELAYED", "NotConnectedError", "RemoteOperator", "RemoteRelay"]
