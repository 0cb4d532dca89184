"""The planner's and the robot-sim's logic driven directly, with no session: decoded messages and the time
in, the messages to publish out."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from support import batch_step

from zentrack.schemas.fleet import decode_fleet, generated_fleet
from zentrack.schemas.health import PlannerRobot
from zentrack.schemas.messages import AccelerationCommand, Odometry
from zentrack.schemas.settings import Clock
from zentrack.schemas.topics import ODOMETRY
from zentrack.services.core.braking import braking_command
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.core.robot_model import robot_step
from zentrack.services.core.simulation import initial_state
from zentrack.services.planner.logic import LEAD_PERIODS, PlannerLogic
from zentrack.services.robot_sim.logic import RobotSimLogic
from zentrack.services.runtime.counters import Counters
from zentrack.services.runtime.inbox import steps_of

EPOCH = 1.7e9


def odometry(robot_id: str, seq: int) -> Odometry:
    return Odometry(robot_id=robot_id, seq=seq, stamp=seq * 0.02, x=0.0, y=0.0, theta=0.0, v=0.0, omega=0.0)


def command(robot_id: str, seq: int, a: float = 0.1, beta: float = 0.0) -> AccelerationCommand:
    return AccelerationCommand(robot_id=robot_id, seq=seq, stamp=1.0, linear_accel=a, angular_accel=beta)


# The planner.


def test_planner_step_is_every_robot_on_its_path_at_k_dt_stamped_from_the_epoch() -> None:
    fleet = generated_fleet(robots=3, path="mixed", name="t")
    planner = PlannerLogic(fleet, epoch=EPOCH)
    references = planner.step(7, wire="columns")
    expected = posture_at(ReferencePaths.from_specs(list(fleet.robots)), np.full(3, 7 * 0.02))
    assert references.wire == "columns" and references.rows.tolist() == [0, 1, 2]
    assert [m.robot_id for m in references.messages] == ["r0", "r1", "r2"]
    assert all(m.seq == 7 and m.stamp == EPOCH + 7 * 0.02 for m in references.messages)
    assert [m.x for m in references.messages] == expected.x.tolist()
    assert [m.theta for m in references.messages] == expected.theta.tolist()
    assert [m.omega for m in references.messages] == expected.omega.tolist()
    assert planner.robot_states()["r1"] == PlannerRobot(state="planned", references_published=1)


def test_planner_puts_outside_robots_references_on_their_own_keys_on_the_columnar_wire() -> None:
    fleet = decode_fleet(
        '[[robots]]\nid = "sim"\n[[robots]]\nid = "visitor"\nexternal = true\n[[robots]]\nid = "tb3"\n[robots.ros2]\n'
    )
    planner = PlannerLogic(fleet, epoch=EPOCH)
    batch = planner.step(3, wire="columns")
    own = planner.on_own_keys(batch)
    assert own is not None and own.wire == "robot" and own.rows.tolist() == [1]
    assert own.messages == [batch.messages[1]]  # the same reference: seq, stamp and posture
    assert planner.on_own_keys(planner.step(4, wire="robot")) is None  # already on every robot's key
    assert PlannerLogic(generated_fleet(robots=2, path="line"), epoch=EPOCH).on_own_keys(batch) is None


def test_planner_real_time_steps_lead_their_stamp_and_skip_periods_that_are_over() -> None:
    planner = PlannerLogic(generated_fleet(robots=1, path="line", name="t"), epoch=EPOCH)
    dt = 0.02
    assert planner.first_step(EPOCH - 60.0) == 0  # before the epoch: from step 0
    k = planner.first_step(EPOCH + 3.2 * dt)  # step 3 went out at 2.5 dt: 4 is the first not over
    assert k == 4
    assert planner.send_time(k) == pytest.approx(EPOCH + (4 - LEAD_PERIODS) * dt)
    assert planner.next_step(4, EPOCH + 3.6 * dt) == 5
    assert planner.next_step(4, EPOCH + 10.0 * dt) == 11  # steps 5-10 are over: skipped, not sent late


def test_planner_lockstep_answers_each_robot_and_step_once_on_the_wire_it_came_by() -> None:
    fleet = generated_fleet(robots=3, path="mixed", name="t")
    planner = PlannerLogic(fleet, epoch=EPOCH)
    burst = [
        batch_step([odometry("r2", 5), odometry("r0", 5), odometry("r2", 5)]),  # with a resent copy
        *steps_of([(ODOMETRY, odometry("r1", 4)), (ODOMETRY, odometry("r1", 4))]),
    ]
    batch, robot = planner.answer(burst)
    assert batch.wire == "columns" and batch.rows.tolist() == [2, 0]
    assert [(m.robot_id, m.seq, m.stamp) for m in batch.messages] == [("r2", 5, 5 * 0.02), ("r0", 5, 5 * 0.02)]
    assert robot.wire == "robot" and robot.rows.tolist() == [1]
    expected = posture_at(ReferencePaths.from_specs(list(fleet.robots)), np.full(3, 4 * 0.02))
    assert robot.messages[0].x == expected.x[1] and robot.messages[0].seq == 4
    assert planner.answer([]) == []
    assert planner.published.tolist() == [1, 1, 1]


# The robot-sim.


def sim(
    n: int = 2, *, clock: Clock, robots: list[str] | None = None, duration: float | None = None, started: float = 0.0
) -> RobotSimLogic:
    """A robot-sim's logic over a generated fleet of ``n`` robots."""
    fleet = generated_fleet(robots=n, path="mixed", name="t")
    return RobotSimLogic(
        fleet, clock=clock, counters=Counters(), epoch=EPOCH, robots=robots, duration=duration, started=started
    )


