"""Tracking metrics of a run, the same definitions everywhere.

``zentrack simulate --json``, the fleet launcher's table and the log report
all call ``tracking_metrics`` on arrays of one robot's run; the launcher's
online tally (``fleet.run_tally``) and the comparison's closed loop
(``baselines.results``) keep running sums instead. All three take the
settle rule from here: ``outside_band`` per step, ``last_outside`` folded
over the steps, ``settle_times`` at the end.

The settle rule. A control step is *outside the band* when its position error
hypot(e_x, e_y) > 5 cm or its heading error |e_θ| > 0.05 rad. A robot has
*settled* when its last step of the run is inside the band; its settle time is
then the time of its last step outside (0 if none was), the time after which
it stays inside. A robot whose last step is outside has not settled, however
short its last excursion: it has no settle time (None in ``TrackingMetrics``,
null in JSON, NaN in the arrays of ``settle_times``).
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np

from .angles import FloatArray

POSITION_TOLERANCE_M = 0.05
HEADING_TOLERANCE_RAD = 0.05
TIME_DIGITS = 6
"""Settle times are rounded to the microsecond. In real time a step's time is its stamp (Unix time, about
1.7e9 s, held to 2^-22 s ≈ 0.24 µs) minus the fleet's epoch: the difference carries that rounding in its last
digits (3.5799999237060547 for the stamp 3.58 s after the epoch), which a time of whole control periods has not."""

METRIC_KEYS = (  # the columns of a table of metrics; ``settled`` shows in the settle column
    "settle_time_s",
    "final_position_error_m",
    "final_heading_error_rad",
    "max_abs_linear_accel",
    "max_abs_angular_accel",
    "max_abs_angular_velocity",
    "rms_position_error_m",
    "steps",
)

METRIC_LABELS = {
    "settle_time_s": "settle s",
    "final_position_error_m": "final pos m",
    "final_heading_error_rad": "final θ rad",
    "max_abs_linear_accel": "max|a|",
    "max_abs_angular_accel": "max|β|",
    "max_abs_angular_velocity": "max|ω|",
    "rms_position_error_m": "rms pos m",
    "steps": "steps",
}
"""Short column headings for tables of metrics."""


class TrackingMetrics(TypedDict):
    settle_time_s: float | None  # None: not settled (the module's rule)
    settled: bool
    final_position_error_m: float
    final_heading_error_rad: float
    max_abs_linear_accel: float
    max_abs_angular_accel: float
    max_abs_angular_velocity: float
    rms_position_error_m: float
    steps: int


def outside_band(position_error: FloatArray, heading_error: FloatArray) -> np.ndarray:
    """Per step: hypot(e_x, e_y) > 5 cm or |e_θ| > 0.05 rad, given those two errors (bool array)."""
    return np.asarray((position_error > POSITION_TOLERANCE_M) | (heading_error > HEADING_TOLERANCE_RAD))


def last_outside(
    previous_s: FloatArray, t: FloatArray | float, outside: np.ndarray, *, robot: np.ndarray | None = None
) -> FloatArray:
    """The running half of the settle rule: per robot, the time of its last step outside the band.

    ``previous_s`` is each robot's so far (NaN: none was); then steps at times ``t`` with ``outside``
    (``outside_band``), of robots ``robot`` (indices into ``previous_s``, each robot's steps in their
    order), or one step of every robot when ``robot`` is None. A copy is returned; ``settle_times``
    turns it into settle times at the end of the run."""
    last = np.array(previous_s, dtype=np.float64, copy=True)
    times = np.broadcast_to(np.asarray(t, dtype=np.float64), np.shape(outside))
    picked = np.flatnonzero(outside)
    if robot is None:
        last[picked] = times[picked]
    elif picked.size:
        from_end = picked[::-1]
        robots, first_from_end = np.unique(robot[from_end], return_index=True)  # each robot's last outside
        last[robots] = times[from_end[first_from_end]]
    return last


def settle_times(last_outside_s: FloatArray | float, outside_at_end: np.ndarray | bool) -> FloatArray:
    """Per robot, its settle time by the module's rule, from the time of its last step outside the band
    (NaN: none was) and whether its last step is outside: NaN where it has not settled, else that time
    rounded to the microsecond (``TIME_DIGITS``), 0 if it never was outside."""
    last = np.asarray(last_outside_s, dtype=np.float64)
    settled_at = np.where(np.isnan(last), 0.0, np.round(last, TIME_DIGITS))
    return np.where(np.asarray(outside_at_end, dtype=bool), np.nan, settled_at)


def settle_time(last_outside_s: float | None, *, outside_at_end: bool) -> float | None:
    """``settle_times`` of one robot: None where it has not settled."""
    value = float(settle_times(np.nan if last_outside_s is None else last_outside_s, outside_at_end))
    return None if np.isnan(value) else value


def tracking_metrics(
    *,
    t: FloatArray,
    e_x: FloatArray,
    e_y: FloatArray,
    e_theta: FloatArray,
    linear_accel: FloatArray,
    angular_accel: FloatArray,
    omega: FloatArray,
) -> TrackingMetrics:
    """Metrics of one robot's run, one array element per control step.

    ``settle_time_s`` and ``settled`` by the module's rule: settled when the
    last step is inside 5 cm / 0.05 rad, and then the last time at which
    hypot(e_x, e_y) > 5 cm or |e_θ| > 0.05 rad (0 if never); None when not.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        raise ValueError("a run with no control steps has no metrics")
    position_error = np.hypot(e_x, e_y)
    heading_error = np.abs(e_theta)
    outside = outside_band(position_error, heading_error)
    last = last_outside(np.array([np.nan]), t, outside, robot=np.zeros(t.size, dtype=np.intp))
    settle = settle_time(None if np.isnan(last[0]) else float(last[0]), outside_at_end=bool(outside[-1]))

    def peak(values: FloatArray) -> float:
        values = np.asarray(values, dtype=np.float64)
        return float(np.max(np.abs(values))) if values.size else 0.0

    return TrackingMetrics(
        settle_time_s=settle,
        settled=settle is not None,
        final_position_error_m=float(position_error[-1]),
        final_heading_error_rad=float(heading_error[-1]),
        max_abs_linear_accel=peak(linear_accel),
        max_abs_angular_accel=peak(angular_accel),
        max_abs_angular_velocity=peak(omega),
        rms_position_error_m=float(np.sqrt(np.mean(position_error**2))),
        steps=int(t.size),
    )
