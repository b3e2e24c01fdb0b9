"""A deployment's security: who may join (Zenoh user/password authentication) and what
each may write (Zenoh's access-control list), on by default.

:func:`make_credentials` writes a run's credentials into a folder (mode 0700): one file
per node (``<node>.toml``), one for the operator (``operator.toml``) and one for ROS 2
consumers (``ros2.toml``: subscribe only), each mode 0600,
and the dictionary of every user (``users.txt``, 0600), which each session checks its
peers against. A session without a known user and its password is not let in.

:func:`access_control` is the list every session of the deployment applies to what
reaches it (default: deny): a node may put only the records it exports (those it owns)
and the ROS 2 topics it publishes (:mod:`jtservo.system.ros2`), declare only its own
processes' liveliness tokens and its own node's token, publish only its own failure
events, and answer only the operator's queries on its own control key; the operator
may put only the operator's commands, query the nodes' control keys and declare the
operator's token; a session with the operator's credentials that connects to the
operator may put commands for it to relay (a remote operator, with its fixed Zenoh id:
:mod:`jtservo.system.remote`) or a ROS 2 goal (any Zenoh id: a ROS 2 node on
``rmw_zenoh``; only ``/jtservo/goal``). Every authenticated session (the ROS 2
consumers' user ``ros2`` included) may subscribe, watch liveliness and declare
queryables (which write nothing). Zenoh's documentation warns that gossip and
multicast scouting can bypass a node's ACL: both are off in every session
(:class:`~jtservo.rcs.network.Endpoints`).

The list is made from the deployment and its config alone (a session's list is fixed
when it opens, before the run's config reaches it), over the config with and without
the vision; a run whose records would cross outside it is refused when it is prepared.

Limits: with user/password authentication each session holds the dictionary, so a
node's host could impersonate another node; mutual TLS (a certificate per node) would
not allow that, and is not done.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Any

from jtservo.rcs.exceptions import ConfigError
from jtservo.rcs.network import (
    KEY_ROOT,
    Credentials,
    alive_key,
    buffer_key,
    control_key,
    event_key,
    node_token_key,
    operator_key,
    remote_key,
    session_id,
)
from jtservo.sensory.settings import VisionSettings
from jtservo.system.config import SystemConfig
from jtservo.system.deployment import OPERATOR, Deployment, Flows
from jtservo.system.ros2 import (
    GOAL_TOPIC,
    GRAPH_SPACE,
    POSE_STAMPED,
    graph_key,
    topic_key,
    topics_of,
)
from jtservo.system.ros2 import TOPICS as ROS2_TOPICS

#: The dictionary of every user's password, beside the credentials files.
USERS_FILE = "users.txt"
#: The session name of a remote operator (``jtservo move --connect``): it logs in with
#: the operator's credentials and reaches the nodes through the running operator.
REMOTE = "remote-operator"
#: The user of ROS 2 consumers (a node on rmw_zenoh, a plain Zenoh subscriber): it may
#: subscribe, and write nothing.
ROS2_USER = "ros2"
#: The ACL subject of a session logged in as the operator with any Zenoh id (a ROS 2
#: node): it may put a goal on ``/jtservo/goal``, nothing else.
ROS2_OPERATOR = "ros2-operator"
_WATCH = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def make_credentials(deployment: Deployment, folder: str | Path) -> dict[str, Path]:
    """Writes new random credentials for every node and the operator into ``folder``;
    returns each one's file, by name."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    users = [n.name for n in deployment.nodes] + [OPERATOR, ROS2_USER]
    passwords = {u: secrets.token_urlsafe(24) for u in users}
    dictionary = folder / USERS_FILE
    fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    out: dict[str, Path] = {}
    for u, p in passwords.items():
        path = folder / f"{u}.toml"
        Credentials(u, p, str(dictionary)).save(path)
        out[u] = path
    return out


def credentials_in(deployment: Deployment, folder: str | Path) -> dict[str, Path]:
    """The credentials in ``folder`` (made there first if any of them is missing: a
    folder kept from an earlier run keeps its credentials, so a remote node's copy stays
    good)."""
    folder = Path(folder)
    users = [n.name for n in deployment.nodes] + [OPERATOR, ROS2_USER]
    paths = {u: folder / f"{u}.toml" for u in users}
    if all(p.is_file() for p in paths.values()) and (folder / USERS_FILE).is_file():
        return paths
    return make_credentials(deployment, folder)


def acl_flows(deployment: Deployment) -> dict[str, Flows]:
    """What each node (and the operator) may send: its flows under the deployment's
    config, with and without the vision."""
    base = SystemConfig.load(deployment.config)
    configs = (
        [base] if base.vision is not None else [base, base.with_vision(VisionSettings.load(None))]
    )
    out: dict[str, Flows] = {}
    for c in configs:
        for name, f in deployment.flows(c).items():
            old = out.get(name, Flows(frozenset(), frozenset()))
            out[name] = Flows(old.exports | f.exports, old.imports | f.imports)
    return out


def check_within(deployment: Deployment, config: SystemConfig) -> None:
    """Refuses a run whose records would cross outside the access-control list.

    Raises:
        ConfigError: some record would be dropped on the way.
    """
    allowed = acl_flows(deployment)
    for name, f in deployment.flows(config).items():
        extra = sorted(f.exports - allowed[name].exports)
        if extra:
            raise ConfigError(
                "config",
                f"'{config.name}' has node '{name}' write {extra} to other nodes",
                f"what the deployment's config '{deployment.config}' lets it write",
            )


