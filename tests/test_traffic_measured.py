"""Measured discs (docs/traffic.md, T4, T5), the pure logic and small closed loops: who gives way, the
odometry a search takes, a robot that starts off its path, and an external robot that ignores its reference
(the others keep clear of where it is, judged from the positions, not from the references)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest
from traffic_scenarios import fleet_of, on_path, run

from zentrack.schemas.columnar import ODOMETRY_COLUMNS
from zentrack.schemas.config import RobotSpec
from zentrack.schemas.messages import Odometry
from zentrack.services.core.simulation import start_loop
from zentrack.services.core.traffic import TrafficClock
from zentrack.services.core.traffic_guard import Measured, give_way, grown_reach
from zentrack.services.core.traffic_simulation import SlowedPaths
from zentrack.services.planner.logic import PlannerLogic
from zentrack.services.runtime.fleet_step import of_messages

pytestmark = pytest.mark.timeout(60)

DT, CE = 0.02, 10


def test_the_grown_disc_is_the_braking_at_half_the_box_and_the_lead() -> None:
    # 1 m/s, a_max 0.3: u²/a_max = 3.33 m (the reference brakes at ½ a_max, T2), and 0.2 s of lead.
    reach = grown_reach(np.array([0.3, 0.3]), 0.1, np.array([1.0, 0.0]), np.array([0.3, 0.3]), np.array([0.2, 0.2]))
    np.testing.assert_allclose(reach, [0.35 + 1.0 / 0.3 + 0.2, 0.35])


def pair_order(x: list[float], y: list[float], theta: list[float], v: list[float], *, waiting: list[bool] | None = None,
               before: np.ndarray | None = None) -> bool:  # fmt: skip
    """Whether robot 0 gives way to robot 1 (T5)."""
    return bool(give_way(
        np.array([0]), np.array([1]), x=np.array(x), y=np.array(y), theta=np.array(theta), v=np.array(v),
        robot=np.array([0, 1]),
        waiting=np.array(waiting or [False, False]), rank=np.array([0, 1]),
        before=np.zeros(0, dtype=np.int64) if before is None else before,
    )[0])  # fmt: skip


def test_the_robot_behind_gives_way_to_the_one_ahead() -> None:
    # 0 behind 1 on one line, both driving +x: 0 closes the gap, 1 opens it.
    assert pair_order([0.0, 2.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.4])
    # The same with the rows swapped: 1 behind 0 gives way.
    assert not pair_order([2.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.4, 1.0])


def test_a_tie_goes_to_the_lower_id_and_a_waiting_robot_gives_way() -> None:
    assert pair_order([0.0, 2.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]) is False  # both at rest: 1 gives way
    assert pair_order([0.0, 2.0], [0.0, 0.0], [0.0, math.pi], [1.0, 1.0]) is False  # head-on, equal speeds
    # Held back by the shared sections already: it gives way, whatever the motion.
    assert pair_order([0.0, 2.0], [0.0, 0.0], [0.0, 0.0], [0.0, 1.0], waiting=[True, False])


def test_an_order_holds_while_the_pair_stays_in_conflict() -> None:
    # 0 gave way at the previous search (key waiter · n + leader = 0 · 2 + 1); now it is at rest and 1 closes.
    assert pair_order([0.0, 2.0], [0.0, 0.0], [0.0, math.pi], [0.0, 1.0], before=np.array([1]))
    assert not pair_order([0.0, 2.0], [0.0, 0.0], [0.0, math.pi], [0.0, 1.0])


def test_a_search_takes_the_odometry_of_the_period_before_it_else_the_newest() -> None:
    measured = Measured.empty(2)
    values = np.array([[1.0, 2.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.5], [0.18, 0.18]])
    measured.observe(np.array([0, 1]), np.array([9, 9]), values, CE)  # seq 9: the period before step 10's search
    newer = values.copy()
    newer[0] = [7.0, 8.0]
    measured.observe(np.array([0]), np.array([12]), newer[:, :1], CE)  # not before a search: newest only
    taken, exact, known = measured.at_search(10, CE)
    np.testing.assert_array_equal(taken[0], [1.0, 2.0])
    assert exact.all() and known.all() and measured.complete(10, CE, np.array([0, 1]))
    assert not measured.complete(20, CE, np.array([0, 1]))
    taken, exact, known = measured.at_search(20, CE)
    np.testing.assert_array_equal(taken[0], [7.0, 2.0])  # each robot's newest
    assert not exact.any() and known.all()
    assert not Measured.empty(2).at_search(0, CE)[2].any()  # before any odometry: not measured


def observe(planner: PlannerLogic, k: int, x: np.ndarray, y: np.ndarray, theta: np.ndarray, v: np.ndarray) -> None:
    """The planner given every robot's odometry of step k, as a lockstep burst brings it."""
    messages = [
        Odometry(robot_id=rid, seq=k, stamp=k * DT, x=float(x[i]), y=float(y[i]), theta=float(theta[i]),
                 v=float(v[i]), omega=0.0)
        for i, rid in enumerate(planner.ids)
    ]  # fmt: skip
    planner.observe_lockstep([of_messages(ODOMETRY_COLUMNS, messages)])


