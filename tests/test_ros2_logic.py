"""The ros2-adapter's logic without a session: frames, the velocity integration (eq. 9) and its bounds, the states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zentrack.schemas.fleet import decode_fleet
from zentrack.schemas.messages import AccelerationCommand
from zentrack.services.ros2.cdr import OdometrySample
from zentrack.services.ros2.logic import (
    BRAKING,
    STOPPED,
    TRACKING,
    WAITING,
    CmdVel,
    Ros2AdapterLogic,
    endpoint_port,
    router_unreachable,
)
from zentrack.services.ros2.velocity import integrate, ramp_to_zero, seed
from zentrack.services.runtime.counters import Counters

DT = 0.02
A_MAX, BETA_MAX = 0.3, 1.2
FLEET = decode_fleet(
    'name = "f"\n[services]\nodometry_timeout = 0.5\ncommand_timeout = 0.5\n'
    '[[robots]]\nid = "tb3"\n[robots.ros2]\nnamespace = "/tb3"\nodom_origin = [1.0, 2.0, 1.5707963267948966]\n'
    '[[robots]]\nid = "big"\n[robots.ros2]\nnamespace = "/big"\n[robots.controller]\na_max = 0.6\nbeta_max = 2.0\n'
)
WALL0 = 1_700_000_000.0


def odometry(v: float = 0.0, omega: float = 0.0, *, stamp: float, x: float = 0.0, y: float = 0.0) -> OdometrySample:
    return OdometrySample(stamp=stamp, x=x, y=y, theta=0.0, v=v, omega=omega)


def command(robot: str, seq: int, a: float, beta: float) -> AccelerationCommand:
    return AccelerationCommand(robot_id=robot, seq=seq, stamp=WALL0, linear_accel=a, angular_accel=beta)


class Clock:
    """Ticks of one period; ``t`` monotonic, ``wall`` Unix time."""

    def __init__(self) -> None:
        self.k = 0

    @property
    def t(self) -> float:
        return self.k * DT

    @property
    def wall(self) -> float:
        return WALL0 + self.t


def test_odometry_is_placed_in_the_fleet_frame() -> None:
    logic = Ros2AdapterLogic(FLEET)
    # tb3's odom frame sits at (1, 2), turned a quarter turn: its x axis is the fleet's y axis.
    logic.receive_odometry(0, OdometrySample(stamp=WALL0, x=1.0, y=0.0, theta=0.5, v=0.4, omega=0.1), now=0.0)
    tick = logic.tick(now=0.0, wall=WALL0)
    (sent,) = [m for m in tick.odometry if m.robot_id == "tb3"]
    assert math.isclose(sent.x, 1.0, abs_tol=1e-12) and math.isclose(sent.y, 3.0)
    assert math.isclose(sent.theta, 0.5 + math.pi / 2)
    assert (sent.v, sent.omega, sent.stamp, sent.seq) == (0.4, 0.1, WALL0, 0)  # the twist is the body's: not rotated


def test_a_robot_waits_then_tracks_from_its_measured_velocity() -> None:
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    logic.receive_odometry(0, odometry(v=0.5, omega=0.2, stamp=clock.wall), now=clock.t)
    tick = logic.tick(now=clock.t, wall=clock.wall)
    assert tick.cmd_vel == [] and logic.state == [WAITING]  # nothing to the base before the first command
    assert [m.seq for m in tick.odometry] == [0]
    out = logic.receive_commands([command("tb3", 0, 0.3, -1.2)], now=clock.t + 0.002)
    # seeded from the measured (0.5, 0.2), then one step of the box
    assert out == [CmdVel(0, 0.5 + 0.3 * DT, 0.2 - 1.2 * DT)]
    assert logic.state == [TRACKING]


def test_one_velocity_step_per_period_and_the_held_velocity_when_no_answer_comes() -> None:
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    logic.receive_odometry(0, odometry(stamp=clock.wall), now=clock.t)
    logic.tick(now=clock.t, wall=clock.wall)
    first = logic.receive_commands([command("tb3", 0, 0.3, 0.0)], now=clock.t)
    clock.k = 1
    logic.tick(now=clock.t, wall=clock.wall)  # sends odometry seq 1
    # two answers in one period (seq 1 and a late duplicate): one step now, nothing more
    out = logic.receive_commands([command("tb3", 1, 0.3, 0.0), command("tb3", 0, 0.3, 0.0)], now=clock.t)
    assert len(out) == 1 and math.isclose(out[0].v - first[0].v, 0.3 * DT)
    clock.k = 2
    tick = logic.tick(now=clock.t, wall=clock.wall)  # seq 2 sent; no answer comes in this period
    assert tick.cmd_vel == []
    clock.k = 3
    tick = logic.tick(now=clock.t, wall=clock.wall)
    assert [c.v for c in tick.cmd_vel] == [out[0].v]  # the period without an answer: the held velocity
    assert logic.held[0] == 1


def test_an_answer_after_its_robots_step_waits_for_the_next_period() -> None:
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    logic.receive_odometry(0, odometry(stamp=clock.wall), now=clock.t)
    logic.tick(now=clock.t, wall=clock.wall)
    logic.receive_commands([command("tb3", 0, 0.3, 0.0)], now=clock.t)
    clock.k = 1
    logic.tick(now=clock.t, wall=clock.wall)
    logic.receive_commands([command("tb3", 1, 0.3, 0.0)], now=clock.t)
    clock.k = 2
    logic.tick(now=clock.t, wall=clock.wall)
    # seq 2's answer and then a second one for seq 2: the duplicate is ignored, not stepped twice
    logic.receive_commands([command("tb3", 2, 0.3, 0.0)], now=clock.t)
    assert logic.receive_commands([command("tb3", 2, 0.3, 0.0)], now=clock.t) == []
    assert math.isclose(float(logic.v_cmd[0]), 3 * 0.3 * DT)


def test_commands_for_odometry_never_sent_are_rejected() -> None:
    counters = Counters()
    logic = Ros2AdapterLogic(FLEET, robots=["tb3"], counters=counters)
    assert logic.receive_commands([command("tb3", 5, 0.1, 0.0)], now=0.0) == []
    logic.receive_odometry(0, odometry(stamp=WALL0), now=0.0)
    logic.tick(now=0.0, wall=WALL0)
    assert logic.receive_commands([command("tb3", 0, math.nan, 0.0)], now=0.0) == []
    assert counters.rejected == {"unknown_seq": 1, "non_finite": 1}


def run_tracking(logic: Ros2AdapterLogic, clock: Clock, periods: int, a: float, beta: float) -> list[CmdVel]:
    """``periods`` periods of fresh odometry answered with (a, β); every velocity command sent."""
    sent = []
    for _ in range(periods):
        for row in range(len(logic.ids)):
            logic.receive_odometry(row, odometry(stamp=clock.wall), now=clock.t)
        tick = logic.tick(now=clock.t, wall=clock.wall)
        sent += tick.cmd_vel
        sent += logic.receive_commands([command(m.robot_id, m.seq, a, beta) for m in tick.odometry], now=clock.t)
        clock.k += 1
    return sent


def steps_of(sent: list[CmdVel], row: int) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([c.v for c in sent if c.row == row])
    w = np.array([c.omega for c in sent if c.row == row])
    return np.abs(np.diff(v)), np.abs(np.diff(w))


def test_odometry_lost_brakes_within_the_box_then_commands_zero_every_period() -> None:
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    sent = run_tracking(logic, clock, 100, 0.3, 1.2)  # up to v = 0.6, ω = 2.4
    v_top = float(logic.v_cmd[0])
    sent_after = []
    for _ in range(300):  # the robot's odometry stops
        sent_after += logic.tick(now=clock.t, wall=clock.wall).cmd_vel
        clock.k += 1
    assert logic.state == [STOPPED] and logic.reason[0].startswith("no odometry")
    dv, dw = steps_of(sent + sent_after, 0)
    assert dv.max() <= A_MAX * DT + 1e-12 and dw.max() <= BETA_MAX * DT + 1e-12
    assert sent_after[-1] == CmdVel(0, 0.0, 0.0) and len(sent_after) == 300  # never silent
    assert v_top > 0.5


def test_commands_stopping_brake_and_their_return_resumes_from_the_measured_velocity() -> None:
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    run_tracking(logic, clock, 50, 0.3, 0.0)
    for _ in range(40):  # odometry goes on, the controller is gone
        logic.receive_odometry(0, odometry(v=0.3, stamp=clock.wall), now=clock.t)
        logic.tick(now=clock.t, wall=clock.wall)
        clock.k += 1
    assert logic.state == [BRAKING] and "no command" in logic.reason[0]
    last = float(logic.v_cmd[0])
    logic.receive_odometry(0, odometry(v=0.3, stamp=clock.wall), now=clock.t)
    tick = logic.tick(now=clock.t, wall=clock.wall)
    # the ramp already stepped this period: the answer waits for the next one
    assert logic.receive_commands([command("tb3", tick.odometry[0].seq, 0.0, 0.0)], now=clock.t) == []
    last = float(logic.v_cmd[0])
    clock.k += 1
    logic.receive_odometry(0, odometry(v=0.3, stamp=clock.wall), now=clock.t)
    out = logic.tick(now=clock.t, wall=clock.wall).cmd_vel
    assert logic.state == [TRACKING]
    # resumed towards the measured 0.3, at most one step from the last command sent
    assert math.isclose(out[0].v, min(0.3, last + A_MAX * DT))


def test_each_robot_keeps_its_own_box() -> None:
    logic, clock = Ros2AdapterLogic(FLEET), Clock()
    sent = run_tracking(logic, clock, 20, 10.0, -10.0)  # a command far outside any box
    for row, (a_max, beta_max) in enumerate([(A_MAX, BETA_MAX), (0.6, 2.0)]):
        dv, dw = steps_of(sent, row)
        assert np.allclose(dv, a_max * DT) and np.allclose(dw, beta_max * DT)


def test_stopping_ramps_every_robot_to_zero_and_leaves_it_there() -> None:
    logic, clock = Ros2AdapterLogic(FLEET), Clock()
    sent = run_tracking(logic, clock, 60, 0.3, 1.2)
    logic.stop()
    for _ in range(400):
        sent += logic.tick(now=clock.t, wall=clock.wall).cmd_vel
        clock.k += 1
        if logic.stopped():
            break
    assert logic.stopped() and logic.state == [STOPPED, STOPPED]
    for row, (a_max, beta_max) in enumerate([(A_MAX, BETA_MAX), (0.6, 2.0)]):
        dv, dw = steps_of(sent, row)
        assert dv.max() <= a_max * DT + 1e-12 and dw.max() <= beta_max * DT + 1e-12
    assert logic.final_commands() == [CmdVel(0, 0.0, 0.0), CmdVel(1, 0.0, 0.0)]


def test_the_controller_sees_the_commanded_or_the_measured_velocity() -> None:
    measured = decode_fleet('[[robots]]\nid = "m"\n[robots.ros2]\nvelocity_feedback = "measured"\n')
    for fleet, expected in ((FLEET, "commanded"), (measured, "measured")):
        logic, clock = Ros2AdapterLogic(fleet), Clock()
        logic.receive_odometry(0, odometry(v=0.7, omega=0.1, stamp=clock.wall), now=clock.t)
        sent = logic.tick(now=clock.t, wall=clock.wall).odometry[0]
        assert (sent.v, sent.omega) == (0.7, 0.1)  # not tracking yet: the measured twist
        out = logic.receive_commands([command(sent.robot_id, 0, 0.3, 0.0)], now=clock.t)
        clock.k = 1
        logic.receive_odometry(0, odometry(v=0.65, omega=0.1, stamp=clock.wall), now=clock.t)
        sent = logic.tick(now=clock.t, wall=clock.wall).odometry[0]
        assert sent.v == (out[0].v if expected == "commanded" else 0.65)


def test_slow_odometry_is_sent_every_period_with_a_new_seq() -> None:
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    seqs, stamps = [], []
    for k in range(10):
        if k % 5 == 0:  # a 10 Hz robot under a 50 Hz loop
            logic.receive_odometry(0, odometry(stamp=clock.wall), now=clock.t)
        tick = logic.tick(now=clock.t, wall=clock.wall)
        seqs += [m.seq for m in tick.odometry]
        stamps += [m.stamp for m in tick.odometry]
        clock.k += 1
    assert seqs == list(range(10))
    assert stamps == [WALL0] * 5 + [WALL0 + 5 * DT] * 5


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.booleans(), st.booleans()), min_size=1, max_size=150),
    st.floats(-2, 2),
    st.floats(-2, 2),
)
def test_every_step_of_the_commanded_velocity_is_within_the_box(
    script: list[tuple[float, float, bool, bool]], v0: float, w0: float
) -> None:
    """Whatever the controller sends, whenever odometry or answers stop and start: |Δv| ≤ a_max dt, |Δω| ≤ β_max dt."""
    logic, clock = Ros2AdapterLogic(FLEET, robots=["tb3"]), Clock()
    sent: list[CmdVel] = []
    for a, beta, odometry_arrives, answered in script:
        if odometry_arrives:
            logic.receive_odometry(0, odometry(v=v0, omega=w0, stamp=clock.wall), now=clock.t)
        tick = logic.tick(now=clock.t, wall=clock.wall)
        sent += tick.cmd_vel
        if answered:
            sent += logic.receive_commands([command("tb3", m.seq, a, beta) for m in tick.odometry], now=clock.t)
        clock.k += 7  # 7 periods of nothing between script steps: timeouts come and go
    logic.stop()
    for _ in range(500):
        sent += logic.tick(now=clock.t, wall=clock.wall).cmd_vel
        clock.k += 1
    dv, dw = steps_of(sent, 0)
    if len(dv):
        assert dv.max() <= A_MAX * DT + 1e-12 and dw.max() <= BETA_MAX * DT + 1e-12
    if sent:
        assert sent[-1] == CmdVel(0, 0.0, 0.0)


def test_velocity_functions() -> None:
    v, w = integrate(
        np.array([0.0]), np.array([1.0]), np.array([9.0]), np.array([-9.0]), dt=0.1, a_max=0.3, beta_max=1.0
    )
    assert np.allclose(v, 0.03) and np.allclose(w, 0.9)
    v, w = ramp_to_zero(np.array([0.01, -1.0]), np.array([0.0, 0.05]), dt=0.1, a_max=0.3, beta_max=1.0)
    assert v.tolist() == [0.0, -0.97] and w.tolist() == [0.0, 0.0]
    assert seed(np.array([1.0, 1.0]), np.array([0.0, 0.0]), np.array([True, False]), step=0.1).tolist() == [0.1, 1.0]


def test_the_unreachable_router_error_names_the_ports_given() -> None:
    assert endpoint_port("tcp/127.0.0.1:7448") == "7448"
    assert endpoint_port("tcp/[::1]:9000#iface=eth0") == "9000"
    assert endpoint_port("udp/10.0.0.2:7450?prio=1") == "7450"
    assert endpoint_port("unixsock-stream/tmp/zenoh.sock") is None
    one = router_unreachable(("tcp/127.0.0.1:7448",), "refused")
    assert "at tcp/127.0.0.1:7448 " in one and "port 7448 open? (refused)" in one and "7447" not in one
    two = router_unreachable(("tcp/10.0.0.2:7450", "tcp/10.0.0.1:7448"), "refused")
    assert "ports 7448, 7450 open?" in two
    assert "and its port open?" in router_unreachable(("unixsock-stream/tmp/z.sock",), "refused")
