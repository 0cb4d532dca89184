"""A mission as a reference: the arcs a robot's reference runs from the instant the mission takes effect.

The rule (docs/controller.md, *Missions*). A mission starts from the robot's
current reference state (x, y, θ, v, ω) at a control instant t_m, so the
reference is continuous there, and every change of its own velocities from
one control period to the next stays within ``RAMP_FRACTION`` a_max dt and
``RAMP_FRACTION`` β_max dt (half the box: the other half is the law's):

1. **straighten**: ω ramps to 0 at v held (``route.omega_ramp``);
2. **speed**: v ramps to the cruise speed V on a straight line (ω = 0);
3. **cruise**: the mission's geometry, straight lines and arcs (a Dubins path
   for ``goto``, Dubins legs through the points for ``waypoints``, the
   mission's pieces for ``route``), run at V. Where two pieces meet the
   curvature steps, so κ(s) is averaged over a window of length
   W = V² (κ_max − κ_min) / (RAMP_FRACTION β_max) of path: |dω/dt| = V² |dκ_W/ds| is
   then at most RAMP_FRACTION β_max, and the heading turned is exactly the
   geometry's (the average keeps ∫κ ds). A straight lead of W/2 before and
   after the geometry keeps the averaging off the speed ramps;
4. **stop**: v ramps to 0 at RAMP_FRACTION a_max on a straight line that ends
   at the goal with the goal's heading (``route.braking``), then rest.

The averaging moves the path off its geometry by about κ W²/24 at each turn
(millimetres at the default turn rate), so the goal a ``goto`` or the last
point of ``waypoints`` arrives at would be off by a few of those. The goal
aimed at is first moved back by that offset, predicted in closed form from
the geometry (``averaging_offset``); the plan is driven forward and, while it
misses by more than ``ARRIVAL_M``, the goal aimed at is moved by the miss and
the plan made again (one plan as a rule). Points passed on the way keep their
few millimetres. A goal closer than the speed ramps and the turns
allow at V would be reached by a detour, so every goto and waypoints mission
is planned at V, V/2, ... V/32 too, and the one that arrives first is kept.

A ``trajectory`` is a goto to its first sample's pose (its first sample is at
rest, so the goto's stop meets it), then the samples in time, each sample's
arc from its own posture as the fleet file's trajectory path runs them
(``route.trajectory_segments``), then a stop on the last one's curvature. Its
own velocity steps are the samples': a trajectory whose (v, ω) change faster
than RAMP_FRACTION a_max and RAMP_FRACTION β_max, or by more than those times
dt from one control period to the next, is refused (``ValueError``).

The turning radius is R = max(V / TURN_RATE, MIN_RADIUS): the reference
never turns faster than ``TURN_RATE`` at cruise.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ...schemas.config import ControllerParams, RouteSegment
from ...schemas.missions import Goto, Mission, Route, Stop, Trajectory, Waypoints
from .dubins import Piece, Pose, shortest_path
from .route import RAMP_FRACTION, Segments, Step, braking, omega_ramp

TURN_RATE = 0.25
"""rad/s: the fastest the reference turns at cruise speed (R = V / TURN_RATE)."""
MIN_RADIUS = 0.5
"""m: the tightest turn a mission's reference takes, whatever its speed."""
ARRIVAL_M = 8e-5
"""m: how closely the planned reference ends at a goto's goal (or the last waypoint): within the 1e-4 m
the module promises, with room for the rounding of the plan's final drive. A plan aimed by the predicted
offset misses by under a micrometre as a rule (one in ten by more than 3e-5 m): one plan in a hundred
is made twice."""
AIM_ITERATIONS = 12
SPEED_HALVINGS = 5
"""A plan is tried at V, V/2, ... V/2⁵; the one that arrives first is kept."""
AT_REST = 1e-9
"""m/s, rad/s: a reference this slow is at rest (a goal it is at needs no motion)."""
RATE_TOLERANCE = 1e-6
"""A trajectory's velocity steps may exceed half the box by this share (rounding)."""
DRAWING_SPACING_M = 0.05
"""m: the closest two points of a plan's drawing are (``MissionPlan.drawing``)."""
AT_GOAL_M, AT_GOAL_RAD = 1e-3, 1e-3
"""A robot at rest this close to a goto's goal pose stays where it is."""


