"""Where the viewer serves Foxglove, and the links that open it there."""

from __future__ import annotations

import ipaddress

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
"""Foxglove's own default WebSocket port: the app's "Open connection" dialog proposes it."""


def parse_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` (on 127.0.0.1) as (host, port)."""
    host, colon, port = address.rpartition(":")
    host = host.strip("[]") if colon else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"a Foxglove address is [HOST:]PORT, got {address!r}") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"port {number} is out of range (0-65535)")
    return host or DEFAULT_HOST, number


def urls(host: str, port: int) -> list[str]:
    """What to open: the WebSocket address (the app's "Open connection"), and links that open it directly."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    address = f"ws://{shown}:{port}"
    return [
        address,
        f"foxglove://open?ds=foxglove-websocket&ds.url={address}",
        f"https://app.foxglove.dev/?ds=foxglove-websocket&ds.url={address}",
    ]


DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1, localhost): no other machine reaches it."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to any address


def check_publishing(host: str, *, publish: bool, remote: bool) -> None:
    """Refuse client publishing on an address other machines reach unless ``remote`` says so: the WebSocket
    has no authentication, so whoever reaches the port could steer the robots."""
    if publish and not remote and not is_loopback(host):
        raise ValueError(
            f"--foxglove-publish on {host}, which other machines may reach: anyone who connects could steer the "
            "robots (the WebSocket has no authentication). Serve on 127.0.0.1, or add --foxglove-publish-any"
        )
