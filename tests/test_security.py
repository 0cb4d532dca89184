"""Secured routers from deploy/: mutual TLS, user/password, access control.

Each variant (deploy/mtls, deploy/usrpwd) runs as two real router processes
(``python -m zentrack.cli router --zenoh-config deploy/<variant>/router-X.json5``)
on free loopback ports, router B linked to router A as in deploy/README.md's
two-host example: the files are used as they are, only the endpoints are
given on the command line. Certificates come from deploy/make-certs.sh (run
by the test, with openssl), passwords are drawn by the test. The sessions of
the test are clients built from the deploy/ client files.

What is proved, with the behaviour observed on zenoh 1.10:

* mTLS: a session without a certificate, with a certificate from another CA
  (even with CN=controller), or over plain TCP cannot open: ``zenoh.open``
  raises ``ZError`` "Unable to connect"; the controller's certificate opens,
  and router A logs the link with the certificate's CN.
* user/password: a wrong password, an unknown user, or no credentials at all:
  ``zenoh.open`` raises; the right password opens. (The router link of this
  variant is mutual TLS: user/password authenticates only the side that
  opens a link, so router B could not otherwise tell router A's traffic from
  an intruder's.)
* access control (both variants): a subscriber authenticated as robot-sim on
  zentrack/f/r1/cmd receives the controller identity's commands and none of
  the planner's or a guest's (an authenticated identity in no subject),
  whether the intruder is connected to the robot's router or to the other
  one; the planner's own reference still reaches the controller.
* the same on the batched wire (zentrack/f/@batch/<kind>/<sender>, the
  default of zentrack's services), for each kind: a real columnar batch
  (``CommandColumns``, ``OdometryColumns``, ``ReferenceColumns``) put by its owner identity
  (controller, robot-sim, planner) crosses the router link to the identity
  that consumes it (robot-sim, controller) and to an observer subscribed to
  every batch key (zentrack/f/@batch/*/*, the recorder's subscription); the
  same batch put by any other identity -- the other two services, a guest,
  the read-only observer -- on the owner's own key (a spoofed sender) or on
  a key of its own name, from either router, reaches neither.
* the deploy files are consistent: the same policy in every router, each
  topic of schemas/topics.py, per-robot and batched, put by exactly the
  identity it belongs to and received by the same identities on both wires,
  with the key-expression semantics of the routers (a rule allows what its
  key expression includes, and no wildcard matches an @ chunk).
"""

from __future__ import annotations

import itertools
import json
import secrets
import shutil
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from deploy_helpers import (
    DEPLOY,
    MAKE_CERTS,
    Proc,
    config_json,
    deploy_config,
    free_port,
    make_certs,
    start_router,
    wait_router_up,
)
from support import wait_for

from zentrack.schemas.columnar import COLUMNAR_KINDS, is_columnar
from zentrack.schemas.topics import (
    BATCH_TOPIC_BY_KIND,
    BATCH_TOPICS,
    COMMAND_BATCH,
    MISSION_STATE,
    ODOMETRY_BATCH,
    REFERENCE_BATCH,
    TOPICS,
    BatchTopic,
    batch_keys,
    epoch_key,
    health_key,
    mission_all,
    mission_key,
)
from zentrack.services.runtime import columnar

SERVICES = ("planner", "controller", "robot-sim")
OBSERVER = "recorder"  # in the policy's read-only "observers" subject
OPERATOR = "operator"  # an observer that may also send missions (the "operators" subject)
ROUTER_B_PASSWORD = "CHANGE-ME-router-b"  # as written in deploy/usrpwd/router-b.json5
FLEET = "f"


