"""Routes and trajectories: reference paths made of arcs of constant (v_t, ω_t) joined end to end.

A route's pieces (straight lines and arcs at ``v_ref``) and a trajectory's
samples become ``Segments``: segment j starts at time t0[j] at posture
(x0, y0, θ0)[j] and runs at (v, ω)[j] until the next one starts, each posture
the one before moved along its arc by the robot model's exact formula
(eqs. 10-11, ``reference_path.posture_at``).

Feasibility. Where two pieces meet, ω_t steps (0 → v/r from a line onto an
arc): no robot with |β| ≤ β_max follows that, and the landing law (eq. 17)
sees a jump of its feed-forward. Measured on the route line 10 m, arc 90° r 3 m,
line 5 m, arc −180° r 2 m, line 10 m at 1 m/s from the paper's initial errors
(``tests/test_route.py``, docs/controller.md): once landed, the tracking error
grows back to several centimetres and a tenth of a radian at each join with
the steps, and stays under a millimetre with the ramps. So each join is a ramp: ω_t moves from one
piece's value to the next in steps of one control period dt, by at most
``RAMP_FRACTION`` β_max dt each, centred on the join. The ramp's steps are
arcs too, so the robot model can follow them exactly, and centring keeps
every piece's heading change and the route's length: the ramp turns as much
as the half periods of the two pieces it replaces. Half of β_max is left to
the law for the errors it still has to correct.

A route without ``loop`` ends by braking at ``RAMP_FRACTION`` a_max along the
last piece's curvature, started early enough to stop at the route's end,
and then holds that posture at rest. A ``loop`` route must close (end where it
starts, heading included): it repeats with period T, its closing join ramped
like the others. A trajectory runs from its first sample (before it, the first
arc backwards), and after its last sample brakes the same way and holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ...schemas.config import ControllerParams, RobotSpec
from ...schemas.errors import ConfigError
from ...schemas.trajectory import Sample
from .angles import FloatArray
from .reference_path import ReferenceArrays, ReferencePaths, posture_at

RAMP_FRACTION = 0.5
"""Share of β_max (at joins) and a_max (to stop) the reference itself may use."""
BOUNDARY_S = 1e-9
"""Times this close before a segment's start count as in it (see ``Segments.at``)."""
CLOSURE_M, CLOSURE_RAD = 1e-3, 1e-3
"""How closely a ``loop`` route must end at its start."""

Step = tuple[float, float, float]
"""(duration s, v m/s, ω rad/s) of one arc."""


class Segments(NamedTuple):
    """A piecewise-arc path; the last segment runs for ever. ``period``: the path repeats (inf: it does not)."""

    t0: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    theta0: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    period: float

    def at(self, t: FloatArray | float) -> ReferenceArrays:
        """p_t, v_t, ω_t at path times ``t`` (any shape)."""
        t = np.asarray(t, dtype=np.float64)
        if math.isfinite(self.period):
            t = np.where(t >= 0.0, np.mod(t, self.period), t)
        # A control instant that falls on a step boundary, up to the rounding of sums of dt, belongs to the
        # step that starts there: every boundary is then crossed at one instant, never two in one period.
        j = np.maximum(np.searchsorted(self.t0, t + BOUNDARY_S, side="right") - 1, 0)
        arcs = ReferencePaths(self.x0[j], self.y0[j], self.theta0[j], self.v[j], self.omega[j])
        return posture_at(arcs, t - self.t0[j])

    @property
    def duration(self) -> float:
        """When the path has run its course: one period of a loop, the start of the final rest otherwise."""
        return self.period if math.isfinite(self.period) else float(self.t0[-1])


def pieces(spec: RobotSpec) -> list[Step]:
    """The route's lines and arcs as (duration, v, ω) at v_ref: arcs turn ``arc`` degrees on ``radius``."""
    v = spec.v_ref
    out = []
    for piece in spec.route:
        if piece.line is not None:
            out.append((piece.line / v, v, 0.0))
        else:
            assert piece.arc is not None and piece.radius is not None  # RouteSegment's own check
            turn = math.radians(piece.arc)
            out.append((abs(turn) * piece.radius / v, v, math.copysign(v / piece.radius, turn)))
    return out


def omega_ramp(
    omega_from: float, omega_to: float, v: float, *, dt: float, beta: float, even: bool = False
) -> list[Step]:
    """ω from one value to another in dt steps of at most β dt (the first and last half steps); ``even``: an
    even number of steps, so that the ramp splits in two halves at its join."""
    n = max(0, math.ceil(abs(omega_to - omega_from) / (beta * dt) - 1e-12))
    n += n % 2 if even else 0
    return [(dt, v, omega_from + (i + 0.5) / n * (omega_to - omega_from)) for i in range(n)]


def braking(v: float, omega: float, *, dt: float, a: float) -> list[Step]:
    """From (v, ω) to rest in dt steps of at most a dt, on the same curvature; then at rest for ever."""
    n = max(1, math.ceil(abs(v) / (a * dt) - 1e-12))
    curvature = omega / v if v else 0.0
    steps = [(dt, v * (1.0 - (i + 1) / n), curvature * v * (1.0 - (i + 1) / n)) for i in range(n - 1)]
    return [*steps, (math.inf, 0.0, 0.0)]


def _describe(spec: RobotSpec, j: int) -> str:
    piece = spec.route[j]
    return f"line {piece.line:g} m" if piece.line is not None else f"arc {piece.arc:g}° on {piece.radius:g} m"


