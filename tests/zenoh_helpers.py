"""Helpers for tests that open Zenoh sessions on loopback."""

from __future__ import annotations

import socket

from jtservo.rcs.network import ZenohStore


def free_port() -> int:
    """A TCP port on loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_connected(*stores: ZenohStore, timeout_s: float = 10.0) -> None:
    """Waits until every store's exports have a subscriber on another session."""
    for s in stores:
        s.wait_matched(timeout_s)
