"""Shards in the fast tier: a shard's planner, ``fleet launch --shards K``'s process table, its refusals.

* ``PlannerLogic(robots=...)``: a shard's references are the very rows a planner of the whole fleet would
  send, and nothing else; in lockstep another shard's odometry is not answered.
* The planner node over an in-process Zenoh session: an odometry batch of every robot (and a ghost) is
  answered with a reference batch of its own robots only; the ghost is counted ``unknown_robot``, the
  other shard's robot is skipped silently.
* The planner node with ``odometry_from``: another robot-sim's batch is never heard.
* ``--shards K``: K planners, controllers and robot-sims, shard i's three serving the same robots,
  controller i hearing only planner i and robot-sim i, planner i only robot-sim i; every argv parses
  back through the CLI; a restarted planner-1 gets its own argv; bad combinations are refused with the
  reason.
* Several planners on ``@epoch``: every answer is heard, and a follower takes the earliest.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import zenoh
from support import batch_payload, batch_step, decode_batch, wait_for
from test_epoch import two_sessions
from test_service_args import parsed, read_back
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import decode_fleet, generated_fleet
from zentrack.schemas.messages import Odometry
from zentrack.schemas.topics import ODOMETRY, ODOMETRY_BATCH, REFERENCE_BATCH
from zentrack.services.fleet.launcher import FleetRun, RunOptions, check_shards
from zentrack.services.fleet.manager import ProcessSpec
from zentrack.services.fleet.respawn import respawn_spec
from zentrack.services.fleet.service_args import ControllerArgs, PlannerArgs, RobotSimArgs
from zentrack.services.planner.logic import PlannerLogic
from zentrack.services.planner.node import Planner
from zentrack.services.runtime.epoch import ask_epoch, declare_epoch_queryable, follower_epoch
from zentrack.services.runtime.inbox import steps_of

EPOCH = 1.7e9


def odometry(robot_id: str, seq: int) -> Odometry:
    return Odometry(robot_id=robot_id, seq=seq, stamp=seq * 0.02, x=0.0, y=0.0, theta=0.0, v=0.0, omega=0.0)


# A shard's planner.


def test_a_shards_planner_sends_its_robots_rows_of_the_whole_fleets_references() -> None:
    fleet = generated_fleet(robots=5, path="mixed", name="t")
    whole = PlannerLogic(fleet, epoch=EPOCH).step(9, wire="columns")
    shard = PlannerLogic(fleet, epoch=EPOCH, robots=["r3", "r1"])
    mine = shard.step(9, wire="columns")
    assert mine.rows.tolist() == [1, 3]  # the fleet's rows, in the fleet's order
    assert mine.messages == [whole.messages[1], whole.messages[3]]  # the same references, to the last digit
    assert shard.published.tolist() == [0, 1, 0, 1, 0]
    assert set(shard.robot_states()) == {"r1", "r3"}


def test_a_shards_planner_answers_only_its_robots_odometry() -> None:
    planner = PlannerLogic(generated_fleet(robots=4, path="line", name="t"), epoch=EPOCH, robots=["r0", "r2"])
    burst = batch_step([odometry(rid, 3) for rid in ("r0", "r1", "r2", "r3")])
    (batch,) = planner.answer([burst, *steps_of([(ODOMETRY, odometry("r1", 3))])])
    assert batch.wire == "columns" and [m.robot_id for m in batch.messages] == ["r0", "r2"]
    assert planner.answer(steps_of([(ODOMETRY, odometry("r3", 4))])) == []  # another shard's, on its own key


def test_a_shards_planner_puts_only_its_own_outside_robots_on_their_keys() -> None:
    fleet = decode_fleet('[[robots]]\nid = "a"\nexternal = true\n[[robots]]\nid = "b"\nexternal = true\n')
    planner = PlannerLogic(fleet, epoch=EPOCH, robots=["b"])
    own = planner.on_own_keys(planner.step(2, wire="columns"))
    assert own is not None and [m.robot_id for m in own.messages] == ["b"]


@pytest.mark.timeout(30)
def test_a_shards_planner_node_answers_a_batch_of_every_robot_with_its_own(session: zenoh.Session) -> None:
    fleet = generated_fleet(robots=4, path="line", name="shard")
    planner = Planner(session, fleet, clock="lockstep", name="planner-0", robots=["r0", "r2"])
    got: list[tuple[str, list[str]]] = []
    answers = session.declare_subscriber(
        REFERENCE_BATCH.all_senders(fleet.name),
        lambda s: got.append((str(s.key_expr), list(decode_batch(REFERENCE_BATCH, s.payload.to_bytes()).robot_ids))),
    )
    runner = threading.Thread(target=planner.run)
    runner.start()
    try:
        items = [odometry(rid, 0) for rid in ("r0", "r1", "r2", "r3", "ghost")]
        session.put(ODOMETRY_BATCH.key(fleet.name, "robot-sim"), batch_payload(items))
        wait_for(lambda: bool(got), timeout=10, what="the planner's answer")
        assert got == [(REFERENCE_BATCH.key(fleet.name, "planner-0"), ["r0", "r2"])]
        # Only the ghost is counted: r1 and r3 are the fleet's, another shard's, and skipped silently.
        assert planner.counters.snapshot()["rejected"] == {"unknown_robot": 1}
    finally:
        planner.stop.set()
        runner.join(timeout=5)
        answers.undeclare()
        planner.close()


@pytest.mark.timeout(30)
def test_a_shards_planner_hears_only_its_own_robot_sims_batches(session: zenoh.Session) -> None:
    """``odometry_from``: a batch on another robot-sim's key, though of this shard's robots, is never heard
    (so it never crosses to this planner's host); its own robot-sim's batch is answered."""
    fleet = generated_fleet(robots=4, path="line", name="shard")
    planner = Planner(
        session, fleet, clock="lockstep", name="planner-0", robots=["r0", "r2"], odometry_from=["robot-sim-0"]
    )
    got: list[tuple[str, list[int]]] = []
    answers = session.declare_subscriber(
        REFERENCE_BATCH.all_senders(fleet.name),
        lambda s: got.append((str(s.key_expr), decode_batch(REFERENCE_BATCH, s.payload.to_bytes()).seq.tolist())),
    )
    runner = threading.Thread(target=planner.run)
    runner.start()
    try:
        for sender, seq in (("robot-sim-1", 0), ("robot-sim-0", 1)):  # in order: the first would be answered first
            payload = batch_payload([odometry(rid, seq) for rid in ("r0", "r2")], sender)
            session.put(ODOMETRY_BATCH.key(fleet.name, sender), payload)
        wait_for(lambda: bool(got), timeout=10, what="the planner's answer")
        assert got == [(REFERENCE_BATCH.key(fleet.name, "planner-0"), [1, 1])]
        assert planner.counters.snapshot()["received"] == 2  # robot-sim-1's batch never reached it
    finally:
        planner.stop.set()
        runner.join(timeout=5)
        answers.undeclare()
        planner.close()


# fleet launch --shards K.


def sharded_table(tmp_path: Path, fleet_toml: str, k: int) -> dict[str, ProcessSpec]:
    options = RunOptions(2.0, "real-time", controllers=k, robot_sims=k, shards=k, log_dir=tmp_path)
    run = FleetRun(decode_fleet(fleet_toml), options)
    run.epoch = EPOCH + 1.0 / 3.0
    return {spec.name: spec for spec in run.process_table()}


FIVE = (
    "".join(f'[[robots]]\nid = "r{i}"\ny0 = {10.0 * i}\n' for i in range(4)) + '[[robots]]\nid = "v"\nexternal = true\n'
)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_shards_are_a_planner_a_controller_and_a_robot_sim_of_the_same_robots(tmp_path: Path, k: int) -> None:
    table = sharded_table(tmp_path, FIVE, k)
    assert sorted(table) == sorted(f"{role}-{i}" for role in ("planner", "controller", "robot-sim") for i in range(k))
    dealt: list[str] = []
    for i in range(k):
        planner, controller, sim = (table[f"{role}-{i}"].service for role in ("planner", "controller", "robot-sim"))
        assert isinstance(planner, PlannerArgs) and isinstance(controller, ControllerArgs)
        assert isinstance(sim, RobotSimArgs)
        assert planner.robots == controller.robots and planner.robots is not None
        assert sim.robots == tuple(r for r in planner.robots if r != "v")  # the outside robot: not simulated
        assert controller.odometry_from == (f"robot-sim-{i}",) and controller.references_from == (f"planner-{i}",)
        assert planner.odometry_from == (f"robot-sim-{i}",)  # lockstep: its own robot-sim's odometry only
        assert sim.commands_from == (f"controller-{i}",)
        assert planner.epoch == sim.epoch == EPOCH + 1.0 / 3.0  # one epoch: every planner answers the same
        dealt += planner.robots
        for args in (planner, controller, sim):
            assert read_back(args, parsed(args.to_args())) == args
    assert sorted(dealt) == ["r0", "r1", "r2", "r3", "v"]  # every robot in exactly one shard


def test_a_shard_of_outside_robots_only_has_no_robot_sim(tmp_path: Path) -> None:
    table = sharded_table(tmp_path, '[[robots]]\nid = "r0"\n[[robots]]\nid = "v"\nexternal = true\n', 2)
    assert sorted(table) == ["controller-0", "controller-1", "planner-0", "planner-1", "robot-sim-0"]


def test_a_restarted_planner_gets_its_own_shards_command_line(tmp_path: Path) -> None:
    table = sharded_table(tmp_path, FIVE, 2)
    original = table["planner-1"]
    again = respawn_spec(original, attempt=1, log_dir=tmp_path, latest={"r0": odometry("r0", 5)})
    assert again == original and "--robots" in again.args and "r1,r3" in again.args


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (RunOptions(1.0, "lockstep", shards=0), "at least one shard"),
        (RunOptions(1.0, "lockstep", controllers=6, robot_sims=6, shards=6), "has 5 robot(s)"),
        (RunOptions(1.0, "lockstep", controllers=2, robot_sims=3, shards=2), "--robot-sims 3"),
    ],
    ids=["no shard", "more shards than robots", "other counts"],
)
def test_a_bad_shard_count_is_refused(options: RunOptions, words: str) -> None:
    with pytest.raises(ConfigError, match="--shards") as refused:
        check_shards(options, robots=5)
    assert words in str(refused.value)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--shards", "2", "--controllers", "3"], "not --controllers 3"),
        (["--shards", "2", "--robot-sims", "1"], "not --robot-sims 1"),
        (["--shards", "5"], "has 4 robot(s)"),
        (["--shards", "0"], "at least one shard"),
    ],
)
def test_fleet_launch_refuses_bad_shards_before_starting_anything(args: list[str], words: str) -> None:
    result = CliRunner().invoke(app, ["fleet", "launch", "--robot-count", "4", *args], env={"COLUMNS": "200"})
    assert result.exit_code == 2, result.output
    assert words in result.output


def test_fleet_launch_help_explains_shards() -> None:
    result = CliRunner().invoke(app, ["fleet", "launch", "--help"], env={"COLUMNS": "200", "NO_COLOR": "1"})
    assert "--shards" in result.output and "planner-i" in result.output


# Several planners on @epoch.


@pytest.mark.timeout(30)
def test_every_planners_epoch_answer_is_heard_and_a_follower_takes_the_earliest() -> None:
    with two_sessions() as (planners, other):
        queryables = [
            declare_epoch_queryable(planners, "shards", epoch, f"planner-{i}")
            for i, epoch in enumerate((EPOCH + 2.0, EPOCH))
        ]
        try:
            wait_for(lambda: len(ask_epoch(other, "shards")) == 2, timeout=10, what="both planners' answers")
            assert sorted(ask_epoch(other, "shards")) == [EPOCH, EPOCH + 2.0]
            assert follower_epoch(other, "shards", given=None, timeout=5) == EPOCH
        finally:
            for queryable in queryables:
                queryable.undeclare()
