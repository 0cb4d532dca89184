"""The robot-sim's performance bookkeeping: command latency and missed control periods."""

from __future__ import annotations

import numpy as np

from zentrack.services.runtime.perf_stats import LatencyStats, PeriodStats


def test_latency_percentiles_and_ring() -> None:
    stats = LatencyStats(capacity=100)
    assert stats.summary_ms() == {"count": 0}
    for ms in range(1, 101):
        stats.add(ms / 1e3)
    summary = stats.summary_ms()
    assert summary["count"] == 100 and summary["max"] == 100.0
    assert abs(summary["p50"] - 50.5) < 1e-6 and abs(summary["p99"] - 99.01) < 1e-6
    for _ in range(100):  # the ring keeps the newest samples; the max is of all
        stats.add(0.002)
    summary = stats.summary_ms()
    assert summary["count"] == 200 and summary["p99"] == 2.0 and summary["max"] == 100.0


def test_missed_periods_count_only_started_robots() -> None:
    periods = PeriodStats()
    # robot 0 answered step 4, robot 1 only step 3 (late), robot 2 never had a command
    assert periods.tick(np.array([4, 3, -1]), expected_seq=4) == 1
    assert periods.tick(np.array([5, 5, -1]), expected_seq=5) == 0
    periods.overrun()
    snap = periods.snapshot()
    assert snap["ticks"] == 2 and snap["periods"] == 4 and snap["missed_periods"] == 1
    assert snap["waiting_periods"] == 2 and snap["tick_overruns"] == 1
    assert snap["missed_fraction"] == 0.25