@dataclass
class SecuredPair:
    """Routers A and B of one deploy/ variant, and how a test session joins them."""

    variant: str  # "mtls" or "usrpwd"
    workdir: Path  # the routers' working directory: certs/, users.txt
    ports: dict[str, int]
    passwords: dict[str, str] = field(default_factory=dict)
    routers: dict[str, Proc] = field(default_factory=dict)

    def endpoint(self, router: str) -> str:
        scheme = "tls" if self.variant == "mtls" else "tcp"
        return f"{scheme}/127.0.0.1:{self.ports[router]}"

    def client(
        self, identity: str, router: str = "a", *, password: str | None = None, certs: Path | None = None
    ) -> zenoh.Config:
        """The deploy/ client file of ``identity`` (the controller's for any other), pointed at ``router``."""
        config = deploy_config(f"{self.variant}/{identity if identity in SERVICES else 'controller'}.json5")
        config.insert_json5("connect/endpoints", json.dumps([self.endpoint(router)]))
        if self.variant == "mtls":
            certs = certs or self.workdir / "certs"
            tls = "transport/link/tls/"
            config.insert_json5(tls + "root_ca_certificate", json.dumps(str(self.workdir / "certs" / "ca.pem")))
            config.insert_json5(tls + "connect_private_key", json.dumps(str(certs / f"{identity}.key")))
            config.insert_json5(tls + "connect_certificate", json.dumps(str(certs / f"{identity}.pem")))
        else:
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(identity))
            secret = password if password is not None else self.passwords[identity]
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(secret))
        return config


@contextmanager
def opened(config: zenoh.Config) -> Iterator[zenoh.Session]:
    session = zenoh.open(config)
    try:
        yield session
    finally:
        session.close()


def free_ports(count: int) -> list[int]:
    ports: list[int] = []
    while len(ports) < count:
        port = free_port()
        if port not in ports:
            ports.append(port)
    return ports


@contextmanager
def secured_pair(variant: str, workdir: Path) -> Iterator[SecuredPair]:
    """Routers A and B from deploy/<variant>/, B linked to A, in ``workdir``; stopped at the end."""
    if shutil.which("openssl") is None:  # what the machine lacks, not the project: deploy/make-certs.sh needs it
        pytest.skip("no openssl on this machine: both variants' certificates are made with it")
    a, b, links = free_ports(3)
    pair = SecuredPair(variant, workdir, {"a": a, "b": b})
    if variant == "mtls":
        make_certs(workdir / "certs")  # router-a, router-b, planner, controller, robot-sim
        make_certs(workdir / "certs", "guest", OBSERVER, OPERATOR)  # same CA: no subject, an observer, an operator
        make_certs(workdir / "rogue", "controller")  # CN=controller from another CA
        listen_a, link = [pair.endpoint("a")], pair.endpoint("a")
    else:
        make_certs(workdir / "certs", "router-a", "router-b")  # the router link is mutual TLS
        pair.passwords = {name: secrets.token_urlsafe(16) for name in (*SERVICES, "guest", OBSERVER, OPERATOR)}
        pair.passwords["router-b"] = ROUTER_B_PASSWORD
        users = workdir / "users.txt"
        users.write_text("".join(f"{user}:{password}\n" for user, password in pair.passwords.items()))
        users.chmod(0o600)
        listen_a, link = [pair.endpoint("a"), f"tls/127.0.0.1:{links}"], f"tls/127.0.0.1:{links}"
    logs = workdir / "logs"
    try:
        pair.routers["a"] = start_router(
            DEPLOY / variant / "router-a.json5", logs, "router-a", listen=listen_a, cwd=workdir
        )
        pair.routers["b"] = start_router(
            DEPLOY / variant / "router-b.json5", logs, "router-b", listen=[pair.endpoint("b")], connect=[link],
            cwd=workdir,
        )  # fmt: skip
        for router in pair.routers.values():
            wait_router_up(router)
        yield pair
    finally:
        codes = {name: router.stop() for name, router in pair.routers.items()}
    # SIGINT closes the router's session and exits 0.
    assert codes == {"a": 0, "b": 0}, "\n".join(r.report() for r in pair.routers.values())


