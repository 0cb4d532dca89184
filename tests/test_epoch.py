"""The fleet's epoch, agreed without typing it (services/runtime/epoch.py, docs/protocol.md "@epoch").

* ``choose_epoch``: --epoch wins; else the earliest answer; else a planner picks now + its start delay and a
  follower asks again.
* In-process sessions: a follower waiting before any planner gets the planner's epoch once it answers, a
  second planner joins the first's, and a follower with no planner fails with a clear message.
* Real processes, in both orders (system): robot-sim started first waits for the planner; a planner, a
  second planner and a recorder started after it all use the first planner's epoch (the recorder keeps it
  in its file); a robot-sim with no planner at all exits with a clear error.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh
from deploy_helpers import Proc, cli, free_port, wait_router_up

from zentrack.services.logs.reader import McapLog
from zentrack.services.runtime.epoch import (
    NoEpochError,
    StoppedWaiting,
    ask_epoch,
    choose_epoch,
    declare_epoch_queryable,
    follower_epoch,
    planner_epoch,
)

FLEET = "epoch"


def test_an_explicit_epoch_wins_over_answers_and_delay() -> None:
    assert choose_epoch(123.0, [456.0], now=1000.0, start_delay=3.0) == 123.0
    assert choose_epoch(123.0, [], now=1000.0, start_delay=None) == 123.0


def test_the_earliest_answer_is_joined_by_planners_and_followers() -> None:
    assert choose_epoch(None, [2000.0, 1990.0], now=1000.0, start_delay=3.0) == 1990.0
    assert choose_epoch(None, [2000.0], now=1000.0, start_delay=None) == 2000.0


def test_a_lone_planner_picks_now_plus_its_delay_and_a_follower_waits() -> None:
    assert choose_epoch(None, [], now=1000.0, start_delay=3.0) == 1003.0
    assert choose_epoch(None, [], now=1000.0, start_delay=None) is None


@contextmanager
def two_sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two peers on loopback, the second connected to the first, no scouting."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    configs = []
    for listen, connect in (([endpoint], []), ([], [endpoint])):
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("listen/endpoints", json.dumps(listen))
        config.insert_json5("connect/endpoints", json.dumps(connect))
        config.insert_json5("scouting/multicast/enabled", "false")
        configs.append(config)
    with ExitStack() as stack:
        first = stack.enter_context(zenoh.open(configs[0]))
        second = stack.enter_context(zenoh.open(configs[1]))
        yield first, second


@pytest.mark.timeout(30)
def test_followers_and_a_second_planner_join_the_first_planners_epoch() -> None:
    with two_sessions() as (planner_session, other):
        got: list[float] = []
        follower = threading.Thread(target=lambda: got.append(follower_epoch(other, FLEET, given=None, timeout=10)))
        follower.start()  # before any planner: it waits
        time.sleep(0.3)
        assert not got
        epoch = planner_epoch(planner_session, FLEET, given=None, start_delay=5.0)
        assert time.time() + 4.0 < epoch < time.time() + 5.0 + 1e-6  # nobody answered: now + its delay
        queryable = declare_epoch_queryable(planner_session, FLEET, epoch, "planner")
        try:
            follower.join(timeout=10)
            assert got == [epoch]
            assert ask_epoch(other, FLEET) == [epoch]
            assert planner_epoch(other, FLEET, given=None, start_delay=1.0) == epoch  # a second planner joins
            assert planner_epoch(other, FLEET, given=42.0, start_delay=1.0) == 42.0  # --epoch still wins
        finally:
            queryable.undeclare()


@pytest.mark.timeout(30)
def test_a_follower_without_a_planner_fails_clearly_or_stops_on_a_signal() -> None:
    with two_sessions() as (_, other):
        with pytest.raises(NoEpochError, match=r"no planner answered zentrack/epoch/@epoch within 0.5 s.*--epoch"):
            follower_epoch(other, FLEET, given=None, timeout=0.5)
        stop = threading.Event()
        stop.set()
        with pytest.raises(StoppedWaiting):
            follower_epoch(other, FLEET, given=None, timeout=10, stop=stop)


FLEET_TOML = f"""
name = "{FLEET}"
[[robots]]
id = "r1"
path = "line"
"""

EPOCH_LOG = re.compile(r"zentrack\.epoch INFO epoch (\S+) \(([^)]*)\)")


def epoch_of(proc: Proc) -> tuple[float, str]:
    match = proc.wait_for_output(EPOCH_LOG.pattern, timeout=20)
    return float(match.group(1)), match.group(2)


@pytest.mark.system
@pytest.mark.timeout(90)
def test_services_started_in_any_order_agree_on_the_epoch(tmp_path: Path) -> None:
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(FLEET_TOML)
    port = free_port()
    logs = tmp_path / "logs"
    processes: list[Proc] = []

    def service(name: str, *args: str) -> Proc:
        command = cli(
            *args, "--fleet", str(fleet), "--name", name, "--zenoh-mode", "client",
            "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting",
        )  # fmt: skip
        processes.append(Proc(command, logs, name))
        return processes[-1]

    try:
        router = Proc(cli("router", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"), logs, "router")
        processes.append(router)
        wait_router_up(router)
        # No planner for the fleet's startup_timeout: a clear error, exit 2 (a unit restarts it).
        impatient = tmp_path / "impatient.toml"
        impatient.write_text(FLEET_TOML + "[services]\nstartup_timeout = 1.0\n")
        alone = Proc(
            cli("robot-sim", "--fleet", str(impatient), "--zenoh-mode", "client",
                "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"),
            logs, "alone",
        )  # fmt: skip
        assert alone.wait(timeout=30) == 2, alone.report()
        assert "Error: no planner answered zentrack/epoch/@epoch within 1 s" in alone.stderr(), alone.report()
        # robot-sim first: it waits for a planner.
        sim = service("robot-sim", "robot-sim")
        sim.wait_for_output(r"waiting for a planner to answer zentrack/epoch/@epoch", timeout=20)
        planner = service("planner", "planner", "--start-delay", "2")
        epoch, origin = epoch_of(planner)
        assert origin == "now + 2 s"
        assert epoch_of(sim) == (epoch, "from the planner")
        # After the planner: a second planner and a recorder join its epoch.
        second = service("planner-2", "planner", "--start-delay", "30")
        recorder = service("recorder", "recorder", "--out", str(tmp_path / "run.mcap"))
        assert epoch_of(second) == (epoch, "joined a planner's")
        assert epoch_of(recorder) == (epoch, "from the planner")
        # An explicit --epoch still wins.
        explicit = service("planner-3", "planner", "--epoch", repr(epoch + 100.0))
        assert epoch_of(explicit) == (epoch + 100.0, "--epoch")
    except BaseException:
        print("\n".join(p.report() for p in processes))
        raise
    finally:
        codes = {p.name: p.stop() for p in reversed(processes)}
    assert set(codes.values()) == {0}, codes
    with McapLog(tmp_path / "run.mcap") as log:  # recording from its start, the epoch noted once heard
        assert log.epoch == epoch
