"""A two-host sharded fleet: shard 0 in one network namespace, shard 1 in another, a router each.

Layout (docs/scaling.md, "Shards")::

    ns host-a: router A, planner-0, controller-0, robot-sim-0  ──veth──  ns host-b: router B, planner-1, ...
               (services: clients of their router on the          10.x.y.1 ↔ 10.x.y.2  (router B connects to A)
               namespace's own loopback)

Four robots, dealt as ``fleet launch --shards 2`` deals them (r0, r2 | r1, r3); each shard's services are
started with the arguments its process table gives them (``--robots``, ``--references-from``,
``--odometry-from``, ``--commands-from``). Nobody is given ``--epoch``: planner-0 picks it, planner-1
(started once planner-0 has) joins it across the link, and both robot-sims ask for it. Then:

* both planners and both robot-sims use the same epoch;
* over a quiet window, the bytes that cross the link from host-b to host-a (its veth's counters) are far
  fewer than planner-1's reference batches alone would be: no shard's loop crosses;
* a subscriber on host-a to planner-1's batch then gets them (Zenoh routes on demand), and the link carries
  at least those bytes while it listens;
* each shard's controller received no more than its own planner's and robot-sim's messages, and each
  robot-sim no more than its own controller's commands (their final health, on SIGINT).

Skipped like tests/test_netns.py where namespaces cannot be made.
"""

from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import pytest
from deploy_helpers import DEPLOY, Proc, cli, wait_router_up
from fleet_helpers import free_port, robot_table, write_fleet
from test_deploy_netns import two_hosts
from test_netns import ip, netns_unavailable

from zentrack.schemas.health import decode_health

pytestmark = pytest.mark.system

FLEET = "shards2"
SHARDS = {"host-a": ("r0", "r2"), "host-b": ("r1", "r3")}
START_DELAY = 6.0  # planner-0's start -> epoch: time for the other five services to import and connect
WINDOW_S = 2.0

LISTENER = """\
import json, sys, time
import zenoh
endpoint, key, window = sys.argv[1], sys.argv[2], float(sys.argv[3])
config = zenoh.Config()
config.insert_json5("mode", '"client"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
got = {"samples": 0, "bytes": 0, "senders": []}
def on_sample(sample):
    got["samples"] += 1
    got["bytes"] += len(sample.payload.to_bytes())
    got["senders"] = sorted({*got["senders"], str(sample.key_expr).rsplit("/", 1)[-1]})
with zenoh.open(config) as session:
    subscriber = session.declare_subscriber(key, on_sample)
    time.sleep(0.5)  # the subscription reaches router B
    got = {"samples": 0, "bytes": 0, "senders": []}
    print("listening", flush=True)
    time.sleep(window)
    snapshot = dict(got)
    print("got", json.dumps(snapshot), flush=True)
    subscriber.undeclare()
"""


def link_tx_bytes(prefix: list[str]) -> int:
    """Bytes sent so far by the namespace's veth end (the one link between the hosts)."""
    out = ip("-n", prefix[-1], "-s", "-j", "link", "show").stdout
    return sum(int(link["stats64"]["tx"]["bytes"]) for link in json.loads(out) if link["ifname"] != "lo")


def final_counts(proc: Proc) -> dict[str, int]:
    """The messages a service received and sent, from the final health it logs on SIGINT."""
    found = re.findall(r"final health: (\{.*\})$", proc.stderr(), re.M)
    assert found, proc.report()
    health = decode_health(found[-1])
    return {"received": health.received, "sent": health.sent}


def epoch_of(proc: Proc) -> float:
    return float(proc.wait_for_output(r"epoch (\S+) \((?:now \+|joined|from the planner)", timeout=30).group(1))