@pytest.fixture(scope="module")
def mtls(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecuredPair]:
    with secured_pair("mtls", tmp_path_factory.mktemp("mtls")) as pair:
        yield pair


@pytest.fixture(scope="module")
def usrpwd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecuredPair]:
    with secured_pair("usrpwd", tmp_path_factory.mktemp("usrpwd")) as pair:
        yield pair


def refused(config: zenoh.Config) -> str:
    """The error of a zenoh.open that must fail (closing the session if it opened after all)."""
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        return str(exc)
    session.close()
    raise AssertionError("the session opened")


# -- (a) mutual TLS -----------------------------------------------------------------


@pytest.mark.system
@pytest.mark.timeout(60)
def test_mtls_router_refuses_sessions_without_a_fleet_certificate(mtls: SecuredPair) -> None:
    ca = str(mtls.workdir / "certs" / "ca.pem")

    no_certificate = mtls.client("controller")
    no_certificate.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": ca}))
    assert "Unable to connect" in refused(no_certificate)

    no_certificate_but_mtls_on = mtls.client("controller")
    no_certificate_but_mtls_on.insert_json5(
        "transport/link/tls", json.dumps({"root_ca_certificate": ca, "enable_mtls": True})
    )
    assert "Unable to connect" in refused(no_certificate_but_mtls_on)

    other_ca = mtls.client("controller", certs=mtls.workdir / "rogue")  # CN=controller, not signed by ca.pem
    assert "Unable to connect" in refused(other_ca)

    plain_tcp = mtls.client("controller")
    plain_tcp.insert_json5("transport/link/protocols", json.dumps(["tcp", "tls"]))
    plain_tcp.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{mtls.ports['a']}"]))
    assert "Unable to connect" in refused(plain_tcp)

    # The same router takes the controller's own certificate, and knows it by its CN.
    with opened(mtls.client("controller")) as session:
        assert session.info.routers_zid(), "a client of router A sees router A"
    mtls.routers["a"].wait_for_output(r"link up: .* as 'controller'", timeout=10)


# -- (b) user/password --------------------------------------------------------------


@pytest.mark.system
@pytest.mark.timeout(60)
def test_usrpwd_router_refuses_a_wrong_password(usrpwd: SecuredPair) -> None:
    assert "Unable to connect" in refused(usrpwd.client("controller", password="not-" + usrpwd.passwords["controller"]))
    assert "Unable to connect" in refused(usrpwd.client("mallory", password="whatever"))
    anonymous = usrpwd.client("controller")
    anonymous.insert_json5("transport/auth/usrpwd", json.dumps({"user": None, "password": None}))
    assert "Unable to connect" in refused(anonymous)
    for router in ("a", "b"):
        with opened(usrpwd.client("controller", router)) as session:
            assert session.info.routers_zid()


# -- (c) access control -------------------------------------------------------------


class Inbox:
    """Payloads received, as text (or as bytes when ``binary``: columnar batches are not text)."""

    def __init__(self, *, binary: bool = False) -> None:
        self.binary = binary
        self.payloads: list[Any] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        self.payloads.append(sample.payload.to_bytes() if self.binary else sample.payload.to_string())

    def has(self, payload: str | bytes) -> bool:
        return payload in self.payloads


def deliver(publisher: zenoh.Session, key: str, payload: str | bytes, inbox: Inbox, *, timeout: float) -> None:
    """Put ``payload`` until ``inbox`` has it: the route (through both routers) is up."""

    def arrived() -> bool:
        if inbox.has(payload):
            return True
        publisher.put(key, payload)
        return False

    try:
        wait_for(arrived, timeout=timeout, what=f"{payload!r} on {key}", interval=0.1)
    except AssertionError as exc:
        raise AssertionError(f"{exc}; got {inbox.payloads}") from None


