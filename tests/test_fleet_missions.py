"""A lockstep fleet given missions by its fleet file equals ``zentrack simulate --fleet`` bit for bit.

Three robots: an idle one sent to a goal, one on a line re-routed through waypoints with a stop queued
behind them, one on a circle stopped. The planner, controller and robot-sim run as processes over Zenoh;
every column of every robot's trace from ``fleet launch --trace-dir`` equals, to the last bit, the trace
``zentrack simulate --fleet FILE --trace DIR`` writes for the same file.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fleet_helpers import (
    free_port,
    read_json,
    robot_table,
    run_cli,
    start_mission_fleet,
    write_fleet,
    zenoh_session,
)
from support import approx_metrics, wait_for
from test_fleet_lockstep import read_csv
from test_fleet_supervision import pids

from zentrack.schemas.fleet import load_fleet
from zentrack.schemas.missions import MissionReply, MissionStatus
from zentrack.schemas.topics import MISSION_STATE, mission_key
from zentrack.services.core.simulation import TRACE_COLUMNS, step_count
from zentrack.services.logs.reader import McapLog
from zentrack.services.runtime.service import settle_services

pytestmark = pytest.mark.system  # launches a fleet of service processes

DURATION = 12.0
MISSIONS = """
[[missions]]
at = 1.0
robot = "idle-a"
goto = { x = 6.0, y = 2.0, theta = 1.0 }

[[missions]]
at = 2.5
robot = "line-b"
waypoints = { points = [[8.0, 33.0], [12.0, 30.0]] }

[[missions]]
at = 3.0
robot = "line-b"
stop = { append = true }

