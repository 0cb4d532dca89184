"""core/mission_plan.py: a mission's reference starts where the reference is, keeps its own velocity steps
within half the box, and ends at rest where the mission says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from zentrack.schemas.config import ControllerParams, RouteSegment
from zentrack.schemas.missions import Goto, Mission, Route, Stop, Waypoints
from zentrack.services.core.mission_plan import AT_GOAL_M, RAMP_FRACTION, MissionPlan, State, plan_mission

PARAMS = ControllerParams()
DT = PARAMS.dt


def sampled(plan: MissionPlan, extra: float = 2.0) -> tuple[np.ndarray, ...]:
    """The plan's reference at every control instant from its start to ``extra`` s after it is done."""
    k0 = round(float(plan.segments.t0[0]) / DT)
    k1 = math.ceil((plan.done_at + extra) / DT)
    reference = plan.segments.at(np.arange(k0, k1 + 1) * DT)
    return reference.x, reference.y, reference.theta, reference.v, reference.omega


def assert_trackable(plan: MissionPlan, start: State, params: ControllerParams = PARAMS) -> None:
    """Continuous at the start; every step of v and ω within RAMP_FRACTION of the box; at rest once done."""
    x, y, theta, v, omega = sampled(plan)
    assert (x[0], y[0]) == pytest.approx((start.x, start.y), abs=1e-12)
    assert math.remainder(theta[0] - start.theta, math.tau) == pytest.approx(0.0, abs=1e-12)
    dv = np.abs(np.diff(np.concatenate([[start.v], v])))
    dw = np.abs(np.diff(np.concatenate([[start.omega], omega])))
    assert dv.max() <= RAMP_FRACTION * params.a_max * params.dt * (1 + 1e-9)
    assert dw.max() <= RAMP_FRACTION * params.beta_max * params.dt * (1 + 1e-9)
    # No jump of position either: a step covers at most the fastest speed for dt.
    steps = np.hypot(np.diff(x), np.diff(y))
    assert steps.max() <= max(np.abs(v).max(), abs(start.v)) * params.dt * (1 + 1e-9) + 1e-12
    done = round(plan.done_at / params.dt) + 1
    rest = slice(done - round(float(plan.segments.t0[0]) / params.dt), None)
    assert np.all(v[rest] == 0.0) and np.all(omega[rest] == 0.0)


speed = st.floats(0.0, 1.5)
turn_rate = st.floats(-0.3, 0.3)
place = st.floats(-15.0, 15.0)
heading = st.floats(-math.pi, math.pi)


@settings(max_examples=25, deadline=None)
@given(speed, turn_rate, place, place, heading)
def test_a_goto_ends_at_its_goal_at_rest_from_any_reference_state(
    v0: float, w0: float, gx: float, gy: float, gtheta: float
) -> None:
    start = State(1.0, -2.0, 0.4, v0, w0)
    plan = plan_mission(Goto(x=gx, y=gy, theta=gtheta), start, 3.0, PARAMS, 1.0)
    assert_trackable(plan, start)
    assert math.hypot(plan.end.x - gx, plan.end.y - gy) <= 1e-4
    assert abs(math.remainder(plan.end.theta - gtheta, math.tau)) <= 1e-9
    assert plan.distance_to_go(3.0) == pytest.approx(plan.length) and plan.distance_to_go(plan.done_at) == 0.0


def test_a_goal_the_robot_is_at_moves_nothing() -> None:
    start = State(2.0, 3.0, 0.5, 0.0, 0.0)
    plan = plan_mission(Goto(x=2.0, y=3.0, theta=0.5), start, 1.0, PARAMS, 1.0)
    assert plan.length == 0.0 and plan.done_at == 1.0 and len(plan.segments.t0) == 1
    x, y, _, v, omega = sampled(plan)
    assert np.all(x == 2.0) and np.all(y == 3.0) and np.all(v == 0.0) and np.all(omega == 0.0)


def test_a_near_goal_is_reached_slower_not_by_a_detour() -> None:
    """Half a metre ahead: at 1 m/s the speed ramps alone need 6.7 m; a slower plan goes straight there."""
    start = State(0.0, 0.0, 0.0, 0.0, 0.0)
    plan = plan_mission(Goto(x=0.5, y=0.0, theta=0.0), start, 0.0, PARAMS, 1.0)
    assert plan.length == pytest.approx(0.5, abs=1e-4)
    assert_trackable(plan, start)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.tuples(place, place), min_size=1, max_size=5), speed)