@dataclass(frozen=True)
class State:
    """A reference state: posture (x, y, θ) and velocities (v, ω)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float

    @property
    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.theta)

    @property
    def at_rest(self) -> bool:
        return abs(self.v) <= AT_REST and abs(self.omega) <= AT_REST


@dataclass(frozen=True)
class MissionPlan:
    """A mission's reference from ``segments.t0[0]`` on: it comes to rest at ``done_at`` (s, path time)
    at ``end``, after ``length`` m of path."""

    segments: Segments
    done_at: float
    end: Pose
    length: float

    def distance_to_go(self, t: float) -> float:
        """Path length left at time ``t`` (m): the whole length before the start, 0 once at rest."""
        s = self.segments
        if t >= self.done_at:
            return 0.0
        if t <= float(s.t0[0]):
            return self.length  # not begun (what a mission's first status says): nothing covered
        durations = np.diff(np.append(s.t0, max(t, float(s.t0[-1]))))
        covered = np.minimum(np.maximum(t - s.t0, 0.0), durations)
        return max(0.0, self.length - float(np.sum(np.abs(s.v) * covered)))

    def drawing(self, count: int, spacing: float = DRAWING_SPACING_M) -> list[tuple[float, float]]:
        """Points (x, y) along the plan's path, evenly spaced in path length from its start to its end, at most
        ``count`` and at least ``spacing`` m apart: a picture of the path, exact on its arcs (each point is
        the reference where it has covered that length). Empty for a plan that does not move."""
        s = self.segments
        if self.length <= 0.0 or count < 2:
            return []
        covered = np.concatenate([[0.0], np.cumsum(np.abs(s.v[:-1]) * np.diff(s.t0))])
        n = int(min(count, max(2, math.ceil(self.length / spacing) + 1)))
        # Path length is linear in time on each arc (v is constant there): the time each length is reached.
        t = np.interp(np.linspace(0.0, float(covered[-1]), n), covered, s.t0)
        at = s.at(t)
        return list(zip(np.round(at.x, 3).tolist(), np.round(at.y, 3).tolist(), strict=True))


class Arcs(NamedTuple):
    """Arcs of constant (v, ω) driven one after another: each one's duration d (s), v (m/s) and ω (rad/s)."""

    d: np.ndarray
    v: np.ndarray
    omega: np.ndarray

    @classmethod
    def of(cls, steps: Sequence[Step]) -> Arcs:
        """The finite steps of a list of ``route.Step`` (a final rest of infinite duration left out)."""
        kept = [step for step in steps if math.isfinite(step[0])]
        return cls(*(np.array([step[i] for step in kept], dtype=np.float64) for i in range(3)))

    @property
    def duration(self) -> float:
        return float(np.sum(self.d))


def join(*parts: Arcs) -> Arcs:
    """The arcs of ``parts``, one after another."""
    return Arcs(*(np.concatenate([getattr(part, name) for part in parts]) for name in Arcs._fields))


def plan_mission(mission: Mission, start: State, t_start: float, params: ControllerParams, v_ref: float) -> MissionPlan:
    """The reference that carries out ``mission`` from ``start`` at path time ``t_start`` (see the module).
    ``v_ref`` is the cruise speed when the mission gives none."""
    speed = mission.speed if mission.speed is not None else v_ref
    if not speed > 0.0:
        raise ValueError(f"a mission needs a cruise speed > 0 m/s, got {speed!r}")
    if isinstance(mission, Stop):
        return _finish(start, _stop_steps(start, params), t_start)
    if isinstance(mission, Goto):
        goal = Pose(mission.x, mission.y, mission.theta)
        if start.at_rest and _at(start.pose, goal):
            return _finish(start, Arcs.of([]), t_start)
        return _finish(start, _fastest(start, params, speed, [], goal), t_start)
    if isinstance(mission, Waypoints):
        return _waypoints(mission.points, start, t_start, params, speed, mission.theta)
    if isinstance(mission, Trajectory):
        return _trajectory(mission, start, t_start, params, speed)
    assert isinstance(mission, Route)
    pieces = [_route_piece(piece) for piece in mission.pieces]
    curvatures = [0.0, *(k for _, k in pieces)]
    window = _window(speed, max(curvatures) - min(curvatures), params)
    return _finish(start, _steps(start, params, speed, lambda _pose: pieces, window), t_start)


