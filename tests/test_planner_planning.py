"""Missions planned in real time away from the reference loop (planner/planning.py), and the drawing of a
mission's path that its status carries (a route, a trajectory: any kind) for the scene.

The planning thread is driven here with a real Zenoh query (a get on a real queryable of a loopback
session) and a stand-in for the loop's latest step, so what it decides is checked by counts and steps,
never by the clock."""

from __future__ import annotations

import itertools
import logging
import math
import threading
from collections.abc import Callable
from typing import cast

import msgspec
import numpy as np
import pytest
import zenoh
from support import loopback_session

from zentrack.schemas.config import ControllerParams, RobotSpec, RouteSegment
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.schemas.messages import ReferencePosture
from zentrack.schemas.missions import MAX_PATH_POINTS, Goto, MissionReply, MissionStatus, Route
from zentrack.schemas.traffic import TrafficConfig
from zentrack.services.core.mission_plan import DRAWING_SPACING_M, State, plan_mission
from zentrack.services.logs.foxglove import SceneUpdate, Time
from zentrack.services.logs.mission_scene import mission_entity, reached
from zentrack.services.planner.logic import PlannerLogic
from zentrack.services.planner.planning import ATTEMPTS, MissionPlanner, ahead_for, steps_ahead
from zentrack.services.planner.replies import Answers, Replier
from zentrack.services.viewer.logic import CUT_POINTS, ViewerLogic

KEY = "test/planning/r0/mission"


def test_a_mission_takes_effect_a_few_steps_ahead_and_more_when_plans_are_slow() -> None:
    assert steps_ahead(0.02) == 3 and steps_ahead(0.05) == 2 and steps_ahead(0.001) == 60
    assert ahead_for([], 0.02) == 3
    assert ahead_for([0.004, 0.01], 0.02) == 3  # plans well inside the lead: the lead
    assert ahead_for([0.004, 0.2], 0.02) == 21  # a plan of 0.2 s: twice that, in steps, and one more


def _planned(
    logic: PlannerLogic, computed: Callable[[], int], mission: Goto
) -> tuple[MissionReply, list[MissionStatus], MissionPlanner]:
    """Send ``mission`` for r0 through a real get, planned by a MissionPlanner whose loop is at
    ``computed()``; its reply and the statuses it published."""
    published: list[MissionStatus] = []
    lock = threading.Lock()
    with loopback_session() as session:

        def answer(query: zenoh.Query, reply: MissionReply) -> None:
            query.reply(query.key_expr, msgspec.json.encode(reply))
            query.drop()  # type: ignore[no-untyped-call]  # its final response: the get ends

        replier = Replier(None, answer, published.extend, lambda: None)
        planner = MissionPlanner(logic.missions, lock, computed, logic.dt, replier, journaled=False)

        def on_query(query: zenoh.Query) -> None:
            pending, refusal = logic.missions.check("r0", query.payload.to_bytes() if query.payload else b"")
            assert pending is not None, refusal
            pending.handle = query
            planner.put(pending)

        queryable = session.declare_queryable(KEY, on_query)
        try:
            replies = list(session.get(KEY, payload=msgspec.json.encode(mission), timeout=10.0))
        finally:
            planner.close()
            replier.close()
            queryable.undeclare()
    (reply,) = [msgspec.json.decode(r.ok.payload.to_bytes(), type=MissionReply) for r in replies if r.ok]
    return reply, published, planner