@pytest.mark.system
@pytest.mark.timeout(60)
@pytest.mark.parametrize("variant", ["mtls", "usrpwd"])
def test_only_the_controller_identity_can_command_a_robot(variant: str, request: pytest.FixtureRequest) -> None:
    pair: SecuredPair = request.getfixturevalue(variant)
    cmd, reference = f"zentrack/{FLEET}/r1/cmd", f"zentrack/{FLEET}/r1/reference"
    commands, references = Inbox(), Inbox()
    with (
        opened(pair.client("robot-sim", "b")) as robot,  # host B, with the robot
        opened(pair.client("controller", "a")) as controller,  # host A
        opened(pair.client("planner", "a")) as planner_a,
        opened(pair.client("planner", "b")) as planner_b,
        opened(pair.client("guest", "a")) as guest_a,
        opened(pair.client("guest", "b")) as guest_b,
    ):
        intruders = {"planner@a": planner_a, "planner@b": planner_b, "guest@a": guest_a, "guest@b": guest_b}
        for name, session in intruders.items():
            assert session.info.routers_zid(), f"{name} is connected: only the policy stands in its way"
        subscribers = [robot.declare_subscriber(cmd, commands), controller.declare_subscriber(reference, references)]
        try:
            deliver(controller, cmd, "controller-first", commands, timeout=20)
            for k in range(10):
                for name, session in intruders.items():
                    session.put(cmd, f"{name}-{k}")
                controller.put(cmd, f"controller-{k}")
                time.sleep(0.02)
            deliver(controller, cmd, "controller-last", commands, timeout=10)
            # The planner is no intruder on its own key: its reference reaches the controller (across the
            # router link, from B to A), a guest's does not.
            guest_b.put(reference, "guest-reference")
            deliver(planner_b, reference, "planner-reference", references, timeout=10)
            time.sleep(0.5)  # anything still in flight arrives
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()

    assert all(commands.has(f"controller-{k}") for k in range(10)), commands.payloads
    intruding = [p for p in commands.payloads if not p.startswith("controller-")]
    assert intruding == [], f"the robot received commands from other identities: {intruding}"
    assert not references.has("guest-reference"), references.payloads
    # The router link is mutual TLS in both variants: each router knows the other by its certificate.
    pair.routers["a"].wait_for_output(r"link up: .* as 'router-b'", timeout=5)
    pair.routers["b"].wait_for_output(r"link up: .* as 'router-a'", timeout=5)


@pytest.mark.system
@pytest.mark.timeout(60)
@pytest.mark.parametrize("variant", ["mtls", "usrpwd"])
def test_only_an_operator_identity_can_send_a_mission(variant: str, request: pytest.FixtureRequest) -> None:
    """The planner's mission queryable hears the operator's mission (across the router link) and the
    operator hears its reply; the controller, robot-sim and recorder identities' gets reach nothing."""
    pair: SecuredPair = request.getfixturevalue(variant)
    heard: list[str] = []

    def answer(query: zenoh.Query) -> None:
        payload = query.payload.to_bytes().decode() if query.payload is not None else ""
        heard.append(payload)
        query.reply(query.key_expr, f"taken: {payload}")

    key = mission_key(FLEET, "r1")
    with (
        opened(pair.client("planner", "a")) as planner,
        opened(pair.client(OPERATOR, "b")) as operator,
        opened(pair.client("controller", "a")) as controller,
        opened(pair.client("robot-sim", "b")) as robot,
        opened(pair.client(OBSERVER, "a")) as recorder,
    ):
        queryable = planner.declare_queryable(mission_all(FLEET), answer)
        try:

            def operator_heard() -> bool:
                replies = [r for r in operator.get(key, payload=f"{OPERATOR}-mission", timeout=2.0) if r.ok]
                return any(r.ok.payload.to_bytes() == f"taken: {OPERATOR}-mission".encode() for r in replies)

            wait_for(operator_heard, timeout=20, what="the operator's mission to be answered", interval=0.2)
            for name, session in (("controller", controller), ("robot-sim", robot), (OBSERVER, recorder)):
                replies = [r for r in session.get(key, payload=f"{name}-mission", timeout=2.0) if r.ok]
                assert replies == [], f"{name} got a reply to a mission"
        finally:
            queryable.undeclare()
    assert f"{OPERATOR}-mission" in heard
    assert not [h for h in heard if not h.startswith(OPERATOR)], f"the planner heard missions from others: {heard}"


