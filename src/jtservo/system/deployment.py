"""A deployment: which boards run on which node, and where each node listens.

A node is one OS process with its own Zenoh session (plus one OS process per board it
runs, on the node's shared memory). A deployment file (TOML) names the nodes, the boards
of each (a config's processors, and ``plant`` for the emulated K-1607 with its serial
link and camera), and their endpoints. From the processes' declared reads and writes it
follows which records cross from node to node: a record written on one node and read on
another, and only those (:meth:`Deployment.flows`).

The 5 ms loop must stay on one node's shared memory: the plant and RRC Communications
(the serial link is a cable) share a node. The operator (``jtservo run``) is a node of
its own: it writes the operator's commands and reads the status records.

``loopback`` is packaged (``--deployment loopback``): three nodes on this machine over
TCP on loopback, with multicast scouting off.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import Field

from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.network import DEFAULT_SYSTEM, Endpoints
from jtservo.sensory.settings import PROCESSORS as VISION_BOARDS
from jtservo.servo import buffers as servo_buffers
from jtservo.servo import link
from jtservo.settings import (
    Allowed,
    Real,
    SettingsBase,
    Text,
    settings,
    table_of_preset_or_file,
)
from jtservo.system import registry
from jtservo.system.config import SystemConfig

PRESETS = ("loopback",)
#: The emulated K-1607 (the plant process): its serial link and its camera.
PLANT = "plant"
#: Records the plant writes, and reads (the serial link's packets, the camera's pairs).
PLANT_WRITES = registry.HARDWARE_WRITES
PLANT_READS = frozenset({link.COMMAND.name})
#: What the operator writes, and reads (every status record; not the link's packets or
#: the camera's images, which only the boards use).
OPERATOR = "operator"
OPERATOR_WRITES = registry.OPERATOR_WRITES
_NOT_WATCHED = frozenset({link.COMMAND.name, link.FEEDBACK.name, "camera_pair", "rrc_feedback"})

_NAME = Annotated[
    str,
    Field(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_-]{0,63}$"),
    Allowed("a name of letters, digits, '_' and '-' (a key chunk)"),
]
_ENDPOINT = Annotated[
    str,
    Field(pattern=r"^(tcp|udp|tls|quic|unixsock-stream)/\S+$"),
    Allowed("a Zenoh endpoint such as 'tcp/192.168.1.10:7447'"),
]


@settings
class NodeEntry(SettingsBase):
    """One ``[[nodes]]`` entry.

    Attributes:
        name: the node's name (in keys and records).
        boards: the config's processors it runs, and ``plant`` for the arm.
        listen: where its session listens.
        connect: what it connects to (default: every node listed before it).
        host: ``here`` if ``jtservo run`` starts it on this machine; otherwise a
            name for the host where ``jtservo node`` starts it.
        clock_offset_s: for tests: the node's clock reads this much more than the
            others' (two hosts' clocks differ; on one host, this makes them differ).
    """

    error = ConfigError
    name: _NAME
    boards: Annotated[tuple[Text, ...], Field(min_length=1), Allowed("a non-empty list")]
    listen: tuple[_ENDPOINT, ...] = ()
    connect: tuple[_ENDPOINT, ...] | None = None
    host: _NAME = "here"
    clock_offset_s: Annotated[float, Real(-100.0, 100.0, "s")] = 0.0


@settings
class DeploymentFile(SettingsBase):
    """A deployment file, typed."""

    error = ConfigError
    nodes: Annotated[tuple[NodeEntry, ...], Field(min_length=1), Allowed("a list of nodes")]
    name: Text = "custom"
    description: Text = ""
    system: _NAME = DEFAULT_SYSTEM
    config: Text = "realtime"


@dataclass(frozen=True)
class Flows:
    """Which records a node sends to, and receives from, other nodes.

    Attributes:
        exports: written on the node, read on another.
        imports: read on the node, written on another.
    """

    exports: frozenset[str]
    imports: frozenset[str]


@dataclass(frozen=True)
class Deployment:
    """A checked deployment.

    Attributes:
        name: its name; description: one line.
        system: the system name in every key (``jtservo/<system>/...``).
        config: the system config it runs by default (a preset or a file).
        nodes: the nodes, in file order.
        source: where it came from.
    """

    name: str
    description: str
    system: str
    config: str
    nodes: tuple[NodeEntry, ...]
    source: str = ""

    @classmethod
    def load(cls, name_or_path: str | Path = "loopback") -> Deployment:
        """A packaged deployment (``loopback``) or a TOML file.

        Raises:
            ConfigError: unknown name, unreadable or malformed file, or a bad entry.
        """
        table, source = table_of_preset_or_file(
            name_or_path, PRESETS, "jtservo.system", "data/deployments", "deployment", ConfigError
        )
        try:
            f = DeploymentFile.from_table(table)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc.field}", exc.problem, exc.allowed) from None
        names = [n.name for n in f.nodes]
        for n in names:
            if names.count(n) > 1 or n == OPERATOR:
                raise ConfigError(
                    f"{source}: nodes",
                    f"node name '{n}' repeated or reserved",
                    "unique names, not 'operator'",
                )
        boards = [b for n in f.nodes for b in n.boards]
        for b in boards:
            if boards.count(b) > 1:
                raise ConfigError(
                    f"{source}: nodes", f"board '{b}' on two nodes", "each board on one node"
                )
        if PLANT not in boards:
            raise ConfigError(
                f"{source}: nodes", "no node runs the plant", f"'{PLANT}' in one node's boards"
            )
        return cls(f.name, f.description, f.system, f.config, f.nodes, source)

    def node(self, name: str) -> NodeEntry:
        """The node named ``name``.

        Raises:
            ConfigError: no such node.
        """
        for n in self.nodes:
            if n.name == name:
                return n
        raise ConfigError("node", f"'{name}'", "one of " + ", ".join(n.name for n in self.nodes))

    def boards(self, node: str, config: SystemConfig) -> tuple[str, ...]:
        """The boards a node runs under ``config`` (a vision board is left out where
        the config runs no vision)."""
        have = {p.name for p in config.rcs.processors} | {PLANT}
        return tuple(b for b in self.node(node).boards if b in have)

    def check(self, config: SystemConfig) -> None:
        """Checks that the deployment can run ``config``: every processor on a node,
        no board that the config lacks (but the vision's), and the serial link on one
        node.

        Raises:
            ConfigError: it cannot.
        """
        where = self.node_of(config)
        missing = sorted(p.name for p in config.rcs.processors if p.name not in where)
        if missing:
            raise ConfigError(
                f"{self.source}: nodes",
                f"{missing} of config '{config.name}' on no node",
                "every processor on a node",
            )
        known = {p.name for p in config.rcs.processors} | {PLANT} | set(VISION_BOARDS)
        extra = sorted({b for n in self.nodes for b in n.boards} - known)
        if extra:
            raise ConfigError(
                f"{self.source}: nodes",
                f"boards {extra} are not in config '{config.name}'",
                "its processors: " + ", ".join(sorted(known)),
            )
        rrc = config.rcs.processor_of("rrc_communications")
        if where[rrc] != where[PLANT]:
            raise ConfigError(
                f"{self.source}: nodes",
                f"the plant on node '{where[PLANT]}', RRC Communications ({rrc}) on '{where[rrc]}'",
                "both on one node (the serial link is a cable: the 5 ms loop stays local)",
            )

    def node_of(self, config: SystemConfig) -> dict[str, str]:
        """Board → node, for the boards ``config`` has (and the plant)."""
        return {b: n.name for n in self.nodes for b in self.boards(n.name, config)}

    def flows(self, config: SystemConfig) -> dict[str, Flows]:
        """Per node (and for :data:`OPERATOR`), the records it sends and receives."""
        where = self.node_of(config)
        writes: dict[str, set[str]] = {n.name: set() for n in self.nodes}
        reads: dict[str, set[str]] = {n.name: set() for n in self.nodes}
        for spec in config.rcs.processors:
            node = where[spec.name]
            for p in spec.processes:
                writes[node] |= registry.writes_of(p)
                reads[node] |= registry.reads_of(p)
                if p in servo_buffers.PROCESSES and p not in servo_buffers.ALWAYS_ACTIVE:
                    reads[node].add(servo_buffers.ACTIVATION.name)  # its schedule looks
                trig = config.rcs.processes[p].trigger
                buffer = getattr(trig, "buffer", None)
                if buffer:
                    reads[node].add(buffer)
        writes[where[PLANT]] |= PLANT_WRITES
        reads[where[PLANT]] |= PLANT_READS
        if config.vision is not None:  # a catch trial's referee sees the motion start
            reads[where[PLANT]].add("primitive_status")
        names = {s.name for s in config.schemas()}
        writes[OPERATOR] = set(OPERATOR_WRITES)
        reads[OPERATOR] = names - _NOT_WATCHED - OPERATOR_WRITES
        writer: dict[str, str] = {}
        for node, ws in writes.items():
            for b in ws & names:
                writer[b] = node  # one writer per record (the config's check says so)
        out: dict[str, Flows] = {}
        for node in writes:
            imports = {b for b in reads[node] & names if writer.get(b, node) != node}
            exports = {
                b for b in writes[node] & names if any(b in reads[o] and o != node for o in reads)
            }
            out[node] = Flows(frozenset(exports), frozenset(imports))
        return out

    def endpoints(self, node: str) -> Endpoints:
        """Where a node listens and what it connects to (by default, every node listed
        before it: with gossip off, each pair is connected once)."""
        entry = self.node(node)
        if entry.connect is not None:
            return Endpoints(entry.listen, entry.connect)
        before: list[str] = []
        for n in self.nodes:
            if n.name == node:
                break
            before.extend(n.listen)
        return Endpoints(entry.listen, tuple(before))

    def operator_endpoints(self, listen: tuple[str, ...] = ()) -> Endpoints:
        """The operator's session: it connects to every node that listens."""
        return Endpoints(listen, tuple(e for n in self.nodes for e in n.listen))


__all__ = ["OPERATOR", "PLANT", "Deployment", "DeploymentFile", "Flows", "NodeEntry"]