[[missions]]
at = 4.0
robot = "circle-c"
stop = {}
"""


@pytest.mark.timeout(120)
def test_a_lockstep_fleet_with_missions_equals_simulate_fleet(tmp_path: Path) -> None:
    fleet_file = write_fleet(
        tmp_path / "fleet.toml",
        "missions3",
        [
            robot_table("idle-a", path="idle", x0=1.0, y0=-1.0, theta0=0.3),
            robot_table("line-b", path="line", y0=30.0, ex0=0.0, ey0=0.5, etheta0=0.2, v0=1.0),
            robot_table("circle-c", path="circle", y0=60.0, omega_ref=0.1, ex0=0.2, ey0=0.4, etheta0=0.1, v0=0.8),
            MISSIONS,
        ],
    )
    fleet = load_fleet(fleet_file)
    assert len(fleet.missions) == 4
    out, traces, simulated = tmp_path / "out.json", tmp_path / "traces", tmp_path / "simulated"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", str(DURATION),
        "--trace-dir", str(traces), "--json-out", str(out), "--log-dir", str(tmp_path / "logs"), timeout=100,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["failures"] == [] and summary["events"] == [], summary
    offline = run_cli("simulate", "--fleet", str(fleet_file), "--duration", str(DURATION), "--trace", str(simulated),
                      timeout=60)  # fmt: skip
    assert offline.returncode == 0, offline.stderr
    steps = step_count(DURATION, fleet.controller.dt)
    for robot in fleet.robots:
        got, want = read_csv(traces / f"{robot.id}.csv"), read_csv(simulated / f"{robot.id}.csv")
        assert got["t"].shape == (steps,)
        for name in TRACE_COLUMNS:
            np.testing.assert_array_equal(got[name], want[name], err_msg=f"{robot.id}.{name}")
    # The missions did something: the idle robot left its pose, the circle came to rest.
    idle, circle = read_csv(traces / "idle-a.csv"), read_csv(traces / "circle-c.csv")
    assert np.hypot(idle["x_ref"][-1] - 1.0, idle["y_ref"][-1] + 1.0) > 1.0
    assert np.all(np.abs(np.diff(circle["x_ref"][-50:])) < 1e-12)


# -- over Zenoh, in real time -------------------------------------------------------------------------------------


def mission_cli(port: int, *args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return run_cli("mission", *args, "--connect", f"tcp/127.0.0.1:{port}", timeout=timeout)


@pytest.mark.timeout(150)
def test_missions_sent_over_zenoh_drive_a_real_time_fleet_and_bad_ones_change_nothing(tmp_path: Path) -> None:
    """An idle robot sent to a goal over Zenoh comes to rest within 5 cm and 3° of it; `mission status`
    follows it to done; every bad mission is refused with its reason and exit 1, and a fleet that is not
    there is exit 2. The run's commands stay inside the box."""
    fleet_file = write_fleet(
        tmp_path / "fleet.toml",
        "live-missions",
        [
            robot_table("idle-a", path="idle", x0=0.0, y0=0.0, theta0=0.0),
            robot_table("line-b", path="line", y0=30.0, max_speed=1.2),
        ],
    )
    port = free_port()
    summary = ("--json-out", str(tmp_path / "out.json"))
    launcher = start_mission_fleet(tmp_path, fleet_file, "live-missions", port, *summary, duration=30)
    try:
        sent = mission_cli(port, "send", "idle-a", "--goto", "3,2,45", "--speed", "0.6", "--json")
        assert sent.returncode == 0, sent.stderr
        reply = json.loads(sent.stdout)
        assert reply["robot"] == "idle-a" and reply["accepted"] and reply["mission"] and reply["kind"] == "goto"
        refusals = {
            ("line-b", "--goto", "1,2,3", "--speed", "5"): "too_fast",
            ("nobody", "--stop"): "unknown_robot",
            ("line-b", "--route", str(tmp_path / "nothing.toml")): "nothing.toml",
        }
        for args, words in refusals.items():
            refused = mission_cli(port, "send", *args)
            assert refused.returncode in (1, 2) and words in refused.stderr, (args, refused.stderr)
        # A payload the CLI would not build, sent as it is: refused by the planner, counted.
        with zenoh_session(f"tcp/127.0.0.1:{port}") as session:
            # A fresh session learns of the planner's queryable a moment after it opens: wait for it,
            # as the CLI does, so a get does not go out to nobody.
            settle_services(session, "live-missions", deadline=time.monotonic() + 10)
            for payload in (b"{not json", b'{"kind": "waypoints", "points": []}', b'{"kind": "goto", "x": 1}'):
                replies = list(session.get(mission_key("live-missions", "line-b"), payload=payload, timeout=5.0))
                answers = [msgspec.json.decode(r.ok.payload.to_bytes(), type=MissionReply) for r in replies if r.ok]
                assert answers and not answers[0].accepted and answers[0].reason.startswith("malformed"), answers

        status = run_cli("fleet", "status", "--connect", f"tcp/127.0.0.1:{port}", timeout=30)
        assert status.returncode == 0 and "Missions" in status.stdout and "idle-a" in status.stdout, status.stdout

        def done() -> bool:
            status = mission_cli(port, "status", "idle-a", "--json")
            assert status.returncode == 0, status.stderr
            (row,) = json.loads(status.stdout)
            return bool(row["state"] == "done")

        wait_for(done, timeout=60, what="the goto to be done", interval=1.0)
        assert launcher.wait(timeout=60) == 0, launcher.report()
    finally:
        launcher.stop()
    trace = read_csv(tmp_path / "traces" / "idle-a.csv")
    assert np.hypot(trace["x"][-1] - 3.0, trace["y"][-1] - 2.0) < 0.05
    assert abs(np.degrees(np.remainder(trace["theta"][-1] - np.radians(45) + np.pi, 2 * np.pi) - np.pi)) < 3.0
    assert np.abs(trace["a"]).max() <= 0.3 + 1e-9 and np.abs(trace["beta"]).max() <= 1.2 + 1e-9
    # The other robot's tracking was left alone: it followed its line as if nothing had been sent.
    line = read_csv(tmp_path / "traces" / "line-b.csv")
    assert np.hypot(line["x"][-1] - line["x_ref"][-1], line["y"][-1] - line["y_ref"][-1]) < 0.05
    planner = read_json(tmp_path / "out.json")["services"]["planner"]
    assert planner["missions"]["accepted"] == 1, planner
    assert planner["missions"]["refused"] == {"too_fast": 1, "unknown_robot": 1, "malformed": 3}, planner
    # No planner at all: exit 2.
    nobody = run_cli("mission", "send", "idle-a", "--stop", "--connect", f"tcp/127.0.0.1:{free_port()}",
                     "--timeout", "1", timeout=30)  # fmt: skip
    assert nobody.returncode == 2 and "no planner answered" in nobody.stderr, nobody.stderr