def route_steps(
    spec: RobotSpec, params: ControllerParams, *, ramp_fraction: float = RAMP_FRACTION
) -> tuple[list[Step], float]:
    """The route's arcs with their joins ramped and its end (see the module); and its period (inf: no loop).

    ``ramp_fraction`` inf gives the route with its steps (no ramps, an immediate stop): what the module's
    figures compare against.
    """
    parts = pieces(spec)
    dt, beta = params.dt, ramp_fraction * params.beta_max
    count = len(parts)
    joins: list[list[Step]] = [[] for _ in range(count + 1)]  # joins[j]: the ramp into piece j
    for j in range(1, count):
        joins[j] = omega_ramp(parts[j - 1][2], parts[j][2], spec.v_ref, dt=dt, beta=beta)
    closing: list[Step] = []
    if spec.loop:
        # Half of the closing ramp ends the lap, half starts the next.
        closing = omega_ramp(parts[-1][2], parts[0][2], spec.v_ref, dt=dt, beta=beta, even=True)
    into = [len(joins[j]) * dt / 2 for j in range(count)]
    out_of = [len(joins[j + 1]) * dt / 2 for j in range(count)]
    if spec.loop:
        into[0] = out_of[-1] = len(closing) * dt / 2
    stop: list[Step] = []
    if not spec.loop:
        stop = braking(spec.v_ref, parts[-1][2], dt=dt, a=ramp_fraction * params.a_max)
        out_of[-1] += sum(d for d, *_ in stop[:-1]) / 2  # the stop covers about half its time's length at v_ref
    steps: list[Step] = closing[len(closing) // 2 :]
    for j, (duration, v, omega) in enumerate(parts):
        body = duration - into[j] - out_of[j]
        if body < -1e-9:
            raise ConfigError(
                f"robots[{spec.id}].route: piece {j + 1} ({_describe(spec, j)}) takes {duration:.3g} s at "
                f"v_ref = {spec.v_ref:g} m/s, less than the turns into and out of it ({into[j] + out_of[j]:.3g} s at "
                f"{RAMP_FRACTION:g} beta_max): lengthen it, lower v_ref or raise beta_max"
            )
        steps += joins[j]
        steps.append((max(body, 0.0), v, omega))
    steps += closing[: len(closing) // 2] if spec.loop else stop
    return steps, (sum(d for d, *_ in steps) if spec.loop else math.inf)


def chain(x: float, y: float, theta: float, steps: Sequence[Step], *, t_start: float = 0.0) -> Segments:
    """``Segments`` of ``steps`` from the posture (x, y, θ) at time ``t_start``, each arc exact (eqs. 10-11)."""
    rows = []
    t = t_start
    for duration, v, omega in steps:
        rows.append((t, x, y, theta, v, omega))
        if math.isinf(duration):
            break
        end = posture_at(ReferencePaths(*(np.array([value]) for value in (x, y, theta, v, omega))), duration)
        x, y, theta, t = float(end.x[0]), float(end.y[0]), float(end.theta[0]), t + duration
    else:
        rows.append((t, x, y, theta, 0.0, 0.0))
    c = [np.array(column, dtype=np.float64) for column in zip(*rows, strict=True)]
    return Segments(c[0], c[1], c[2], c[3], c[4], c[5], period=math.inf)


def route_segments(spec: RobotSpec, params: ControllerParams, *, ramp_fraction: float = RAMP_FRACTION) -> Segments:
    """A route's ``Segments``; a ``loop`` route is checked to close."""
    steps, period = route_steps(spec, params, ramp_fraction=ramp_fraction)
    segments = chain(spec.x0, spec.y0, spec.theta0, [s for s in steps if s[0] > 0.0])
    if not spec.loop:
        return segments
    end = chain(spec.x0, spec.y0, spec.theta0, [*steps, (math.inf, 0.0, 0.0)])
    gap = math.hypot(float(end.x0[-1]) - spec.x0, float(end.y0[-1]) - spec.y0)
    turn = abs(math.remainder(float(end.theta0[-1]) - spec.theta0, math.tau))
    if gap > CLOSURE_M or turn > CLOSURE_RAD:
        raise ConfigError(
            f"robots[{spec.id}].route does not close: it ends {gap:.3g} m and {turn:.3g} rad from its start "
            "(loop = true needs a closed route)"
        )
    return segments._replace(period=period)


def trajectory_segments(samples: Sequence[Sample], params: ControllerParams) -> Segments:
    """A trajectory's ``Segments``: each sample's arc until the next sample, then a stop and rest."""
    t0, x0, y0, theta0 = (np.array([s[i] for s in samples], dtype=np.float64) for i in range(4))
    v, omega = (np.array([s[i] for s in samples], dtype=np.float64) for i in (4, 5))
    last = samples[-1]
    stop = chain(last[1], last[2], last[3], braking(last[4], last[5], dt=params.dt, a=RAMP_FRACTION * params.a_max),
                 t_start=last[0])  # fmt: skip
    return Segments(
        np.concatenate([t0[:-1], stop.t0]), np.concatenate([x0[:-1], stop.x0]),
        np.concatenate([y0[:-1], stop.y0]), np.concatenate([theta0[:-1], stop.theta0]),
        np.concatenate([v[:-1], stop.v]), np.concatenate([omega[:-1], stop.omega]), period=math.inf,
    )  # fmt: skip