# -- access control on the batched wire --------------------------------------------


@dataclass(frozen=True)
class BatchCase:
    """Who may put a batch key (its ``--name`` is the identity's own), from where, and who consumes it."""

    topic: BatchTopic
    owner: str
    owner_router: str
    consumer: str  # on the other router: the batch must cross the router link


BATCH_CASES = {
    "cmd": BatchCase(COMMAND_BATCH, "controller", "a", "robot-sim"),
    "odom": BatchCase(ODOMETRY_BATCH, "robot-sim", "b", "controller"),
    "reference": BatchCase(REFERENCE_BATCH, "planner", "b", "controller"),
}


def batch_payload(topic: BatchTopic, sender: str, seq: int) -> bytes:
    """A valid columnar batch of ``topic``, as the services put and accept it, from ``sender``: two robots at
    step ``seq``."""
    if topic is COMMAND_BATCH:
        fields: dict[str, float] = {"linear_accel": 0.1, "angular_accel": -0.1}
    else:
        fields = {"x": 1.0, "y": 2.0, "theta": 0.5, "v": 0.3, "omega": 0.0}
    stamp = 1_800_000_000.0 + seq * 0.02
    kind = COLUMNAR_KINDS[topic.kind]
    values = tuple(np.full(2, stamp if name == "stamp" else fields[name]) for name in kind.fields)
    return columnar.encode(kind, sender, b"r1,r2", np.full(2, seq), values)


def batch_sender(topic: BatchTopic, payload: bytes) -> str:
    return columnar.decode(COLUMNAR_KINDS[topic.kind], payload).sender


@pytest.mark.system
@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", sorted(BATCH_CASES))
@pytest.mark.parametrize("variant", ["mtls", "usrpwd"])
def test_only_the_owner_identity_can_put_a_batch(variant: str, kind: str, request: pytest.FixtureRequest) -> None:
    pair: SecuredPair = request.getfixturevalue(variant)
    case = BATCH_CASES[kind]
    topic, far = case.topic, "a" if case.owner_router == "b" else "b"
    owner_key = topic.key(FLEET, case.owner)
    consumed, observed = Inbox(binary=True), Inbox(binary=True)
    labels: dict[bytes, str] = {}  # payload -> who put it
    seqs = itertools.count()

    def batch(label: str, sender: str) -> bytes:
        payload = batch_payload(topic, sender, next(seqs))
        labels[payload] = label
        return payload

    with ExitStack() as stack:
        owner = stack.enter_context(opened(pair.client(case.owner, case.owner_router)))
        consumer = stack.enter_context(opened(pair.client(case.consumer, far)))
        observer = stack.enter_context(opened(pair.client(OBSERVER, far)))  # read-only: receives every batch
        intruders = {
            (identity, router): stack.enter_context(opened(pair.client(identity, router)))
            for identity in (*SERVICES, "guest", OBSERVER)
            if identity != case.owner
            for router in ("a", "b")
        }
        for (identity, router), session in intruders.items():
            assert session.info.routers_zid(), f"{identity}@{router} is connected: only the policy stands in its way"
        subscribers = [
            consumer.declare_subscriber(topic.all_senders(FLEET), consumed),  # as the services subscribe
            observer.declare_subscriber(batch_keys(FLEET), observed),  # as the recorder subscribes
        ]
        try:
            for inbox in (consumed, observed):
                deliver(owner, owner_key, batch("owner-first", case.owner), inbox, timeout=20)
            for k in range(10):
                for (identity, router), session in intruders.items():
                    # A spoofed sender on the owner's own key, and a batch under the intruder's own name.
                    session.put(owner_key, batch(f"{identity}@{router} as {case.owner}", case.owner))
                    session.put(topic.key(FLEET, identity), batch(f"{identity}@{router}", identity))
                owner.put(owner_key, batch(f"owner-{k}", case.owner))
                time.sleep(0.02)
            for inbox in (consumed, observed):
                deliver(owner, owner_key, batch("owner-last", case.owner), inbox, timeout=10)
            time.sleep(0.5)  # anything still in flight arrives
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()

    for who, inbox in ((case.consumer, consumed), (OBSERVER, observed)):
        got = [labels.get(payload, payload) for payload in inbox.payloads]
        assert all(f"owner-{k}" in got for k in range(10)), (who, got)
        intruding = [label for label in got if not label.startswith("owner-")]
        assert intruding == [], f"{who} received {topic.schema.__name__}s from other identities: {intruding}"
        assert all(batch_sender(topic, payload) == case.owner for payload in inbox.payloads)
        assert any(is_columnar(payload) for payload in inbox.payloads), "both encodings went through"