@pytest.mark.timeout(30)
def test_a_mission_is_planned_from_a_step_the_loop_has_not_reached_and_the_reference_stays_continuous() -> None:
    fleet = generated_fleet(robots=2, path="line", name="planning")
    logic, before = PlannerLogic(fleet, epoch=0.0), PlannerLogic(fleet, epoch=0.0)
    logic.step(500, wire="columns")
    reply, published, planner = _planned(logic, lambda: logic.last_step, Goto(x=3.0, y=4.0, theta=1.0))
    assert reply.accepted and reply.step == 500 + steps_ahead(logic.dt) and planner.replanned == 0
    (status,) = published
    assert status.state == "active" and status.seq == status.start_step == reply.step
    assert 2 <= len(status.path) <= MAX_PATH_POINTS
    # Up to the mission's step the reference is the line's, from it on the plan's, which starts there.
    for k in range(500, reply.step):
        assert logic.paths.state(0, k * logic.dt) == before.paths.state(0, k * logic.dt)
    first = np.array(logic.paths.state(0, reply.step * logic.dt))
    line = np.array(before.paths.state(0, reply.step * logic.dt))
    params = fleet.controller
    assert np.allclose(first[:3], line[:3], atol=1e-12)  # the posture is where the line's reference is
    assert abs(first[3] - line[3]) <= 0.5 * params.a_max * params.dt + 1e-12  # its velocities step inside half
    assert abs(first[4] - line[4]) <= 0.5 * params.beta_max * params.dt + 1e-12  # the box
    assert status.path[0] == pytest.approx(tuple(first[:2]), abs=1e-3)
    assert status.path[-1] == pytest.approx((3.0, 4.0), abs=1e-3)


@pytest.mark.timeout(30)
def test_a_plan_the_loop_overtook_is_made_again_later_and_refused_after_its_attempts() -> None:
    # Idle robots: a plan from any step is the same short goto (the loop's steps do not lengthen it).
    fleet = FleetConfig(
        name="planning",
        robots=[RobotSpec(id=f"r{i}", path="idle", y0=5.0 * i) for i in range(2)],
        traffic=TrafficConfig(mode="off"),
    )  # no traffic clock to run to the millionth step
    logic = PlannerLogic(fleet, epoch=0.0)
    asked: list[int] = []

    def racing() -> int:  # a loop a million steps further each time it is looked at: never caught up
        asked.append(len(asked))
        return 1_000_000 * len(asked)

    reply, published, planner = _planned(logic, racing, Goto(x=3.0, y=4.0, theta=1.0))
    assert not reply.accepted and reply.reason.startswith("unplannable: planning fell behind")
    assert planner.replanned == ATTEMPTS and published == [] and logic.missions.refused["unplannable"] == 1
    assert 0 not in logic.missions.book.records  # nothing was installed


def test_a_status_draws_any_kind_of_mission_path_evenly_and_within_bounds() -> None:
    params = ControllerParams()
    start = State(0.0, 0.0, 0.0, 0.5, 0.0)
    route = Route(pieces=[RouteSegment(line=4.0), RouteSegment(arc=180.0, radius=2.0), RouteSegment(line=4.0)])
    plan = plan_mission(route, start, 0.0, params, 0.5)
    drawing = plan.drawing(MAX_PATH_POINTS)
    assert len(drawing) == MAX_PATH_POINTS
    steps = np.hypot(*np.diff(np.array(drawing), axis=0).T)
    # Evenly spaced along the path (the chords of the arc a hair shorter than the path between them).
    assert steps.max() <= plan.length / (MAX_PATH_POINTS - 1) + 2e-3 and steps.min() > 0.8 * steps.max()
    assert drawing[0] == (0.0, 0.0) and drawing[-1] == pytest.approx((plan.end.x, plan.end.y), abs=1e-3)
    assert max(y for _, y in drawing) == pytest.approx(4.0, abs=0.05)  # the half turn of radius 2, drawn round
    short = plan_mission(Goto(x=0.2, y=0.0, theta=0.0), State(0.0, 0.0, 0.0, 0.0, 0.0), 0.0, params, 0.5)
    assert len(short.drawing(MAX_PATH_POINTS)) == math.ceil(short.length / DRAWING_SPACING_M) + 1
    at_goal = plan_mission(Goto(x=0.0, y=0.0, theta=0.0), State(0.0, 0.0, 0.0, 0.0, 0.0), 0.0, params, 0.5)
    assert at_goal.drawing(MAX_PATH_POINTS) == []