def _connects_to(deployment: Deployment, peer: str, session: str) -> bool:
    """True if ``peer``'s session connects to ``session``'s (which then checks its
    credentials: its user name is known there)."""
    if session == OPERATOR:
        return False  # the operator connects to the nodes, none to it
    listen = set(deployment.node(session).listen)
    connect = (
        deployment.operator_endpoints().connect
        if peer == OPERATOR
        else deployment.endpoints(peer).connect
    )
    return bool(listen & set(connect))


def access_control(deployment: Deployment, session: str) -> dict[str, Any]:
    """The access-control list of one session of the deployment (a node's, or the
    operator's), for what reaches it from each of the others (see the module).

    A peer is named by its Zenoh id (:func:`~jtservo.rcs.network.session_id`, fixed by
    its name) and, where it connects to this session and so was authenticated here, by
    its user name as well: Zenoh knows a peer's user name only on the side that checked
    its password.
    """
    system = deployment.system
    flows = acl_flows(deployment)
    rules: list[dict[str, Any]] = [
        {
            "id": "watch",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": [*_WATCH, "declare_queryable"],
            # jtservo's keys, and its ROS 2 topics (a subscriber on them writes nothing)
            "key_exprs": [
                f"{KEY_ROOT}/{system}/**",
                *(ros2_key(t) for t in ROS2_TOPICS),
                graph_key(),  # ROS 2's graph (rmw_zenoh's liveliness tokens)
            ],
        },
        {
            "id": "egress",  # what this session sends is checked by its receivers
            "permission": "allow",
            "flows": ["egress"],
            "messages": [
                "put",
                "delete",
                "query",
                "reply",
                "liveliness_token",
                "declare_queryable",
                *_WATCH,
            ],
            # (``**`` does not match a verbatim chunk: ROS 2's graph is named apart)
            "key_exprs": ["**", f"{GRAPH_SPACE}/**"],
        },
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for peer in [n.name for n in deployment.nodes] + [OPERATOR]:
        if peer == session:
            continue
        if peer == OPERATOR:
            ops = [buffer_key(system, b) for b in sorted(flows[OPERATOR].exports)]
            own = [
                _rule("operator-puts", ["put"], ops),
                _rule("operator-queries", ["query"], [control_key(system, "*")]),
                _rule("operator-token", ["liveliness_token"], [operator_key(system)]),
            ]
        else:
            owns = [buffer_key(system, b) for b in sorted(flows[peer].exports)]
            # and its ROS 2 topics (relayed by a listening operator to ROS 2 consumers)
            ros = [ros2_key(t) for t in ROS2_TOPICS if t.topic in _ros2_topics(deployment, peer)]
            own = [
                _rule(f"{peer}-puts", ["put"], [*owns, *ros, event_key(system, peer)]),
                _rule(
                    f"{peer}-tokens",
                    ["liveliness_token"],
                    [
                        alive_key(system, peer, "*"),
                        node_token_key(system, peer),
                        graph_key(zid=session_id(system, peer)),  # its own ROS node
                    ],
                ),
                _rule(f"{peer}-replies", ["reply"], [control_key(system, peer)]),
            ]
        rules += own
        subject: dict[str, Any] = {"id": peer, "zids": [session_id(system, peer)]}
        if _connects_to(deployment, peer, session):
            subject["usernames"] = [peer]
        subjects.append(subject)
        policies.append({"rules": ["watch", "egress", *(r["id"] for r in own)], "subjects": [peer]})
    # ROS 2 consumers connect to a node or to a listening operator: they may subscribe
    subjects.append({"id": ROS2_USER, "usernames": [ROS2_USER]})
    policies.append({"rules": ["watch", "egress"], "subjects": [ROS2_USER]})
    if session == OPERATOR:  # a remote operator's commands, for the operator to relay
        rules.append(_rule("remote-operator-puts", ["put"], [remote_key(system, "*")]))
        subjects.append(
            {"id": REMOTE, "zids": [session_id(system, REMOTE)], "usernames": [OPERATOR]}
        )
        policies.append(
            {"rules": ["watch", "egress", "remote-operator-puts"], "subjects": [REMOTE]}
        )
        # A ROS 2 goal: from any session logged in as the operator (a node on rmw_zenoh
        # has a Zenoh id of its own), and only on the goal's key.
        rules.append(_rule("ros2-goal-puts", ["put"], [topic_key(GOAL_TOPIC, POSE_STAMPED)]))
        subjects.append({"id": ROS2_OPERATOR, "usernames": [OPERATOR]})
        policies.append(
            {"rules": ["watch", "egress", "ros2-goal-puts"], "subjects": [ROS2_OPERATOR]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _ros2_topics(deployment: Deployment, node: str) -> tuple[str, ...]:
    """The ROS 2 topics ``node`` publishes, under any config of the deployment."""
    return topics_of(acl_flows(deployment)[node].exports, deployment.node(node).boards)


def ros2_key(t: Any) -> str:
    """The key of one of jtservo's ROS 2 topics."""
    return topic_key(t.topic, t.type_name)


def _rule(rule_id: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": ["ingress"],
        "messages": messages,
        "key_exprs": keys,
    }


__all__ = [
    "USERS_FILE",
    "access_control",
    "acl_flows",
    "check_within",
    "credentials_in",
    "make_credentials",
]
