"""The metrics of a large fleet as a summary: median, 95th percentile and worst of each column, the worst robots."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from zentrack.cli.tables import NOT_SETTLED, SUMMARY_ABOVE, WORST_SHOWN, print_fleet_metrics, summary_tables
from zentrack.services.core.metrics import TrackingMetrics


def metrics(final: float, *, settle: float | None = 3.5, steps: int = 500) -> TrackingMetrics:
    return TrackingMetrics(
        settle_time_s=settle, settled=settle is not None, final_position_error_m=final, final_heading_error_rad=0.01,
        max_abs_linear_accel=0.3, max_abs_angular_accel=1.2, max_abs_angular_velocity=1.0,
        rms_position_error_m=0.5, steps=steps,
    )  # fmt: skip


def rendered(table: object) -> str:
    console = Console(file=io.StringIO(), width=200, color_system=None)
    console.print(table)
    text = console.file.getvalue()  # type: ignore[attr-defined]
    assert isinstance(text, str)
    return text


def row_of(text: str, label: str) -> list[str]:
    line = next(line for line in text.splitlines() if f" {label} " in line)
    return [cell.strip() for cell in line.strip("│ \n").split("│")]


def test_the_summary_gives_each_columns_median_95th_percentile_and_worst() -> None:
    rows = [(f"r{i:03}", metrics(0.01 * (i + 1), steps=500 - i)) for i in range(100)]  # final error 0.01 .. 1.0
    stats, worst = (rendered(t) for t in summary_tables(rows, title="fleet 'f': 100 robots"))
    assert row_of(stats, "median")[2] == "0.51" and row_of(stats, "median")[-1] == "450"
    assert row_of(stats, "95th percentile")[2] == "0.96" and row_of(stats, "95th percentile")[-1] == "405"
    assert row_of(stats, "worst")[2] == "1" and row_of(stats, "worst")[-1] == "401"  # the fewest steps is worst
    # The worst robots: the largest final errors first.
    assert [row_of(worst, f"r{i:03}")[0] for i in range(99, 99 - WORST_SHOWN, -1)] == [
        f"r{i:03}" for i in range(99, 99 - WORST_SHOWN, -1)
    ]
    assert worst.index("r099") < worst.index("r098") < worst.index("r090")
    assert "r089" not in worst
    assert "every robot settled" in worst


def test_a_robot_that_did_not_settle_is_the_worst_and_makes_the_worst_settle_not_settled() -> None:
    rows = [(f"r{i:03}", metrics(0.02)) for i in range(60)] + [("stuck", metrics(0.001, settle=None))]
    stats, worst = (rendered(t) for t in summary_tables(rows, title="t"))
    assert row_of(stats, "worst")[1] == NOT_SETTLED
    assert row_of(stats, "median")[1] == "3.5"
    assert worst.index("stuck") < worst.index("r000")  # ranked first despite its small final error
    assert "1 robot not settled" in worst


def test_auto_prints_every_row_up_to_the_threshold_and_a_summary_beyond(capsys: pytest.CaptureFixture[str]) -> None:
    few = [(f"r{i}", metrics(0.01)) for i in range(SUMMARY_ABOVE)]
    print_fleet_metrics(few, title="few")
    out = capsys.readouterr().out
    assert all(f"r{i} " in out for i in range(SUMMARY_ABOVE)) and "summary" not in out
    many = [(f"r{i}", metrics(0.01)) for i in range(SUMMARY_ABOVE + 1)]
    print_fleet_metrics(many, title="many")
    out = capsys.readouterr().out
    assert "many: summary" in out and out.count("│ r") == WORST_SHOWN
    print_fleet_metrics(many, title="many", table="all")
    assert capsys.readouterr().out.count("│ r") == SUMMARY_ABOVE + 1
    print_fleet_metrics(few, title="few", table="summary")
    assert "few: summary" in capsys.readouterr().out
