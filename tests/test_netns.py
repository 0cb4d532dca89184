"""A fleet spread over network namespaces, joined through a router: a link cut and restored.

Layout (deploy/README.md's several-hosts layout, with namespaces for hosts)::

    ns "ctl"  planner, controller ──veth── root ns: zentrack router ──veth── ns "sim": robot-sim
              (clients of 10.x.y.5)           (deploy/plain/router-a.json5)       (client of 10.x.y.1)
                                                    └── 127.0.0.1: the test's observer

Every service is a client (deploy/plain/client.json5, multicast scouting
off) of the router's address on its own veth link, and so is the test's
observer, on loopback in the root namespace: it sees what reaches the router.
It understands both wires of the protocol: the batched one
(``zentrack/<fleet>/@batch/{odom,cmd}/<sender>``, one message per step whose
items are the robots' messages), the services' default and the test's first
run, and the per-robot one (``zentrack/<fleet>/<robot>/{odom,cmd}``), the
second run's, with ``--wire robot``; each run checks that the messages came
on its wire only.

The fleet: two robots (a line and a circle) that start on their paths, at
0.3 m/s. Once commands flow, the robot-sim's link is cut from the router's
side (``ip link set <veth> down``) for ``CUT_S``, then brought back up.

* While cut, no command reaches the robots: robot-sim's watchdog
  (``--command-timeout``) must start braking each robot between
  command_timeout - 0.1 s and command_timeout + 0.4 s after the cut, and
  bring it to rest (v = ω = 0) within the braking time at its acceleration
  bounds (|v|/a_max) after that, then stay at rest until the link is back.
  The observation is robot-sim's own log, which records each robot's state
  change (tracking -> braking -> stopped -> tracking) with a timestamp: the
  only view of the robots while their namespace is cut off from everything
  else, on the same clock as the test's.
* Once restored, the robots (which fell behind their moving references)
  resume tracking and converge again: the observer sees their position error
  to the reference, recomputed from the fleet file at each odometry's stamp,
  go back under ``CONVERGED_M``.

Skipped, with the reason, where network namespaces cannot be created (not
root, no ``ip``, no veth). Names are unique per run; the namespaces (and
their veth pairs) are deleted in a ``finally``, after the processes the test
started are stopped.
"""

from __future__ import annotations

import math
import os
import re
import secrets
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh
from deploy_helpers import DEPLOY, Proc, cli, deploy_config, free_port, wait_router_up
from fault_helpers import FLEET_TOML as FAULT_FLEET_TOML
from support import decode_batch, wait_for

from zentrack.schemas.columnar import is_columnar
from zentrack.schemas.fleet import load_fleet
from zentrack.schemas.messages import AccelerationCommand, Odometry
from zentrack.schemas.topics import COMMAND, COMMAND_BATCH, ODOMETRY, ODOMETRY_BATCH
from zentrack.services.core.reference_path import ReferencePaths, posture_at

pytestmark = pytest.mark.system  # network namespaces and service processes

FLEET_NAME = "netns"
COMMAND_TIMEOUT = 0.5
DT = 0.02
START_DELAY = 8.0  # from the services' start to the paths' epoch: time for 4 processes to import and connect
CUT_S = 3.0
CONVERGED_M = 0.05
FELL_BEHIND_M = 0.3  # 3 s without commands at 0.3 m/s: the robots fall most of a metre behind

FLEET_TOML = FAULT_FLEET_TOML.format(name=FLEET_NAME, dt=DT)  # the fault tests' two slow robots
ROBOTS = ("line", "circle")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "creating network namespaces needs root (CAP_SYS_ADMIN, CAP_NET_ADMIN)"
    probe = f"zt-probe-{secrets.token_hex(3)}"
    added = ip("netns", "add", probe, check=False)
    if added.returncode != 0:
        return f"`ip netns add` failed: {added.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


def _batch_wire(payload: bytes) -> str:
    return "columns" if is_columnar(payload) else "batch"


