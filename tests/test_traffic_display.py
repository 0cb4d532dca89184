"""Shared space shown (docs/traffic.md): the planner tells each waiting robot's hold on its mission_state
(whom it waits for, its deadlock, the section it waits for, its time slowed); the recording keeps them and
its scene draws them, as the live view does; ``log report`` lists the deadlocks, from when to when, and
each robot's ``traffic_wait_s``, from a real MCAP file."""

from __future__ import annotations

import functools
import io
import json
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader
from traffic_scenarios import crossing, fleet_of, head_on
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.missions import MAX_SECTION_POINTS, MissionStatus, TrafficHold
from zentrack.schemas.topics import MISSION_STATE
from zentrack.services.core.traffic import shared_sections
from zentrack.services.logs.foxglove import Time
from zentrack.services.logs.layout import SCENE_UPDATE, foxglove_schema, paths_topic
from zentrack.services.logs.reader import McapLog
from zentrack.services.logs.traffic_log import recorded_traffic
from zentrack.services.logs.traffic_scene import traffic_entities
from zentrack.services.planner.logic import PlannerLogic
from zentrack.services.recorder.logic import FleetRecording
from zentrack.services.viewer.logic import ViewerLogic

pytestmark = pytest.mark.timeout(60)

AT = 1_700_000_000_000_000_000


@functools.cache
def told_of(scenario: str, mode: str = "reserve") -> tuple[PlannerLogic, list[MissionStatus]]:
    """``told`` of a scenario over 700 steps, run once for the tests that read it (nothing changes it)."""
    return told(fleet_of({"crossing": crossing, "head-on": head_on}[scenario](), mode), 700)


def told(fleet: FleetConfig, steps: int) -> tuple[PlannerLogic, list[MissionStatus]]:
    """The statuses a planner of ``fleet`` puts over ``steps`` real-time steps, and its last ones."""
    planner = PlannerLogic(fleet, epoch=0.0)
    statuses: list[MissionStatus] = []
    for k in range(steps):
        planner.step(k, wire="columns")
        statuses += planner.traffic_statuses()
    return planner, statuses + planner.traffic_statuses(final=True)


def test_the_exits_of_a_shared_section_follow_its_entries() -> None:
    """Two crossing lines of samples: each robot's section runs from its entry to its exit, around the
    crossing."""
    s = np.arange(-8.0, 8.01, 0.5)
    x = np.stack([s, np.zeros_like(s)], axis=1)
    y = np.stack([np.zeros_like(s), s], axis=1)
    found = shared_sections(x, y, np.array([0.5, 0.5]))
    assert len(found.first) == 1
    for entry, leave in ((found.entry_first[0], found.exit_first[0]), (found.entry_second[0], found.exit_second[0])):
        assert s[entry] == pytest.approx(-0.5) and s[leave] == pytest.approx(0.5)


def test_a_head_on_pair_is_told_waiting_then_deadlocked_with_its_section_and_its_wait() -> None:
    planner, statuses = told_of("head-on")
    holds = [(s.robot_id, s.traffic) for s in statuses]
    assert holds[0][1] is not None and holds[0][1].reason.startswith("waiting for")
    dead = [(rid, hold) for rid, hold in holds if hold is not None and hold.deadlock]
    assert {rid for rid, _ in dead} == {"a", "b"}
    for rid, hold in dead:
        other = "b" if rid == "a" else "a"
        assert hold.deadlock == ["a", "b"] and hold.waits_for == other
        assert hold.reason == f"deadlock: waiting for {other}" == planner.traffic_reason(planner.row[rid])
        # The section on its own line, y = 0, from where it is towards the other.
        points = np.array(hold.section)
        assert 2 <= len(points) <= MAX_SECTION_POINTS and np.allclose(points[:, 1], 0.0, atol=1e-9)
        heading = 1.0 if rid == "a" else -1.0
        assert np.all(np.diff(points[:, 0]) * heading > 0)
    # The planner's last statuses: every robot it slowed, with the time it was slowed, as its health says.
    final = {s.robot_id: s for s in statuses[-2:]}
    for rid, status in final.items():
        assert status.traffic_wait_s == pytest.approx(planner.traffic_wait(planner.row[rid])) and status.traffic_wait_s
        assert status.traffic is not None and status.traffic.deadlock == ["a", "b"]
    # A status asked for (a get, a mission's change) carries the hold too.
    asked = planner.with_traffic(planner.missions.status(planner.row["a"], 700))
    assert asked.traffic == final["a"].traffic


def test_a_crossing_robot_is_told_it_waits_then_that_it_goes_on() -> None:
    _, statuses = told_of("crossing")
    b = [s for s in statuses if s.robot_id == "b"]
    assert b[0].traffic is not None and b[0].traffic.reason == "waiting for a" and not b[0].traffic.deadlock
    assert b[1].traffic is None and b[1].seq > b[0].seq  # it goes on
    assert all(s.robot_id == "b" for s in statuses)  # a goes first: never held, never told


def test_traffic_off_tells_nothing() -> None:
    planner, statuses = told(fleet_of(crossing(), "off"), 100)
    assert statuses == [] and planner.told is None
    status = planner.missions.status(0, 10)
    assert planner.with_traffic(status) is status


def record(fleet: FleetConfig, statuses: list[MissionStatus], out: Path) -> bytes:
    """The planner's statuses recorded by the recorder's logic into a real MCAP file."""
    stream = io.BytesIO()
    recording = FleetRecording(stream, fleet, clock="lockstep")
    items = [
        (AT + i, MISSION_STATE.key(fleet.name, s.robot_id), msgspec.json.encode(s)) for i, s in enumerate(statuses)
    ]
    recording.write(items)
    recording.finish()
    out.write_bytes(stream.getvalue())
    return stream.getvalue()


