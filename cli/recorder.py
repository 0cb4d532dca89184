"""``zentrack recorder``: record every message of a fleet to an MCAP file (started by ``fleet launch --record``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..services.logs.layout import DEFAULT_CHUNK_SIZE
from ..services.runtime.service import run_service
from ..services.runtime.transport import ZenohOptions
from .errors import clear_errors
from .options import (
    ClockChoice,
    ClockOption,
    EpochOption,
    FleetOption,
    FlushIntervalOption,
    NameOption,
    SchedulingOption,
    fleet_from,
)
from .zenoh_options import zenoh_connection


@zenoh_connection()
def recorder(
    out: Annotated[
        Path, typer.Option("--out", "-o", metavar="FILE", help="MCAP file to write (replaced if it exists).")
    ],
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    name: NameOption = None,
    epoch: EpochOption = None,
    flush_interval: FlushIntervalOption = None,
    chunk_size: Annotated[
        int,
        typer.Option(min=4096, metavar="BYTES", help="Close a chunk once it holds this many (uncompressed) bytes."),
    ] = DEFAULT_CHUNK_SIZE,
    fsync: Annotated[
        bool, typer.Option("--fsync", help="Also fsync at every flush, to survive a power cut (costs disk time).")
    ] = False,
    no_derived: Annotated[
        bool,
        typer.Option(
            "--no-derived", help="Write only the messages received: no Foxglove transforms, tracking errors, scene."
        ),
    ] = False,
    derived_rate: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            metavar="HZ",
            help="Write the derived channels at this rate, by the messages' stamps (0: every step); "
            "the raw channels keep every message. Default: 10 Hz, less above 2,000 robots (20,000 robot rows "
            "a second: 2 Hz at 10,000).",
        ),
    ] = None,
    scheduling: SchedulingOption = None,
    *,
    connection: ZenohOptions,
) -> None:
    """Record every message of a fleet (zentrack/<fleet>/*/* and .../@batch/*/*) to an MCAP file for Foxglove.

    Valid messages are written byte for byte to one channel per key, with the
    fleet file and the software version in the file's metadata; Foxglove
    transforms, the tracking errors and the reference paths are derived
    channels, written at --derived-rate (10 Hz by the messages' stamps; 0 for
    every step). Payloads that do not validate are counted and kept apart, in
    zentrack/<fleet>/@rejected. Runs until SIGINT or SIGTERM, then finishes
    the file; after a kill -9, `zentrack log recover` rebuilds it.

    Real time without --epoch: it records at once and keeps the epoch the
    planner answers (zentrack/<fleet>/@epoch) in the file when it comes.
    """
    with clear_errors():
        config = fleet_from(fleet, flush_interval=flush_interval)
        from ..services.recorder.node import Recorder  # imported here: a service starts with its own modules only

        raise typer.Exit(
            run_service(
                lambda s: Recorder(
                    s,
                    config,
                    out,
                    clock=clock.value,
                    name=name or "recorder",
                    chunk_size=chunk_size,
                    fsync=fsync,
                    derived=not no_derived,
                    derived_rate=derived_rate,
                    epoch=epoch,
                    ask_epoch=clock is ClockChoice.real_time,
                    scheduling=None if scheduling is None else scheduling.value,
                ),
                connection,
            )
        )