@dataclass
class Namespaces:
    """Two namespaces "sim" and "ctl", each with a veth link to the root namespace."""

    token: str = field(default_factory=lambda: secrets.token_hex(3))
    created: list[str] = field(default_factory=list)
    links: list[str] = field(default_factory=list)
    subnet: str = ""

    def name(self, role: str) -> str:
        return f"zt-{role}-{self.token}"

    def veth(self, role: str) -> str:
        return f"zt{role[0]}{self.token}"  # 9 characters: under the 15 of IFNAMSIZ

    def router_ip(self, role: str) -> str:
        return f"{self.subnet}.{1 if role == 'sim' else 5}"

    def service_ip(self, role: str) -> str:
        return f"{self.subnet}.{2 if role == 'sim' else 6}"

    def create(self) -> None:
        self.subnet = free_subnet()
        for role in ("sim", "ctl"):
            ns, host_side, ns_side = self.name(role), self.veth(role), self.veth(role) + "p"
            ip("netns", "add", ns)
            self.created.append(ns)
            ip("link", "add", host_side, "type", "veth", "peer", "name", ns_side)
            self.links.append(host_side)
            ip("link", "set", ns_side, "netns", ns)
            ip("addr", "add", f"{self.router_ip(role)}/30", "dev", host_side)
            ip("link", "set", host_side, "up")
            ip("-n", ns, "addr", "add", f"{self.service_ip(role)}/30", "dev", ns_side)
            ip("-n", ns, "link", "set", ns_side, "up")
            ip("-n", ns, "link", "set", "lo", "up")

    def delete(self) -> None:
        for ns in self.created:
            ip("netns", "del", ns, check=False)  # takes the namespace's end of its veth pair, and so the pair
        for link in self.links:
            if ip("link", "show", link, check=False).returncode == 0:
                ip("link", "del", link, check=False)

    def run(self, role: str, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.name(role), *args]


def free_subnet() -> str:
    """10.a.b (a /29 at .0) that no address or route of this host uses."""
    taken = ip("-4", "-o", "addr", "show").stdout + ip("-4", "route", "show", "table", "all").stdout
    for _ in range(100):
        subnet = f"10.{secrets.randbelow(150) + 100}.{secrets.randbelow(256)}"
        if f"{subnet}." not in taken:
            return subnet
    raise AssertionError("no free 10.x.y.0/29 found")


@contextmanager
def namespaces() -> Iterator[Namespaces]:
    spaces = Namespaces()
    try:
        try:
            spaces.create()
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"this machine cannot link namespaces by veth: {' '.join(exc.cmd)}: {exc.stderr.strip()}")
        yield spaces
    finally:
        spaces.delete()