class Crossed(NamedTuple):
    gap: np.ndarray  # (K,) centre distance, robot a to the external one
    x: np.ndarray  # (K,) robot a's x
    a: np.ndarray  # (K,) robot a's commands
    v_ref: np.ndarray  # (K,) robot a's reference speed
    reasons: set[tuple[str, str]]


def cross_external(*, guard: bool, ext_speed: float = 0.5, behind: float = 0.0, duration: float = 30.0) -> Crossed:
    """Robot ``a`` on the x axis from (−10, 0) at 1 m/s (``behind`` m behind its reference, at rest then);
    ``ext`` (external) has its path 40 m away, but drives across a's line at x = 2 at ``ext_speed``, ignoring
    its reference (at y = 0 when a would be there; standing there at speed 0)."""
    a = on_path("a", -10.0, 0.0, 0.0)
    if behind:
        a = RobotSpec(id="a", x0=-10.0, y0=0.0, theta0=0.0, v_ref=1.0, ex0=behind, ey0=0.0, etheta0=0.0, v0=0.0)
    robots = [a, on_path("ext", -10.0, 40.0, 0.0, external=True)]
    fleet = fleet_of(robots)
    planner = PlannerLogic(fleet, epoch=0.0)
    clock = planner.traffic
    assert isinstance(clock, TrafficClock)
    params = fleet.controller_for("a")
    loop = start_loop([robots[0]], params, SlowedPaths(planner.paths, clock, np.array([0]), DT))
    loop.block = 1
    steps = round(duration / DT)
    gap, xs, accel, v_ref = (np.empty(steps) for _ in range(4))
    reasons = set()
    for k in range(steps):
        t = k * DT
        ext_x, ext_y = 2.0, ext_speed * (t - 12.0)
        step = loop.step(k, steps)
        state = step.state
        gap[k] = math.hypot(float(state.x[0]) - ext_x, float(state.y[0]) - ext_y)
        xs[k], accel[k], v_ref[k] = state.x[0], step.output.linear_accel[0], step.reference.v[0]
        if guard and (k + 1) % CE == 0:
            observe(planner, k, np.array([state.x[0], ext_x]), np.array([state.y[0], ext_y]),
                    np.array([state.theta[0], math.pi / 2]), np.array([state.v[0], ext_speed]))  # fmt: skip
        if k % CE == 1:
            reasons.add((planner.traffic_reason(0), planner.traffic_reason(1)))
    return Crossed(gap, xs, accel, v_ref, reasons)


def test_an_external_robot_that_ignores_its_reference_is_kept_clear_of() -> None:
    run_ = cross_external(guard=True)
    # Kept clear of its measured disc (radius + margin/2 each), judged from the positions.
    assert run_.gap.min() >= 0.3 + 0.3 + 0.1, run_.gap.min()
    assert ("waiting for ext", "going first: a waits") in run_.reasons
    # a came to rest (exactly: no creep) and went on once ext had passed.
    assert np.any(run_.v_ref == 0.0) and run_.x[-1] > 5.0  # past ext's line (x = 2)
    # Every command inside the box, every reference step inside half of it.
    assert np.all(np.abs(run_.a) <= 0.3 * (1 + 1e-9))
    assert np.all(np.abs(np.diff(run_.v_ref)) <= 0.5 * 0.3 * DT * (1 + 1e-8))
    # Without the odometry, the same run drives into it (so the checks above can fail).
    assert cross_external(guard=False, duration=13.0).gap.min() < 0.6


def test_a_robot_that_starts_off_its_path_is_kept_clear_of() -> None:
    """``b``'s path is 3 m to the side of a's line, but b starts on that line, facing a, at 0.5 m/s (large
    initial errors): the shared sections see only b's path; the measured discs see b."""
    robots = [
        on_path("a", -3.0, 0.0, 0.0),
        RobotSpec(id="b", x0=1.0, y0=-3.0, theta0=0.0, v_ref=0.5, ex0=0.0, ey0=-3.0, etheta0=math.pi, v0=0.5),
    ]
    result = run(fleet_of(robots), 20.0)
    gap = np.hypot(result.x[:, 0] - result.x[:, 1], result.y[:, 0] - result.y[:, 1])
    assert gap[0] < 4.5 and gap.min() >= 0.7, gap.min()  # b started 4 m ahead of a
    assert np.all(np.abs(result.a) <= 0.3 * (1 + 1e-9)) and np.all(np.abs(result.beta) <= 1.2 * (1 + 1e-9))
    # a was held for b (it lost time against its path), and then went on.
    assert result.x[-1, 0] < -3.0 + 20.0 - 0.5 and result.x[-1, 0] > 5.0