# -- the deploy files ---------------------------------------------------------------


def acl(relative: str) -> dict[str, Any]:
    value = config_json(deploy_config(relative), "access_control")
    assert isinstance(value, dict)
    return value


def allowed(policy: dict[str, Any], message: str, flow: str, key: str) -> set[str]:
    """The subjects whose policies allow ``message`` in ``flow`` on ``key``, as a router decides.

    A rule applies when one of its key expressions *includes* ``key`` (the routers' test), with Zenoh's
    own semantics: ``zentrack/**`` includes ``zentrack/f/r1/cmd`` but not ``zentrack/f/@batch/cmd/c``.
    """
    rules = {
        r["id"]
        for r in policy["rules"]
        if message in r["messages"]
        and flow in r["flows"]
        and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
    }
    return {s for p in policy["policies"] if rules & set(p["rules"]) for s in p["subjects"]}


OWNER = {"cmd": "controller", "odom": "robots", "status": "robots", "reference": "planner", "mission_state": "planner"}
READERS = {
    "cmd": {"robots", "observers"},
    "odom": {"planner", "controller", "observers"},
    "reference": {"controller", "observers"},
    "status": {"observers"},
    "mission_state": {"observers"},
}
SUBJECTS = {"planner", "controller", "robots", "observers", "routers"}


