"""``zentrack router``: a Zenoh router for a fleet spread over several hosts."""

from __future__ import annotations

import typer

from ..services.fleet.router import router_options, run_router
from ..services.runtime.transport import ZenohOptions
from .errors import clear_errors
from .zenoh_options import zenoh_connection


@zenoh_connection(mode_help=None)  # a router, whatever the --zenoh-config file says
def router(*, connection: ZenohOptions) -> None:
    """Run a Zenoh router until SIGINT or SIGTERM (one per host; see deploy/README.md).

    The services of a host connect to its router as clients (--zenoh-mode client
    --connect tcp/HOST:7447); the routers of the other hosts connect to it with
    --connect. TLS, user/password authentication and access control come from
    the --zenoh-config file (deploy/).
    """
    with clear_errors():
        options = router_options(
            listen=connection.listen,
            connect=connection.connect,
            config_file=connection.config_file,
            multicast_scouting=connection.multicast_scouting,
        )
        raise typer.Exit(run_router(options))
