"""One row of the comparison: a controller's results over a scenario set.

Definitions (docs/comparison.md):

* settled, settle time: ``core.metrics``' rule: a robot has settled when its
  last step is inside 5 cm / 0.05 rad, and its settle time is then the last
  time it was outside (0 if never); a robot outside at the end has none;
* converged: settled, and inside from the settle time on for at least
  ``hold_s`` before the end of the run;
* the row's ``settled`` counts the robots of the set that settled; the settle
  median is over those robots alone (None if none settled), the settle worst
  is None when any robot did not settle (the worst is then unbounded, not a
  time);
* max |a|, |β|: of the commands *before* any limiter (what the law asks for);
* box-exceeded steps: robot-steps whose commanded |a| > a_max or |β| > β_max;
* RMS jerk: of the executed accelerations' change per period, pooled over
  every robot-step of the set;
* path length ratio: the robot's distance driven over the reference's, median.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np

from ..angles import FloatArray
from .results import RobotResults

JSON_KEYS = (
    "controller",
    "scenario",
    "robots",
    "converged",
    "settle_time_median_s",
    "settle_time_worst_s",
    "final_position_error_worst_m",
    "max_abs_linear_accel",
    "max_abs_angular_accel",
    "box_exceeded_steps",
    "rms_jerk_linear",
    "rms_jerk_angular",
)
EXTRA_KEYS = ("final_heading_error_worst_rad", "path_length_ratio_median", "settled")
"""Keys of a row beyond the issue's list (documented in docs/comparison.md)."""


class ComparisonRow(TypedDict):
    controller: str
    scenario: str
    robots: int
    converged: int
    settle_time_median_s: float | None  # over the settled robots; None: none settled
    settle_time_worst_s: float | None  # None: some robot did not settle
    final_position_error_worst_m: float
    max_abs_linear_accel: float
    max_abs_angular_accel: float
    box_exceeded_steps: int
    rms_jerk_linear: float
    rms_jerk_angular: float
    final_heading_error_worst_rad: float
    path_length_ratio_median: float
    settled: int


def run_end(results: RobotResults) -> float:
    """The time of the run's last step, s."""
    return (results.steps - 1) * results.dt


def settled(results: RobotResults) -> np.ndarray:
    """Per robot: inside the tolerance at the run's last step (``core.metrics``' rule)."""
    return ~np.isnan(results.settle_time_s)


def settle_or_end(results: RobotResults) -> FloatArray:
    """Per robot its settle time, the run's end for a robot that did not settle: a cost for ranking and a
    place on a plot, not a settle time (an unsettled robot would have settled later, if ever)."""
    return np.where(settled(results), results.settle_time_s, run_end(results))


def converged(results: RobotResults, hold_s: float) -> np.ndarray:
    """Per robot: settled, and inside the tolerance for the last ``hold_s`` of the run at least."""
    return np.asarray(settled(results) & (settle_or_end(results) + hold_s <= run_end(results) + 1e-9))


def summarise(controller: str, scenario: str, results: RobotResults, *, hold_s: float) -> ComparisonRow:
    """The row of ``controller`` on ``scenario``."""
    n = results.settle_time_s.size
    jerk_samples = n * max(results.steps - 1, 1)
    done = settled(results)
    settle = results.settle_time_s[done]
    return ComparisonRow(
        controller=controller,
        scenario=scenario,
        robots=n,
        converged=int(np.count_nonzero(converged(results, hold_s))),
        settle_time_median_s=float(np.median(settle)) if settle.size else None,
        settle_time_worst_s=float(np.max(settle)) if done.all() else None,
        final_position_error_worst_m=float(np.max(results.final_position_error_m)),
        max_abs_linear_accel=float(np.max(results.max_abs_linear_accel)),
        max_abs_angular_accel=float(np.max(results.max_abs_angular_accel)),
        box_exceeded_steps=int(np.sum(results.box_exceeded_steps)),
        rms_jerk_linear=float(np.sqrt(np.sum(results.jerk_sq_linear) / jerk_samples)),
        rms_jerk_angular=float(np.sqrt(np.sum(results.jerk_sq_angular) / jerk_samples)),
        final_heading_error_worst_rad=float(np.max(results.final_heading_error_rad)),
        path_length_ratio_median=float(
            np.median(results.path_length_m / np.maximum(results.reference_length_m, 1e-12))
        ),
        settled=int(np.count_nonzero(done)),
    )


class RobustnessRow(ComparisonRow):
    """A row of ``compare --model``/``--sweep``: the comparison's, with the model it ran under and the
    errors that a base's effects leave (of the true pose, docs/robustness.md)."""

    sweep: str | None  # the model field varied, None without --sweep
    value: float | None  # its value in this row
    model: dict[str, object]  # every model field set
    rms_position_error_m: float | None  # after each robot's settle time, the worst robot; None: none settled
    rms_heading_error_rad: float | None
    heading_peak_to_peak_rad: float  # over the last 10 s, the worst robot: the limit-cycle measure


def robustness_row(
    row: ComparisonRow, results: RobotResults, *, model: dict[str, object], sweep: str | None, value: float | None
) -> RobustnessRow:
    """``row`` (``summarise``) with the robustness columns of ``results``."""
    done = settled(results)

    def worst(values: FloatArray) -> float | None:
        return float(np.max(values[done])) if done.any() else None

    return RobustnessRow(
        **row,
        sweep=sweep,
        value=value,
        model=model,
        rms_position_error_m=worst(results.rms_position_error_m),
        rms_heading_error_rad=worst(results.rms_heading_error_rad),
        heading_peak_to_peak_rad=float(np.max(results.heading_peak_to_peak_rad)),
    )
