"""Tables of tracking metrics for the terminal, and the words around them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rich.console import Console
from rich.table import Table

from ..services.core.metrics import METRIC_KEYS, METRIC_LABELS, TrackingMetrics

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


SUMMARY_ABOVE = 50
"""A table of more robots than this prints as a summary (``summary_tables``) unless every row is asked for."""
WORST_SHOWN = 10

_FEWER_IS_WORSE = {"steps"}  # every other column: more is worse (errors, accelerations, a later settle)


def _worst_first(key: str, values: list[float | int | None]) -> np.ndarray:
    """The column as numbers ordered so that larger is worse: an unsettled robot is +inf, steps negated."""
    column = np.array([np.inf if v is None else float(v) for v in values], dtype=np.float64)
    return -column if key in _FEWER_IS_WORSE else column


def _cell(key: str, value: float) -> str:
    if key in _FEWER_IS_WORSE:
        return str(round(-value))
    if np.isinf(value):
        return NOT_SETTLED
    return metric_cell(key, value)


def summary_tables(
    rows: Sequence[tuple[str, TrackingMetrics]], *, title: str, caption: str | None = None
) -> list[Table]:
    """A fleet's metrics at a glance: per column its median, 95th percentile and worst (the worse end: the
    largest error, the latest settle, "not settled" where robots did not, the fewest steps), then the
    ``WORST_SHOWN`` worst robots, ranked unsettled first and then by final position error."""
    columns = {key: _worst_first(key, [m[key] for _, m in rows]) for key in METRIC_KEYS}  # type: ignore[literal-required]
    unsettled = sum(1 for _, m in rows if m["settle_time_s"] is None)
    stats = Table(title=f"{title}: summary", caption=caption)
    stats.add_column("of the robots", no_wrap=True)
    for key in METRIC_KEYS:
        stats.add_column(METRIC_LABELS[key], justify="right", no_wrap=True)
    # "higher" interpolation: a percentile is a value some robot has (an unsettled one's +inf included).
    for label, q in (("median", 50.0), ("95th percentile", 95.0), ("worst", 100.0)):
        stats.add_row(label, *(_cell(k, float(np.percentile(columns[k], q, method="higher"))) for k in METRIC_KEYS))
    order = np.lexsort((-columns["final_position_error_m"], ~np.isinf(columns["settle_time_s"])))
    worst = [rows[i] for i in order[:WORST_SHOWN].tolist()]
    settled_note = f"{plural(unsettled, 'robot')} not settled" if unsettled else "every robot settled"
    ranked = metrics_table(worst, title=f"the {len(worst)} worst ({settled_note}; --table all: every robot)")
    return [stats, ranked]


def print_fleet_metrics(
    rows: Sequence[tuple[str, TrackingMetrics]], *, title: str, caption: str | None = None, table: str = "auto"
) -> None:
    """``print_metrics`` (``table`` "all"), or the summary of ``summary_tables`` ("summary", and "auto" for more
    than ``SUMMARY_ABOVE`` robots): a 10,000-row table is unreadable, and took 25 s to print."""
    if table == "all" or (table == "auto" and len(rows) <= SUMMARY_ABOVE) or not rows:
        print_metrics(rows, title=title, caption=caption)
        return
    console = Console(width=max(Console().width, 120))
    for part in summary_tables(rows, title=title, caption=caption):
        console.print(part)


SHARED_SPACE_ROWS = 10
"""The shared-space table shows the robots that came closest to another, at most this many."""


def shared_space_table(separations: dict[str, float], waits: dict[str, float]) -> None:
    """The robots that came closest to another (``min_separation_m``, from their odometry) and the time
    shared space slowed each (``traffic_wait_s``): nothing when no two robots came within 10 m."""
    closest = sorted(separations.items(), key=lambda item: (item[1], item[0]))
    if not closest and not waits:
        return
    shown = closest[:SHARED_SPACE_ROWS]
    table = Table(title="Shared space: the closest robots")
    for column in ("robot", "min separation m", "traffic wait s"):
        table.add_column(column, justify="left" if column == "robot" else "right", no_wrap=True)
    for rid, gap in shown:
        table.add_row(rid, f"{gap:.3g}", f"{waits.get(rid, 0.0):.3g}")
    left = len(closest) - len(shown)
    slowed = sum(1 for wait in waits.values() if wait > 0)
    table.caption = (f"{left:,} more robots came within 10 m of another; " if left > 0 else "") + (
        f"{slowed:,} robots were slowed by shared space" if slowed else "no robot was slowed by shared space"
    )
    Console(width=max(Console().width, 80)).print(table)
