"""The deployment plan (TOML): which host runs which service of a fleet, and how the hosts are secured.

    fleet = "fleet.toml"          # the fleet file every host gets (relative to the plan's folder)
    security = "mtls"             # "plain" | "mtls" | "usrpwd"
    routers = "star"              # "star": every router links to the first host's | "mesh": to every earlier host's
    [[hosts]]
    name = "host-a"
    address = "10.0.0.1"          # how the other hosts reach it: an IP address or a DNS name
    services = ["router", "planner", "controller", "recorder"]
    [options]                     # DeployOptions; every field optional
    controllers = 2               # controller shards (on the controller's host)

Decoding is strict, as the fleet file's (``decode_toml``): an unknown field or
a wrong type is an error naming its line. What a decoded plan gets wrong as a
whole (a service on no host, two planners, a host no router reaches) is listed
by ``plan_problems``, all at once, before anything is rendered.
"""

from __future__ import annotations

import ipaddress
import re
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from .errors import ConfigError
from .fleet import decode_toml
from .messages import is_valid_name

Security = Literal["plain", "mtls", "usrpwd"]
RouterLayout = Literal["star", "mesh"]
ServiceName = Literal["router", "planner", "controller", "robot-sim", "recorder"]

SERVICE_ORDER: tuple[ServiceName, ...] = ("router", "recorder", "planner", "controller", "robot-sim")
"""Start order on a host: its router first (every service is its client), the recorder before what it records."""
REQUIRED: tuple[ServiceName, ...] = ("planner", "controller", "robot-sim")
SINGLE: tuple[ServiceName, ...] = ("planner", "controller", "robot-sim", "recorder")
"""Services that run on one host only (their shards, ``[options]``, run side by side there)."""

Shards = Annotated[int, msgspec.Meta(ge=1, le=64)]
Port = Annotated[int, msgspec.Meta(ge=1, le=65535)]
Delay = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)]


class Host(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One machine of the fleet and the services it runs."""

    name: str
    address: str
    services: list[ServiceName]


class DeployOptions(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Per-service options and the hosts' layout."""

    controllers: Shards = 1
    robot_sims: Shards = 1
    record: str = "fleet.mcap"
    """The recorder's file, relative to its host's folder (the unit's WorkingDirectory)."""
    start_delay: Delay = 10.0
    """Planner: from its start to the paths' epoch, when it finds no epoch to join (docs/protocol.md)."""
    port: Port = 7447
    """Every router's port for its host's services (and, plain and mtls, for the other routers)."""
    router_port: Port = 7448
    """usrpwd: the routers' mutual-TLS port between hosts."""
    directory: str = "/etc/zentrack"
    """Where each host's folder is copied: the units' WorkingDirectory."""
    user: str = "zentrack"
    """The dedicated system user the units run as."""
    command: str = "/usr/local/bin/zentrack"
    """The ``zentrack`` executable on the hosts (ExecStart, start.sh)."""
    ca: str = "ca"
    """The fleet's CA folder (ca.pem, ca.key, the usrpwd passwords), relative to the plan: reused when there."""


class DeployPlan(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A fleet over several hosts: ``zentrack deploy check`` and ``deploy render`` read it."""

    fleet: str
    security: Security = "plain"
    routers: RouterLayout = "star"
    hosts: list[Host]
    options: DeployOptions = msgspec.field(default_factory=DeployOptions)

    def host_of(self, service: ServiceName) -> Host | None:
        """The (first) host that runs ``service``."""
        return next((h for h in self.hosts if service in h.services), None)

    def router_links(self) -> dict[str, list[str]]:
        """For each host with a router, the hosts whose routers it connects to (``routers`` layout)."""
        routed = [h.name for h in self.hosts if "router" in h.services]
        if self.routers == "star":
            hub = self.hosts[0].name if self.hosts else ""
            return {name: ([hub] if name != hub and hub in routed else []) for name in routed}
        return {name: routed[:i] for i, name in enumerate(routed)}

    def listened_to(self, host: str) -> bool:
        """Whether another router connects to ``host``'s router (its router then listens off loopback)."""
        return any(host in targets for targets in self.router_links().values())


HOSTNAME = re.compile(r"(?=.{1,253}$)(?!-)[A-Za-z0-9-]{1,63}(?<!-)(?:\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*")


def is_address(text: str) -> bool:
    """An IPv4 or IPv6 address, or a DNS host name (RFC 1123 labels), that another host can connect to."""
    try:
        address = ipaddress.ip_address(text)
    except ValueError:
        return HOSTNAME.fullmatch(text) is not None and not re.fullmatch(r"[\d.]+", text)
    return not (address.is_unspecified or address.is_multicast)


def plan_problems(plan: DeployPlan) -> list[str]:
    """Everything wrong with ``plan`` as a whole, one sentence each (empty: it can be rendered)."""
    problems: list[str] = []
    if not plan.hosts:
        return ["the plan has no [[hosts]]"]
    seen: dict[str, str] = {}
    for host in plan.hosts:
        if not is_valid_name(host.name):
            problems.append(f"host name {host.name!r} must be 1-64 letters, digits, '-' or '_'")
        if host.name in seen:
            problems.append(f"host {host.name!r} appears twice")
        seen[host.name] = host.address
        if not is_address(host.address):
            problems.append(f"host {host.name!r}: address {host.address!r} is not an IP address or a host name")
        if len(set(host.services)) != len(host.services):
            problems.append(f"host {host.name!r} lists a service twice")
        if host.services and "router" not in host.services:
            problems.append(
                f"host {host.name!r} has no router, so no router path reaches it: its services "
                f"({', '.join(host.services)}) are clients of their own host's router"
            )
    addresses = [h.address for h in plan.hosts]
    for address in sorted({a for a in addresses if addresses.count(a) > 1}):
        problems.append(f"address {address!r} is given to more than one host")
    for service in REQUIRED:
        if plan.host_of(service) is None:
            problems.append(f"service {service!r} is on no host")
    for service in SINGLE:
        hosts = [h.name for h in plan.hosts if service in h.services]
        if len(hosts) > 1:
            many = "two planners" if service == "planner" else f"{service} on {len(hosts)} hosts"
            problems.append(f"{many} ({', '.join(hosts)}): a fleet runs one (shards: [options])")
    problems += _unreached(plan)
    return problems


def _unreached(plan: DeployPlan) -> list[str]:
    """Hosts that no chain of router links joins to the first host's router."""
    links = plan.router_links()
    if not links:
        return []
    start = plan.hosts[0].name
    if start not in links:
        return [f"the first host {start!r} has no router: with routers = {plan.routers!r} no other host reaches it"]
    joined = {start}
    changed = True
    while changed:
        changed = False
        for name, targets in links.items():
            if name not in joined and (joined & set(targets) or any(name in links[j] for j in joined)):
                joined.add(name)
                changed = True
    return [f"no router path reaches host {name!r}" for name in links if name not in joined]


def decode_plan(text: str, *, source: str = "<plan>") -> DeployPlan:
    """Decode a plan's text strictly; errors name the field and ``source:line``."""
    return decode_toml(text, DeployPlan, source=source)


def load_plan(path: Path) -> DeployPlan:
    """Read and decode a plan file (``ConfigError`` when it cannot be read or decoded)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read plan {path}: {exc.strerror}") from None
    return decode_plan(text, source=str(path))
