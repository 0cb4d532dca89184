"""The comparison's metrics of any tracking law in closed loop with the robot model.

The loop is ``core.simulation.ClosedLoop``, the one ``zentrack simulate``
runs, with the planned path to look ahead on (``lookahead="path"``). The
metrics are accumulated as the run goes, so 1,000 robots over minutes need no
(K, N) trace; a small run can record one (``record=True``) for figures.

With robot models (``effects``) the law is given the odometry, and every
metric is of the *true* pose: the errors the robot really has, not the noise
it reports (docs/robustness.md). Without, the two are the same arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ....schemas.config import RobotLimits
from ..angles import FloatArray
from ..error_posture import error_posture
from ..laws.law import AccelBox, TrackingLaw
from ..metrics import last_outside, outside_band, settle_times
from ..paths import RobotPaths
from ..robot_effects import RobotEffects
from ..robot_model import RobotState
from ..simulation import ClosedLoop

LIMIT_CYCLE_WINDOW_S = 10.0
"""The heading error's peak-to-peak is taken over the run's last this many seconds (the limit-cycle measure)."""
BOX_TOLERANCE = 1e-9
"""Relative slack before a command counts as outside the box (rounding of v_s/dt and the like)."""

RECORDED = (
    "x",
    "y",
    "x_ref",
    "y_ref",
    "e_x",
    "e_y",
    "e_theta",
    "v",
    "omega",
    "commanded_a",
    "commanded_beta",
    "a",
    "beta",
)


class RobotResults(NamedTuple):
    """Per-robot results of one run, each of shape (N,)."""

    settle_time_s: FloatArray  # metrics.settle_times: NaN where outside the band at the last step
    final_position_error_m: FloatArray
    final_heading_error_rad: FloatArray
    max_abs_linear_accel: FloatArray  # of the commands before any limiter
    max_abs_angular_accel: FloatArray
    box_exceeded_steps: np.ndarray  # int: steps with a commanded |a| > a_max or |β| > β_max
    jerk_sq_linear: FloatArray  # Σ over steps of (Δa/dt)², the executed accelerations
    jerk_sq_angular: FloatArray
    path_length_m: FloatArray
    reference_length_m: FloatArray
    rms_position_error_m: FloatArray  # after the settle time; NaN where not settled
    rms_heading_error_rad: FloatArray
    heading_peak_to_peak_rad: FloatArray  # max − min of e_θ over the last LIMIT_CYCLE_WINDOW_S
    steps: int
    dt: float


class Run(NamedTuple):
    results: RobotResults
    t: FloatArray
    recorded: dict[str, FloatArray] | None  # RECORDED columns of shape (K, N), with record=True


def run_law(
    law: TrackingLaw,
    paths: RobotPaths,
    start: RobotState,
    box: AccelBox,
    *,
    dt: float,
    steps: int,
    record: bool = False,
    progress: Callable[[int], None] | None = None,
    effects: RobotEffects | None = None,
) -> Run:
    """``steps`` control periods of N robots on ``paths`` from ``start``; ``progress(k)`` after each.

    A law with one gain per robot gives them in the loop's order (``ClosedLoop.order_of``); the results
    are in the robots' own order. ``effects`` are the robots' models (in the robots' order)."""
    n = start.x.size
    limits = RobotLimits(a_max=box.a_max, beta_max=box.beta_max)
    loop = ClosedLoop(paths, start, law, box, limits, dt, lookahead="path", effects=effects)
    outside_s = np.full(n, np.nan)  # each robot's last time outside the band (metrics.last_outside)
    peak_a, peak_beta = np.zeros(n), np.zeros(n)
    exceeded = np.zeros(n, dtype=np.int64)
    jerk_a, jerk_beta = np.zeros(n), np.zeros(n)
    previous_a = previous_beta = None
    length = np.zeros(n)
    reference_length = np.zeros(n)
    recorded = {name: np.empty((steps, n)) for name in RECORDED} if record else None
    a_bound, beta_bound = box.a_max * (1 + BOX_TOLERANCE), box.beta_max * (1 + BOX_TOLERANCE)
    errors = None
    # Sums of squared errors, in all and up to each robot's last step outside the band: their difference is
    # the sum after the settle time, whatever it turns out to be.
    sq_position, sq_heading = np.zeros(n), np.zeros(n)
    sq_position_out, sq_heading_out, steps_out = np.zeros(n), np.zeros(n), np.zeros(n)
    window_from = steps - min(steps, round(LIMIT_CYCLE_WINDOW_S / dt))
    heading_high, heading_low = np.full(n, -np.inf), np.full(n, np.inf)
    for k in range(steps):
        _, reference, reported, out, following, state = loop.step(k, steps)
        errors = reported
        if loop.effects is not None:
            errors = error_posture(reference.x, reference.y, reference.theta, state.x, state.y, state.theta)
        reference_length += np.abs(reference.v) * dt
        outside = outside_band(np.hypot(errors.e_x, errors.e_y), np.abs(errors.e_theta))
        outside_s = last_outside(outside_s, k * dt, outside)
        sq_position += errors.e_x**2 + errors.e_y**2
        sq_heading += errors.e_theta**2
        np.copyto(sq_position_out, sq_position, where=outside)
        np.copyto(sq_heading_out, sq_heading, where=outside)
        np.copyto(steps_out, k + 1.0, where=outside)
        if k >= window_from:
            np.maximum(heading_high, errors.e_theta, out=heading_high)
            np.minimum(heading_low, errors.e_theta, out=heading_low)
        abs_a, abs_beta = np.abs(out.commanded_linear_accel), np.abs(out.commanded_angular_accel)
        np.maximum(peak_a, abs_a, out=peak_a)
        np.maximum(peak_beta, abs_beta, out=peak_beta)
        exceeded += (abs_a > a_bound) | (abs_beta > beta_bound)
        # What the robot executed (after its own box), so the jerk is of the motion, not of the commands.
        executed_a, executed_beta = (following.v - state.v) / dt, (following.omega - state.omega) / dt
        if previous_a is not None and previous_beta is not None:
            jerk_a += ((executed_a - previous_a) / dt) ** 2
            jerk_beta += ((executed_beta - previous_beta) / dt) ** 2
        previous_a, previous_beta = executed_a, executed_beta
        length += np.abs(following.v) * dt  # eqs. 10-11: the arc of the new v over the period
        if recorded is not None:
            columns = (
                state.x, state.y, reference.x, reference.y, *errors, state.v, state.omega,
                out.commanded_linear_accel, out.commanded_angular_accel, out.linear_accel, out.angular_accel,
            )  # fmt: skip
            for name, column in zip(RECORDED, columns, strict=True):
                recorded[name][k] = column
        if progress is not None:
            progress(k)
    assert errors is not None  # steps ≥ 1
    final_position, final_heading = np.hypot(errors.e_x, errors.e_y), np.abs(errors.e_theta)
    ours = loop.in_spec_order
    settle = settle_times(outside_s, outside_band(final_position, final_heading))
    after = np.where(np.isnan(settle), np.nan, steps - steps_out)
    results = RobotResults(
        settle_time_s=ours(settle),
        final_position_error_m=ours(final_position),
        final_heading_error_rad=ours(final_heading),
        max_abs_linear_accel=ours(peak_a),
        max_abs_angular_accel=ours(peak_beta),
        box_exceeded_steps=ours(exceeded),
        jerk_sq_linear=ours(jerk_a),
        jerk_sq_angular=ours(jerk_beta),
        path_length_m=ours(length),
        reference_length_m=ours(reference_length),
        rms_position_error_m=ours(np.sqrt((sq_position - sq_position_out) / after)),
        rms_heading_error_rad=ours(np.sqrt((sq_heading - sq_heading_out) / after)),
        heading_peak_to_peak_rad=ours(heading_high - heading_low),
        steps=steps,
        dt=dt,
    )
    recorded = None if recorded is None else {name: ours(column) for name, column in recorded.items()}
    return Run(results, np.arange(steps, dtype=np.float64) * dt, recorded)
