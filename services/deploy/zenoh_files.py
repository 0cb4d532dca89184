"""The Zenoh configurations of a deployment plan: each host's router, each service's client, the policy.

They are the deploy/<security>/ files with the plan's host names, addresses
and ports filled in (tests/test_deploy.py holds the two to the same access-
control policy). Paths inside them (certs/, users.txt) are relative to the
host folder, the services' working directory.
"""

from __future__ import annotations

import ipaddress
from typing import Any

from ...schemas.deploy import DeployPlan, Host, Security
from ...schemas.topics import COMMAND, MISSION, MISSION_STATE, ODOMETRY, REFERENCE, STATUS

TX_QUEUE = {
    "size": {
        "control": 2, "real_time": 16, "interactive_high": 16, "interactive_low": 16,
        "data_high": 4, "data": 8, "data_low": 4, "background": 4,
    }
}  # fmt: skip
"""Room for a fleet's bursts (one message per robot per period) in every priority, as deploy/ has."""

EPOCH_KEY = "zentrack/*/@epoch"
MISSION_KEY = f"zentrack/*/*/{MISSION}"
MISSION_STATE_KEY = f"zentrack/*/*/{MISSION_STATE.kind}"
"""A robot's mission queryable and its mission state (schemas/topics.py): only an operator sends missions."""
"""The planner's epoch queryable (schemas/topics.py ``epoch_key``), written out: no wildcard matches @epoch."""

CLIENT_IDENTITY = {"planner": "planner", "controller": "controller", "robot-sim": "robot-sim", "recorder": "recorder"}
"""The identity (certificate CN, user name) each service runs as; a service's shards share it."""


def _rule(rule_id: str, messages: list[str], flows: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "key_exprs": keys, "messages": messages, "flows": flows, "permission": "allow"}


def _kind_keys(kind: str) -> list[str]:
    return [f"zentrack/*/*/{kind}", *([] if kind == "status" else [f"zentrack/*/@batch/{kind}/*"])]


KINDS = {"references": REFERENCE.kind, "commands": COMMAND.kind, "odometry": ODOMETRY.kind, "status": STATUS.kind}
"""The policy's name of each kind's rules (the rule ids deployed routers hold), and the topic's kind: its one
spelling (schemas/topics.py)."""

