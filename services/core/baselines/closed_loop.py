"""Any tracking law in closed loop with the robot model, and the comparison's metrics.

Step k of N robots, the order of ``core.simulation``: the reference p_t(k dt)
(``posture_at``), the error posture (eq. 2), the law's commands, then
``robot_step`` (the robot's box, eq. 9, eqs. 10-11). The metrics are
accumulated as the run goes, so 1,000 robots over minutes need no (K, N)
trace; a small run can record one (``record=True``) for figures.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from zentrack.schemas.config import RobotLimits
from zentrack.services.core.angles import FloatArray
from zentrack.services.core.baselines.law import AccelBox, LawInputs, TrackingLaw
from zentrack.services.core.error_posture import error_posture
from zentrack.services.core.metrics import last_outside, outside_band, settle_times
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.reference_path import ReferenceArrays, ReferencePaths, posture_at
from zentrack.services.core.robot_model import RobotState, robot_step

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
    steps: int
    dt: float


class Run(NamedTuple):
    results: RobotResults
    t: FloatArray
    recorded: dict[str, FloatArray] | None  # RECORDED columns of shape (K, N), with record=True


def run_law(
    law: TrackingLaw,
    paths: ReferencePaths | RobotPaths,
    start: RobotState,
    box: AccelBox,
    *,
    dt: float,
    steps: int,
    record: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Run:
    """``steps`` control periods of N robots on ``paths`` from ``start``; ``progress(k)`` after each."""
    n = start.x.size
    limits = RobotLimits(a_max=box.a_max, beta_max=box.beta_max)

    def trajectory(tau: FloatArray | float) -> ReferenceArrays:
        """The robots' references at times ``tau`` (lines and circles, routes and trajectories alike)."""
        return paths.at(tau) if isinstance(paths, RobotPaths) else posture_at(paths, tau)

    state, memory = start, law.start(n)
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
    for k in range(steps):
        t = k * dt
        reference = trajectory(t)
        reference_length += np.abs(reference.v) * dt
        errors = error_posture(reference.x, reference.y, reference.theta, state.x, state.y, state.theta)
        memory, out = law.step(memory, LawInputs(t, reference, state, errors, trajectory), box, dt)
        outside_s = last_outside(outside_s, t, outside_band(np.hypot(errors.e_x, errors.e_y), np.abs(errors.e_theta)))
        abs_a, abs_beta = np.abs(out.commanded_linear_accel), np.abs(out.commanded_angular_accel)
        np.maximum(peak_a, abs_a, out=peak_a)
        np.maximum(peak_beta, abs_beta, out=peak_beta)
        exceeded += (abs_a > a_bound) | (abs_beta > beta_bound)
        following = robot_step(state, out.linear_accel, out.angular_accel, limits, dt)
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
        state = following
        if progress is not None:
            progress(k)
    assert errors is not None  # steps ≥ 1
    final_position, final_heading = np.hypot(errors.e_x, errors.e_y), np.abs(errors.e_theta)
    results = RobotResults(
        settle_time_s=settle_times(outside_s, outside_band(final_position, final_heading)),
        final_position_error_m=final_position,
        final_heading_error_rad=final_heading,
        max_abs_linear_accel=peak_a,
        max_abs_angular_accel=peak_beta,
        box_exceeded_steps=exceeded,
        jerk_sq_linear=jerk_a,
        jerk_sq_angular=jerk_beta,
        path_length_m=length,
        reference_length_m=reference_length,
        steps=steps,
        dt=dt,
    )
    return Run(results, np.arange(steps, dtype=np.float64) * dt, recorded)
