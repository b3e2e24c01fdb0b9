"""A remote operator: commands a running deployment over Zenoh, from another process or
host, with the operator's credentials.

``jtservo run --realtime --deployment D --listen ENDPOINT`` makes the running operator's
session a Zenoh router on ENDPOINT; a :class:`RemoteOperator` connects to it as a
client with the operator's credentials (``<out>/credentials/operator.toml``) and the
remote operator's Zenoh id, and its Primitive commands reach the nodes through it. The
running operator's access-control list lets it write only the operator's commands;
without the credentials, or with wrong ones, it is not let in at all. Its motions go
through the same checks as a local one: the Operator's (reach, gains, the numbers)
here, then Primitive Planning's on its node; the running system's record holds the
motion (the nodes' writes) like a local one.
"""

from __future__ import annotations

import time
from typing import Any

from jtservo.rcs.clock import Clock
from jtservo.rcs.config import to_ns
from jtservo.rcs.exceptions import RcsError
from jtservo.rcs.network import Credentials, Endpoints, ZenohStore, session_id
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
        self.store = ZenohStore(
            local, session, system, {"primitive_command"}, flows.imports, self.clock, True
        )
        try:
            if self.store.wait_new("joint_feedback", 0, timeout_s) == 0:
                raise NotConnectedError(
                    f"no joint feedback from {', '.join(self.connect)} within {timeout_s} s "
                    "(is the deployment running there with --listen, and are these its "
                    "operator's credentials?)"
                )
            self.store.wait_matched(timeout_s)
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
        if self.store is None:
            raise NotConnectedError("not connected")
        now = self.now
        seq = self.store.write(name, values, now)
        self._trace.add(to_ns(now), WRITE, name, seq)

    def command(self, cmd: ServoCommand) -> None:
        """Not offered: a remote operator commands the Primitive Level only."""
        raise RcsError(f"a remote operator sends Primitive commands, not a {cmd.mode} command")

    def run(self, duration: float) -> None:
        time.sleep(max(duration, 0.0))

    def safe_hold(self, settle_s: float = 1.0) -> None:
        """Nothing to stop here: the running system holds the arm itself."""

    @property
    def trace(self) -> Trace:
        return self._trace

    def close(self) -> None:
        """Leaves the running system."""
        if self.store is not None:
            self.store.close()
            self.store = None


__all__ = ["NotConnectedError", "RemoteOperator"]