@pytest.mark.timeout(120)
def test_until_done_ends_a_lockstep_run_when_its_missions_are_done(tmp_path: Path) -> None:
    """`fleet launch --until-done`: a 100 s lockstep run whose one mission is done after a few seconds ends
    there, with the robot at its goal."""
    fleet_file = write_fleet(
        tmp_path / "fleet.toml",
        "until-done",
        [
            robot_table("idle-a", path="idle"),
            '[[missions]]\nat = 0.5\nrobot = "idle-a"\ngoto = { x = 2.0, y = 0.0, theta = 0.0, speed = 0.5 }\n',
        ],
    )
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", "100", "--until-done",
        "--trace-dir", str(tmp_path / "traces"), "--json-out", str(tmp_path / "out.json"),
        "--log-dir", str(tmp_path / "logs"), timeout=100,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    trace = read_csv(tmp_path / "traces" / "idle-a.csv")
    assert trace["t"][-1] < 60.0, f"ran {trace['t'][-1]} s of 100: --until-done did not end it"
    assert np.hypot(trace["x"][-1] - 2.0, trace["y"][-1]) < 0.05


@pytest.mark.timeout(150)
def test_a_mission_survives_its_planner_killed_right_after_it_said_yes(tmp_path: Path) -> None:
    """The planner is SIGKILLed the moment it has accepted a goto: the launcher starts it again, it gives
    the mission again from its journal, and the robot still comes to rest at the goal."""
    fleet_file = write_fleet(tmp_path / "fleet.toml", "durable", [robot_table("idle-a", path="idle")])
    port, logs = free_port(), tmp_path / "logs"
    launcher = start_mission_fleet(tmp_path, fleet_file, "durable", port, "--json-out", str(tmp_path / "out.json"),
                                   "--until-done", "--record", str(tmp_path / "run.mcap"), duration=45)  # fmt: skip
    try:
        sent = mission_cli(port, "send", "idle-a", "--goto", "4,1,30", "--speed", "0.6", "--json")
        assert sent.returncode == 0, sent.stderr
        old = pids(logs)["planner"]
        os.kill(old, signal.SIGKILL)  # the planner's own pid, from the launcher's list
        wait_for(lambda: pids(logs).get("planner", old) != old, timeout=15, what="the planner restarted")
        mission = json.loads(sent.stdout)["mission"]
        # --until-done: the run ends once the restarted planner says the mission is done.
        assert launcher.wait(timeout=60) == 0, launcher.report()
    finally:
        launcher.stop()
    trace = read_csv(tmp_path / "traces" / "idle-a.csv")
    assert np.hypot(trace["x"][-1] - 4.0, trace["y"][-1] - 1.0) < 0.05, (trace["x"][-1], trace["y"][-1])
    assert abs(np.degrees(np.remainder(trace["theta"][-1] - np.radians(30) + np.pi, 2 * np.pi) - np.pi)) < 3.0
    assert np.abs(trace["a"]).max() <= 0.3 + 1e-9 and np.abs(trace["beta"]).max() <= 1.2 + 1e-9
    summary = read_json(tmp_path / "out.json")
    assert summary["restarts"]["planner"] == 1, summary["restarts"]
    assert summary["services"]["planner"]["missions"]["restored"] == 1, summary["services"]["planner"]
    journal = (logs / "planner.missions.jsonl").read_text().splitlines()
    assert len(journal) == 2 and json.loads(journal[1])["id"] == mission
    # The recording replays the run, live mission and restart included: the controller of this checkout
    # gives the recorded commands, the report the launcher's figures, and the mission is there with the
    # step it took effect at (the lost planner's word, and the restarted one's).
    check = run_cli("log", "check", str(tmp_path / "run.mcap"), "--json", timeout=60)
    assert check.returncode == 0 and json.loads(check.stdout)["max_difference"] < 1e-5, check.stdout + check.stderr
    report = run_cli("log", "report", str(tmp_path / "run.mcap"), "--out", str(tmp_path / "report"), timeout=60)
    assert report.returncode == 0, report.stderr
    reported = json.loads((tmp_path / "report" / "metrics.json").read_text())["robots"]["idle-a"]
    assert reported == approx_metrics(summary["robots"]["idle-a"], rel=1e-12, abs=0)
    with McapLog(tmp_path / "run.mcap") as recorded:
        key = MISSION_STATE.key("durable", "idle-a")
        states = [msgspec.json.decode(m.message.data, type=MissionStatus) for m in recorded.messages([key])]
    given = json.loads(journal[1])["start_step"]
    assert {s.mission for s in states} == {mission} and {s.start_step for s in states} == {given}
    assert [s.state for s in states][-1] == "done"
