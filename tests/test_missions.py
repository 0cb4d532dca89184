"""Missions: their schemas, the fleet file's [[missions]], the book that queues and replaces them, and the
closed loop that carries them out inside the box."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
import pytest

from zentrack.schemas.config import ControllerParams, RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import FleetConfig, load_fleet
from zentrack.schemas.missions import Goto, ScriptedMission, Stop, Waypoints, decode_mission, mission_kind
from zentrack.services.core.missions import MissionBook, scripted_book
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.simulation import initial_state, simulate_trace
from zentrack.services.planner.logic import PlannerLogic

PARAMS = ControllerParams()


@pytest.mark.parametrize(
    ("payload", "words"),
    [
        (b'{"kind": "goto", "x": 1, "y": 2}', "missing required field `theta`"),
        (b'{"kind": "goto", "x": 1e400, "y": 2, "theta": 0}', "$.x"),
        (b'{"kind": "goto", "x": 1, "y": 2, "theta": 0, "speed": 0}', "$.speed"),
        (b'{"kind": "goto", "x": 1, "y": 2, "theta": 0, "speed": 1000}', "$.speed"),
        (b'{"kind": "waypoints", "points": []}', "$.points"),
        (b'{"kind": "waypoints", "points": [[0, 0, 0]]}', "$.points[0]"),
        (b'{"kind": "route", "pieces": [{"arc": 90}]}', "radius"),
        (b'{"kind": "stop", "extra": 1}', "unknown field `extra`"),
        (b'{"kind": "fly"}', "$.kind"),
        (b'{"kind": "goto", "x": NaN, "y": 0, "theta": 0}', "malformed"),
        (b"[1, 2]", "Expected `object`"),
    ],
)
def test_a_bad_mission_is_refused_with_what_is_wrong(payload: bytes, words: str) -> None:
    with pytest.raises((msgspec.ValidationError, msgspec.DecodeError), match=None) as caught:
        decode_mission(payload)
    assert words in str(caught.value)


def test_waypoints_are_bounded_in_number() -> None:
    too_many = msgspec.json.encode({"kind": "waypoints", "points": [[i, 0] for i in range(1001)]})
    with pytest.raises(msgspec.ValidationError, match="length <= 1000"):
        decode_mission(too_many)
    most = msgspec.json.encode({"kind": "waypoints", "points": [[i, 0] for i in range(1000)]})
    assert mission_kind(decode_mission(most)) == "waypoints"


def test_the_fleet_file_gives_missions_by_kind_with_the_line_of_a_mistake(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(
        'name = "m"\n[[robots]]\nid = "r1"\npath = "idle"\nx0 = 2.0\n'
        '[[missions]]\nat = 1.0\nrobot = "r1"\ngoto = { x = 4.0, y = 1.0, theta = 0.5, speed = 0.5 }\n'
        '[[missions]]\nat = 9.0\nrobot = "r1"\nstop = {}\n'
    )
    fleet = load_fleet(good)
    assert [m.mission for m in fleet.missions] == [Goto(x=4.0, y=1.0, theta=0.5, speed=0.5), Stop()]
    cases = {
        "goto = { x = 4.0, y = 1.0 }": ("bad.toml:9", "theta"),
        "goto = { x = 4.0, y = 1.0, theta = 0.0 }\nstop = {}": ("bad.toml", "give one of"),
        "": ("bad.toml", "give one of"),
        "jump = { x = 1.0 }": ("bad.toml:9", "jump"),
    }
    for body, (where, words) in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text('name = "m"\n[[robots]]\nid = "r1"\npath = "idle"\nx0 = 2.0\n[[missions]]\nat = 1.0\n'
                       f'robot = "r1"\n{body}\n')  # fmt: skip
        with pytest.raises(ConfigError) as caught:
            load_fleet(bad)
        assert where in str(caught.value) and words in str(caught.value), str(caught.value)
    bad.write_text('name = "m"\n[[robots]]\nid = "r1"\n[[missions]]\nat = 1.0\nrobot = "r2"\nstop = {}\n')
    with pytest.raises(ConfigError, match=r"robot 'r2' .* is not in"):
        load_fleet(bad)


def idle_book(*specs: RobotSpec) -> MissionBook:
    paths = RobotPaths(list(specs), PARAMS)
    return MissionBook(paths, [s.id for s in specs], [PARAMS] * len(specs), [s.v_ref for s in specs])


def test_an_idle_robot_holds_its_pose_until_given_a_mission() -> None:
    spec = RobotSpec(id="r", path="idle", x0=3.0, y0=-1.0, theta0=0.7, ex0=0.5, v0=1.0)
    start = initial_state([spec])
    assert (start.x[0], start.y[0], start.theta[0], start.v[0], start.omega[0]) == (3.0, -1.0, 0.7, 0.0, 0.0)
    book = idle_book(spec)
    reference = book.paths.at(np.array([0.0, 50.0, 1e5])[:, None])
    assert np.all(reference.x == 3.0) and np.all(reference.v == 0.0)
    record = book.give(0, Goto(x=6.0, y=2.0, theta=0.0), step=100)
    assert record.state(1.99) == "queued" and record.state(2.0) == "active"
    assert book.paths.state(0, 1.0) == (3.0, -1.0, 0.7, 0.0, 0.0)  # before the mission: as it was
    assert record.state(record.plan.done_at) == "done" and record.progress(record.plan.done_at) == 1.0
    x, y, _, v, omega = book.paths.state(0, record.plan.done_at + 5.0)
    assert (x, y) == pytest.approx((6.0, 2.0), abs=1e-4) and v == omega == 0.0


def test_append_queues_a_mission_and_a_new_one_replaces_the_queue() -> None:
    book = idle_book(RobotSpec(id="r", path="idle"))
    first = book.give(0, Goto(x=5.0, y=0.0, theta=0.0), step=0)
    queued = book.give(0, Goto(x=5.0, y=5.0, theta=1.5, append=True), step=10)
    dt = PARAMS.dt
    assert queued.start_step == math.ceil(first.plan.done_at / dt - 1e-9) > 10
    assert queued.state(1.0) == "queued" and first.state(1.0) == "active"
    assert book.current(0, 1.0) is first and book.current(0, queued.start_step * dt) is queued
    # A mission without append, given while the first runs: both others end cancelled at its step.
    replacing = book.give(0, Stop(), step=50)
    assert first.state(1.0) == "cancelled" and queued.state(1.0) == "cancelled"
    assert replacing.state(1.0) == "active" and book.current(0, 1.0) is replacing
    _, _, _, v, _ = book.paths.state(0, replacing.plan.done_at)
    assert v == 0.0 and [r.id for r in book.records[0]] == ["m1", "m2", "m3"]


def test_missions_drop_out_of_memory_once_superseded() -> None:
    book = idle_book(RobotSpec(id="r", path="idle"))
    for k in range(0, 2000, 100):
        book.give(0, Goto(x=float(k % 7), y=1.0, theta=0.0), step=k)
    assert len(book.paths.missions[0]) == 20
    book.paths.forget_before(1950 * PARAMS.dt)
    assert len(book.paths.missions[0]) == 1 and float(book.paths.missions[0][0].t0[0]) == 1900 * PARAMS.dt


def test_scripted_missions_are_given_at_their_steps_in_order() -> None:
    specs = [RobotSpec(id="a", path="idle"), RobotSpec(id="b")]
    scripted = [
        ScriptedMission(at=3.0, robot="a", stop=Stop()),
        ScriptedMission(at=1.01, robot="a", goto=Goto(x=9.0, y=0.0, theta=0.0)),
        ScriptedMission(at=2.0, robot="b", waypoints=Waypoints(points=[(40.0, 3.0)])),
    ]
    paths = RobotPaths(specs, PARAMS)
    book = scripted_book(paths, ["a", "b"], [PARAMS] * 2, [1.0, 1.0], scripted)
    assert [(r.robot, r.given_step, r.kind) for rs in book.records.values() for r in rs] == [
        ("a", 51, "goto"),
        ("a", 150, "stop"),
        ("b", 100, "waypoints"),
    ]


def test_an_idle_robot_sent_to_a_goal_arrives_within_5_cm_and_3_degrees_inside_the_box() -> None:
    specs = [RobotSpec(id="idle", path="idle", x0=3.0, y0=-2.0, theta0=1.0)]
    missions = [ScriptedMission(at=0.5, robot="idle", goto=Goto(x=-4.0, y=6.0, theta=-2.0))]
    trace = simulate_trace(specs, PARAMS, duration=70.0, missions=missions)
    assert math.hypot(trace.x[-1, 0] + 4.0, trace.y[-1, 0] - 6.0) < 0.05
    assert abs(math.degrees(math.remainder(trace.theta[-1, 0] + 2.0, math.tau))) < 3.0
    assert abs(trace.v[-1, 0]) < 1e-3
    assert np.abs(trace.a).max() <= PARAMS.a_max + 1e-12 and np.abs(trace.beta).max() <= PARAMS.beta_max + 1e-12


def test_a_moving_robot_rerouted_through_waypoints_passes_each_and_stops_at_the_last() -> None:
    specs = [RobotSpec(id="line", path="line")]
    points = [(12.0, 3.0), (18.0, -2.0), (25.0, 0.0)]
    missions = [ScriptedMission(at=10.0, robot="line", waypoints=Waypoints(points=points))]
    trace = simulate_trace(specs, PARAMS, duration=90.0, missions=missions)
    for px, py in points:
        assert np.hypot(trace.x[:, 0] - px, trace.y[:, 0] - py).min() < 0.10
    assert math.hypot(trace.x[-1, 0] - 25.0, trace.y[-1, 0]) < 0.05 and abs(trace.v[-1, 0]) < 1e-3
    assert np.abs(trace.a).max() <= PARAMS.a_max + 1e-12 and np.abs(trace.beta).max() <= PARAMS.beta_max + 1e-12


def test_bad_missions_are_refused_by_reason_and_change_no_reference() -> None:
    """Every kind of bad mission, sent to a planner between its steps: each refused with its reason and
    counted, another shard's robot left to its planner, and every robot's references (the sending one's
    too) the same, bit for bit, as a planner that was sent nothing."""
    fleet = FleetConfig(
        name="bad",
        robots=[
            RobotSpec(id="a", path="idle"),
            RobotSpec(id="b", path="line", y0=5.0, max_speed=1.2),
            RobotSpec(id="c", path="circle", y0=-5.0),
        ],
    )
    sent, quiet = PlannerLogic(fleet, epoch=0.0, robots=["a", "b"]), PlannerLogic(fleet, epoch=0.0, robots=["a", "b"])
    bad = [
        ("nobody", b'{"kind": "stop"}', "unknown_robot"),
        ("a", b"{not json", "malformed"),
        ("a", b'{"kind": "goto", "x": NaN, "y": 0, "theta": 0}', "malformed"),
        ("a", b'{"kind": "goto", "x": 1e12, "y": 0, "theta": 0}', "malformed"),
        ("b", b'{"kind": "waypoints", "points": []}', "malformed"),
        ("b", msgspec.json.encode({"kind": "waypoints", "points": [[0, i] for i in range(1001)]}), "malformed"),
        ("b", b'{"kind": "goto", "x": 1, "y": 2, "theta": 0, "speed": 1.5}', "too_fast"),
        # v from 0 to 0.5 m/s in 1 s: above half the box's a_max.
        (
            "a",
            b'{"kind": "trajectory", "samples": [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0.5, 0], [2, 0.5, 0, 0, 0.5, 0]]}',
            "unplannable",
        ),
    ]
    refused: Counter[str] = Counter()
    for k in range(0, 400):
        if k % 40 == 0:
            robot, payload, reason = bad[(k // 40) % len(bad)]
            pending, refusal = sent.missions.check(robot, payload)
            if pending is not None:  # passes the first checks: refused where it is planned
                refusal, _ = sent.missions.take(pending, k)
            assert refusal is not None and not refusal.accepted and refusal.reason.startswith(reason), refusal
            refused[reason] += 1
            assert sent.missions.check("c", b'{"kind": "stop"}') == (None, None)  # c is another shard's
        got, want = sent.step(k, wire="columns"), quiet.step(k, wire="columns")
        np.testing.assert_array_equal(np.stack(got.values), np.stack(want.values))
    assert sent.missions.health().refused == dict(refused) and sent.missions.health().accepted == 0