def _trajectory(mission: Trajectory, start: State, t_start: float, params: ControllerParams,
                speed: float) -> MissionPlan:  # fmt: skip
    """The join (a goto to the first sample, at ``speed``), the samples from when it ends, the stop."""
    samples = mission.samples
    _check_rates(samples, params)
    first, last = samples[0], samples[-1]
    approach = plan_mission(Goto(x=first[1], y=first[2], theta=first[3]), start, t_start, params, speed).segments
    shift = float(approach.t0[-1]) - first[0]
    rows = np.array(samples, dtype=np.float64)
    # The last sample's own arc for a period, then the stop from it: its (v, ω) is met, not stepped over.
    held = Arcs(np.array([params.dt]), np.array([last[4]]), np.array([last[5]]))
    resting = State(*last[1:])
    tail = _stop_steps(resting, params) if resting.at_rest else join(held, _stop_steps(resting, params))
    x, y, theta = _arcs(Pose(*last[1:4]), tail)
    columns = (
        np.concatenate(
            [approach.t0[:-1], rows[:-1, 0] + shift, last[0] + shift + np.concatenate([[0.0], np.cumsum(tail.d)])]
        ),
        np.concatenate([approach.x0[:-1], rows[:-1, 1], x]),
        np.concatenate([approach.y0[:-1], rows[:-1, 2], y]),
        np.concatenate([approach.theta0[:-1], rows[:-1, 3], np.remainder(theta + np.pi, 2 * np.pi) - np.pi]),
        np.concatenate([approach.v[:-1], rows[:-1, 4], tail.v, [0.0]]),
        np.concatenate([approach.omega[:-1], rows[:-1, 5], tail.omega, [0.0]]),
    )
    segments = Segments(*columns, period=math.inf)
    _check_steps(segments, float(approach.t0[-1]), t_start, params, samples)
    length = float(np.sum(np.abs(segments.v[:-1]) * np.diff(segments.t0)))
    end = Pose(float(x[-1]), float(y[-1]), float(segments.theta0[-1]))
    return MissionPlan(segments, float(segments.t0[-1]), end, length)


def _check_rates(samples: Sequence[Sequence[float]], params: ControllerParams) -> None:
    """Refuse samples whose own accelerations Δv/Δt, Δω/Δt exceed RAMP_FRACTION a_max, RAMP_FRACTION β_max."""
    rows = np.array(samples, dtype=np.float64)
    dt = np.diff(rows[:, 0])
    for column, name, bound, unit in ((4, "v", params.a_max, "m/s²"), (5, "omega", params.beta_max, "rad/s²")):
        rate = np.abs(np.diff(rows[:, column])) / dt
        worst = int(np.argmax(rate))
        if rate[worst] > RAMP_FRACTION * bound * (1.0 + RATE_TOLERANCE):
            raise ValueError(
                f"trajectory samples[{worst + 1}] (t = {rows[worst + 1, 0]:g}): {name} changes at "
                f"{rate[worst]:.4g} {unit}, above half the box ({RAMP_FRACTION * bound:g} {unit})"
            )


def _check_steps(segments: Segments, t_from: float, t_start: float, params: ControllerParams,
                 samples: Sequence[Sequence[float]]) -> None:  # fmt: skip
    """Refuse a plan whose (v, ω) step by more than RAMP_FRACTION a_max dt, RAMP_FRACTION β_max dt between
    two control instants t_start + k dt from the one before ``t_from`` (the samples' start) on: samples
    further apart than dt step at one instant by all they change."""
    dt = params.dt
    k0 = max(0, math.floor((t_from - t_start) / dt) - 1)
    k1 = math.ceil((float(segments.t0[-1]) - t_start) / dt) + 1
    at = segments.at(t_start + np.arange(k0, k1 + 1) * dt)
    for values, name, bound, unit in ((at.v, "v", params.a_max, "m/s"), (at.omega, "omega", params.beta_max, "rad/s")):
        step = np.abs(np.diff(values))
        worst = int(np.argmax(step))
        if step[worst] > RAMP_FRACTION * bound * dt * (1.0 + RATE_TOLERANCE):
            t = t_start + (k0 + worst + 1) * dt
            index = int(np.searchsorted([s[0] for s in samples], t - t_from + samples[0][0], side="right")) - 1
            raise ValueError(
                f"trajectory samples[{max(index, 0)}] (t = {samples[max(index, 0)][0]:g}): {name} steps by "
                f"{step[worst]:.4g} {unit} in one control period, above half the box times dt "
                f"({RAMP_FRACTION * bound * dt:g} {unit}): sample the trajectory every dt = {dt:g} s or finer"
            )


def _at(pose: Pose, goal: Pose) -> bool:
    gap = math.hypot(pose.x - goal.x, pose.y - goal.y)
    return gap <= AT_GOAL_M and abs(math.remainder(pose.theta - goal.theta, math.tau)) <= AT_GOAL_RAD


