"""``zentrack deploy render``: one self-contained folder per host of a deployment plan.

    <out>/<host>/
      fleet.toml              the plan's fleet file
      zenoh/router.json5      the host's router: listen and connect endpoints of the plan's layout
      zenoh/<service>.json5   one client configuration per service (mtls: its certificate; usrpwd: its login)
      certs/                  mtls, usrpwd: ca.pem and this host's own certificates and keys, never ca.key
      users.txt               usrpwd: the router's dictionary (its services, the routers that connect to it)
      systemd/*.service       one unit per process
      start.sh                the same processes, for a host without systemd

The CA (and usrpwd's passwords) live in the plan's ``ca`` folder, made by
deploy/make-certs.sh on first use and reused after: rendering again issues
fresh certificates from the same CA, which is how a certificate is rotated.
"""

from __future__ import annotations

import ipaddress
import json
import secrets
import shutil
import subprocess
from pathlib import Path
from typing import Any

from ...schemas.deploy import SERVICE_ORDER, DeployPlan, Host, plan_problems
from ...schemas.errors import ConfigError
from ...schemas.fleet import load_fleet
from ..fleet.launcher import shards
from ..fleet.service_args import ControllerArgs, PlannerArgs, RecorderArgs, RobotSimArgs
from ..runtime.transport import ZenohOptions
from .host_units import HostProcess, start_script, unit_file
from .zenoh_files import (
    CLIENT_IDENTITY,
    client_config,
    router_config,
    router_identity,
    users_file,
)

MAKE_CERTS = Path(__file__).with_name("make-certs.sh")
"""deploy/make-certs.sh: this package holds a link to it, installed as a copy (package data)."""


def host_processes(plan: DeployPlan, host: Host, robot_ids: list[str], simulated: list[str]) -> list[HostProcess]:
    """The processes of ``host``, in start order, each with its command line (relative paths: its folder)."""
    o = plan.options
    command = o.command
    processes: list[HostProcess] = []

    def connection(service: str) -> ZenohOptions:
        # --zenoh-mode client too: the services' flag (default peer) would override the file's mode.
        return ZenohOptions(mode="client", config_file=f"zenoh/{service}.json5", multicast_scouting=False)

    shared: dict[str, Any] = {"fleet": "fleet.toml", "clock": "real-time"}
    for service in (s for s in SERVICE_ORDER if s in host.services):
        if service == "router":
            processes.append(
                HostProcess("router", "router", (command, "router", "--zenoh-config", "zenoh/router.json5"))
            )
        elif service == "recorder":
            args = RecorderArgs(**shared, name="recorder", out=o.record, connection=connection(service))
            processes.append(HostProcess("recorder", service, (command, *args.to_args()), writes=o.record))
        elif service == "planner":
            planner = PlannerArgs(**shared, name="planner", start_delay=o.start_delay, connection=connection(service))
            processes.append(HostProcess("planner", service, (command, *planner.to_args())))
        elif service == "controller":
            for i, shard in enumerate(shards(robot_ids, o.controllers)):
                name = "controller" if o.controllers == 1 else f"controller-{i}"
                robots = None if o.controllers == 1 else tuple(shard)
                controller = ControllerArgs(**shared, name=name, robots=robots, connection=connection(service))
                processes.append(HostProcess(name, service, (command, *controller.to_args())))
        else:
            every = o.robot_sims == 1 and len(simulated) == len(robot_ids)
            for i, shard in enumerate(shards(simulated, o.robot_sims)):
                name = "robot-sim" if o.robot_sims == 1 else f"robot-sim-{i}"
                sim = RobotSimArgs(
                    **shared, name=name, robots=None if every else tuple(shard), connection=connection(service)
                )
                processes.append(HostProcess(name, service, (command, *sim.to_args())))
    return processes


def _san(address: str) -> str:
    try:
        ipaddress.ip_address(address)
    except ValueError:
        return f"DNS:{address}"
    return f"IP:{address}"


