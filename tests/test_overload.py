"""Overload degrades, it does not collapse (docs/reliability.md, *Overload*), in the logic, with no session.

* ``pacing``: of the batches queued during a pass each sender's newest is kept, in order, and the older
  ones counted; a late periodic loop skips the periods that are over; the pace says what it kept;
* the controller fed more odometry than it can answer answers the newest step and counts the others;
* the closed loop of the planner's, the controller's and the robot-sim's logic on a simulated clock whose
  passes take 2.5 periods for a while: every robot keeps being commanded and tracked, within the box,
  the periods skipped are counted, and it all recovers once the passes are short again; without the
  robot-sim's skipping, the same overload is the collapse the issue measured (stale odometry, every robot
  gone);
* a recorder stopped with a backlog records it for at most its drain time, then finishes its file; one
  starved of CPU keeps the newest payloads up to its bound and counts the oldest it dropped.

No wall-clock timing: the clocks are the test's numbers; the assertions are counts and order.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh
from log_helpers import assert_valid_mcap, traffic
from support import batch_step

from zentrack.cli.fleet import pace_cells
from zentrack.schemas.columnar import COMMAND_COLUMNS, REFERENCE_COLUMNS, ColumnarKind, join_ids
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.health import Pacing
from zentrack.schemas.messages import Odometry, ReferencePosture, RobotStatus
from zentrack.schemas.topics import ODOMETRY, REFERENCE
from zentrack.services.controller.logic import ControllerLogic
from zentrack.services.fleet.launcher import pace_words
from zentrack.services.planner.logic import PlannerLogic
from zentrack.services.recorder.node import CLOSE_DRAIN_S, Recorder
from zentrack.services.robot_sim.logic import CATCH_UP_S, RobotSimLogic
from zentrack.services.robot_sim.statuses import StatusOutbox, statuses_per_tick
from zentrack.services.runtime.counters import Counters
from zentrack.services.runtime.fleet_step import COLUMNS, FleetStep, vias
from zentrack.services.runtime.pacing import BoundedQueue, Pace, newest_batches, periods_behind

EPOCH = 1.7e9
DT = 0.02


def odometry_batch(seq: int, robots: int = 3, sender: str = "robot-sim") -> FleetStep:
    messages = [
        Odometry(robot_id=f"r{i}", seq=seq, stamp=EPOCH + seq * DT, x=0.0, y=5.0 * i, theta=0.0, v=0.0, omega=0.0)
        for i in range(robots)
    ]
    return batch_step(messages, sender)


def reference_batch(seq: int, robots: int = 3, sender: str = "planner") -> FleetStep:
    messages = [
        ReferencePosture(
            robot_id=f"r{i}", seq=seq, stamp=EPOCH + seq * DT, x=0.0, y=5.0 * i, theta=0.0, v=0.0, omega=0.0
        )
        for i in range(robots)
    ]
    return batch_step(messages, sender)


# -- pacing --------------------------------------------------------------------------------------------------


def test_newest_batches_keeps_each_senders_newest_of_a_kind_in_order_and_counts_the_rest() -> None:
    own = Odometry(robot_id="visitor", seq=3, stamp=EPOCH, x=0.0, y=0.0, theta=0.0, v=0.0, omega=0.0)
    entries = [
        (ODOMETRY, odometry_batch(1)),
        (REFERENCE, reference_batch(2)),
        (ODOMETRY, odometry_batch(1, sender="robot-sim-1")),
        (ODOMETRY, own),  # a robot's own message: the logic keeps each robot's newest
        (ODOMETRY, odometry_batch(2)),
        (REFERENCE, reference_batch(3)),
        (ODOMETRY, odometry_batch(3)),
    ]
    kept, dropped = newest_batches(entries)
    shown = [(getattr(m, "sender", "own key"), int(m.seq[0]) if isinstance(m, FleetStep) else m.seq) for _, m in kept]
    assert shown == [("robot-sim-1", 1), ("own key", 3), ("planner", 3), ("robot-sim", 3)]
    assert [(s.kind.kind, s.sender, int(s.seq[0])) for s in dropped] == [
        ("odom", "robot-sim", 1), ("reference", "planner", 2), ("odom", "robot-sim", 2),
    ]  # fmt: skip
    assert newest_batches(kept) == (kept, [])  # nothing superseded: the entries as they are
    # The controller's: odometry only. Every reference batch stays (a dropped one would pair a later
    # odometry with an older reference, and log check, which replays them all, could not follow).
    kept, dropped = newest_batches(entries, kinds=("odom",))
    shown = [(getattr(m, "sender", "own key"), int(m.seq[0]) if isinstance(m, FleetStep) else m.seq) for _, m in kept]
    assert shown == [("planner", 2), ("robot-sim-1", 1), ("own key", 3), ("planner", 3), ("robot-sim", 3)]
    assert [(s.kind.kind, int(s.seq[0])) for s in dropped] == [("odom", 1), ("odom", 2)]


def test_a_late_periodic_loop_skips_only_the_periods_that_are_over() -> None:
    assert periods_behind(10.0, 9.99, DT) == 0  # early
    assert periods_behind(10.0, 10.0 + 0.5 * DT, DT) == 0  # late within its period: nothing skipped
    assert periods_behind(10.0, 10.0 + 1.5 * DT, DT) == 1
    assert periods_behind(10.0, 10.0 + 25.2 * DT, DT) == 25


def test_the_pace_says_the_rate_kept_the_periods_dropped_and_that_it_recovered() -> None:
    pace = Pace(50.0, window_s=1.0)
    t = 0.0
    for _ in range(50):  # one second on time
        t += DT
        pace.ran(t)
    assert pace.pacing(t).effective_hz == pytest.approx(50.0, abs=1.0)
    assert not pace.pacing(t).overloaded
    for i in range(20):  # one second of passes 2.5 periods long, each skipping 1 or 2 periods
        t += 2.5 * DT
        pace.ran(t, dropped=1 if i % 2 else 2)
    overloaded = pace.pacing(t)
    assert overloaded.overloaded and overloaded.dropped == overloaded.dropped_recent == 30
    assert overloaded.effective_hz == pytest.approx(20.0, abs=1.0)
    for _ in range(60):  # the load goes
        t += DT
        pace.ran(t)
    recovered = pace.pacing(t)
    assert not recovered.overloaded and recovered.dropped == 30 and recovered.dropped_recent == 0
    assert recovered.effective_hz == pytest.approx(50.0, abs=1.0)
    assert pace.pacing(t + 5.0).effective_hz == 0.0  # a loop that stopped passing


# -- the controller fed faster than it answers -----------------------------------------------------------------


def test_the_controller_fed_steps_faster_than_it_answers_answers_the_newest_and_counts_the_others() -> None:
    logic = ControllerLogic(generated_fleet(robots=3, path="line", name="t"), clock="real-time")
    answered: list[int] = []
    seq = 0
    for queued in (1, 4, 2, 7, 1):  # batches that came while the last pass ran, each with the planner's
        entries = []
        for _ in range(queued):
            seq += 1
            entries += [(REFERENCE, reference_batch(seq)), (ODOMETRY, odometry_batch(seq))]
        kept, dropped = newest_batches(entries)
        wall = EPOCH + seq * DT + 0.001
        logic.receive([m for _, m in kept], wall=wall, now=wall, dropped=dropped)
        answers = logic.compute(now=wall)
        assert len(answers) == 3 and set(answers.seq.tolist()) == {seq}  # every robot, the newest step
        answered.append(seq)
    assert answered == [1, 5, 7, 14, 15]  # in order, none twice
    assert logic.superseded == 3 * (3 + 1 + 6)  # every robot of every batch left out
    assert logic.pace.dropped == 10
    assert logic.counters.snapshot()["rejected"] == {}  # nothing refused, nothing stale


def test_a_whole_pass_refused_is_counted_at_once_per_robot() -> None:
    counters = Counters()
    logic = ControllerLogic(generated_fleet(robots=3, path="line", name="t"), clock="real-time", counters=counters)
    logic.receive([odometry_batch(1)], wall=EPOCH + 30.0, now=0.0)  # stamped 30 s ago
    assert counters.snapshot()["rejected"] == {"stale": 3}


# -- the closed loop under overload ----------------------------------------------------------------------------


@dataclass
class Loop:
    """The planner's, controller's and robot-sim's logic closed on a simulated clock: each robot-sim tick
    wakes at ``wall`` (late when the last pass was long), takes the commands, publishes its odometry, which
    the controller answers (with the planner's references of the present step) in the same instant."""

    robots: int
    skip: bool = True
    fleet: object = None
    wall: float = EPOCH + DT  # the first tick: step 1's period
    published: list[tuple[int, float, float]] = field(default_factory=list)  # (seq, stamp, wake time)
    errors: list[float] = field(default_factory=list)  # the fleet's largest distance to its reference, per tick
    speeds: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        fleet = generated_fleet(robots=self.robots, path="line", name="t")
        self.planner = PlannerLogic(fleet, epoch=EPOCH)
        self.controller = ControllerLogic(fleet, clock="real-time")
        self.sim = RobotSimLogic(fleet, clock="real-time", counters=Counters(), epoch=EPOCH, started=EPOCH)
        self.sim.start_real_time(EPOCH, EPOCH)
        self.commands: list[FleetStep] = []
        self.ids = tuple(r.id for r in fleet.robots)
        self.a_max, self.beta_max = fleet.controller.a_max, fleet.controller.beta_max

    def step(
        self, kind: ColumnarKind, sender: str, rows: np.ndarray, seq: np.ndarray, values: tuple[np.ndarray, ...]
    ) -> FleetStep:
        """The messages of ``kind`` of the robots ``rows`` as the columnar batch ``sender`` puts, decoded."""
        ids = tuple(self.ids[row] for row in rows.tolist())
        return FleetStep(kind, sender, ids, join_ids(ids), seq, values, vias(COLUMNS, len(ids)))

    def tick(self, pass_periods: float) -> None:
        """One tick of the robot-sim; its pass (and so the whole loop's) takes ``pass_periods`` periods."""
        sim = self.sim
        sim.take_commands(self.commands, self.wall)
        sim.count_period()
        if self.skip:
            sim.catch_up(self.wall, self.wall)
        sim.advance(self.wall)
        odometry = sim.odometry_columns(self.wall, "robot-sim")
        seq = int(odometry.seq[0])
        self.published.append((seq, float(odometry.stamp[0]), self.wall))
        references = self.planner.step(seq, wire="columns")
        values = (references.stamp, *references.values)
        reference = self.step(REFERENCE_COLUMNS, "planner", references.rows, references.seq, values)
        self.controller.receive([reference, odometry], wall=self.wall, now=self.wall)
        answers = self.controller.compute(now=self.wall)
        values = (answers.stamp, answers.linear_accel, answers.angular_accel)
        self.commands = [self.step(COMMAND_COLUMNS, "controller", answers.rows, answers.seq, values)]
        self.controller.expire(now=self.wall)
        x, y = odometry.column("x"), odometry.column("y")
        self.errors.append(float(np.hypot(x - references.values[0], y - references.values[1]).max()))
        self.speeds.append(odometry.column("v").copy())
        # The next tick wakes at its period's start, or when this pass ends if that is later.
        self.wall = max(EPOCH + (sim.k + 1) * DT, self.wall + pass_periods * DT)


def run_loop(loop: Loop, *, settle: int, overload: int, recover: int) -> tuple[int, int]:
    """``settle`` ticks on time, ``overload`` ticks whose pass takes 2.5 periods, ``recover`` on time again;
    returns where the overload began and ended in ``loop.published``."""
    for _ in range(settle):
        loop.tick(0.3)
    start = len(loop.published)
    for _ in range(overload):
        loop.tick(2.5)
    end = len(loop.published)
    for _ in range(recover):
        loop.tick(0.3)
    return start, end


def test_overloaded_loop_keeps_tracking_the_newest_step_within_the_box_and_recovers() -> None:
    loop = Loop(robots=5)
    start, end = run_loop(loop, settle=250, overload=100, recover=150)
    seqs = [seq for seq, _, _ in loop.published]
    assert seqs == sorted(set(seqs))  # each step published once, in order
    # Every published odometry is of the present period: stamped within a period of its tick's wake-up.
    assert all(wake - DT - 1e-6 <= stamp <= wake + 1e-6 for _, stamp, wake in loop.published)
    skipped = np.diff(seqs) - 1
    assert skipped[: start - 1].sum() == 0 and skipped[end:].sum() == 0  # on time: no period skipped
    assert skipped[start - 1 : end].sum() == loop.sim.periods.dropped > 100  # 1 or 2 a tick while overloaded
    performance = loop.sim.performance()
    assert performance.dropped_periods == loop.sim.periods.dropped
    # The controller answered every robot at every tick: nothing stale, nobody left, nobody braked.
    assert loop.controller.counters.snapshot()["rejected"] == {}
    assert loop.controller.table.active.all() and not loop.controller.table.braking.any()
    assert performance.braking_periods == 0
    assert loop.controller.table.commands.min() == len(seqs)
    # Tracked at the lower rate: the error stays small through the overload and is gone after it.
    assert max(loop.errors[start:end]) < 0.02
    assert loop.errors[-1] < 0.01
    # Within the box: between two published steps the speed changes by at most a_max per second.
    seqs_and_speeds = list(zip(seqs, loop.speeds, strict=True))
    for (seq0, v0), (seq1, v1) in pairwise(seqs_and_speeds):
        assert np.all(np.abs(v1 - v0) <= loop.a_max * (seq1 - seq0) * DT + 1e-9)
    pace = loop.sim.pace.pacing(loop.wall)
    assert not pace.overloaded and pace.dropped == loop.sim.periods.dropped


def test_without_skipping_periods_the_same_overload_is_the_collapse() -> None:
    loop = Loop(robots=5, skip=False)
    start, end = run_loop(loop, settle=250, overload=100, recover=50)
    # Each late tick stamps its odometry a period after the last one: 1.5 periods further behind every tick,
    # until the controller, judging stamps by its clock, refuses every robot's as stale and forgets them all.
    lag = [wake - stamp for _, stamp, wake in loop.published]
    assert lag[end - 1] > 2.0  # far beyond the controller's odometry timeout (0.5 s)
    rejected = loop.controller.counters.snapshot()["rejected"]
    assert rejected["stale"] >= 5 * (end - start) // 2
    assert not loop.controller.table.active.any()  # every robot "left: no odometry for 0.50 s"
    assert loop.sim.performance().braking_periods > 0  # and the robot-sim braked them


def test_a_tick_later_than_the_catch_up_bound_moves_the_robots_through_that_bound_only() -> None:
    fleet = generated_fleet(robots=2, path="line", name="t")
    sim = RobotSimLogic(fleet, clock="real-time", counters=Counters(), epoch=EPOCH, started=EPOCH)
    sim.start_real_time(EPOCH, EPOCH)
    behind = round((CATCH_UP_S + 3.0) / DT)
    wake = EPOCH + (behind + 1) * DT + 0.001
    changes = sim.catch_up(wake, wake)
    # Uncommanded for longer than the watchdog allows, every robot braked to rest in the skipped periods:
    # each change is said, in order (the once-a-second statuses of those periods are not).
    said = [(i, status.state) for i, status in changes]
    assert said == [(0, "braking"), (1, "braking"), (0, "stopped"), (1, "stopped")]
    sim.advance(wake)
    assert sim.k == behind + 1 and sim.stamp(sim.k) <= wake < sim.stamp(sim.k + 1)
    assert sim.periods.dropped == behind and sim.periods.waiting == 2 * behind  # no command ever came
    assert sim.pace.pacing(wake).dropped_recent == behind


# -- what the fleet says -----------------------------------------------------------------------------------------


def test_the_live_line_and_fleet_status_say_the_overload() -> None:
    assert pace_words(49.8, 50.0) == "commands 49.8 Hz of 50"
    assert pace_words(21.4, 50.0) == "commands 21.4 Hz of 50, overloaded"  # below 90 % of the rate
    on_time = Pacing(rate_hz=20.0, effective_hz=20.0, window_s=2.0, dropped=0, dropped_recent=0, overloaded=False)
    assert pace_cells(on_time) == ("20.0 of 20", "0")
    busy = msgspec.structs.replace(on_time, effective_hz=12.5, dropped=1204, dropped_recent=38, overloaded=True)
    assert pace_cells(busy) == ("12.5 of 20", "1,204 (38 in the last 2 s, overloaded)")
    assert pace_cells(msgspec.structs.replace(busy, dropped_recent=0, overloaded=False)) == ("12.5 of 20", "1,204")
    assert pace_cells(None) == ("-", "-")  # lockstep, or an observer


# -- stopping at any load ------------------------------------------------------------------------------------------


@pytest.mark.timeout(30)
@pytest.mark.parametrize("drain_s", [CLOSE_DRAIN_S, 0.0])
def test_a_recorder_stopping_with_a_backlog_finishes_its_file_within_its_drain_time(
    session: zenoh.Session, tmp_path: Path, caplog: pytest.LogCaptureFixture, drain_s: float
) -> None:
    fleet = generated_fleet(robots=3, path="line", name="t")
    out = tmp_path / "backlog.mcap"
    recorder = Recorder(session, fleet, out, clock="real-time", epoch=EPOCH)
    items = traffic(fleet, "real-time", dict.fromkeys((r.id for r in fleet.robots), True))
    for item in items:  # what a starved recorder's callbacks queued and its loop never took
        recorder.queue.put(item)
    recorder.close_drain_s = drain_s
    with caplog.at_level(logging.WARNING, logger="zentrack.recorder"):
        recorder.close()
    assert_valid_mcap(out)  # finished: summary, indexes, footer, whatever was left out
    left_out = [r.getMessage() for r in caplog.records if "left out of the recording" in r.getMessage()]
    recorded = sum(recorder.recording.summary()["recorded"].values())
    if drain_s:
        assert left_out == [] and recorded == 3 * len(items)  # a batch holds every robot
    else:
        assert left_out == [f"stopping: {len(items)} payloads still queued after 0 s were left out of the recording "
                            "(a backlog the machine gave no time for)"] and recorded == 0  # fmt: skip


def test_a_bounded_queue_keeps_the_newest_bytes_and_counts_the_oldest_dropped() -> None:
    queue = BoundedQueue(10, size_of=len)
    for payload in (b"aaaa", b"bbbb", b"cc"):
        queue.put(payload)
    assert (queue.qsize(), queue.queued_bytes, queue.dropped) == (3, 10, 0)
    queue.put(b"ddd")  # 13 bytes: the oldest goes
    assert queue.take(timeout=0, most=2) == [b"bbbb", b"cc"] and queue.dropped == 1
    queue.put(b"e" * 12)  # larger than the bound alone: everything older goes, it is kept
    assert queue.take(timeout=0, most=10) == [b"e" * 12] and queue.dropped == 2
    assert queue.empty() and queue.queued_bytes == 0 and queue.take(timeout=0, most=1) == []
    for payload in (b"aaaa", b"bbb", b"cc"):
        queue.put(payload)
    assert queue.take(timeout=0, most=10, most_bytes=2) == [b"aaaa"]  # the first whatever its size
    assert queue.take(timeout=0, most=10, most_bytes=4) == [b"bbb", b"cc"] and queue.queued_bytes == 0


@pytest.mark.timeout(30)
def test_a_starved_recorder_keeps_the_newest_payloads_and_says_how_many_it_dropped(
    session: zenoh.Session, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    fleet = generated_fleet(robots=3, path="line", name="t")
    recorder = Recorder(session, fleet, tmp_path / "starved.mcap", clock="real-time", epoch=EPOCH)
    items = traffic(fleet, "real-time", dict.fromkeys((r.id for r in fleet.robots), True))
    recorder.queue.bound = sum(len(payload) for _, _, payload in items[-10:])  # room for the last 10 only
    for item in items:
        recorder.queue.put(item)
    with caplog.at_level(logging.WARNING, logger="zentrack.recorder"):
        taken = recorder._take(timeout=0)
    assert taken == items[-10:]  # the newest, in order
    assert recorder.health().recording.dropped == len(items) - 10
    assert f"{len(items) - 10} payloads dropped, the oldest first" in caplog.text
    recorder.close()


def test_a_change_of_the_whole_fleet_goes_out_over_ticks_each_robots_newest_in_its_place() -> None:
    def status(robot: int, state: str) -> tuple[int, RobotStatus]:
        return robot, RobotStatus(robot_id=f"r{robot}", seq=1, stamp=EPOCH, state=state, reason="")

    assert statuses_per_tick(10, 0.02) == 100 and statuses_per_tick(10_000, 0.02) == 400
    outbox = StatusOutbox(per_tick=3)
    outbox.add([status(i, "braking") for i in range(7)])
    assert [(i, s.state) for i, s in outbox.due()] == [(0, "braking"), (1, "braking"), (2, "braking")]
    outbox.add([status(5, "stopped"), status(1, "tracking")])  # r5's newer status waits in r5's place
    assert [(i, s.state) for i, s in outbox.due()] == [(3, "braking"), (4, "braking"), (5, "stopped")]
    assert [(i, s.state) for i, s in outbox.due()] == [(6, "braking"), (1, "tracking")]
    assert outbox.due() == [] and len(outbox) == 0