def _route_piece(piece: RouteSegment) -> Piece:
    if piece.line is not None:
        return (piece.line, 0.0)
    assert piece.arc is not None and piece.radius is not None  # RouteSegment's own check
    turn = math.radians(piece.arc)
    return (abs(turn) * piece.radius, math.copysign(1.0 / piece.radius, turn))


def _stop_steps(start: State, params: ControllerParams) -> Arcs:
    """Brake to rest on the current curvature; a reference turning on the spot first stops turning."""
    dt = params.dt
    if abs(start.v) <= AT_REST:
        return Arcs.of(omega_ramp(start.omega, 0.0, 0.0, dt=dt, beta=RAMP_FRACTION * params.beta_max))
    return Arcs.of(braking(start.v, start.omega, dt=dt, a=RAMP_FRACTION * params.a_max))


def speed_ramp(v_from: float, v_to: float, *, dt: float, a: float) -> Arcs:
    """v from one value to another on a straight line in dt steps of at most a dt (half steps at each end)."""
    n = max(0, math.ceil(abs(v_to - v_from) / (a * dt) - 1e-12))
    return Arcs(np.full(n, dt), v_from + (np.arange(n) + 0.5) / max(n, 1) * (v_to - v_from), np.zeros(n))


def radius_for(speed: float) -> float:
    """The turning radius of a mission at cruise speed ``speed``: R = max(V / TURN_RATE, MIN_RADIUS)."""
    return max(speed / TURN_RATE, MIN_RADIUS)


def _window(speed: float, curvature_range: float, params: ControllerParams) -> float:
    """W = V² (κ_max − κ_min) / (RAMP_FRACTION β_max): the averaging that keeps |dω/dt| within the ramps'."""
    # A hair wider than the bound needs: the window's differences of K₂ round, and the bound must hold.
    return (1.0 + 1e-6) * speed * speed * curvature_range / (RAMP_FRACTION * params.beta_max)


class _Ends(NamedTuple):
    """What a plan at one speed begins and ends with whatever its geometry (the same for all its aims)."""

    head: Arcs
    head_end: Pose
    """Where the head ends: the cruise's start."""
    lead: Pose
    """Where the cruise's first lead of W/2 ends: its geometry's start."""
    stop: Arcs
    stop_length: float
    """m: the path the stop covers, on a straight line (ω = 0 throughout)."""


def _steps(
    start: State, params: ControllerParams, speed: float, geometry: Callable[[Pose], list[Piece]], window: float,
    ends: _Ends | None = None,
) -> Arcs:  # fmt: skip
    """Straighten, speed ramp, a lead of W/2, ``geometry`` (its pieces from the pose where the lead ends), a
    lead of W/2 and the stop: the module's rule, as arcs. ``ends``: the head and the stop, when already
    known (``_ends``)."""
    ends = ends if ends is not None else _ends(start, params, speed, window)
    return join(ends.head, _cruise(ends, geometry, speed, window, params.dt), ends.stop)


def _cruise(ends: _Ends, geometry: Callable[[Pose], list[Piece]], speed: float, window: float, dt: float) -> Arcs:
    """The cruise of a plan: a lead of W/2, ``geometry`` from where it ends, a lead of W/2, at ``speed``."""
    return _cruise_steps([(window / 2, 0.0), *geometry(ends.lead), (window / 2, 0.0)], speed, window, dt)


def _ends(start: State, params: ControllerParams, speed: float, window: float) -> _Ends:
    """The head of a plan at ``speed``, where it and its lead of W/2 end, and its stop."""
    head = _head(start, params, speed)
    head_end = _drive_steps(start.pose, head)
    stop, stop_length = _cruise_stop(speed, params.dt, RAMP_FRACTION * params.a_max)
    return _Ends(head, head_end, _ahead(head_end, window / 2), stop, stop_length)


@functools.lru_cache(maxsize=256)
def _cruise_stop(speed: float, dt: float, a: float) -> tuple[Arcs, float]:
    """The stop from cruise at ``speed`` on a straight line, and the length it covers: the same for every plan
    at that speed, so made once (a planner gives many missions at its robots' few cruise speeds). Its arrays
    are never written."""
    stop = Arcs.of(braking(speed, 0.0, dt=dt, a=a))
    for column in stop:
        column.flags.writeable = False
    return stop, float(np.sum(stop.v * stop.d))