def _identities(plan: DeployPlan, host: Host) -> dict[str, str]:
    """The certificates ``host`` holds: name -> make-certs.sh spec (with SANs for a router)."""
    wanted: dict[str, str] = {}
    if plan.security == "plain" or "router" not in host.services:
        return wanted
    identity = router_identity(host.name)
    wanted[identity] = f"{identity}={_san(host.address)},DNS:{host.name},DNS:localhost,IP:127.0.0.1"
    if plan.security == "mtls":  # usrpwd: the services log in by password, only the routers have certificates
        for service in host.services:
            if service != "router":
                wanted[CLIENT_IDENTITY[service]] = CLIENT_IDENTITY[service]
    return wanted


def _issue(ca: Path, specs: list[str]) -> None:
    if not MAKE_CERTS.is_file():
        raise ConfigError(f"cannot issue certificates: {MAKE_CERTS} not found (a broken zentrack install)")
    done = subprocess.run(["bash", str(MAKE_CERTS), str(ca), *specs], capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise ConfigError(f"deploy/make-certs.sh failed: {done.stderr.strip() or done.stdout.strip()}")


def _passwords(plan: DeployPlan, ca: Path) -> dict[str, str]:
    """usrpwd: every login's password, kept in the CA folder (mode 600) so that a render again keeps them."""
    if plan.security != "usrpwd":
        return {}
    file = ca / "passwords.json"
    known: dict[str, str] = json.loads(file.read_text()) if file.is_file() else {}
    logins = [*CLIENT_IDENTITY.values(), *(router_identity(h.name) for h in plan.hosts)]
    for login in logins:
        known.setdefault(login, secrets.token_urlsafe(24))
    ca.mkdir(parents=True, exist_ok=True)
    file.write_text(json.dumps(known, indent=2) + "\n")
    file.chmod(0o600)
    return known


def _write(path: Path, text: str, mode: int = 0o644) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(mode)


def render(plan: DeployPlan, plan_file: Path, out: Path) -> list[Path]:
    """Write every host's folder under ``out``; returns them. Refuses a plan with problems."""
    problems = plan_problems(plan)
    if problems:
        raise ConfigError("the plan cannot be rendered: " + "; ".join(problems))
    base = plan_file.parent
    fleet_file = (base / plan.fleet).resolve()
    fleet = load_fleet(fleet_file)
    robot_ids = [r.id for r in fleet.robots]
    simulated = [r.id for r in fleet.simulated]
    ca = (base / plan.options.ca).resolve()
    passwords = _passwords(plan, ca)
    specs = [spec for host in plan.hosts for spec in _identities(plan, host).values()]
    if specs:
        _issue(ca, specs)
    folders = []
    for host in plan.hosts:
        folder = out / host.name
        if folder.exists():
            shutil.rmtree(folder)  # a folder is the whole of a host: nothing stale from a previous render
        folder.mkdir(parents=True)
        shutil.copyfile(fleet_file, folder / "fleet.toml")
        secret = 0o600 if plan.security == "usrpwd" else 0o644
        if "router" in host.services:
            _write(
                folder / "zenoh" / "router.json5", json.dumps(router_config(plan, host, passwords), indent=2), secret
            )
        for service in host.services:
            if service != "router":
                config = client_config(plan, service, passwords)
                _write(folder / "zenoh" / f"{service}.json5", json.dumps(config, indent=2) + "\n", secret)
        identities = _identities(plan, host)
        if identities:
            (folder / "certs").mkdir()
            shutil.copyfile(ca / "ca.pem", folder / "certs" / "ca.pem")
            for name in identities:
                shutil.copyfile(ca / f"{name}.pem", folder / "certs" / f"{name}.pem")
                shutil.copyfile(ca / f"{name}.key", folder / "certs" / f"{name}.key")
                (folder / "certs" / f"{name}.key").chmod(0o600)
        if plan.security == "usrpwd":
            _write(folder / "users.txt", users_file(plan, host, passwords), 0o600)
        processes = host_processes(plan, host, robot_ids, simulated)
        for process in processes:
            _write(folder / "systemd" / process.unit, unit_file(plan, host, process))
        _write(folder / "start.sh", start_script(plan, host, processes), 0o755)
        folders.append(folder)
    return folders