def test_a_robot_behind_its_reference_is_held_by_its_reference_disc() -> None:
    """``a`` starts 3 m behind its reference, at rest, and ``ext`` stands on a's line: the reference's own disc
    meets ext's measured one first (T4), so the reference is held before it, and a, driven on to it, too."""
    run_ = cross_external(guard=True, ext_speed=0.0, behind=3.0, duration=20.0)
    assert run_.gap.min() >= 0.3 + 0.3 + 0.1, run_.gap.min()
    assert run_.v_ref[-1] == 0.0 and run_.x[-1] < 2.0
    assert np.all(np.abs(run_.a) <= 0.3 * (1 + 1e-9))
    assert cross_external(guard=False, ext_speed=0.0, behind=3.0, duration=20.0).gap.min() < 0.6


def test_a_lockstep_search_waits_for_every_simulated_robots_odometry_of_the_period_before_it() -> None:
    planner = PlannerLogic(fleet_of([on_path("a", -10.0, 0.0, 0.0), on_path("b", 0.0, -10.0, math.pi / 2)]),
                           epoch=0.0)  # fmt: skip
    burst = of_messages(ODOMETRY_COLUMNS, [
        Odometry(robot_id="a", seq=10, stamp=10 * DT, x=-9.8, y=0.0, theta=0.0, v=1.0, omega=0.0)
    ])  # fmt: skip
    assert planner.search_missing([burst])  # step 10's search lacks both robots' odometry of step 9
    planner.answer([of_messages(ODOMETRY_COLUMNS, [
        Odometry(robot_id=rid, seq=k, stamp=k * DT, x=0.0, y=0.0, theta=0.0, v=1.0, omega=0.0)
        for k in range(9) for rid in ("a", "b")
    ])])  # fmt: skip
    assert planner.search_missing([burst])  # steps 0 … 8 answered: still
    earlier = of_messages(ODOMETRY_COLUMNS, [
        Odometry(robot_id="a", seq=8, stamp=8 * DT, x=0.0, y=0.0, theta=0.0, v=1.0, omega=0.0)
    ])  # fmt: skip
    assert not planner.search_missing([earlier])  # a burst of step 8 runs no search
    observe(planner, 9, np.array([-9.8, 0.0]), np.array([0.0, -9.8]), np.array([0.0, 1.5]), np.array([1.0, 1.0]))
    assert not planner.search_missing([burst])


def test_robots_on_their_references_are_left_to_the_shared_sections(monkeypatch: pytest.MonkeyPatch) -> None:
    """T6: in the crossing and the lane grid every robot tracks within margin/2 of its reference, so no measured
    disc holds anyone, and the robots lose only what the shared sections cost (3.9 s at most in the crossing,
    against 9.2 s when every pair of measured discs was checked)."""
    from traffic_scenarios import crossing, lanes

    from zentrack.services.core import traffic_simulation

    clocks: list[TrafficClock] = []
    made = traffic_simulation.fleet_clock

    def kept(*args: object, **kwargs: object) -> TrafficClock:
        clocks.append(made(*args, **kwargs))  # type: ignore[arg-type]
        return clocks[-1]

    monkeypatch.setattr(traffic_simulation, "fleet_clock", kept)
    for make, duration, most_lost in ((crossing, 40.0, 4.5), (lanes, 90.0, 8.0)):
        result = run(fleet_of(make()), duration)
        clock = clocks[-1]
        assert not clock._guard_log, make.__name__  # no measured conflict was a hold
        assert clock.lag.max() < most_lost, (make.__name__, clock.lag.max())
        gap = np.hypot(result.x[:, :, None] - result.x[:, None, :], result.y[:, :, None] - result.y[:, None, :])
        gap[:, np.arange(gap.shape[1]), np.arange(gap.shape[1])] = np.inf
        assert gap.min() >= 0.6, make.__name__


def test_a_robot_off_its_reference_by_more_than_half_the_margin_is_checked() -> None:
    """The same two robots at the same places: on their references, not a measured conflict (T6); one of them
    1 m off its reference, a conflict whose robot closing the gap gives way."""
    fleet = fleet_of([on_path("a", -3.0, 0.0, 0.0), on_path("b", 0.0, -3.0, math.pi / 2)])
    for offset, held in ((0.0, False), (1.0, True)):
        planner = PlannerLogic(fleet, epoch=0.0)
        clock = planner.traffic
        assert isinstance(clock, TrafficClock)
        for k in range(CE):
            ref_x, ref_y, _, _, _, _, _ = clock._kept_at(k)
            observe(planner, k, ref_x - np.array([offset, 0.0]), ref_y, np.array([0.0, math.pi / 2]),
                    np.array([1.0, 1.0]))  # fmt: skip
        clock._kept_at(CE)
        assert bool(clock._guard_log) is held, offset
