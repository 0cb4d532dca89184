"""Tables of tracking metrics for the terminal, and the words around them."""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console
from rich.table import Table

from zentrack.services.core.metrics import METRIC_KEYS, METRIC_LABELS, TrackingMetrics

NOT_SETTLED = "not settled"
"""The settle cell of a robot outside 5 cm / 0.05 rad at its last step (``core.metrics``' rule): it has no
settle time, and a number there (the run's length, its last time outside) would read as one."""


def plural(count: int, noun: str, many: str | None = None) -> str:
    """``count`` and ``noun``, pluralised: 1 robot, 2 robots (``many``: a plural other than noun + "s")."""
    return f"{count} {noun if count == 1 else many or noun + 's'}"


def fleet_title(name: str, *, shown: int, robots: int) -> str:
    """The title of a fleet's table: ``fleet 'demo': 4 robots``, or ``3 of 4 robots`` when only ``shown``
    of the fleet's ``robots`` have a row. The name is quoted: a fleet called "fleet" reads right too."""
    count = plural(robots, "robot") if shown == robots else f"{shown} of {plural(robots, 'robot')}"
    return f"fleet {name!r}: {count}"


def metric_cell(key: str, value: float | int | None, *, digits: int = 3) -> str:
    """One cell of a metrics table: ``digits`` significant digits; an unsettled robot's settle time
    (None) as ``NOT_SETTLED``."""
    if value is None:
        if key != "settle_time_s":
            raise ValueError(f"metric {key!r} has no value")
        return NOT_SETTLED
    return str(value) if isinstance(value, int) else f"{value:.{digits}g}"


def metrics_table(
    rows: Sequence[tuple[str, TrackingMetrics]], *, title: str, first: str = "robot", caption: str | None = None
) -> Table:
    table = Table(title=title, caption=caption)
    table.add_column(first, no_wrap=True)
    for key in METRIC_KEYS:
        table.add_column(METRIC_LABELS[key], justify="right", no_wrap=True)
    for name, metrics in rows:
        table.add_row(name, *(metric_cell(k, metrics[k]) for k in METRIC_KEYS))  # type: ignore[literal-required]
    return table


def print_metrics(
    rows: Sequence[tuple[str, TrackingMetrics]], *, title: str, first: str = "robot", caption: str | None = None
) -> None:
    """Print the table, wide enough for every column even when piped; ``caption`` goes under it."""
    console = Console(width=max(Console().width, 120))
    console.print(metrics_table(rows, title=title, first=first, caption=caption))
