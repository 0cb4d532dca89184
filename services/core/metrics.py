"""Tracking metrics of a run, the same definitions everywhere.

``zentrack simulate --json``, the fleet launcher's table and the log report
all call ``tracking_metrics`` on arrays of one robot's run.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np

from zentrack.services.core.angles import FloatArray

POSITION_TOLERANCE_M = 0.05
HEADING_TOLERANCE_RAD = 0.05

METRIC_KEYS = (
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
    settle_time_s: float
    final_position_error_m: float
    final_heading_error_rad: float
    max_abs_linear_accel: float
    max_abs_angular_accel: float
    max_abs_angular_velocity: float
    rms_position_error_m: float
    steps: int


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

    ``settle_time_s`` is the last time at which hypot(e_x, e_y) > 5 cm or
    |e_θ| > 0.05 rad (0 if never).
    """
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        raise ValueError("a run with no control steps has no metrics")
    position_error = np.hypot(e_x, e_y)
    heading_error = np.abs(e_theta)
    outside = (position_error > POSITION_TOLERANCE_M) | (heading_error > HEADING_TOLERANCE_RAD)
    settle = float(t[np.flatnonzero(outside)[-1]]) if outside.any() else 0.0

    def peak(values: FloatArray) -> float:
        values = np.asarray(values, dtype=np.float64)
        return float(np.max(np.abs(values))) if values.size else 0.0

    return TrackingMetrics(
        settle_time_s=settle,
        final_position_error_m=float(position_error[-1]),
        final_heading_error_rad=float(heading_error[-1]),
        max_abs_linear_accel=peak(linear_accel),
        max_abs_angular_accel=peak(angular_accel),
        max_abs_angular_velocity=peak(omega),
        rms_position_error_m=float(np.sqrt(np.mean(position_error**2))),
        steps=int(t.size),
    )