class Observer:
    """Odometry and commands of the fleet as they reach the router, on either wire, with arrival times."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.odometry: dict[str, list[tuple[float, Odometry]]] = {r: [] for r in ROBOTS}
        self.commands: dict[str, list[float]] = {r: [] for r in ROBOTS}
        self.wires: dict[tuple[str, str], int] = {}  # (kind, wire) -> messages (a batch counts 1)
        self._odometry = msgspec.json.Decoder(Odometry).decode
        self._command = msgspec.json.Decoder(AccelerationCommand).decode
        self.subscribers = [
            session.declare_subscriber(ODOMETRY.all_robots(FLEET_NAME), self._on_odometry),
            session.declare_subscriber(ODOMETRY_BATCH.all_senders(FLEET_NAME), self._on_odometry_batch),
            session.declare_subscriber(COMMAND.all_robots(FLEET_NAME), self._on_command),
            session.declare_subscriber(COMMAND_BATCH.all_senders(FLEET_NAME), self._on_command_batch),
        ]

    def _odometry_in(self, wire: str, messages: list[Odometry]) -> None:
        now = time.time()
        with self.lock:
            self._count(ODOMETRY.kind, wire)
            for message in messages:
                self.odometry[message.robot_id].append((now, message))

    def _commands_in(self, wire: str, messages: list[AccelerationCommand]) -> None:
        now = time.time()
        with self.lock:
            self._count(COMMAND.kind, wire)
            for message in messages:
                self.commands[message.robot_id].append(now)

    def _count(self, kind: str, wire: str) -> None:
        self.wires[kind, wire] = self.wires.get((kind, wire), 0) + 1

    def _on_odometry(self, sample: zenoh.Sample) -> None:
        self._odometry_in("robot", [self._odometry(sample.payload.to_bytes())])

    def _on_odometry_batch(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        self._odometry_in(_batch_wire(payload), decode_batch(ODOMETRY_BATCH, payload).messages())

    def _on_command(self, sample: zenoh.Sample) -> None:
        self._commands_in("robot", [self._command(sample.payload.to_bytes())])

    def _on_command_batch(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        self._commands_in(_batch_wire(payload), decode_batch(COMMAND_BATCH, payload).messages())

    def wires_seen(self) -> dict[tuple[str, str], int]:
        with self.lock:
            return dict(self.wires)

    def commanded_since(self, since: float) -> bool:
        with self.lock:
            return all(any(t >= since for t in self.commands[r]) for r in ROBOTS)

    def since(self, robot: str, since: float) -> list[tuple[float, Odometry]]:
        with self.lock:
            return [(t, o) for t, o in self.odometry[robot] if t >= since]

    def close(self) -> None:
        for subscriber in self.subscribers:
            subscriber.undeclare()


class Errors:
    """Position error of an odometry message to its robot's reference at the message's stamp."""

    def __init__(self, fleet_file: Path, epoch: float) -> None:
        fleet = load_fleet(fleet_file)
        self.row = {spec.id: i for i, spec in enumerate(fleet.robots)}
        self.paths = ReferencePaths.from_specs(list(fleet.robots))
        self.epoch = epoch

    def __call__(self, odometry: Odometry) -> float:
        i = self.row[odometry.robot_id]
        path = ReferencePaths(*(column[[i]] for column in self.paths))
        reference = posture_at(path, np.array([odometry.stamp - self.epoch]))
        return math.hypot(odometry.x - float(reference.x[0]), odometry.y - float(reference.y[0]))


TRANSITION = re.compile(
    r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) zentrack\.robot_sim \w+ robot (\S+): (\w+) -> (\w+)", re.MULTILINE
)


def transitions(log: str) -> list[tuple[float, str, str]]:
    """(Unix time, robot, new state) of every state change in robot-sim's log (local-time timestamps)."""
    found = []
    for stamp, robot, _old, new in TRANSITION.findall(log):
        at = datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()
        found.append((at, robot, new))
    return found


@pytest.mark.timeout(90)
@pytest.mark.parametrize("wire", ["columns", "robot"])  # columns: the services' default, no --wire given
def test_robots_brake_when_their_link_is_cut_and_converge_when_it_is_back(wire: str, tmp_path: Path) -> None:
    reason = netns_unavailable()
    if reason:
        pytest.skip(f"this machine cannot create network namespaces: {reason}")
    with namespaces() as spaces:
        run_fleet(spaces, tmp_path, wire)


def run_fleet(spaces: Namespaces, tmp_path: Path, wire: str) -> None:
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(FLEET_TOML)
    limits = load_fleet(fleet_file).robot_limits
    logs = tmp_path / "logs"
    port = free_port()
    processes: list[Proc] = []
    try:
        router = Proc(
            cli(
                "router", "--zenoh-config", str(DEPLOY / "plain" / "router-a.json5"),
                "--listen", f"tcp/{spaces.router_ip('sim')}:{port}",
                "--listen", f"tcp/{spaces.router_ip('ctl')}:{port}",
                "--listen", f"tcp/127.0.0.1:{port}",
            ),
            logs, "router",
        )  # fmt: skip
        processes.append(router)
        wait_router_up(router)
        epoch = time.time() + START_DELAY

        def service(role: str, command: str, *extra: str) -> Proc:
            args = (
                command, "--fleet", str(fleet_file), "--clock", "real-time", *extra,
                "--zenoh-mode", "client", "--zenoh-config", str(DEPLOY / "plain" / "client.json5"),
                "--connect", f"tcp/{spaces.router_ip(role)}:{port}", "--no-multicast-scouting",
            )  # fmt: skip
            proc = Proc(spaces.run(role, *cli(*args)), logs, command)
            processes.append(proc)
            return proc

        wire_flag = () if wire == "columns" else ("--wire", wire)  # the controller answers on the wire it hears
        service("ctl", "planner", "--epoch", repr(epoch), *wire_flag)
        service("ctl", "controller")
        sim = service("sim", "robot-sim", "--epoch", repr(epoch), "--command-timeout", str(COMMAND_TIMEOUT), *wire_flag)

        observer_config = deploy_config("plain/client.json5")
        observer_config.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        session = zenoh.open(observer_config)
        try:
            observer = Observer(session)
            try:
                check_cut_and_restore(spaces, sim, observer, Errors(fleet_file, epoch), limits.a_max, processes)
                # Everything came on the wire of this run, none on the other.
                seen = observer.wires_seen()
                assert {w for _, w in seen} == {wire}, seen
                assert {k for k, _ in seen} == {ODOMETRY.kind, COMMAND.kind}, seen
            finally:
                observer.close()
        finally:
            session.close()
    except BaseException:
        print("\n".join(p.report() for p in processes))
        raise
    finally:
        codes = {p.name: p.stop() for p in reversed(processes)}
    assert set(codes.values()) == {0}, codes