def _waypoints(points: Sequence[tuple[float, float]], start: State, t_start: float, params: ControllerParams,
               speed: float, theta: float | None = None) -> MissionPlan:  # fmt: skip
    """Dubins legs through each point, heading at a point along the line from the point before to the point
    after; the last point is the goal, heading ``theta`` if given, else its leg's."""
    kept: list[tuple[float, float]] = []
    for point in points:
        # A point where the reference already is counts as passed only for a reference at rest: a moving
        # one has to come back to it.
        before = kept[-1] if kept else ((start.x, start.y) if start.at_rest else None)
        if before is None or math.hypot(point[0] - before[0], point[1] - before[1]) > AT_GOAL_M:
            kept.append((float(point[0]), float(point[1])))
    if not kept:  # every point is where the reference is, at rest: it stays there
        return _finish(start, Arcs.of([]), t_start)
    line = [(start.x, start.y), *kept]
    poses: list[Pose] = []
    for i in range(1, len(line)):
        before, after = line[i - 1], line[min(i + 1, len(line) - 1)]
        dx, dy = after[0] - before[0], after[1] - before[1]
        direction = (
            math.atan2(dy, dx) if math.hypot(dx, dy) > AT_GOAL_M else (poses[-1].theta if poses else start.theta)
        )
        poses.append(Pose(line[i][0], line[i][1], direction))
    if theta is not None:
        poses[-1] = Pose(poses[-1].x, poses[-1].y, theta)
    return _finish(start, _fastest(start, params, speed, poses[:-1], poses[-1]), t_start)


def _fastest(start: State, params: ControllerParams, speed: float, through: Sequence[Pose], goal: Pose) -> Arcs:
    """Of the plans at V, V/2, ... V/2^SPEED_HALVINGS, the one that arrives first (of equals, the fastest V).

    A plan at V' is not made when it cannot arrive first. It begins with its head (straighten, then the
    speed ramp to V': ``_head``, known exactly before any planning), and from where the head ends its path
    is at least the straight line through its points, at V' or slower: it takes at least the head's time
    plus that length over V'. The plans are made fastest V first, and once that bound reaches the best
    plan's time the search ends (a slower V' only takes longer to cover the same line).
    """
    best: Arcs | None = None
    for h in range(SPEED_HALVINGS + 1):
        cruise = speed / 2**h
        if best is not None:
            head = _head(start, params, cruise)
            x, y = _drive_steps(start.pose, head)[:2]
            line = [(x, y), *((p.x, p.y) for p in through), (goal.x, goal.y)]
            rest = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(line))
            if head.duration + rest / cruise >= best.duration:
                break
        plan = _aimed(start, params, cruise, through, goal)
        if best is None or plan.duration < best.duration:
            best = plan
    assert best is not None
    return best


def _head(start: State, params: ControllerParams, speed: float) -> Arcs:
    """The plan's start: ω ramps to 0 at v held, then v ramps to ``speed`` on a straight line."""
    dt, a, b = params.dt, RAMP_FRACTION * params.a_max, RAMP_FRACTION * params.beta_max
    # route.omega_ramp's steps, as columns (the same numbers: each ω_i = ω₀ + (i + ½) / n (0 − ω₀)).
    n = max(0, math.ceil(abs(start.omega) / (b * dt) - 1e-12))
    straighten = Arcs(
        np.full(n, dt), np.full(n, start.v), start.omega + (np.arange(n) + 0.5) / max(n, 1) * -start.omega
    )
    return join(straighten, speed_ramp(start.v, speed, dt=dt, a=a))