@pytest.mark.timeout(60)
def test_a_two_host_sharded_fleet_keeps_each_shard_on_its_host(tmp_path: Path) -> None:
    reason = netns_unavailable()
    if reason:
        pytest.skip(f"this machine cannot create network namespaces: {reason}")
    fleet = write_fleet(
        tmp_path / "fleet.toml", FLEET, [robot_table(f"r{i}", path="line", y0=10.0 * i, ey0=0.2) for i in range(4)]
    )
    logs = tmp_path / "logs"
    processes: list[Proc] = []
    with two_hosts() as (in_a, in_b, subnet):
        prefix = {"host-a": in_a, "host-b": in_b}
        link, local = free_port(), free_port()
        try:

            def start(host: str, name: str, *args: str) -> Proc:
                proc = Proc([*prefix[host], *cli(*args)], logs, f"{host}-{name}")
                processes.append(proc)
                return proc

            routers = {}
            for host, address, connect in (("host-a", 1, ()), ("host-b", 2, ("--connect", f"tcp/{subnet}.1:{link}"))):
                routers[host] = start(
                    host, "router", "router", "--zenoh-config", str(DEPLOY / "plain" / f"router-{host[-1]}.json5"),
                    "--listen", f"tcp/{subnet}.{address}:{link}", "--listen", f"tcp/127.0.0.1:{local}", *connect,
                )  # fmt: skip
            for router in routers.values():
                wait_router_up(router)

            def service(host: str, i: int, command: str, *extra: str) -> Proc:
                return start(
                    host, f"{command}-{i}", command, "--fleet", str(fleet), "--name", f"{command}-{i}",
                    "--robots", ",".join(SHARDS[host]), *extra, "--zenoh-mode", "client",
                    "--connect", f"tcp/127.0.0.1:{local}", "--no-multicast-scouting",
                )  # fmt: skip

            # As docs/scaling.md runs planner i: --odometry-from robot-sim-i (its shard's robots are the ones its
            # measured discs take in real time, so no other shard's odometry crosses to its host).
            planners = {"host-a": service("host-a", 0, "planner", "--odometry-from", "robot-sim-0",
                                          "--start-delay", str(START_DELAY))}  # fmt: skip
            sims, controllers = {}, {}
            for i, host in enumerate(SHARDS):
                controllers[host] = service(
                    host, i, "controller", "--references-from", f"planner-{i}", "--odometry-from", f"robot-sim-{i}"
                )
                sims[host] = service(host, i, "robot-sim", "--commands-from", f"controller-{i}")
            epoch = epoch_of(planners["host-a"])
            planners["host-b"] = service("host-b", 1, "planner", "--odometry-from", "robot-sim-1")  # planner-0's epoch
            assert [epoch_of(p) for p in (planners["host-b"], *sims.values())] == [epoch] * 3

            time.sleep(max(0.0, epoch + 1.0 - time.time()))  # every shard's loop is running
            before = link_tx_bytes(in_b)
            time.sleep(WINDOW_S)
            quiet = link_tx_bytes(in_b) - before

            listener_py = tmp_path / "listener.py"
            listener_py.write_text(LISTENER)
            key = f"zentrack/{FLEET}/@batch/reference/*"
            listener = Proc(
                [*in_a, sys.executable, str(listener_py), f"tcp/127.0.0.1:{local}", key, str(WINDOW_S)],
                logs,
                "listener",
            )
            processes.append(listener)
            listener.wait_for_output("listening", timeout=15)
            before = link_tx_bytes(in_b)
            got = json.loads(listener.wait_for_output(r"got (\{.*\})", timeout=15).group(1))
            listened = link_tx_bytes(in_b) - before
            assert listener.wait(timeout=10) == 0, listener.report()
            for proc in processes:
                assert proc.popen.poll() is None or proc is listener, proc.report()
        except BaseException:
            print("\n".join(p.report() for p in processes))
            raise
        finally:
            codes = {p.name: p.stop(grace=10) for p in reversed(processes)}
    assert set(codes.values()) == {0}, codes

    # Both planners' batches reach host-a's listener: planner-1's came over the link because it asked.
    assert got["senders"] == ["planner-0", "planner-1"], got
    assert got["samples"] >= 0.8 * 2 * WINDOW_S / 0.02, got
    planner_1_bytes = got["bytes"] / 2  # two planners of the same size of batch
    assert listened >= planner_1_bytes, (listened, got)
    # Unasked, the link carried a small part of what planner-1's batches alone are (keep-alives only).
    assert quiet < 0.2 * planner_1_bytes, (quiet, planner_1_bytes)

    counts = {p.name: final_counts(p) for p in processes if p.name != "listener" and "router" not in p.name}
    for i, host in enumerate(SHARDS):
        controller, sim = counts[f"{host}-controller-{i}"], counts[f"{host}-robot-sim-{i}"]
        own = counts[f"{host}-planner-{i}"]["sent"] + sim["sent"]  # its planner's references, its robots' odometry
        assert 0.5 * own < controller["received"] <= own, (host, controller, own)
        assert 0.5 * controller["sent"] < sim["received"] <= controller["sent"], (host, sim, controller)
