"""``zentrack viewer``: serve a running fleet live to Foxglove (started by ``fleet launch --foxglove``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..services.runtime.service import run_service
from ..services.runtime.transport import ZenohOptions
from ..services.viewer.address import DEFAULT_ADDRESS, check_publishing, parse_address
from ..services.viewer.logic import DEFAULT_VIEW_RATE
from ..services.viewer.node import Viewer
from .errors import clear_errors, fail
from .options import (
    ClockChoice,
    ClockOption,
    FleetOption,
    NameOption,
    SchedulingOption,
    WireChoice,
    fleet_from,
)
from .zenoh_options import zenoh_connection

FoxgloveAddress = Annotated[
    str,
    typer.Option(
        "--foxglove",
        metavar="[HOST:]PORT",
        help="Where the Foxglove WebSocket server listens (a bare PORT: on 127.0.0.1; 0: any free port).",
    ),
]


PUBLISH_HELP = (
    "Let Foxglove clients publish goals: a pose on /<robot>/goal_pose (a PoseStamped or a "
    "foxglove.PoseInFrame, JSON; frame map, world or empty) becomes a goto for that robot (docs/foxglove.md). "
    "The WebSocket has no authentication: loopback only, unless with the -any flag."
)
PUBLISH_REMOTE_HELP = (
    "With --foxglove-publish: allow it on an address other machines reach (0.0.0.0, ...), where anyone who "
    "connects can steer the robots."
)

PublishOption = Annotated[bool, typer.Option("--foxglove-publish", help=PUBLISH_HELP)]
PublishRemoteOption = Annotated[bool, typer.Option("--foxglove-publish-any", help=PUBLISH_REMOTE_HELP)]


@zenoh_connection()
def viewer(
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    name: NameOption = None,
    view_rate: Annotated[
        float,
        typer.Option(
            min=0.1, max=100.0, metavar="HZ", help="Frames a second sent to Foxglove (the fleet runs at 1/dt)."
        ),
    ] = DEFAULT_VIEW_RATE,
    foxglove: FoxgloveAddress = DEFAULT_ADDRESS,
    layout: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Write a Foxglove layout for this fleet's channels to this file and exit (serve nothing).",
        ),
    ] = None,
    layout_wire: Annotated[
        WireChoice,
        typer.Option(
            "--wire",
            help="With --layout: the wire the fleet runs on (fleet launch --wire), which says where the simulated "
            "robots' errors arrive (batched: /derived/<fleet>/errors; robot: each robot's own channel).",
        ),
    ] = WireChoice.columns,
    scheduling: SchedulingOption = None,
    foxglove_publish: PublishOption = False,
    foxglove_publish_any: PublishRemoteOption = False,
    *,
    connection: ZenohOptions,
) -> None:
    """Serve a running fleet live to Foxglove over its WebSocket protocol (open ws://HOST:PORT in the app).

    Subscribes to the fleet's keys (zentrack/<fleet>/*/* and .../@batch/*/*),
    keeps each robot's latest state and sends, at --view-rate, the channels a
    recording's derived ones are: the transforms (/derived/<fleet>/tf), the
    tracking errors (/derived/<fleet>/errors; /derived/<fleet>/<robot>/errors
    for a robot on its own keys), the scene with paths, robots and their
    fading trails (/derived/<fleet>/paths), and each change of a robot's
    safety state (/derived/<fleet>/log). A layout for them:
    docs/foxglove-layout.json (--layout writes one for
    another fleet). A client that cannot keep up loses frames; the
    fleet never waits on the viewer. With --foxglove-publish, a goal pose a
    client publishes on /<robot>/goal_pose is sent to the robot as a goto,
    logged with the client's address and shown on the log channel. Runs
    until SIGINT or SIGTERM.
    """
    with clear_errors():
        config = fleet_from(fleet)
        if layout is not None:
            from ..services.viewer.layout import layout_text  # foxglove's layout types: a tenth of a second

            layout.write_text(layout_text(config, layout_wire.value))
            typer.echo(f"wrote {layout}: import it in Foxglove (Layouts, Import from file)")
            return
        try:
            host, port = parse_address(foxglove)
            check_publishing(host, publish=foxglove_publish, remote=foxglove_publish_any)
        except ValueError as exc:
            raise fail(str(exc)) from None
        raise typer.Exit(
            run_service(
                lambda s: Viewer(
                    s,
                    config,
                    clock=clock.value,
                    name=name or "viewer",
                    view_rate=view_rate,
                    host=host,
                    port=port,
                    scheduling=None if scheduling is None else scheduling.value,
                    publish=foxglove_publish,
                    publish_remote=foxglove_publish_any,
                ),
                connection,
            )
        )