def _aimed(start: State, params: ControllerParams, speed: float, through: Sequence[Pose], goal: Pose) -> Arcs:
    """Dubins legs through the poses ``through`` and on to a pose short of ``goal`` by the stop and a lead,
    planned again with that pose moved by the miss until the reference ends at ``goal``. The window is the
    turning radius's worst case (a left turn onto a right one), so the end moves smoothly with the aim."""
    radius = radius_for(speed)
    window = _window(speed, 2.0 / radius, params)
    ends = _ends(start, params, speed, window)
    short_by = ends.stop_length + window / 2
    cruise = Arcs.of([])
    words: list[str | None] = [None] * (len(through) + 1)  # each leg's word, kept from the first plan

    def geometry_to(aim: Pose) -> Callable[[Pose], list[Piece]]:
        short = Pose(aim.x - short_by * math.cos(goal.theta), aim.y - short_by * math.sin(goal.theta), goal.theta)

        def geometry(here: Pose) -> list[Piece]:
            pieces: list[Piece] = []
            for leg, pose in enumerate([*through, short]):
                words[leg], leg_pieces = shortest_path(here, pose, radius, words[leg])
                pieces += leg_pieces
                here = pose
            return pieces

        return geometry

    # The first aim corrects the goal by the turns' offset, predicted from the geometry aimed at the goal
    # itself (``averaging_offset``): the plan then arrives within ARRIVAL_M as a rule, one plan a speed.
    leads = (window / 2, 0.0)
    offset = averaging_offset([leads, *geometry_to(goal)(ends.lead), leads], ends.head_end.theta, speed, window,
                              params.dt)  # fmt: skip
    aim = Pose(goal.x - offset[0], goal.y - offset[1], goal.theta)
    for _ in range(AIM_ITERATIONS):
        cruise = _cruise(ends, geometry_to(aim), speed, window, params.dt)
        # The miss, driven from the head's end (the same for every aim) over the cruise; the stop is a
        # straight line of known length from there.
        end = _ahead(_drive_steps(ends.head_end, cruise), ends.stop_length)
        miss = (goal.x - end.x, goal.y - end.y)
        if math.hypot(*miss) <= ARRIVAL_M:
            break
        aim = Pose(aim.x + miss[0], aim.y + miss[1], goal.theta)
    return join(ends.head, cruise, ends.stop)


_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(6)
PREDICTED_CORNERS = 32
"""A geometry with more joins than this (long waypoints) is aimed without the prediction (the sums grow
as joins × nodes)."""


def averaging_offset(pieces: Sequence[Piece], theta0: float, speed: float, window: float,
                     dt: float) -> tuple[float, float]:  # fmt: skip
    """How far (dx, dy) the cruise's end lies from the end of its geometry, from heading ``theta0``: what the
    averaging of κ over ``window`` and the steps of dt do to the path, predicted without making the steps.

    The averaged heading is θ_W(s) = θ(s) + Σ_j Δκ_j φ(s − b_j), each join b_j (κ steps by Δκ_j) adding
    φ(u) = (u + W/2)² / (2W) − max(u, 0) for |u| ≤ W/2 (the box average of a kink; 0 outside): the
    averaging is linear in θ, so overlapping windows add up. Behind the windows both headings agree, so the
    path's end is moved by ∫ (e^{iθ_W} − e^{iθ}) ds over them (6-point Gauss-Legendre on every stretch
    between the windows' ends and the joins, where θ_W is a polynomial). The steps run the chords of θ_W
    between their ends: a step of length h across a window turns with θ_W'' = Δκ / W, which moves the
    end by i e^{iθ(b_j)} Δκ_j h² / 12 more per join. What is left is of second order in the joins'
    turns across overlapping windows and in the steps' phase: micrometres.
    """
    kept = [(length, k) for length, k in pieces if length > 0.0]
    if len(kept) < 2 or not window > 0.0:
        return 0.0, 0.0
    lengths = np.array([length for length, _ in kept])
    kappa = np.array([k for _, k in kept])
    starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    turned = theta0 + np.concatenate([[0.0], np.cumsum(kappa * lengths)[:-1]])  # θ at each piece's start
    joins = np.flatnonzero(kappa[1:] != kappa[:-1]) + 1
    if not 0 < len(joins) <= PREDICTED_CORNERS:
        return 0.0, 0.0
    b, jump, half = starts[joins], kappa[joins] - kappa[joins - 1], window / 2
    # Every stretch between the windows' ends and the joins (a stretch outside every window adds 0 exactly).
    edges = np.sort(np.concatenate([b - half, b, b + half]))
    centre, radius = 0.5 * (edges[1:] + edges[:-1]), 0.5 * (edges[1:] - edges[:-1])
    s = centre[:, None] + radius[:, None] * _NODES
    weight = radius[:, None] * _WEIGHTS
    u = s[..., None] - b
    phi = np.where(np.abs(u) <= half, (u + half) ** 2 / (2 * window) - np.maximum(u, 0.0), 0.0)
    shift = phi @ jump
    j = _piece_at(starts, s)
    theta = turned[j] + kappa[j] * (s - starts[j])
    dx = float(np.sum(weight * (np.cos(theta + shift) - np.cos(theta))))
    dy = float(np.sum(weight * (np.sin(theta + shift) - np.sin(theta))))
    chord = jump * (speed * dt) ** 2 / 12.0
    at_join = turned[joins]
    return dx - float(np.sum(chord * np.sin(at_join))), dy + float(np.sum(chord * np.cos(at_join)))


