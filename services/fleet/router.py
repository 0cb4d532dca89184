"""A Zenoh router in a zentrack process: ``zentrack router``.

A fleet spread over several hosts runs one router per host (see
``deploy/README.md``): the services of a host connect to it as clients, and
the routers connect to each other. The router is a Python session in router
mode, configured like every other session (``transport.zenoh_config``: a
JSON5 file overridden by the flags), so the same file format carries its TLS,
user/password and access-control settings. It logs each link that comes and
goes, with the identity the link authenticated with (a TLS certificate's
common name) when there is one, and runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import json
import logging
import signal
import threading

import zenoh

from ..runtime.transport import ZenohOptions, open_session, zenoh_config

log = logging.getLogger("zentrack.router")


def router_options(
    *,
    listen: tuple[str, ...] = (),
    connect: tuple[str, ...] = (),
    config_file: str | None = None,
    multicast_scouting: bool = True,
) -> ZenohOptions:
    """The options of a router session: router mode, whatever the file says."""
    return ZenohOptions(
        mode="router", listen=listen, connect=connect, config_file=config_file, multicast_scouting=multicast_scouting
    )


def configured(config: zenoh.Config, key: str) -> str:
    """A setting of ``config`` for the log line ("default" when unset)."""
    try:
        value = json.loads(config.get_json(key))
    except Exception:  # an unknown key: nothing to show
        return "?"
    if value is None or value == []:
        return "default"
    return ", ".join(value) if isinstance(value, list) else json.dumps(value)


def _log_link(event: zenoh.LinkEvent) -> None:
    link = event.link
    identity = link.auth_identifier
    who = f" as {identity!r}" if identity else ""
    if event.kind == zenoh.SampleKind.PUT:
        log.info("link up: %s %s <- %s%s", link.zid, link.src, link.dst, who)
    else:
        log.info("link down: %s %s <- %s%s", link.zid, link.src, link.dst, who)


def run_router(options: ZenohOptions, *, stop: threading.Event | None = None) -> int:
    """Run a router session until ``stop`` is set (by SIGINT/SIGTERM when not given); close it."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    zenoh.init_log_from_env_or("error")
    stop_requested = stop if stop is not None else threading.Event()
    previous = {}
    if stop is None:

        def request_stop(signum: int, _frame: object) -> None:
            stop_requested.set()

        previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        config = zenoh_config(options)  # the same as open_session's, for the log line
        with open_session(options) as session, session.info.declare_link_events_listener(_log_link, history=True):
            log.info(
                "router %s up: listening on %s; connecting to %s",
                session.info.zid(),
                configured(config, "listen/endpoints"),
                configured(config, "connect/endpoints"),
            )
            stop_requested.wait()
            log.info("router %s stopping", session.info.zid())
        return 0
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