COORDINATION = ["declare_subscriber", "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
QUERIES = ["declare_queryable", "query", "reply"]
BOTH = ["ingress", "egress"]

RULES: list[dict[str, Any]] = [
    _rule("coordination", COORDINATION, BOTH, ["zentrack/**", "zentrack/*/@alive/**", "zentrack/*/@health/**"]),
    # Queries are allowed key by key: a robot's mission key is an operator's alone.
    _rule("health", QUERIES, BOTH, ["zentrack/*/@health/**"]),
    _rule("subscribe-batches", ["declare_subscriber"], ["ingress", "egress"], ["zentrack/*/@batch/**"]),
    *(_rule(f"put-{name}", ["put"], ["ingress"], _kind_keys(kind)) for name, kind in KINDS.items()),
    *(_rule(f"get-{name}", ["put"], ["egress"], _kind_keys(kind)) for name, kind in KINDS.items()),
    # The epoch (docs/protocol.md): only the planner answers it, the followers ask it.
    _rule("answer-epoch", ["declare_queryable", "reply"], ["ingress"], [EPOCH_KEY]),
    _rule("hear-epoch-queries", ["query"], ["egress"], [EPOCH_KEY]),
    _rule("ask-epoch", ["query"], ["ingress"], [EPOCH_KEY]),
    _rule("epoch-answers", ["reply"], ["egress"], [EPOCH_KEY]),
    _rule("relay", ["put", "delete"], ["ingress", "egress"], ["zentrack/**", "zentrack/*/@batch/**"]),
    _rule("relay-epoch", QUERIES, BOTH, [EPOCH_KEY]),
    # Missions (docs/protocol.md): the planner answers; an operator sends them; observers ask their state.
    _rule("put-mission-state", ["put"], ["ingress"], [MISSION_STATE_KEY]),
    _rule("get-mission-state", ["put"], ["egress"], [MISSION_STATE_KEY]),
    _rule("answer-missions", ["declare_queryable", "reply"], ["ingress"], [MISSION_KEY, MISSION_STATE_KEY]),
    _rule("hear-mission-queries", ["query"], ["egress"], [MISSION_KEY, MISSION_STATE_KEY]),
    _rule("send-missions", ["query"], ["ingress"], [MISSION_KEY]),
    _rule("mission-replies", ["reply"], ["egress"], [MISSION_KEY]),
    _rule("ask-mission-state", ["query"], ["ingress"], [MISSION_STATE_KEY]),
    _rule("mission-state-answers", ["reply"], ["egress"], [MISSION_STATE_KEY]),
    _rule("relay-missions", QUERIES, BOTH, [MISSION_KEY, MISSION_STATE_KEY]),
]

POLICIES: list[dict[str, Any]] = [
    {"id": "planner", "subjects": ["planner"], "rules": ["coordination", "health", "subscribe-batches",
     "put-references", "get-odometry", "answer-epoch", "hear-epoch-queries", "ask-epoch", "epoch-answers",
     "put-mission-state", "answer-missions", "hear-mission-queries"]},
    {"id": "controller", "subjects": ["controller"], "rules": ["coordination", "health", "subscribe-batches",
     "put-commands", "get-odometry", "get-references"]},
    {"id": "robots", "subjects": ["robots"], "rules": ["coordination", "health", "subscribe-batches",
     "put-odometry", "put-status", "get-commands", "ask-epoch", "epoch-answers"]},
    {"id": "observers", "subjects": ["observers"], "rules": ["coordination", "health", "subscribe-batches",
     "get-odometry", "get-references", "get-commands", "get-status", "ask-epoch", "epoch-answers",
     "get-mission-state", "ask-mission-state", "mission-state-answers"]},
    {"id": "operators", "subjects": ["operators"], "rules": ["send-missions", "mission-replies"]},
    {"id": "routers", "subjects": ["routers"], "rules": ["coordination", "health", "subscribe-batches", "relay",
     "relay-epoch", "relay-missions"]},
]  # fmt: skip


def access_control(security: Security, routers: list[str]) -> dict[str, Any]:
    """The fleet's policy, identical in every router: services by certificate CN (mtls) or user name
    (usrpwd), routers (``routers``: their identities) by certificate CN in both."""
    by = "cert_common_names" if security == "mtls" else "usernames"
    subjects = [
        {"id": "planner", by: ["planner"]},
        {"id": "controller", by: ["controller"]},
        {"id": "robots", by: ["robot-sim"]},
        {"id": "observers", by: ["recorder", "operator"]},
        {"id": "operators", by: ["operator"]},
        {"id": "routers", "cert_common_names": routers},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": RULES, "subjects": subjects, "policies": POLICIES}


def router_identity(host: str) -> str:
    return f"router-{host}"


def _endpoint_host(address: str) -> str:
    """``address`` as an endpoint's host part (an IPv6 address in brackets)."""
    try:
        return f"[{address}]" if ipaddress.ip_address(address).version == 6 else address
    except ValueError:
        return address


def _tls(identity: str, *, listen: bool) -> dict[str, Any]:
    tls: dict[str, Any] = {"root_ca_certificate": "certs/ca.pem", "enable_mtls": True}
    if listen:
        tls |= {"listen_private_key": f"certs/{identity}.key", "listen_certificate": f"certs/{identity}.pem"}
    tls |= {
        "connect_private_key": f"certs/{identity}.key",
        "connect_certificate": f"certs/{identity}.pem",
        "verify_name_on_connect": True,
    }
    if listen:
        tls["close_link_on_expiration"] = True
    return tls


def router_config(plan: DeployPlan, host: Host, passwords: dict[str, str]) -> dict[str, Any]:
    """The router of ``host``: its services on loopback, the other routers on the fleet network."""
    o, security = plan.options, plan.security
    hosts = {h.name: h for h in plan.hosts}
    peers = [hosts[name] for name in plan.router_links()[host.name]]
    open_to_fleet = plan.listened_to(host.name)
    identity = router_identity(host.name)
    link: dict[str, Any] = {"tx": {"queue": TX_QUEUE}}
    config: dict[str, Any] = {"mode": "router"}
    if security == "plain":
        listen = [f"tcp/{'0.0.0.0' if open_to_fleet else '127.0.0.1'}:{o.port}"]
        connect = [f"tcp/{_endpoint_host(p.address)}:{o.port}" for p in peers]
    elif security == "mtls":
        listen = [f"tls/{'0.0.0.0' if open_to_fleet else '127.0.0.1'}:{o.port}"]
        connect = [f"tls/{_endpoint_host(p.address)}:{o.port}" for p in peers]
        link |= {"protocols": ["tls"], "tls": _tls(identity, listen=True)}
    else:  # usrpwd: services log in on loopback; routers link over mutual TLS on their own port
        listen = [f"tcp/127.0.0.1:{o.port}", *([f"tls/0.0.0.0:{o.router_port}"] if open_to_fleet else [])]
        connect = [f"tls/{_endpoint_host(p.address)}:{o.router_port}" for p in peers]
        link |= {"protocols": ["tcp", "tls"], "tls": _tls(identity, listen=True)}
        usrpwd: dict[str, Any] = {"dictionary_file": "users.txt"}
        if peers:  # this router's own login at the routers it connects to
            usrpwd |= {"user": identity, "password": passwords[identity]}
        config["transport_auth"] = usrpwd
    config["listen"] = {"endpoints": listen}
    if connect:
        config["connect"] = {"endpoints": connect}  # a router retries its links for ever
    config["scouting"] = {"multicast": {"enabled": False}}
    auth = config.pop("transport_auth", None)
    config["transport"] = {**({"auth": {"usrpwd": auth}} if auth else {}), "link": link}
    if security != "plain":
        routers = [router_identity(h.name) for h in plan.hosts if "router" in h.services]
        config["access_control"] = access_control(security, routers)
    return config


def client_config(plan: DeployPlan, service: str, passwords: dict[str, str]) -> dict[str, Any]:
    """A service of any host: a client of its own host's router, and of nothing else."""
    o, security = plan.options, plan.security
    identity = CLIENT_IDENTITY[service]
    scheme = "tls" if security == "mtls" else "tcp"
    link: dict[str, Any] = {"tx": {"queue": TX_QUEUE}}
    transport: dict[str, Any] = {}
    if security == "mtls":
        link |= {"protocols": ["tls"], "tls": _tls(identity, listen=False)}
    elif security == "usrpwd":
        transport["auth"] = {"usrpwd": {"user": identity, "password": passwords[identity]}}
    return {
        "mode": "client",
        # exit_on_failure: a service without its router exits (and systemd restarts it) instead of running deaf.
        "connect": {"endpoints": [f"{scheme}/127.0.0.1:{o.port}"], "timeout_ms": 0, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {**transport, "link": link},
    }


def users_file(plan: DeployPlan, host: Host, passwords: dict[str, str]) -> str:
    """usrpwd: ``host``'s router dictionary: its own services, and the routers that connect to it."""
    users = sorted({CLIENT_IDENTITY[s] for s in host.services if s != "router"})
    users += [router_identity(n) for n, targets in plan.router_links().items() if host.name in targets]
    return "".join(f"{user}:{passwords[user]}\n" for user in users)