def check_cut_and_restore(
    spaces: Namespaces, sim: Proc, observer: Observer, error: Errors, a_max: float, processes: list[Proc]
) -> None:
    def running() -> None:
        for p in processes:
            if p.popen.poll() is not None:
                raise AssertionError(f"{p.name} exited early\n{p.report()}")

    # Commands flow to both robots, and they track their paths.
    def tracking() -> bool:
        running()
        now = time.time()
        if not observer.commanded_since(now - 0.2):
            return False
        recent = [error(o) for r in ROBOTS for _, o in observer.since(r, now - 1.0)]
        return len(recent) > 50 and max(recent) < CONVERGED_M

    wait_for(tracking, timeout=START_DELAY + 25, what="both robots tracking under commands", interval=0.1)
    speed = max(abs(o.v) for r in ROBOTS for _, o in observer.since(r, time.time() - 0.5))

    cut_before = time.time()
    ip("link", "set", spaces.veth("sim"), "down")
    cut_after = time.time()
    time.sleep(CUT_S)
    ip("link", "set", spaces.veth("sim"), "up")
    restored = time.time()

    # Converged again: every robot's odometry of the last second is on its reference.
    def converged() -> bool:
        running()
        now = time.time()
        recent = {r: [error(o) for _, o in observer.since(r, now - 1.0) if o.stamp > restored] for r in ROBOTS}
        return all(len(e) > 30 and max(e) < CONVERGED_M for e in recent.values())

    wait_for(converged, timeout=20, what="the robots to converge again after the link came back", interval=0.1)
    converged_at = time.time()

    # They had fallen behind: the cut stopped them while their references went on.
    behind = {r: max(error(o) for _, o in observer.since(r, restored) if o.stamp > restored) for r in ROBOTS}
    assert all(e > FELL_BEHIND_M for e in behind.values()), behind

    # robot-sim's own account of the cut.
    braking_time = speed / a_max
    changes = transitions(sim.output())
    for robot in ROBOTS:
        during = [(t, state) for t, r, state in changes if r == robot and t >= cut_before - 0.1]
        print(  # shown with the failure report, or with -s
            f"{robot}: cut {cut_after - cut_before:.3f} s, restored +{restored - cut_before:.3f} s, "
            f"converged +{converged_at - cut_before:.3f} s, behind {behind[robot]:.2f} m, states after the cut: "
            + ", ".join(f"{state} +{t - cut_before:.3f} s" for t, state in during)
        )
        states = [state for _, state in during]
        assert states[:3] == ["braking", "stopped", "tracking"], (robot, during)
        (braked, _), (stopped, _), (resumed, _) = during[:3]
        assert cut_before + COMMAND_TIMEOUT - 0.1 <= braked <= cut_after + COMMAND_TIMEOUT + 0.4, (
            f"{robot}: braking {braked - cut_before:.3f} s after the cut, command timeout {COMMAND_TIMEOUT} s"
        )
        assert stopped <= braked + braking_time + 0.4, (
            f"{robot}: at rest {stopped - braked:.3f} s after braking from {speed:.2f} m/s at {a_max} m/s²"
        )
        assert restored - 0.1 <= resumed <= converged_at, f"{robot}: tracking again {resumed - restored:.3f} s"