def _ahead(pose: Pose, distance: float) -> Pose:
    return Pose(pose.x + distance * math.cos(pose.theta), pose.y + distance * math.sin(pose.theta), pose.theta)


def _cruise_steps(pieces: Sequence[Piece], speed: float, window: float, dt: float) -> Arcs:
    """The pieces at ``speed`` in steps of dt (the last one shorter), each step's ω the speed times the mean
    over its stretch of path of κ averaged over ``window``: exact, from κ's second integral K₂(s).

    Only the steps near the pieces' ends are computed one by one (their windows reach a join, the path's
    start or its end). Between two such stretches κ_W is one piece's κ, so every step there turns at V κ
    exactly and they all join into one arc of that ω, from the first such step's start to the last one's
    end, in closed form: a goto's cruise of 5-35 m is some 200 steps near its joins and a few arcs, not
    1,750 steps gathered into arcs afterwards.
    """
    pieces = [(length, k) for length, k in pieces if length > 0.0]
    if not pieces:
        return Arcs.of([])
    lengths = np.array([length for length, _ in pieces])
    kappa = np.array([k for _, k in pieces])
    starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    turned = np.concatenate([[0.0], np.cumsum(kappa * lengths)[:-1]])  # K₁ at each piece's start
    total = float(starts[-1] + lengths[-1])
    step = speed * dt
    count = max(1, math.ceil(total / step - 1e-9))
    if not window > 0.0:
        return _plain_steps(starts, lengths, kappa, turned, total, step, count, speed)
    half = window / 2
    # The steps from first_near to last_near of every boundary (with two steps to spare; the exact test in
    # ``_near_omega`` decides), as few ranges: the bounds ascend, so a range that overlaps the one before
    # extends it.
    bounds = np.append(starts, total)
    first_near = np.maximum(np.floor((bounds - half) / step).astype(np.intp) - 2, 0)
    last_near = np.minimum(np.ceil((bounds + half) / step).astype(np.intp) + 3, count)
    last_near = np.maximum.accumulate(last_near)
    opens = np.flatnonzero(np.concatenate([[True], first_near[1:] > last_near[:-1]]))
    range_lo = first_near[opens]
    range_hi = np.append(last_near[opens[1:] - 1], last_near[-1])
    sizes = range_hi - range_lo
    near = np.repeat(range_lo - np.cumsum(sizes) + sizes, sizes) + np.arange(int(sizes.sum()))
    a = np.minimum(near * step, total)
    b = np.where(near + 1 == count, total, np.minimum((near + 1) * step, total))
    near_d = (b - a) / speed
    near_omega = _near_omega(a, b, starts, lengths, kappa, turned, total, window, speed)
    # Between range m and range m + 1: one piece's κ from the step range_hi[m] to the step range_lo[m + 1].
    gap_a, gap_b = range_hi[:-1] * step, range_lo[1:] * step
    gap_d = (gap_b - gap_a) / speed
    gap_omega = speed * kappa[_piece_at(starts, gap_a)]
    # Interleaved in path order: a gap after the near steps of its range (keys: each step's index).
    order = np.argsort(np.concatenate([near, range_hi[:-1]]), kind="stable")
    d = np.concatenate([near_d, gap_d])[order]
    omega = np.concatenate([near_omega, gap_omega])[order]
    return _joined(d, omega, speed)


def _near_omega(a: np.ndarray, b: np.ndarray, starts: np.ndarray, lengths: np.ndarray, kappa: np.ndarray,
                turned: np.ndarray, total: float, window: float, speed: float) -> np.ndarray:  # fmt: skip
    """ω of the cruise steps [a, b] of path: V times the mean of κ_W over the step, (K₂(b + W/2) − K₂(b −
    W/2) − K₂(a + W/2) + K₂(a − W/2)) / (W (b − a)); a step whose window lies inside one piece turns at V κ
    exactly (not the rounding of a difference of K₂), so that it joins the arc of that piece's interior."""
    half = window / 2
    omega: np.ndarray = speed * kappa[_piece_at(starts, a)]
    lo = np.searchsorted(starts, a - half, side="right") - 1
    hi = np.searchsorted(starts, b + half, side="left") - 1
    averaged = np.flatnonzero((lo != hi) | (a - half < 0.0) | (b + half > total))
    if not len(averaged):
        return omega
    a, b = a[averaged], b[averaged]
    second = np.concatenate([[0.0], np.cumsum(turned * lengths + 0.5 * kappa * lengths**2)[:-1]])  # K₂ there
    # K₂(s) = ∫₀ˢ K₁, K₁(s) = ∫₀ˢ κ: quadratic inside a piece; 0 before the path, linear after it. At the
    # four window ends of every such step, in one call.
    at = np.concatenate([b + half, b - half, a + half, a - half])
    j = _piece_at(starts, at)
    u = np.maximum(at, 0.0) - starts[j]
    inside = np.minimum(u, lengths[j])
    k2 = second[j] + turned[j] * inside + 0.5 * kappa[j] * inside**2
    k2 += (turned[j] + kappa[j] * lengths[j]) * np.maximum(u - lengths[j], 0.0)
    n = len(a)
    turn = (k2[:n] - k2[n : 2 * n]) / window - (k2[2 * n : 3 * n] - k2[3 * n :]) / window
    span = b - a
    omega[averaged] = speed * turn / np.where(span > 0.0, span, 1.0)
    return omega


