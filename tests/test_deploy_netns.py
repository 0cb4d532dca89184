"""Issue 15's done-when: a two-host plan rendered and run, each host in its own network namespace.

For each security variant, ``zentrack deploy render`` writes host-a (router,
recorder, planner, controller) and host-b (router, robot-sim); each folder's
start.sh runs in a namespace of its own, the two joined by one veth pair
(host-a 10.x.y.1, host-b 10.x.y.2: the plan's addresses), exactly as the
folders would run on two machines. host-b starts first, so its robot-sim
waits for the planner's epoch over the router link; nobody is given
``--epoch``. Then:

* the recorder's file (``zentrack log report``) has both robots under 5 cm at the end (one starts 0.3 m off);
* mtls and usrpwd: an intruder with host-a's planner identity (its certificate, or its login) is connected
  and puts commands, per robot and batched, while the robots track: none reaches the recorder, which
  receives every command that the policy lets through (the policy in force is the rendered one);
* SIGINT to each start.sh stops every service it started (each exits 0, by pid, none is killed).

Skipped like tests/test_netns.py where namespaces cannot be made. Namespaces
and the veth pair are deleted in a ``finally``, after every process is stopped.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from deploy_helpers import Proc
from fault_helpers import FLEET_TOML as FAULT_FLEET_TOML
from fleet_helpers import run_cli
from test_netns import free_subnet, ip, netns_unavailable

from zentrack.services.logs.reader import McapLog

pytestmark = pytest.mark.system

FLEET = "dn"
FLEET_TOML = FAULT_FLEET_TOML.format(name=FLEET, dt=0.02).replace("ey0 = 0.0", "ey0 = 0.3", 1)  # line: 0.3 m off
START_DELAY = 6.0  # planner start -> epoch: host-b's robot-sim is already waiting
RUN_AFTER_EPOCH = 8.0  # the line robot settles in ~3.4 s (zentrack simulate)
CONVERGED_M = 0.05
INTRUDER_MARK = 0.4321  # the intruder's acceleration: found in no recorded command

INTRUDER = """\
import json, sys, time
import zenoh
config, fleet, mark = sys.argv[1], sys.argv[2], float(sys.argv[3])
with zenoh.open(zenoh.Config.from_file(config)) as session:
    print("connected to", [str(z) for z in session.info.routers_zid()], flush=True)
    for seq in range(150):
        stamp = time.time()
        for robot in ("line", "circle"):
            cmd = {"robot_id": robot, "seq": 10**6 + seq, "stamp": stamp, "linear_accel": mark, "angular_accel": mark}
            session.put(f"zentrack/{fleet}/{robot}/cmd", json.dumps(cmd))
            batch = {"sender": "controller", "items": [cmd]}
            session.put(f"zentrack/{fleet}/@batch/cmd/controller", json.dumps(batch))  # a spoofed sender
        session.put(f"zentrack/{fleet}/@batch/cmd/planner", json.dumps({"sender": "planner", "items": [cmd]}))
        time.sleep(0.02)