def test_the_live_view_draws_what_is_left_of_an_active_missions_path() -> None:
    fleet = generated_fleet(robots=1, path="line", name="drawn")
    rid = fleet.robots[0].id
    route = Route(pieces=[RouteSegment(line=6.0), RouteSegment(arc=90.0, radius=2.0)])
    plan = plan_mission(route, State(0.0, 0.0, 0.0, 0.5, 0.0), 0.0, ControllerParams(), 0.5)
    path = plan.drawing(MAX_PATH_POINTS)
    status = MissionStatus(robot_id=rid, seq=1, stamp=0.0, mission="m1", kind="route", state="active", spec=route,
                           path=path)  # fmt: skip
    whole = mission_entity(rid, (1.0, 0.0, 0.0), status, Time(0, 0))
    assert whole is not None and [(p.x, p.y) for p in whole.lines[0].points] == path
    assert (whole.arrows[0].pose.position.x, whole.arrows[0].pose.position.y) == path[-1]

    logic = ViewerLogic(fleet)
    logic.take("mission_state", [status], batched=False, receive_ns=0)
    drawn: list[list[tuple[float, float]]] = []

    def frames(first: int, last: int) -> None:
        for frame in range(first, last):
            for publication in logic.frame(frame):
                if publication.topic.endswith("/paths"):
                    update = msgspec.json.decode(publication.payload, type=SceneUpdate)
                    drawn.extend([(p.x, p.y) for p in e.lines[0].points] for e in update.entities
                                 if e.id == f"{rid}/mission")  # fmt: skip

    frames(0, 1)
    assert drawn == [path]  # no reference yet: drawn whole
    x, y = path[40]
    logic.take("reference", [ReferencePosture(robot_id=rid, seq=10, stamp=0.2, x=x, y=y, theta=0.0, v=0.5,
                                              omega=0.0)], batched=False, receive_ns=0)  # fmt: skip
    frames(1, 4 * logic.spacing + 1)
    # Cut forward a window of points at a time, to within CUT_POINTS of where the reference is.
    cut = len(path) - len(drawn[-1])
    assert 40 - CUT_POINTS < cut <= 40 and drawn[-1] == path[cut:]
    assert all(len(a) > len(b) for a, b in itertools.pairwise(drawn))
    assert reached(path, 0, x, y) == 19 and reached(path, 30, x, y) == 40 and reached(path, 45, x, y) == 45


def test_mission_answers_are_logged_a_few_robots_at_a_time_then_counted(caplog: pytest.LogCaptureFixture) -> None:
    """100 missions a second would be 100 log lines a second: the first few of a kind are told robot by
    robot, the rest of the interval in one line with the count (the journal and mission states keep all)."""
    answered: list[str] = []
    replier = Replier(None, lambda _query, reply: answered.append(reply.robot), lambda _statuses: None, lambda: None)
    answers = Answers(7)
    for i in range(40):
        reply = MissionReply(robot=f"r{i}", accepted=True, mission=f"m{i}", kind="goto", step=7)
        answers.replies.append((cast(zenoh.Query, None), reply))
    refused = MissionReply(robot="r99", accepted=False, kind="goto", reason="unplannable: too short")
    answers.replies.append((cast(zenoh.Query, None), refused))
    with caplog.at_level(logging.INFO, logger="zentrack.planner"):
        replier.put(answers)
        replier.close()
    lines = [r.getMessage() for r in caplog.records]
    assert len(answered) == 41
    assert [line for line in lines if "accepted" in line] == [
        *(f"robot r{i}: goto mission accepted" for i in range(5)),
        "35 robots: goto mission accepted (r5, r6, r7, r8, r9 and 30 more)",
    ]
    assert [line for line in lines if "refused" in line] == ["robot r99: mission refused (unplannable)"]