def _plain_steps(starts: np.ndarray, lengths: np.ndarray, kappa: np.ndarray, turned: np.ndarray, total: float,
                 step: float, count: int, speed: float) -> Arcs:  # fmt: skip
    """The steps of pieces of one curvature (no window): each step's ω its heading's change over its time."""
    s = np.minimum(np.arange(count + 1) * step, total)
    s[-1] = total
    spans = np.diff(s)
    j = _piece_at(starts, s)
    heading = turned[j] + kappa[j] * np.minimum(s - starts[j], lengths[j])
    omega = speed * np.diff(heading) / np.where(spans > 0.0, spans, 1.0)
    return _joined(spans / speed, omega, speed)


def _joined(d: np.ndarray, omega: np.ndarray, speed: float) -> Arcs:
    """Steps of durations ``d`` (those of none left out) at ``speed``, consecutive steps of one ω as one arc
    (a line is one arc, not one per period)."""
    keep = d > 0.0
    d, omega = d[keep], omega[keep]
    first = np.flatnonzero(np.concatenate([[True], omega[1:] != omega[:-1]]))
    return Arcs(np.add.reduceat(d, first), np.full(len(first), speed), omega[first])


def _piece_at(starts: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The piece each path length ``at`` lies on (the first before the path, the last after it)."""
    # np.minimum/np.maximum rather than np.clip: the same numbers, without clip's Python wrapper, which
    # cost more than the search on these short arrays.
    return np.minimum(np.maximum(np.searchsorted(starts, at, side="right") - 1, 0), len(starts) - 1)


def _arcs(pose: Pose, arcs: Arcs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The start posture of each arc and the end of the last: (x, y, θ) columns of len(arcs) + 1, each arc
    exact (the chord v d sinc(turn/2) along the mid heading, eqs. 10-11)."""
    d, v, w = arcs
    n = len(d)
    turn = w * d
    half = 0.5 * turn
    chord = v * d
    # sinc(turn/2) = sin(half) / half, 1 on a line (the stop, the speed ramps: most arcs of a plan).
    turning = half != 0.0
    safe = np.where(turning, half, 1.0)
    chord *= np.where(turning, np.sin(safe) / safe, 1.0)
    theta, x, y = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
    np.cumsum(turn, out=theta[1:])
    theta += pose.theta
    mid = theta[:-1] + half
    np.cumsum(chord * np.cos(mid), out=x[1:])
    np.cumsum(chord * np.sin(mid), out=y[1:])
    x += pose.x
    y += pose.y
    return x, y, theta


def _drive_steps(pose: Pose, arcs: Arcs) -> Pose:
    """The pose at the end of ``arcs``."""
    x, y, theta = _arcs(pose, arcs)
    return Pose(float(x[-1]), float(y[-1]), float(theta[-1]))


def _finish(start: State, arcs: Arcs, t_start: float) -> MissionPlan:
    """The plan of ``arcs`` from ``start`` at ``t_start``, then at rest for ever, as ``Segments``."""
    arcs = Arcs(*(column[arcs.d > 0.0] for column in arcs))
    x, y, theta = _arcs(start.pose, arcs)
    t0 = t_start + np.concatenate([[0.0], np.cumsum(arcs.d)])
    v, omega = np.append(arcs.v, 0.0), np.append(arcs.omega, 0.0)
    segments = Segments(t0, x, y, np.remainder(theta + np.pi, 2 * np.pi) - np.pi, v, omega, period=math.inf)
    length = float(np.sum(np.abs(arcs.v) * arcs.d))
    end = Pose(float(x[-1]), float(y[-1]), float(segments.theta0[-1]))
    return MissionPlan(segments, float(t0[-1]), end, length)
