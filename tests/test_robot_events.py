"""Per-robot events in a readable log: one line for a mass event, a line each for a few robots, a bounded rate."""

from __future__ import annotations

import logging

import pytest

from zentrack.services.runtime.robot_events import SHOWN, RobotEvents


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def told(caplog: pytest.LogCaptureFixture) -> tuple[RobotEvents, Clock, pytest.LogCaptureFixture]:
    caplog.set_level(logging.INFO, logger="test.events")
    clock = Clock()
    return RobotEvents(logging.getLogger("test.events"), interval=1.0, clock=clock), clock, caplog


def lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [record.getMessage() for record in caplog.records]


def test_a_mass_event_is_one_line_with_the_count_and_the_first_ids(
    told: tuple[RobotEvents, Clock, pytest.LogCaptureFixture],
) -> None:
    events, _, caplog = told
    events.tell(logging.WARNING, "left: no odometry for 0.50 s", [f"r{i}" for i in range(9998)])
    assert lines(caplog) == ["9,998 robots left: no odometry for 0.50 s (r0, r1, r2, r3, r4 and 9,993 more)"]
    assert caplog.records[0].levelno == logging.WARNING


def test_a_few_robots_keep_a_line_each_told_at_once(told: tuple[RobotEvents, Clock, pytest.LogCaptureFixture]) -> None:
    events, _, caplog = told
    events.tell(logging.INFO, "joined", ["outside"])
    events.tell(logging.INFO, "joined", ["late", "quitter"])
    events.tell(logging.WARNING, ": reference stale or missing, braking", ["r1"])
    assert lines(caplog) == ["robot outside joined", "robot late joined", "robot quitter joined",
                             "robot r1: reference stale or missing, braking"]  # fmt: skip


def test_robots_past_the_budget_wait_for_one_line_at_the_intervals_end(
    told: tuple[RobotEvents, Clock, pytest.LogCaptureFixture],
) -> None:
    events, clock, caplog = told
    for i in range(256):  # one robot a pass at 64 Hz (exact in binary), for 4 s: at most SHOWN + 1 lines a second
        events.tell(logging.WARNING, ": tracking -> braking", [f"r{i}"])
        events.flush(due_only=True)
        clock.now += 1 / 64
    events.flush()
    messages = lines(caplog)
    assert messages[:SHOWN] == [f"robot r{i}: tracking -> braking" for i in range(SHOWN)]
    assert messages[SHOWN] == "59 robots: tracking -> braking (r5, r6, r7, r8, r9 and 54 more)"
    assert len(messages) <= 4 * (SHOWN + 1) + 1
    # Every robot is counted once, in order: the ones told by name and the counts of the held lines.
    counted = sum(int(m.split()[0].replace(",", "")) if m[0].isdigit() else 1 for m in messages)
    assert counted == 256


def test_each_kind_has_its_own_budget(told: tuple[RobotEvents, Clock, pytest.LogCaptureFixture]) -> None:
    events, _, caplog = told
    events.tell(logging.INFO, "joined", [f"r{i}" for i in range(10)])
    events.tell(logging.WARNING, ": waiting -> braking (no valid command for 0.5 s)", ["r3"])
    events.tell(logging.INFO, "joined", ["r10"])  # over the budget: held
    assert lines(caplog) == ["10 robots joined (r0, r1, r2, r3, r4 and 5 more)",
                             "robot r3: waiting -> braking (no valid command for 0.5 s)"]  # fmt: skip
    events.flush()
    assert lines(caplog)[-1] == "robot r10 joined"


def test_nothing_held_is_lost_at_the_end(told: tuple[RobotEvents, Clock, pytest.LogCaptureFixture]) -> None:
    events, _, caplog = told
    events.tell(logging.INFO, "joined", [f"r{i}" for i in range(6)])
    events.tell(logging.INFO, "joined", [f"s{i}" for i in range(7)])
    events.flush(due_only=True)  # its interval is not over: still held
    assert len(lines(caplog)) == 1
    events.flush()
    assert lines(caplog)[-1] == "7 robots joined (s0, s1, s2, s3, s4 and 2 more)"


def test_held_robots_are_told_once_their_interval_is_over_without_another_event(
    told: tuple[RobotEvents, Clock, pytest.LogCaptureFixture],
) -> None:
    events, clock, caplog = told
    events.tell(logging.WARNING, "left: no odometry for 0.50 s", [f"r{i}" for i in range(6)])
    events.tell(logging.WARNING, "left: no odometry for 0.50 s", ["r6"])
    clock.now += 0.5
    events.flush(due_only=True)
    assert len(lines(caplog)) == 1
    clock.now += 0.5
    events.flush(due_only=True)
    assert lines(caplog)[-1] == "robot r6 left: no odometry for 0.50 s"