def test_robot_sim_takes_the_newest_command_and_refuses_old_and_ahead_ones() -> None:
    logic = sim(clock="real-time")
    logic.k = 10
    assert logic.take_commands([command("r0", 9, a=0.1)], 1.0) == 1
    assert logic.take_commands([command("r0", 11, a=0.3)], 1.1) == 0  # answers no odometry yet
    assert logic.take_commands([command("r0", 8, a=0.2)], 1.2) == 0  # older than the newest
    assert logic.take_commands([command("r0", 9, a=0.1)], 1.3) == 0  # a repeat: taken, not new
    latest = logic.command_of("r0")
    assert (latest.seq, latest.linear_accel, latest.received_at) == (9, 0.1, 1.3)
    assert logic.counters.snapshot()["rejected"] == {"out_of_order": 2}
    # Two of one robot in one pass are taken in the order they came: the last is the newest.
    assert logic.take_commands([command("r1", 9, a=0.2), command("r0", 10, a=0.4), command("r1", 10, a=0.5)], 2.0)
    assert logic.command_of("r1").seq == 10 and logic.command_of("r1").linear_accel == 0.5
    assert logic.command_seq.tolist() == [10, 10]


def test_robot_sim_times_the_first_answer_to_each_odometry() -> None:
    logic = sim(clock="real-time")
    messages = logic.odometry(100.0)
    assert [(m.robot_id, m.seq, m.stamp) for m in messages] == [("r0", 0, EPOCH), ("r1", 0, EPOCH)]
    logic.take_commands([command("r0", 0), command("r1", 0)], np.array([100.004, 100.010]))
    logic.take_commands([command("r0", 0)], 100.5)  # a repeat is not timed again
    summary = logic.latency.summary_ms()
    assert summary["count"] == 2 and summary["max"] == pytest.approx(10.0)


def test_robot_sim_advances_with_the_robot_model_under_the_newest_command() -> None:
    fleet = generated_fleet(robots=2, path="mixed", name="t")
    logic = RobotSimLogic(fleet, clock="lockstep", counters=Counters(), epoch=EPOCH)
    logic.odometry(0.0)
    logic.take_commands([command("r0", 0, a=0.2, beta=0.5), command("r1", 0, a=-9.0, beta=0.0)], 0.0)
    logic.advance(0.001)
    expected = robot_step(
        initial_state(fleet.simulated), np.array([0.2, -9.0]), np.array([0.5, 0.0]), fleet.robot_limits, 0.02
    )  # eqs. 9-11, r1's command saturated to the acceleration box
    assert logic.k == 1
    assert logic.state.x.tolist() == expected.x.tolist() and logic.state.v.tolist() == expected.v.tolist()
    messages = logic.odometry(0.002, [1])
    assert [(m.robot_id, m.seq, m.stamp, m.v) for m in messages] == [("r1", 1, 0.02, expected.v[1])]


