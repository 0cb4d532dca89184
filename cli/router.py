"""``zentrack router``: a Zenoh router for a fleet spread over several hosts."""

from __future__ import annotations

import typer

from zentrack.cli.errors import clear_errors
from zentrack.cli.options import ConfigOption, ConnectOption, ListenOption, ScoutingOption
from zentrack.services.fleet.router import router_options, run_router


def router(
    listen: ListenOption = None,
    connect: ConnectOption = None,
    zenoh_config: ConfigOption = None,
    multicast_scouting: ScoutingOption = True,
) -> None:
    """Run a Zenoh router until SIGINT or SIGTERM (one per host; see deploy/README.md).

    The services of a host connect to its router as clients (--zenoh-mode client
    --connect tcp/HOST:7447); the routers of the other hosts connect to it with
    --connect. TLS, user/password authentication and access control come from
    the --zenoh-config file (deploy/).
    """
    with clear_errors():
        options = router_options(
            listen=tuple(listen or ()),
            connect=tuple(connect or ()),
            config_file=None if zenoh_config is None else str(zenoh_config),
            multicast_scouting=multicast_scouting,
        )
        raise typer.Exit(run_router(options))