print("done", flush=True)
"""


@contextmanager
def two_hosts() -> Iterator[tuple[list[str], list[str], str]]:
    """Namespaces host-a and host-b linked by one veth pair: (ip netns exec prefix a, prefix b, subnet)."""
    token = secrets.token_hex(3)
    a, b = f"zt-ha-{token}", f"zt-hb-{token}"
    veth = f"zth{token}"
    made: list[str] = []
    try:
        try:
            subnet = free_subnet()
            for ns in (a, b):
                ip("netns", "add", ns)
                made.append(ns)
            ip("link", "add", veth + "a", "type", "veth", "peer", "name", veth + "b")
            for ns, end, host in ((a, "a", 1), (b, "b", 2)):
                ip("link", "set", veth + end, "netns", ns)
                ip("-n", ns, "addr", "add", f"{subnet}.{host}/30", "dev", veth + end)
                ip("-n", ns, "link", "set", veth + end, "up")
                ip("-n", ns, "link", "set", "lo", "up")
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"this machine cannot link namespaces by veth: {' '.join(exc.cmd)}: {exc.stderr.strip()}")
        yield ["ip", "netns", "exec", a], ["ip", "netns", "exec", b], subnet
    finally:
        for ns in made:
            ip("netns", "del", ns, check=False)  # takes its end of the veth pair, and so the pair
        if ip("link", "show", veth + "a", check=False).returncode == 0:
            ip("link", "del", veth + "a", check=False)


def plan(subnet: str, security: str) -> str:
    return (
        f'fleet = "fleet.toml"\nsecurity = "{security}"\n'
        f'[[hosts]]\nname = "host-a"\naddress = "{subnet}.1"\n'
        'services = ["router", "planner", "controller", "recorder"]\n'
        f'[[hosts]]\nname = "host-b"\naddress = "{subnet}.2"\nservices = ["router", "robot-sim"]\n'
        f'[options]\ncommand = "{Path(sys.executable).with_name("zentrack")}"\nstart_delay = {START_DELAY}\n'
        'record = "run.mcap"\n'
    )


def started_pids(start_sh: Proc) -> dict[str, int]:
    return {name: int(pid) for name, pid in re.findall(r"^started (\S+) \(pid (\d+)\)$", start_sh.stdout(), re.M)}


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return b""


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.timeout(120)
@pytest.mark.parametrize("security", ["plain", "mtls", "usrpwd"])
def test_a_rendered_two_host_plan_runs_in_two_namespaces(security: str, tmp_path: Path) -> None:
    reason = netns_unavailable()
    if reason:
        pytest.skip(f"this machine cannot create network namespaces: {reason}")
    with two_hosts() as (in_a, in_b, subnet):
        (tmp_path / "fleet.toml").write_text(FLEET_TOML)
        (tmp_path / "plan.toml").write_text(plan(subnet, security))
        out = tmp_path / "out"
        rendered = run_cli("deploy", "render", str(tmp_path / "plan.toml"), "--out", str(out), timeout=60)
        assert rendered.returncode == 0, rendered.stderr
        epoch = run_hosts(in_a, in_b, out, tmp_path / "logs", security)
        with McapLog(out / "host-a" / "run.mcap") as log:
            assert log.epoch == epoch, "the recorder keeps the planner's epoch"
        report = run_cli(
            "log", "report", str(out / "host-a" / "run.mcap"), "--out", str(tmp_path / "report"), timeout=60
        )
        assert report.returncode == 0, report.stderr
        metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())["robots"]
        for robot in ("line", "circle"):
            assert metrics[robot]["steps"] > 200, metrics
            assert metrics[robot]["final_position_error_m"] < CONVERGED_M, metrics
        assert metrics["line"]["rms_position_error_m"] > 0.01, "the line robot started off its path"
        if security != "plain":
            assert_no_intruding_command(out / "host-a" / "run.mcap")


def run_hosts(in_a: list[str], in_b: list[str], out: Path, logs: Path, security: str) -> float:
    """Run both hosts' start.sh (host-b first) until after the robots converged, then SIGINT; the epoch."""
    hosts = {
        name: Proc([*prefix, "bash", str(out / name / "start.sh")], logs, name)
        for name, prefix in (("host-b", in_b), ("host-a", in_a))  # host-b first: its robot-sim waits
    }
    intruder: Proc | None = None
    try:
        planner_log = out / "host-a" / "logs" / "planner.log"
        deadline = time.time() + 40
        epoch = None
        while epoch is None:
            for proc in hosts.values():
                assert proc.popen.poll() is None, proc.report()
            found = re.search(r"epoch (\S+) \(now \+ ", planner_log.read_text()) if planner_log.exists() else None
            epoch = float(found.group(1)) if found else None
            assert time.time() < deadline, "the planner logged no epoch\n" + "\n".join(
                p.report() for p in hosts.values()
            )
            time.sleep(0.2)
        wait_log(out / "host-b" / "logs" / "robot-sim.log", f"epoch {epoch!r} (from the planner)", epoch)
        if security != "plain":
            time.sleep(max(0.0, epoch + 1.0 - time.time()))
            script = out.parent / "intruder.py"
            script.write_text(INTRUDER)
            command = [*in_a, sys.executable, str(script), "zenoh/planner.json5", FLEET, repr(INTRUDER_MARK)]
            intruder = Proc(command, logs, "intruder", cwd=out / "host-a")
        time.sleep(max(0.0, epoch + RUN_AFTER_EPOCH - time.time()))
        if intruder is not None:
            assert intruder.wait(timeout=20) == 0, intruder.report()
            assert "connected to ['" in intruder.stdout(), "the intruder is connected: only the policy refuses it"
        for proc in hosts.values():
            assert proc.popen.poll() is None, proc.report()
        pids = {name: started_pids(proc) for name, proc in hosts.items()}
        assert set(pids["host-a"]) == {"router", "recorder", "planner", "controller"}, hosts["host-a"].report()
        assert set(pids["host-b"]) == {"router", "robot-sim"}, hosts["host-b"].report()
        for name in ("host-a", "host-b"):  # SIGINT to start.sh only: it stops what it started
            os.kill(hosts[name].pid, signal.SIGINT)
        for name, proc in hosts.items():
            assert proc.wait(timeout=30) == 0, proc.report()
            stopped = dict(re.findall(r"^stopped (\S+) \(pid \d+\): exit (\d+)$", proc.stdout(), re.M))
            assert stopped == {service: "0" for service in pids[name]}, proc.report()
            assert "killed" not in proc.stdout(), proc.report()
            assert not [pid for pid in pids[name].values() if alive(pid)], proc.report()
        return epoch
    except BaseException:
        for proc in [*hosts.values(), *([intruder] if intruder else [])]:
            print(proc.report())
        for folder in ("host-a", "host-b"):
            for log in sorted((out / folder / "logs").glob("*.log")):
                print(f"--- {folder}/{log.name}\n{log.read_text()[-3000:]}")
        raise
    finally:
        for proc in [*([intruder] if intruder else []), *hosts.values()]:
            proc.stop(grace=20)
        # A start.sh that had to be killed cannot stop its services (they are not of its process group):
        # stop each one it said it started, by its pid, so that a failed run leaves nothing running.
        for proc in hosts.values():
            for name, pid in started_pids(proc).items():
                if alive(pid) and f"zentrack {name}".encode() in _cmdline(pid):  # still that service, not a reused pid
                    os.kill(pid, signal.SIGKILL)


def wait_log(path: Path, text: str, epoch: float) -> None:
    while text not in (path.read_text() if path.exists() else ""):
        assert time.time() < epoch, f"{path.name} has no {text!r} before the epoch"
        time.sleep(0.2)


def assert_no_intruding_command(recording: Path) -> None:
    with McapLog(recording) as log:
        commands = [c.topic for c in log.raw_channels() if c.topic.endswith("/cmd") or "/@batch/cmd/" in c.topic]
        assert f"zentrack/{FLEET}/@batch/cmd/controller" in commands, commands
        assert f"zentrack/{FLEET}/@batch/cmd/planner" not in commands, commands
        count, mark = 0, repr(INTRUDER_MARK).encode()
        for message in log.messages(commands):
            count += 1
            assert mark not in message.message.data, message.channel.topic
        assert count > 300, count  # the controller's batches (50 a second) were recorded all along
