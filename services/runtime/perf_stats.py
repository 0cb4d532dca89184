"""Cheap performance bookkeeping of a service: command latency and missed control periods.

Kept in preallocated numpy arrays (no Python object per message), read by the
health answer and logged once at exit.
"""

from __future__ import annotations

import resource
from typing import Any

import numpy as np


class LatencyStats:
    """Latency samples in seconds, the newest ``capacity`` of them kept in a ring."""

    def __init__(self, capacity: int = 1 << 20) -> None:
        self._samples = np.zeros(capacity, dtype=np.float64)
        self.count = 0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        self._samples[self.count % len(self._samples)] = seconds
        self.count += 1
        if seconds > self.max:
            self.max = seconds

    def add_many(self, seconds: np.ndarray) -> None:
        n = len(seconds)
        if n == 0:
            return
        positions = (self.count + np.arange(n)) % len(self._samples)
        self._samples[positions] = seconds
        self.count += n
        self.max = max(self.max, float(seconds.max()))

    def summary_ms(self) -> dict[str, float | int]:
        n = min(self.count, len(self._samples))
        if n == 0:
            return {"count": 0}
        p50, p99 = np.percentile(self._samples[:n], [50.0, 99.0])
        return {
            "count": self.count,
            "p50": round(float(p50) * 1e3, 3),
            "p99": round(float(p99) * 1e3, 3),
            "max": round(self.max * 1e3, 3),
        }


class PeriodStats:
    """Control periods of the robots of a simulator, and those whose command came late.

    At each tick, a robot that has had at least one command is expected to
    have the command answering the odometry of the previous tick; if not, its
    period is missed (it runs on an older command, or brakes). Robots that
    never had a command yet (start-up) are counted apart, as ``waiting``.
    A robot that runs a period under the braking command (no valid command:
    braking, or stopped after it) is counted in ``braking``, whatever it had
    before: the launcher's verdict holds that share against the run.
    """

    def __init__(self) -> None:
        self.periods = 0
        self.missed = 0
        self.waiting = 0
        self.ticks = 0
        self.overruns = 0
        self.braking = 0
        self.dropped = 0

    def tick(self, command_seq: np.ndarray, expected_seq: int) -> int:
        """Count one tick; ``command_seq`` is each robot's newest command seq. Returns the misses."""
        started = command_seq >= 0
        n_started = int(np.count_nonzero(started))
        missed = int(np.count_nonzero(started & (command_seq < expected_seq)))
        self.ticks += 1
        self.periods += n_started
        self.waiting += len(command_seq) - n_started
        self.missed += missed
        return missed

    def skipped(self, ticks: int, command_seq: np.ndarray) -> None:
        """Count ``ticks`` periods skipped by a late loop (no odometry went out for them): each is a missed
        period of every robot that has had a command (none could answer it), a waiting one of the others."""
        started = int(np.count_nonzero(command_seq >= 0))
        self.dropped += ticks
        self.periods += ticks * started
        self.missed += ticks * started
        self.waiting += ticks * (len(command_seq) - started)

    def braked(self, robots: int) -> None:
        """Count ``robots`` robot periods run under the braking command."""
        self.braking += robots

    def overrun(self) -> None:
        self.overruns += 1

    def snapshot(self) -> dict[str, Any]:
        return {
            "ticks": self.ticks,
            "periods": self.periods,
            "missed_periods": self.missed,
            "missed_fraction": (self.missed / self.periods) if self.periods else 0.0,
            "waiting_periods": self.waiting,
            "tick_overruns": self.overruns,
            "braking_periods": self.braking,
            "dropped_periods": self.dropped,
        }


def cpu_seconds() -> float:
    """User + system CPU time of this process, every thread included."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime
