"""The offline closed-loop simulator: controller and robot model in one process.

Step k of N robots (the order the fleet services follow over Zenoh too):
reference p_t(k dt) → errors and commands from the controller → the robot
model advances to k+1. The trace holds, per step, the state at k, the
reference at k and the commands computed at k.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from zentrack.schemas.config import ControllerParams, RobotLimits, RobotSpec
from zentrack.services.core.angles import FloatArray
from zentrack.services.core.control import ControlInputs, TrackingController
from zentrack.services.core.error_posture import ErrorPosture, posture_from_error
from zentrack.services.core.metrics import TrackingMetrics, tracking_metrics
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.core.robot_model import RobotState, robot_step

TRACE_COLUMNS = (
    "t", "x", "y", "theta", "v", "omega", "a", "beta",
    "e_x", "e_y", "e_theta", "x_ref", "y_ref", "theta_ref",
)  # fmt: skip


class Trace(NamedTuple):
    """A run of N robots over K steps: every column has shape (K, N) except t (K,)."""

    t: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    v: FloatArray
    omega: FloatArray
    a: FloatArray
    beta: FloatArray
    e_x: FloatArray
    e_y: FloatArray
    e_theta: FloatArray
    x_ref: FloatArray
    y_ref: FloatArray
    theta_ref: FloatArray

    def robot(self, i: int) -> Trace:
        """The trace of robot ``i`` alone, columns of shape (K, 1)."""
        return Trace(self.t, *(column[:, i : i + 1] for column in self[1:]))

    def metrics(self, i: int = 0) -> TrackingMetrics:
        return tracking_metrics(
            t=self.t,
            e_x=self.e_x[:, i],
            e_y=self.e_y[:, i],
            e_theta=self.e_theta[:, i],
            linear_accel=self.a[:, i],
            angular_accel=self.beta[:, i],
            omega=self.omega[:, i],
        )


def initial_state(specs: Sequence[RobotSpec]) -> RobotState:
    """Robots placed at their initial errors (ex0, ey0, etheta0) to the path at t = 0."""
    start = posture_at(ReferencePaths.from_specs(specs), 0.0)
    errors = ErrorPosture(
        np.array([s.ex0 for s in specs], dtype=np.float64),
        np.array([s.ey0 for s in specs], dtype=np.float64),
        np.array([s.etheta0 for s in specs], dtype=np.float64),
    )
    x, y, theta = posture_from_error(start.x, start.y, start.theta, errors)
    return RobotState(
        x,
        y,
        theta,
        np.array([s.v0 for s in specs], dtype=np.float64),
        np.array([s.omega0 for s in specs], dtype=np.float64),
    )


def step_count(duration: float, dt: float) -> int:
    """Control steps in ``duration`` seconds: round(duration / dt), at least 1."""
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    return max(1, round(duration / dt))


def simulate(
    specs: Sequence[RobotSpec],
    params: ControllerParams,
    *,
    duration: float,
    limits: RobotLimits | None = None,
    record: bool = True,
    progress: Callable[[int], None] | None = None,
) -> Trace | RobotState:
    """Run N robots in closed loop for ``duration`` seconds.

    Returns the full Trace, or with ``record=False`` only the final state (for
    benchmarks and long runs where K × N columns would not fit). The robots'
    own box defaults to the controller's bounds.
    """
    if not specs:
        raise ValueError("simulate needs at least one robot")
    limits = limits or RobotLimits(a_max=params.a_max, beta_max=params.beta_max)
    steps = step_count(duration, params.dt)
    paths = ReferencePaths.from_specs(specs)
    state = initial_state(specs)
    controller = TrackingController(params, [s.id for s in specs])
    columns: list[list[FloatArray]] = [[] for _ in TRACE_COLUMNS[1:]]
    for k in range(steps):
        reference = posture_at(paths, k * params.dt)
        output = controller.step(ControlInputs(*reference, *state))
        if record:
            row = (
                *state, output.linear_accel, output.angular_accel, *output.errors,
                reference.x, reference.y, reference.theta,
            )  # fmt: skip
            for column, value in zip(columns, row, strict=True):
                column.append(value)
        state = robot_step(state, output.linear_accel, output.angular_accel, limits, params.dt)
        if progress is not None:
            progress(k)
    if not record:
        return state
    t = np.arange(steps, dtype=np.float64) * params.dt
    return Trace(t, *(np.stack(column) for column in columns))


def simulate_trace(
    specs: Sequence[RobotSpec],
    params: ControllerParams,
    *,
    duration: float,
    limits: RobotLimits | None = None,
    progress: Callable[[int], None] | None = None,
) -> Trace:
    """``simulate`` with the trace recorded (typed for callers that need it)."""
    trace = simulate(specs, params, duration=duration, limits=limits, progress=progress)
    assert isinstance(trace, Trace)
    return trace
