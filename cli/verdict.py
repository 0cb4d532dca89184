"""``fleet launch``'s verdict: its thresholds' flags (the Verdict panel), its exit code, its lines on stderr.

The checks themselves are ``services/fleet/verdict.py``'s; docs/reliability.md ("The verdict") has each
check, its default and its flag.
"""

from __future__ import annotations

from typing import Annotated

import typer

from ..services.fleet.verdict import Thresholds, Verdict

VERDICT = "Verdict"
"""The panel of ``fleet launch --help`` that holds the thresholds."""

UNHEALTHY = 3
"""``fleet launch``'s exit code for a run that ended as planned but did not do its job (a reason of the
verdict); 1 stays a failure (a service that died, a recorder left unfinished), 2 a usage error, 130 Ctrl-C."""

_DEFAULTS = Thresholds()

MaxBraking = Annotated[
    float,
    typer.Option(
        "--max-braking",
        min=0.0,
        max=100.0,
        metavar="PCT",
        rich_help_panel=VERDICT,
        help="Exit 3 when robots braked for missing commands more than this % of the robot-sims' robot-periods "
        "(real time).",
    ),
]
MaxMissed = Annotated[
    float,
    typer.Option(
        "--max-missed",
        min=0.0,
        max=100.0,
        metavar="PCT",
        rich_help_panel=VERDICT,
        help="Exit 3 when the robot-sims missed more than this % of their robots' periods (a command late; real time).",
    ),
]
MaxDropped = Annotated[
    float,
    typer.Option(
        "--max-dropped",
        min=0.0,
        max=100.0,
        metavar="PCT",
        rich_help_panel=VERDICT,
        help="Exit 3 when more than this % of the control steps the robot-sims ran were "
        "never heard complete (odometry, its command, its reference).",
    ),
]
MaxNeverCommanded = Annotated[
    int,
    typer.Option(
        "--max-never-commanded",
        min=0,
        metavar="N",
        rich_help_panel=VERDICT,
        help="Exit 3 when more than N robots (simulated, or outside ones that showed up) never received a command.",
    ),
]
AllowKilled = Annotated[
    bool,
    typer.Option(
        "--allow-kill-at-shutdown",
        rich_help_panel=VERDICT,
        help="Do not exit 3 for a service that did not stop on SIGINT within the grace period and was killed.",
    ),
]


def thresholds(
    *, braking: float, missed: float, dropped: float, never_commanded: int, allow_killed: bool
) -> Thresholds:
    return Thresholds(
        max_braking_pct=braking,
        max_missed_pct=missed,
        max_dropped_pct=dropped,
        max_never_commanded=never_commanded,
        allow_killed_at_shutdown=allow_killed,
    )


def report(verdict: Verdict, *, interrupted: bool) -> None:
    """The verdict's reasons on stderr, one line each (nothing for a healthy run). An interrupted run (Ctrl-C)
    exits as it did: the reasons are told, they do not set the exit code."""
    for reason in verdict.reasons:
        typer.echo(f"Unhealthy: {reason}", err=True)
    if verdict.reasons and not interrupted:
        typer.echo(f"The run did not do its job: exit {UNHEALTHY} (thresholds: fleet launch --help, Verdict)", err=True)
