"""The planner's mission journal (services/planner/journal.py): what a restarted planner gives again.

* A planner given missions, then a new planner restored from the journal the first one wrote, publishes
  the same references from the restart's step on, bit for bit, and names its next mission after the last.
* A line the kill cut short is left out; a journal of another run is refused with what differs; a line
  that is no journal line is refused with its file:line.
"""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from zentrack.schemas.config import RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.missions import Goto, JournalHeader, Waypoints
from zentrack.schemas.traffic import TrafficConfig
from zentrack.services.planner.journal import Journal, read_journal
from zentrack.services.planner.logic import PlannerLogic

HEADER = JournalHeader(fleet="j", planner="planner", clock="real-time", epoch=1000.0)
FLEET = FleetConfig(
    name="j",
    robots=[RobotSpec(id="a", path="idle"), RobotSpec(id="b", path="line", y0=5.0), RobotSpec(id="c", path="idle")],
    traffic=TrafficConfig(mode="off"),  # a and c rest on one spot: the journal is tested, not shared space
)


def give(logic: PlannerLogic, journal: Journal, robot: str, mission: object, step: int) -> str:
    pending, refusal = logic.missions.check(robot, msgspec.json.encode(mission))
    assert pending is not None and refusal is None
    reply, _ = logic.missions.take(pending, step)
    assert reply.accepted, reply
    journal.add(logic.missions.entry_of(reply))
    journal.sync()
    return reply.mission


def references(logic: PlannerLogic, steps: range) -> np.ndarray:
    return np.stack([np.stack(logic.step(k, wire="columns").values) for k in steps])


def test_a_restarted_planner_publishes_the_references_the_lost_one_had_planned(tmp_path: Path) -> None:
    path = tmp_path / "planner.missions.jsonl"
    first = PlannerLogic(FLEET, epoch=1000.0)
    journal = Journal.open(path, HEADER)
    ids = [
        give(first, journal, "a", Goto(x=4.0, y=3.0, theta=1.0, speed=0.5), 10),
        give(first, journal, "b", Waypoints(points=[(3.0, 6.0), (6.0, 4.0)]), 40),
        give(first, journal, "a", Goto(x=-2.0, y=1.0, theta=3.0), 200),  # replaces the first, mid-way
        give(first, journal, "a", Goto(x=0.0, y=0.0, theta=0.0, append=True), 210),  # queued behind it
    ]
    journal.close()
    assert ids == ["m1", "m2", "m3", "m4"]

    restart = 300
    second = PlannerLogic(FLEET, epoch=1000.0)
    reopened = Journal.open(path, HEADER)
    restored = second.missions.restore(reopened.entries, from_step=restart)
    # Robot a's first goto was over by the restart: only what is in effect from it on is planned again.
    assert [r.id for r in restored] == ["m3", "m4", "m2"]
    np.testing.assert_array_equal(
        references(second, range(restart, 2500, 7)), references(first, range(restart, 2500, 7))
    )
    for k in (restart, 2500, 20_000):
        assert second.missions.status(0, k) == first.missions.status(0, k)
    assert second.missions.status(0, 20_000).state == "done"
    # The next mission is named after the journal's last, and the journal goes on where it stopped.
    assert give(second, reopened, "c", Goto(x=1.0, y=1.0, theta=0.0), 400) == "m5"
    reopened.close()
    assert [e.id for e in read_journal(path, HEADER)] == ["m1", "m2", "m3", "m4", "m5"]
    assert second.missions.health().restored == 3


def test_lockstep_restores_every_mission_in_order(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    header = msgspec.structs.replace(HEADER, clock="lockstep", epoch=0.0)
    first, journal = PlannerLogic(FLEET, epoch=0.0), Journal.open(path, header)
    give(first, journal, "a", Goto(x=4.0, y=3.0, theta=1.0), 10)
    give(first, journal, "a", Goto(x=1.0, y=-3.0, theta=0.0), 100)
    journal.close()
    second = PlannerLogic(FLEET, epoch=0.0)
    assert len(second.missions.restore(read_journal(path, header), from_step=None)) == 2
    np.testing.assert_array_equal(references(second, range(0, 1500, 3)), references(first, range(0, 1500, 3)))


def test_a_line_cut_short_is_left_out_and_the_rest_is_kept(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "j.jsonl"
    logic, journal = PlannerLogic(FLEET, epoch=1000.0), Journal.open(path, HEADER)
    give(logic, journal, "a", Goto(x=1.0, y=1.0, theta=0.0), 5)
    journal.close()
    with path.open("ab") as handle:
        handle.write(b'{"type":"mission","robot":"a","id":"m2","giv')  # the kill, mid-write
    assert [e.id for e in read_journal(path, HEADER)] == ["m1"]
    assert "cut short" in caplog.text


@pytest.mark.parametrize(
    ("other", "words"),
    [
        (msgspec.structs.replace(HEADER, epoch=2000.0), "epoch 2000.0"),
        (msgspec.structs.replace(HEADER, planner="planner-1"), "planner 'planner-1'"),
        (msgspec.structs.replace(HEADER, fleet="other"), "fleet 'other'"),
    ],
)
def test_a_journal_of_another_run_is_refused_with_what_differs(
    tmp_path: Path, other: JournalHeader, words: str
) -> None:
    path = tmp_path / "j.jsonl"
    Journal.open(path, other).close()
    with pytest.raises(ConfigError, match=words) as error:
        Journal.open(path, HEADER)
    assert "remove it" in str(error.value)


def test_a_line_that_is_no_journal_line_is_refused_with_its_place(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    Journal.open(path, HEADER).close()
    with path.open("ab") as handle:
        handle.write(b'{"type":"mission","robot":"a"}\n')
    with pytest.raises(ConfigError, match=r"j\.jsonl:2: not a mission journal line"):
        read_journal(path, HEADER)
