"""The closed-loop simulator: a tracking law and the robot model in one process.

Step k of N robots (the order the fleet services follow over Zenoh too):
reference p_t(k dt) → errors (eq. 2) and commands from the law (any
``laws.law.TrackingLaw``, its commands in the box: ``step_law``) → the robot
model advances to k+1 (eq. 9, eqs. 10-11). ``ClosedLoop`` is that loop, for
``zentrack simulate`` (``simulate``: the trace holds, per step, the state at
k, the reference at k and the commands computed at k) and for ``zentrack
compare`` (``baselines.results.run_law``: metrics accumulated as it goes).

What a look-ahead law (pure pursuit) reads ahead is ``lookahead``:
``"reference"``, each robot's reference at k carried along its arc, what the
fleet's controller knows (``laws.law.newest_reference_inputs``), so that a
lockstep fleet equals ``simulate`` with any law; or ``"path"``, the planned
path itself, which ``compare`` gives the baselines (Nav2's controller follows
a plan).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal, NamedTuple, TypeVar, cast

import numpy as np

from ...schemas.config import ControllerParams, RobotLimits, RobotSpec
from ...schemas.missions import ScriptedMission
from ...schemas.robot_model import RobotModel
from .angles import FloatArray, wrap_angle
from .error_posture import ErrorPosture, error_posture_from_trig, posture_from_error
from .laws.law import (
    AccelBox,
    LawInputs,
    LawOutput,
    TrackingLaw,
    newest_reference_inputs,
    step_law,
)
from .laws.named import box_of, tracking_law
from .metrics import TrackingMetrics, tracking_metrics
from .missions import scripted_book
from .paths import RobotPaths
from .reference_path import ReferenceArrays, ReferencePaths, posture_at
from .robot_effects import RobotEffects
from .robot_model import RobotState, robot_step

Lookahead = Literal["reference", "path"]
Column = TypeVar("Column", bound=np.ndarray)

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
    """Robots placed at their initial errors (ex0, ey0, etheta0) to the path at t = 0; an idle robot on its
    pose (x0, y0, theta0), at rest."""
    start = RobotPaths(specs).at(0.0)  # a route's ramps do not move its start: default parameters do
    moving = np.array([s.path != "idle" for s in specs])  # an idle robot starts on its pose, at rest

    def column(name: str) -> FloatArray:
        return np.where(moving, np.array([getattr(s, name) for s in specs], dtype=np.float64), 0.0)

    errors = ErrorPosture(column("ex0"), column("ey0"), column("etheta0"))
    x, y, theta = posture_from_error(start.x, start.y, start.theta, errors)
    return RobotState(x, y, theta, column("v0"), column("omega0"))


def step_count(duration: float, dt: float) -> int:
    """Control steps in ``duration`` seconds: round(duration / dt), at least 1."""
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    return max(1, round(duration / dt))


_REFERENCE_ELEMENTS = 1 << 16
"""(step, robot) pairs of reference postures computed at once: 512 KiB arrays, the
fastest of 2^13 … 2^18 at N = 10,000 on the benchmark machine (docs/performance.md)."""


class LoopStep(NamedTuple):
    """Step k of every robot (in the loop's order): the state at k, the reference at k, the error posture
    (eq. 2), the law's commands, and the state at k + 1. With robot models, ``state`` is the odometry the
    law was given (what the fleet's controller and recorder see), ``following`` the true state at k + 1 and
    ``true_state`` the true state at k (``state`` itself without models)."""

    state: RobotState
    reference: ReferenceArrays
    errors: ErrorPosture
    output: LawOutput
    following: RobotState
    true_state: RobotState


class ClosedLoop:
    """One closed-loop run of N robots with ``law``: the state between steps.

    Each step is the law (``step_law``) and ``robot_step``, and with the
    Xu–Yang law the results are bit for bit those of the plain loop over
    ``posture_at``/``control_step``/``robot_step`` (bench/bench_simulator.py
    checks it on every run). What is arranged for speed:

    * The reference p_t and cos θ_t, sin θ_t of eq. 2 do not depend on the
      robots, so they are computed ahead for a block of steps (one
      ``posture_at`` call instead of one per step), and once for all for the
      lines, whose θ_t is constant: two sin/cos fewer per robot-step.
    * The robots are reordered, lines first, each group by start heading. The
      maths is elementwise, so no value changes, but neighbours with close
      headings take the same branches in libm's sin and cos, the largest cost
      of a step, which are then faster (docs/performance.md). A law given one
      gain per robot (the gain search) gives them in this order (``order_of``).
    * ``simulate`` writes the trace into preallocated (K, N) columns.

    ``effects`` (robots in the order of the specs) are the robots' models
    (``robot_effects``): the law is then given their odometry, and they
    execute its commands late, lagged, slipping or saturated at the wheels.
    """

    def __init__(
        self,
        robot_paths: RobotPaths,
        start: RobotState,
        law: TrackingLaw,
        box: AccelBox,
        limits: RobotLimits,
        dt: float,
        *,
        lookahead: Lookahead = "reference",
        effects: RobotEffects | None = None,
    ) -> None:
        paths = robot_paths.arcs
        group = self._groups(robot_paths)
        n = len(group)
        self.order = self.order_of(robot_paths)
        self.paths = ReferencePaths(*(np.ascontiguousarray(c[self.order]) for c in paths))
        self.robot_paths = robot_paths
        self.circles = int(np.count_nonzero(group == 1))
        self.state = RobotState(*(np.ascontiguousarray(c[self.order]) for c in start))
        self.law, self.box, self.dt, self.lookahead = law, box, dt, lookahead
        self.memory = law.start(n)
        self.limits = limits
        self.effects = None if effects is None else effects.take(self.order)
        self.effect_memory = None if self.effects is None else self.effects.start(self.state)
        self.lines = int(np.count_nonzero(group == 0))
        self.block = max(1, _REFERENCE_ELEMENTS // n)
        self.block_start = 0
        self.block_steps = 0
        self.x_t, self.y_t, self.theta_t, self.cos_t, self.sin_t = (np.empty((self.block, n)) for _ in range(5))
        # v_t, ω_t: constants of a line or a circle, of each step for a route or a trajectory.
        self.v_t, self.omega_t = np.empty((self.block, n)), np.empty((self.block, n))
        self.v_t[:] = self.paths.v
        self.omega_t[:] = self.paths.omega
        # A line has ω_t = ±0, so posture_at's turn ω_t·t is ±0 (one sign) for
        # every t ≥ 0: θ_t and the chord heading θ0 + turn/2 are constants and
        # sinc(0) = 1, which leaves p_t = (x0 + v t cos θ0', y0 + v t sin θ0').
        line = ReferencePaths(*(c[: self.lines] for c in self.paths))
        turn = line.omega * 0.0
        mid_heading = line.theta0 + 0.5 * turn
        self.line_cos, self.line_sin = np.cos(mid_heading), np.sin(mid_heading)
        line_theta = wrap_angle(line.theta0 + turn)
        if not self._lines_follow_posture_at(line, line_theta):
            # posture_at has changed: use it for every robot.
            self.lines = 0
            self.line_cos, self.line_sin, line_theta = (a[:0] for a in (self.line_cos, self.line_sin, line_theta))
        self.theta_t[:, : self.lines] = line_theta
        self.cos_t[:, : self.lines] = np.cos(line_theta)
        self.sin_t[:, : self.lines] = np.sin(line_theta)

    @staticmethod
    def _groups(robot_paths: RobotPaths) -> np.ndarray:
        """Lines (0), then circles (1), then routes and trajectories (2: piecewise arcs, by RobotPaths)."""
        return np.where(robot_paths.is_arc, (robot_paths.arcs.omega != 0.0).astype(np.int64), 2)

    @classmethod
    def order_of(cls, robot_paths: RobotPaths) -> np.ndarray:
        """The robots' order in the loop: by group, each group by start heading."""
        return np.lexsort((robot_paths.arcs.theta0, cls._groups(robot_paths)))

    def _lines_follow_posture_at(self, line: ReferencePaths, line_theta: FloatArray) -> bool:
        """The shortcut for the lines is posture_at bit for bit (checked at a few times)."""
        for t in (0.0, self.dt, 1.0, 1e4):
            reference = posture_at(line, t)
            chord = line.v * t
            shortcut = (line.x0 + chord * self.line_cos, line.y0 + chord * self.line_sin, line_theta)
            if not all(np.array_equal(a, b) for a, b in zip(reference[:3], shortcut, strict=True)):
                return False
        return True

    def _fill_reference(self, k0: int, steps: int) -> None:
        """Rows 0 … count − 1: p_t, cos θ_t, sin θ_t of steps k0 … k0 + count − 1."""
        count = min(self.block, steps - k0)
        # k·dt as a float64 product: the same number as posture_at(paths, k * dt).
        t = np.arange(k0, k0 + count, dtype=np.float64) * self.dt
        rows, lines = slice(0, count), slice(0, self.lines)
        circles, piecewise = slice(self.lines, self.lines + self.circles), slice(self.lines + self.circles, None)
        chord = self.paths.v[lines] * t[:, None]
        np.add(self.paths.x0[lines], chord * self.line_cos, out=self.x_t[rows, lines])
        np.add(self.paths.y0[lines], chord * self.line_sin, out=self.y_t[rows, lines])
        if self.circles:
            reference = posture_at(ReferencePaths(*(c[circles] for c in self.paths)), t[:, None])
            self.x_t[rows, circles] = reference.x
            self.y_t[rows, circles] = reference.y
            self.theta_t[rows, circles] = reference.theta
            np.cos(reference.theta, out=self.cos_t[rows, circles])
            np.sin(reference.theta, out=self.sin_t[rows, circles])
        if self.lines + self.circles < len(self.order):
            reference = self.robot_paths.at(t[:, None], self.order[piecewise])
            for name in ("x", "y", "theta", "v", "omega"):
                getattr(self, f"{name}_t")[rows, piecewise] = getattr(reference, name)
            np.cos(reference.theta, out=self.cos_t[rows, piecewise])
            np.sin(reference.theta, out=self.sin_t[rows, piecewise])
        self.block_start, self.block_steps = k0, count

    def _path_ahead(self, tau: FloatArray) -> ReferenceArrays:
        """The planned path of every robot (in the loop's order) at its own time ``tau``."""
        return self.robot_paths.at(tau, self.order)

    def step(self, k: int, steps: int) -> LoopStep:
        """Step k → k + 1 of every robot."""
        row = k - self.block_start
        if row >= self.block_steps:
            self._fill_reference(k, steps)
            row = 0
        x_t, y_t, theta_t = self.x_t[row], self.y_t[row], self.theta_t[row]
        true_state = self.state
        state = true_state if self.effect_memory is None else self.effect_memory.reported
        errors = error_posture_from_trig(
            x_t, y_t, theta_t, self.cos_t[row], self.sin_t[row], state.x, state.y, state.theta
        )
        reference = ReferenceArrays(x_t, y_t, theta_t, self.v_t[row], self.omega_t[row])
        if self.lookahead == "path":
            inputs = LawInputs(k * self.dt, reference, state, errors, self._path_ahead)
        else:
            inputs = newest_reference_inputs(reference, state, errors)
        self.memory, output = step_law(self.law, self.memory, inputs, self.box, self.dt)
        if self.effects is None or self.effect_memory is None:
            self.state = robot_step(state, output.linear_accel, output.angular_accel, self.limits, self.dt)
        else:
            effects, memory = self.effects, self.effect_memory
            sent = np.full(len(self.order), k, dtype=np.int64)
            a, beta = effects.command(memory, k, output.linear_accel, output.angular_accel, sent)
            self.state = effects.move(memory, k, true_state, a, beta, self.limits)
            effects.observe(memory, k + 1, self.state)
        return LoopStep(state, reference, errors, output, self.state, true_state)

    def in_spec_order(self, values: Column) -> Column:
        """``values`` (robots along the last axis) back in the order of the specs."""
        inverse = np.empty_like(self.order)
        inverse[self.order] = np.arange(self.order.size)
        return cast(Column, np.ascontiguousarray(values[..., inverse]))  # a permutation keeps the dtype


def simulate(
    specs: Sequence[RobotSpec],
    params: ControllerParams,
    *,
    duration: float,
    limits: RobotLimits | None = None,
    record: bool = True,
    progress: Callable[[int], None] | None = None,
    missions: Sequence[ScriptedMission] = (),
    models: Sequence[RobotModel | None] = (),
    paths: RobotPaths | None = None,
) -> Trace | RobotState:
    """Run N robots in closed loop for ``duration`` seconds with the law ``params.law``.

    Returns the full Trace, or with ``record=False`` only the final state (for
    benchmarks and long runs where K × N columns would not fit). The robots'
    own box defaults to the controller's bounds. ``missions`` (a fleet file's
    ``[[missions]]`` for these robots) are given as the planner gives them; ``paths`` (the specs' paths,
    missions given) replaces them: a fleet in shared space passes its robots' paths as slowed by traffic.
    ``models`` (one per spec, or none) are the robots' models (``robot_effects``); the trace's postures
    and velocities are then the odometry the law was given, as a fleet's recording holds.
    """
    if not specs:
        raise ValueError("simulate needs at least one robot")
    steps = step_count(duration, params.dt)
    if paths is None:
        paths = RobotPaths(specs, params)
        scripted_book(paths, [s.id for s in specs], [params] * len(specs), [s.v_ref for s in specs], missions)
    fleet = start_loop(specs, params, paths, limits=limits, models=models)
    trace = TraceColumns(steps, len(specs)) if record else None
    for k in range(steps):
        step = fleet.step(k, steps)
        if trace is not None:
            trace.write(k, step)
        if progress is not None:
            progress(k)
    if trace is None:
        final = fleet.state if fleet.effect_memory is None else fleet.effect_memory.reported
        return RobotState(*(fleet.in_spec_order(c) for c in final))
    return trace.trace(fleet, params.dt)


def start_loop(
    specs: Sequence[RobotSpec], params: ControllerParams, paths: RobotPaths, *, limits: RobotLimits | None = None,
    models: Sequence[RobotModel | None] = (),
) -> ClosedLoop:  # fmt: skip
    """The closed loop ``simulate`` runs: the specs' robots at their initial errors on ``paths``, with the law
    ``params.law``, their own box (default: the controller's bounds) and models."""
    limits = limits or RobotLimits(a_max=params.a_max, beta_max=params.beta_max)
    effects = RobotEffects.of(models, [s.id for s in specs], params.dt) if models else None
    return ClosedLoop(
        paths, initial_state(specs), tracking_law(params), box_of(params), limits, params.dt, effects=effects
    )


class TraceColumns:
    """A trace's preallocated (K, N) columns, filled step by step in a loop's order."""

    def __init__(self, steps: int, n: int) -> None:
        self.columns = [np.empty((steps, n)) for _ in TRACE_COLUMNS[1:]]

    def write(self, k: int, step: LoopStep) -> None:
        output = step.output
        values = (*step.state, output.linear_accel, output.angular_accel, *step.errors, *step.reference[:3])
        for column, value in zip(self.columns, values, strict=True):
            column[k] = value

    def trace(self, loop: ClosedLoop, dt: float) -> Trace:
        t = np.arange(len(self.columns[0]), dtype=np.float64) * dt
        return Trace(t, *(loop.in_spec_order(c) for c in self.columns))


def simulate_trace(
    specs: Sequence[RobotSpec],
    params: ControllerParams,
    *,
    duration: float,
    limits: RobotLimits | None = None,
    progress: Callable[[int], None] | None = None,
    missions: Sequence[ScriptedMission] = (),
    models: Sequence[RobotModel | None] = (),
    paths: RobotPaths | None = None,
) -> Trace:
    """``simulate`` with the trace recorded (typed for callers that need it)."""
    trace = simulate(specs, params, duration=duration, limits=limits, progress=progress, missions=missions,
                     models=models, paths=paths)  # fmt: skip
    assert isinstance(trace, Trace)
    return trace