@pytest.mark.timeout(30)
def test_deploy_configs_are_consistent() -> None:
    for path in sorted(DEPLOY.glob("*/*.json5")):
        relative = str(path.relative_to(DEPLOY))
        config = deploy_config(relative)
        mode = config_json(config, "mode")
        assert mode == ("router" if path.name.startswith("router") else "client"), relative
        assert config_json(config, "scouting/multicast/enabled") is False, f"{relative}: multicast scouting on"
        if mode == "client":
            assert config_json(config, "connect/endpoints"), f"{relative}: a client needs its router"
    for variant in ("mtls", "usrpwd"):
        policy = acl(f"{variant}/router-a.json5")
        assert policy == acl(f"{variant}/router-b.json5"), f"{variant}: the routers enforce different policies"
        assert policy["enabled"] is True and policy["default_permission"] == "deny"
        assert all(r["permission"] == "allow" for r in policy["rules"]), "a deny rule would need its own check"
        # Every topic, per robot and batched (a new one needs a rule: this fails until it has one), has
        # exactly one writer besides the relaying routers, and the same readers on both wires.
        keys = [(topic.kind, topic.key(FLEET, "r1"), topic.all_robots(FLEET)) for topic in TOPICS]
        keys += [
            (topic.kind, topic.key(FLEET, sender), topic.all_senders(FLEET))
            for topic in BATCH_TOPICS
            for sender in ("planner", "controller", "robot-sim", "controller-1", "guest")
        ]
        for kind, key, subscription in keys:
            assert allowed(policy, "put", "ingress", key) == {OWNER[kind], "routers"}, (variant, key)
            assert allowed(policy, "put", "egress", key) == READERS[kind] | {"routers"}, (variant, key)
            for flow in ("ingress", "egress"):
                assert allowed(policy, "declare_subscriber", flow, subscription) == SUBJECTS, (variant, subscription)
        for flow in ("ingress", "egress"):  # the recorder's and the monitor's subscriptions
            assert allowed(policy, "declare_subscriber", flow, batch_keys(FLEET)) == SUBJECTS, variant
        # No service may put anything else: a kind with no batch, a key of no topic, another root.
        for key in (
            f"zentrack/{FLEET}/@batch/status/robot-sim",
            f"zentrack/{FLEET}/@batch/other/controller",
            f"zentrack/{FLEET}/@batch/cmd",
            f"zentrack/{FLEET}/@batch/cmd/controller/r1",
            f"zentrack/{FLEET}/r1/other",
            f"zentrack/{FLEET}/@alive/controller/controller",
            f"elsewhere/{FLEET}/r1/cmd",
        ):
            assert allowed(policy, "put", "ingress", key) <= {"routers"}, (variant, key)
        assert "status" not in BATCH_TOPIC_BY_KIND, "a status batch needs its rules (put-status, get-status)"
        # The epoch (zentrack/<fleet>/@epoch): only the planner answers it; the services that need it ask it.
        epoch = epoch_key(FLEET)
        assert allowed(policy, "declare_queryable", "ingress", epoch) == {"planner", "routers"}, variant
        assert allowed(policy, "reply", "ingress", epoch) == {"planner", "routers"}, variant
        assert allowed(policy, "query", "egress", epoch) == {"planner", "routers"}, variant
        askers = {"planner", "robots", "observers", "routers"}
        assert allowed(policy, "query", "ingress", epoch) == askers, variant
        assert allowed(policy, "reply", "egress", epoch) == askers, variant
        # Missions: only an operator sends them (the controller, robot-sim and recorder identities cannot);
        # only the planner answers; observers (the operator among them) ask each robot's mission state.
        for mission in (mission_key(FLEET, "r1"), mission_key(FLEET, "*"), mission_key("*", "r1")):
            assert allowed(policy, "query", "ingress", mission) == {"operators", "routers"}, (variant, mission)
            assert allowed(policy, "reply", "egress", mission) == {"operators", "routers"}, (variant, mission)
            assert allowed(policy, "declare_queryable", "ingress", mission) == {"planner", "routers"}, variant
            assert allowed(policy, "reply", "ingress", mission) == {"planner", "routers"}, variant
            assert allowed(policy, "query", "egress", mission) == {"planner", "routers"}, variant
        state = MISSION_STATE.key(FLEET, "r1")
        assert allowed(policy, "query", "ingress", state) == {"observers", "routers"}, variant
        assert allowed(policy, "declare_queryable", "ingress", state) == {"planner", "routers"}, variant
        # The health of every service stays everyone's to ask and answer.
        health = health_key(FLEET, "controller", "controller")
        assert allowed(policy, "query", "ingress", health) == SUBJECTS, variant
        assert allowed(policy, "declare_queryable", "ingress", health) == SUBJECTS, variant
        for service in SERVICES:
            client = deploy_config(f"{variant}/{service}.json5")
            if variant == "mtls":
                assert config_json(client, "transport/link/tls/connect_certificate") == f"certs/{service}.pem"
                assert config_json(client, "transport/link/tls/enable_mtls") is True
            else:
                assert config_json(client, "transport/auth/usrpwd/user") == service
    users = (DEPLOY / "usrpwd" / "users.txt.example").read_text().split()
    assert {line.split(":")[0] for line in users} == {*SERVICES, "router-b"}
    assert MAKE_CERTS.stat().st_mode & 0o111, "deploy/make-certs.sh is executable"