def scene_updates(data: bytes, fleet: str) -> list[dict[str, Any]]:
    return [
        json.loads(m.data) for _, c, m in make_reader(io.BytesIO(data)).iter_messages() if c.topic == paths_topic(fleet)
    ]


def test_the_recording_draws_each_held_robot_and_deletes_it_when_it_goes_on(tmp_path: Path) -> None:
    fleet = fleet_of(crossing())
    _, statuses = told_of("crossing")
    scene = scene_updates(record(fleet, statuses, tmp_path / "crossing.mcap"), fleet.name)
    check = jsonschema.Draft7Validator(json.loads(foxglove_schema(SCENE_UPDATE)))
    for update in scene:
        check.validate(update)
    disc = [e for u in scene for e in u["entities"] if e["id"] == "b/traffic"]
    assert len(disc) == 1 and disc[0]["frame_id"] == "b" and disc[0]["frame_locked"]
    assert disc[0]["cylinders"][0]["size"]["x"] == pytest.approx(2 * 0.3)
    assert disc[0]["texts"][0]["text"] == "waiting for a"
    (section,) = [e for u in scene for e in u["entities"] if e["id"] == "b/traffic_section"]
    xs = [p["x"] for p in section["lines"][0]["points"]]
    assert section["frame_id"] == "world" and np.allclose(xs, 0.0, atol=1e-9)  # along b's own line, x = 0
    deleted = [d["id"] for u in scene for d in u["deletions"]]
    assert deleted.count("b/traffic") == 1 and deleted.count("b/traffic_section") == 1
    assert not any(e["id"].startswith("a/traffic") for u in scene for e in u["entities"])


def test_log_report_lists_the_deadlocks_and_each_robots_wait_from_the_recording(tmp_path: Path) -> None:
    fleet = fleet_of(head_on())
    _, statuses = told_of("head-on")
    file = tmp_path / "head-on.mcap"
    record(fleet, statuses, file)
    with McapLog(file) as log:
        traffic = recorded_traffic(log, dt=fleet.controller.dt)
    first = min(s.seq for s in statuses if s.traffic is not None and s.traffic.deadlock)
    assert [(d.robots, d.resolved) for d in traffic.deadlocks] == [(["a", "b"], False)]
    assert traffic.deadlocks[0].from_s == pytest.approx(first * 0.02)
    assert traffic.deadlocks[0].to_s == pytest.approx(max(s.seq for s in statuses) * 0.02)
    result = CliRunner().invoke(app, ["log", "report", str(file), "--out", str(tmp_path / "report")])
    assert result.exit_code == 0, result.output
    assert f"deadlock: a, b from {first * 0.02:.2f} s" in result.output
    assert "traffic wait s" in result.output
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert metrics["deadlocks"] == [d.as_json() for d in traffic.deadlocks]
    last = {s.robot_id: s.traffic_wait_s for s in statuses[-2:]}  # the planner's last word: its health's
    assert {rid: metrics["robots"][rid]["traffic_wait_s"] for rid in ("a", "b")} == last
    assert "deadlock: a, b" in (tmp_path / "report" / "metrics.md").read_text()


def hold_status(rid: str, seq: int, deadlock: list[str] | None, wait: float = 0.0) -> MissionStatus:
    other = "b" if rid == "a" else "a"
    traffic = None if deadlock is None else TrafficHold(waits_for=other, reason="…", deadlock=deadlock)
    return MissionStatus(robot_id=rid, seq=seq, stamp=seq * 0.02, traffic=traffic, traffic_wait_s=wait)


def test_a_deadlock_ends_when_the_last_of_its_robots_leaves_it(tmp_path: Path) -> None:
    """A new mission takes a out of its deadlock at step 300, and b goes on at 310: resolved at 310."""
    fleet = fleet_of(head_on())
    statuses = [hold_status("a", 100, ["a", "b"], 1.0), hold_status("b", 100, ["a", "b"], 1.5),
                hold_status("a", 300, None, 5.0), hold_status("b", 310, None, 5.5)]  # fmt: skip
    file = tmp_path / "resolved.mcap"
    record(fleet, statuses, file)
    with McapLog(file) as log:
        traffic = recorded_traffic(log, dt=0.02)
    assert [d.as_json() for d in traffic.deadlocks] == [
        {"robots": ["a", "b"], "from_s": 2.0, "to_s": 6.2, "resolved": True}
    ]
    assert traffic.waits == {"a": 5.0, "b": 5.5}


def test_the_live_view_draws_a_held_robot_as_the_recording_does() -> None:
    fleet = fleet_of(crossing())
    _, statuses = told_of("crossing")
    held, going, *_ = (s for s in statuses if s.robot_id == "b")
    logic = ViewerLogic(fleet)
    stamp = Time.of(AT)
    logic.take("mission_state", [held], batched=False, receive_ns=AT)
    (scene,) = [json.loads(p.payload) for p in logic.frame(AT) if p.topic == paths_topic(fleet.name)]
    drawn = {e["id"]: e for e in scene["entities"]}
    for entity in traffic_entities("b", 0.3, held, stamp):
        want = json.loads(msgspec.json.encode(entity))
        assert drawn[entity.id] == {**want, "timestamp": drawn[entity.id]["timestamp"]}
    logic.take("mission_state", [going], batched=False, receive_ns=AT + 1)
    (scene,) = [json.loads(p.payload) for p in logic.frame(AT + 1) if p.topic == paths_topic(fleet.name)]
    assert {d["id"] for d in scene["deletions"]} >= {"b/traffic", "b/traffic_section"}
    assert not any(e["id"].startswith("b/traffic") for e in scene["entities"])