@example(points=[(0.0, 0.001)], v0=0.0)  # a point where the robot rests: it stays
def test_waypoints_are_passed_in_turn_and_the_last_is_where_it_rests(
    points: list[tuple[float, float]], v0: float
) -> None:
    start = State(0.0, 0.0, 0.0, v0, 0.0)
    plan = plan_mission(Waypoints(points=points), start, 0.0, PARAMS, 1.0)
    assert_trackable(plan, start)
    x, y, *_ = sampled(plan)
    last = points[-1]
    if v0 == 0.0 and all(math.hypot(px, py) <= AT_GOAL_M for px, py in points):
        assert plan.length == 0.0  # every point is where the robot rests (within AT_GOAL_M): it stays
        return
    assert math.hypot(plan.end.x - last[0], plan.end.y - last[1]) <= 1e-4
    # Each point is passed, in order: the reference comes within a few centimetres of it (the averaged
    # turns move the path by millimetres; the tightest corners of a random list by more).
    reached = 0
    for px, py in points:
        near = np.flatnonzero(np.hypot(x[reached:] - px, y[reached:] - py) <= 0.05)
        assert near.size, (px, py)
        reached += int(near[0])


def test_waypoints_with_a_heading_rest_at_it() -> None:
    """A path's last pose (ROS 2 ``plan``) gives the heading at the last point, not its leg's."""
    start = State(0.0, 0.0, 0.0, 0.0, 0.0)
    plan = plan_mission(Waypoints(points=[(4.0, 0.0), (6.0, 3.0)], theta=-1.0), start, 0.0, PARAMS, 1.0)
    assert_trackable(plan, start)
    assert math.hypot(plan.end.x - 6.0, plan.end.y - 3.0) <= 1e-4
    assert abs(math.remainder(plan.end.theta + 1.0, math.tau)) <= 1e-9


def test_a_route_mission_turns_as_its_pieces_do_and_stops_at_its_end() -> None:
    start = State(0.0, 0.0, 0.0, 1.0, 0.0)
    pieces = [RouteSegment(line=5.0), RouteSegment(arc=90.0, radius=3.0), RouteSegment(line=4.0)]
    plan = plan_mission(Route(pieces=pieces), start, 0.0, PARAMS, 1.0)
    assert_trackable(plan, start)
    assert plan.end.theta == pytest.approx(math.pi / 2, abs=1e-9)
    window = 1.0 * (1 / 3.0) / (RAMP_FRACTION * PARAMS.beta_max)  # V² Δκ / (½ β_max)
    assert plan.length == pytest.approx(5.0 + 3.0 * math.pi / 2 + 4.0 + window + 1.0 / (2 * 0.15), rel=2e-3)


@pytest.mark.parametrize(("v0", "w0"), [(1.0, 0.1), (0.6, -0.2), (0.0, 0.3), (0.0, 0.0)])
def test_a_stop_brakes_on_the_current_curvature_to_rest(v0: float, w0: float) -> None:
    start = State(0.0, 0.0, 0.0, v0, w0)
    plan = plan_mission(Stop(), start, 0.0, PARAMS, 1.0)
    assert_trackable(plan, start)
    _, _, _, v, omega = sampled(plan, extra=0.0)
    if v0 > 0:
        assert np.allclose(omega[:-1] * v0, v[:-1] * w0)  # ω / v kept: the same curve
        assert plan.length == pytest.approx(v0 * v0 / (2 * RAMP_FRACTION * PARAMS.a_max), rel=0.02)


@pytest.mark.parametrize(
    "mission",
    [Goto(x=5.0, y=5.0, theta=0.0, speed=0.4), Waypoints(points=[(3.0, 1.0), (6.0, 0.0)], speed=0.4)],
    ids=["goto", "waypoints"],
)
def test_the_speed_a_mission_gives_is_its_cruise_speed(mission: Mission) -> None:
    start = State(0.0, 0.0, 0.0, 0.0, 0.0)
    plan = plan_mission(mission, start, 0.0, PARAMS, 1.0)
    *_, v, _ = sampled(plan)
    assert v.max() == pytest.approx(0.4) or v.max() <= 0.4


def test_a_robots_own_box_sets_its_ramps() -> None:
    """A robot with a smaller box gets gentler ramps: its own a_max and β_max, not the fleet's."""
    own = ControllerParams(a_max=0.1, beta_max=0.4)
    start = State(0.0, 0.0, 0.0, 0.5, 0.2)
    plan = plan_mission(Goto(x=-3.0, y=8.0, theta=2.0), start, 0.0, own, 1.0)
    assert_trackable(plan, start, own)


def test_a_mission_needs_a_positive_cruise_speed() -> None:
    with pytest.raises(ValueError, match="cruise speed"):
        plan_mission(Stop(), State(0, 0, 0, 0, 0), 0.0, PARAMS, 0.0)