def test_robot_sim_watchdog_brakes_a_robot_without_fresh_commands_and_resumes_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    fleet = generated_fleet(robots=2, path="mixed", name="t")
    logic = RobotSimLogic(fleet, clock="real-time", counters=Counters(), epoch=EPOCH, started=0.0)
    logic.start_real_time(EPOCH, 0.0)
    assert logic.states == ["waiting", "waiting"]
    assert logic.fresh_commands(0.5).all()  # the grace period of command_timeout from the start
    # r0 is answered; r1 never is, and its grace period is over.
    logic.take_commands([command("r0", 0, a=0.0)], 0.55)
    before = logic.state
    with caplog.at_level(logging.WARNING, logger="zentrack.robot_sim"):
        statuses = logic.advance(0.6)
    brake_a, _ = braking_command(before.v, before.omega, a_max=0.3, beta_max=1.2, dt=0.02)
    assert logic.states == ["tracking", "braking"]
    assert logic.state.v.tolist() == [before.v[0], before.v[1] + brake_a[1] * 0.02]
    by_robot = {status.robot_id: status for _, status in statuses}
    assert by_robot["r1"].state == "braking" and by_robot["r1"].reason == "no valid command for 0.5 s"
    assert by_robot["r1"].seq == 1 and by_robot["r1"].stamp == EPOCH + 0.02
    assert "robot r1: waiting -> braking" in caplog.text
    assert logic.performance().braking_periods == 1  # r1's period under the braking command (the verdict's)
    # An answer to odometry more than command_timeout old is stale too: r0 brakes as well.
    logic.k = 40
    logic.take_commands([command("r0", 1, a=0.0)], 0.7)
    assert logic.fresh_commands(0.7).tolist() == [False, False]
    # Braked to rest (v 1 m/s at 0.3 m/s²: 3.4 s), then a fresh command resumes tracking.
    now = 0.7
    while logic.states != ["stopped", "stopped"]:
        now += 0.02
        logic.advance(now)
        assert now < 5.0
    assert logic.state.v.tolist() == [0.0, 0.0]
    braked = logic.periods.braking
    assert braked > 2 * 100  # both robots, every period until at rest and after: stopped is braking too
    logic.take_commands([command("r1", logic.k)], now)
    statuses = logic.advance(now + 0.02)
    assert logic.states == ["stopped", "tracking"]
    assert [(i, s.state, s.reason) for i, s in statuses if s.robot_id == "r1"] == [(1, "tracking", "commands resumed")]
    assert logic.periods.braking == braked + 1  # r0 only


def test_robot_sim_status_of_each_robot_once_a_second_spread_over_the_second() -> None:
    logic = sim(n=100, clock="lockstep", started=0.0)
    ticks = []
    for step in range(100):  # 2 s of steps, every robot answered: no state changes
        now = step * 0.02  # the same expression as each robot's due time: no rounding between them
        logic.take_commands([command(rid, logic.k) for rid in logic.ids], now)
        ticks.append(logic.advance(now))
    assert len(ticks[0]) == 2 and ticks[0][0][1].state == "tracking"
    due = [[i for i, _ in statuses] for statuses in ticks]
    assert due[0] == [0, 50] and due[1] == [1, 51] and due[50] == [0, 50]
    assert sorted(i for tick in due[:50] for i in tick) == list(range(100))  # each robot once in the second
    assert all(status.state == "tracking" and status.reason == "" for tick in ticks for _, status in tick)


def test_robot_sim_lockstep_knows_who_is_missing_and_when_to_resend() -> None:
    logic = sim(n=3, clock="lockstep", duration=0.04)
    assert logic.fresh_commands(1e9).all()  # lockstep never brakes: it waits
    assert logic.waiting_for() == 3
    logic.odometry(5.0)
    logic.take_commands([command("r1", 0)], 5.1)
    logic.answered(5.1)
    assert logic.missing().tolist() == [0, 2] and logic.waiting_for() == 2
    assert not logic.resend_due(5.3)  # counted from the last answer, not from the burst
    assert logic.resend_due(5.36)
    resent = logic.odometry(5.36, logic.missing().tolist())
    assert [m.robot_id for m in resent] == ["r0", "r2"]
    assert not logic.resend_due(5.5)  # the resend restarts the wait
    logic.take_commands([command("r0", 0), command("r2", 0)], 5.6)
    assert logic.missing().tolist() == [] and not logic.finished()
    logic.advance(5.6)
    logic.advance(5.62)
    assert logic.finished() and logic.k == 2


def test_robot_sim_simulates_the_robots_selected() -> None:
    with pytest.raises(ValueError, match="no robots to simulate"):
        sim(clock="lockstep", robots=["nobody"])
    assert sim(n=3, clock="lockstep", robots=["r2", "r0"]).ids == ["r0", "r2"]  # in the fleet's order
