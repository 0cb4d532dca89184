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
from zentrack.services.core.angles import FloatArray, sinc_inplace, wrap_angle, wrap_angle_inplace
from zentrack.services.core.error_posture import ErrorPosture, posture_from_error
from zentrack.services.core.landing_curve import landing_curve
from zentrack.services.core.metrics import TrackingMetrics, tracking_metrics
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.core.robot_model import RobotState, saturate_command
from zentrack.services.core.shunting import shunting_step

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


_REFERENCE_ELEMENTS = 1 << 15
"""(robot, step) pairs of circle references computed at once (256 KiB per array)."""


class _Fleet:
    """One closed-loop run of N robots, kept in preallocated arrays.

    ``simulate`` used to call ``posture_at``, ``control_step`` and ``robot_step``
    once per step; each allocates a dozen (N,) temporaries and evaluates
    sin/cos that the step does not need (cos θ_t of a line never changes).
    This class runs the same arithmetic, operation for operation, so the
    results are bit for bit those of that loop (bench/bench_simulator.py
    checks it on every run), but:

    * every intermediate lives in a buffer allocated once, written with
      ``out=``; quantities that come in pairs (x, y; cos, sin; the linear and
      angular laws) are stacked as (2, N) rows and go through one ufunc call;
    * the robots are reordered, lines first, each group by start heading.
      Every equation is elementwise, so no value changes, but neighbours with
      close headings take the same branches in libm's sin and cos (the largest
      cost of a step), which are then faster;
    * the reference p_t and cos θ_t, sin θ_t do not depend on the robots, so
      they are computed ahead: once for the lines (θ_t is constant) and for
      blocks of steps for the circles, robot by robot, whose angles then change
      slowly from one element to the next (same branch effect);
    * the landing curve (eq. 17) and the shunting step (eq. 14) are the
      public functions themselves, the shunting step called once on the
      stacked (e_x, θ_p − θ_c) rows.
    """

    def __init__(self, specs: Sequence[RobotSpec], params: ControllerParams, limits: RobotLimits) -> None:
        paths = ReferencePaths.from_specs(specs)
        start = initial_state(specs)
        n = len(specs)
        self.order = np.lexsort((paths.theta0, paths.omega != 0.0))
        self.paths = ReferencePaths(*(np.ascontiguousarray(c[self.order]) for c in paths))
        self.params = params
        self.limits = limits
        # The controller's saturation (eqs. 16, 19) already keeps the command in
        # [−a_max, a_max] × [−β_max, β_max]; the robot's own box (eq. 6) can only
        # change it when it is tighter or has a wheel model.
        self.robot_box = limits.wheels is not None or limits.a_max < params.a_max or limits.beta_max < params.beta_max
        self.lines = int(np.count_nonzero(paths.omega == 0.0))
        # State (permuted order): position rows (x, y), heading, velocity rows (v, ω).
        self.position = np.stack([start.x[self.order], start.y[self.order]])
        self.theta = np.ascontiguousarray(start.theta[self.order])
        self.velocity = np.stack([start.v[self.order], start.omega[self.order]])
        self.activity = np.zeros((2, n))  # (v_s1, ω_s1) of eqs. 15 and 18
        # Reference ahead: row r is step block_start + r.
        self.block = max(1, _REFERENCE_ELEMENTS // n)
        self.block_start = 0
        self.block_steps = 0
        self.ref_position = np.empty((self.block, 2, n))  # (x_t, y_t)
        self.ref_trig = np.empty((self.block, 2, n))  # (cos θ_t, sin θ_t)
        self.ref_theta = np.empty((self.block, n))
        self.scratch_ref = [np.empty((n - self.lines, self.block)) for _ in range(4)]
        # Lines: ω_t = ±0, so turn = ω_t·t = ±0 for every t ≥ 0 (same sign), the
        # chord heading θ0 + turn/2 and θ_t = wrap(θ0 + turn) are constants and
        # sinc(0) = 1: p_t = (x0 + v t cos θ0', y0 + v t sin θ0'), as posture_at.
        lines = slice(0, self.lines)
        turn = self.paths.omega[lines] * 0.0
        mid_heading = self.paths.theta0[lines] + 0.5 * turn
        self.line_trig = np.stack([np.cos(mid_heading), np.sin(mid_heading)])
        self.line_start = np.stack([self.paths.x0[lines], self.paths.y0[lines]])
        line_theta = wrap_angle(self.paths.theta0[lines] + turn)
        self.ref_theta[:, lines] = line_theta
        self.ref_trig[:, 0, lines] = np.cos(line_theta)
        self.ref_trig[:, 1, lines] = np.sin(line_theta)
        # Per-step buffers.
        self.delta = np.empty((2, n))  # (x_t − x_c, y_t − y_c)
        self.by_cos = np.empty((2, n))
        self.by_sin = np.empty((2, n))
        self.switch_input = np.empty((2, n))  # (e_x, θ_p − θ_c): eqs. 14, 15, 18
        self.e_y = np.empty(n)
        self.e_theta = np.empty(n)
        self.error_trig = np.empty((2, n))  # (cos e_θ, sin e_θ)
        self.rates = np.empty((2, n))  # (ė_x, ω_p − ω_c)
        self.e_y_rate = np.empty(n)
        self.work = np.empty((2, n))
        self.command = np.empty((2, n))  # (a, β)
        self.magnitude = np.empty((2, n))
        self.one = np.empty(n)
        self.two = np.empty(n)
        self.switch_gain = np.array([[2.0 * params.a_max], [2.0 * params.beta_max]])
        self.bound = np.array([[params.a_max], [params.beta_max]])

    def _fill_reference(self, k0: int, steps: int) -> None:
        """posture_at(paths, k·dt) and cos θ_t, sin θ_t for k = k0 … k0 + block − 1."""
        count = min(self.block, steps - k0)
        # k·dt as a float64 product: the same number as posture_at(paths, k * dt).
        t = np.arange(k0, k0 + count, dtype=np.float64) * self.params.dt
        lines, circles = slice(0, self.lines), slice(self.lines, None)
        chord = self.paths.v[lines] * t[:, None]
        np.add(self.line_start, chord[:, None, :] * self.line_trig, out=self.ref_position[:count, :, lines])
        if self.lines == self.theta.size:
            self.block_start, self.block_steps = k0, count
            return
        # Circles: posture_at on (robot, step) arrays, written through transposed views.
        p = self.paths
        omega, v = p.omega[circles, None], p.v[circles, None]
        turn, half, chord_c, trig = (s[:, :count] for s in self.scratch_ref)
        np.multiply(omega, t, out=turn)
        np.multiply(0.5, turn, out=half)
        np.divide(half, np.pi, out=chord_c)
        sinc_inplace(chord_c, trig)
        np.multiply(v, t, out=chord_c)
        np.multiply(chord_c, trig, out=chord_c)
        np.add(p.theta0[circles, None], half, out=half)  # heading of the chord
        for row, (function, start) in enumerate(((np.cos, p.x0), (np.sin, p.y0))):
            function(half, out=trig)
            np.multiply(chord_c, trig, out=trig)
            np.add(start[circles, None], trig, out=self.ref_position[:count, row, circles].T)
        np.add(p.theta0[circles, None], turn, out=turn)
        wrap_angle_inplace(turn)
        self.ref_theta[:count, circles].T[...] = turn
        np.cos(turn, out=self.ref_trig[:count, 0, circles].T)
        np.sin(turn, out=self.ref_trig[:count, 1, circles].T)
        self.block_start, self.block_steps = k0, count

    def step(self, k: int, steps: int, trace: list[FloatArray] | None) -> None:
        """Step k → k + 1 of every robot; with ``trace``, also row k of its columns."""
        row = k - self.block_start
        if row >= self.block_steps:
            self._fill_reference(k, steps)
            row = 0
        params = self.params
        dt = params.dt
        ref_position, ref_theta = self.ref_position[row], self.ref_theta[row]
        cos_t, sin_t = self.ref_trig[row]
        v_t, omega_t = self.paths.v, self.paths.omega
        position, theta, velocity = self.position, self.theta, self.velocity
        v, omega = velocity
        delta, by_cos, by_sin = self.delta, self.by_cos, self.by_sin
        switch_input, e_y, e_theta = self.switch_input, self.e_y, self.e_theta
        e_x, heading_error = switch_input
        one, two, work, magnitude = self.one, self.two, self.work, self.magnitude
        rates, e_y_rate, command = self.rates, self.e_y_rate, self.command

        # Eq. 2 (error_posture): e_x = dx cos θ_t + dy sin θ_t,
        # e_y = −dx sin θ_t + dy cos θ_t (= dy cos θ_t − dx sin θ_t exactly), e_θ wrapped.
        np.subtract(ref_position, position, out=delta)
        np.multiply(delta, cos_t, out=by_cos)
        np.multiply(delta, sin_t, out=by_sin)
        np.add(by_cos[0], by_sin[1], out=e_x)
        np.subtract(by_cos[1], by_sin[0], out=e_y)
        np.subtract(ref_theta, theta, out=e_theta)
        wrap_angle_inplace(e_theta)
        if trace is not None:
            for column, value in zip(trace, (*position, theta, *velocity), strict=False):
                column[k] = value

        # Eq. 3 (error_dynamics): ė_x = v_t − v_c cos e_θ + ω_t e_y,
        # ė_y = −ω_t e_x + v_c sin e_θ (= v_c sin e_θ − ω_t e_x exactly).
        np.cos(e_theta, out=self.error_trig[0])
        np.sin(e_theta, out=self.error_trig[1])
        np.multiply(v, self.error_trig, out=work)
        np.subtract(v_t, work[0], out=one)
        np.multiply(omega_t, e_y, out=two)
        np.add(one, two, out=rates[0])
        np.multiply(omega_t, e_x, out=two)
        np.subtract(work[1], two, out=e_y_rate)

        # Eq. 17 as corrected, then θ_p − θ_c = e_θ + (θ_p − θ_t), wrapped (control_step).
        landing = landing_curve(e_y, e_y_rate, omega_t, c_e=params.c_e, omega_p_max=params.omega_p_max)
        np.add(e_theta, landing.landing_angle, out=heading_error)
        wrap_angle_inplace(heading_error)

        # Eq. 14 advanced over the period for both activities in one call.
        activity = shunting_step(self.activity, switch_input, A=params.A, B=params.B, D=params.D, dt=dt)
        self.activity = activity

        # Eqs. 15 and 18: (ė_x, ω_p − ω_c) + sqrt((2 a_max, 2 β_max) · |e|) · (v_s1, ω_s1),
        # then eqs. 16 and 19: clip(· / dt) to the controller's box.
        np.subtract(landing.omega_p, omega, out=rates[1])
        np.abs(switch_input, out=magnitude)
        np.multiply(self.switch_gain, magnitude, out=work)
        np.sqrt(work, out=work)
        np.multiply(work, activity, out=work)
        np.add(rates, work, out=command)
        np.divide(command, dt, out=command)
        np.clip(command, -self.bound, self.bound, out=command)
        if trace is not None:
            values = (*command, e_x, e_y, e_theta, *ref_position, ref_theta)
            for column, value in zip(trace[5:], values, strict=True):
                column[k] = value

        # robot_step: the robot's box (eq. 6), eq. 9, then eqs. 10-11 (arc_step).
        if self.robot_box:
            command[0], command[1] = saturate_command(command[0], command[1], self.limits)
        np.multiply(command, dt, out=command)
        np.add(velocity, command, out=velocity)
        half_turn = one
        np.multiply(0.5, omega, out=half_turn)
        np.multiply(half_turn, dt, out=half_turn)
        np.divide(half_turn, np.pi, out=two)
        sinc_inplace(two, e_y_rate)
        np.multiply(v, dt, out=two)
        np.multiply(two, e_y_rate, out=two)  # the chord v dt sinc(φ/2)
        np.add(theta, half_turn, out=half_turn)  # its heading θ + φ/2
        np.cos(half_turn, out=work[0])
        np.sin(half_turn, out=work[1])
        np.multiply(two, work, out=work)
        np.add(position, work, out=position)
        np.multiply(omega, dt, out=two)
        np.add(theta, two, out=theta)
        wrap_angle_inplace(theta)

    def in_spec_order(self, values: FloatArray) -> FloatArray:
        """``values`` (robots along the last axis) back in the order of the specs."""
        inverse = np.empty_like(self.order)
        inverse[self.order] = np.arange(self.order.size)
        return np.ascontiguousarray(values[..., inverse])

    def state(self) -> RobotState:
        x, y = self.position
        v, omega = self.velocity
        return RobotState(*(self.in_spec_order(c) for c in (x, y, self.theta, v, omega)))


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
    fleet = _Fleet(specs, params, limits)
    # Preallocated (K, N) columns, filled row by row, in the fleet's order.
    trace = [np.empty((steps, len(specs))) for _ in TRACE_COLUMNS[1:]] if record else None
    for k in range(steps):
        fleet.step(k, steps, trace)
        if progress is not None:
            progress(k)
    if trace is None:
        return fleet.state()
    t = np.arange(steps, dtype=np.float64) * params.dt
    return Trace(t, *(fleet.in_spec_order(c) for c in trace))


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
