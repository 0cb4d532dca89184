"""The launcher's verdict with real processes: a healthy run exits 0, one that did not do its job exits 3.

* A small real-time run of simulated robots: exit 0, ``verdict.healthy`` in its JSON, every check made
  (none skipped), the measured shares within their defaults.
* A fleet with an outside robot that never shows up (the test publishes no odometry for it): its
  controller never commands it; the run ends as planned, every service stops as asked, and the launcher
  exits 3, the reason naming the robot on stderr and in the JSON's verdict; the summary's other keys
  are as they were.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet

from zentrack.services.fleet.verdict import CHECKS

pytestmark = pytest.mark.system  # every test here runs fleet launch as a process


@pytest.mark.timeout(90)
def test_a_healthy_real_time_run_exits_0_with_a_healthy_verdict(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    done = run_cli(
        "fleet", "launch", "--robot-count", "3", "--duration", "6", "--start-delay", "2",
        "--json-out", str(out), "--log-dir", str(tmp_path / "logs"), timeout=80,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "Unhealthy" not in done.stderr, done.stderr
    verdict = read_json(out)["verdict"]
    assert verdict["healthy"] is True and verdict["reasons"] == [] and verdict["skipped"] == {}, verdict
    measured = verdict["measured"]
    assert set(measured) == set(CHECKS), measured
    assert measured["never_commanded"] == 0 and measured["killed_at_shutdown"] == [], measured
    for share, limit in (("braking", "max_braking_pct"), ("missed_periods", "max_missed_pct"),
                         ("dropped_steps", "max_dropped_pct")):  # fmt: skip
        assert measured[share] <= verdict["thresholds"][limit], verdict


@pytest.mark.timeout(90)
def test_a_robot_that_never_received_a_command_makes_the_run_exit_3_saying_so(tmp_path: Path) -> None:
    fleet = write_fleet(
        tmp_path / "fleet.toml", "ghosted",
        [robot_table("sim", path="line"), robot_table("ghost", path="line", y0=30.0, external=True)],
    )  # fmt: skip
    out = tmp_path / "run.json"
    done = run_cli(
        "fleet", "launch", str(fleet), "--duration", "5", "--start-delay", "2", "--json-out", str(out),
        "--log-dir", str(tmp_path / "logs"), timeout=80,
    )  # fmt: skip
    assert done.returncode == 3, done.stderr
    assert "Unhealthy: 1 of 2 robots never received a command (ghost)" in done.stderr, done.stderr
    assert "Error:" not in done.stderr, done.stderr  # no service failed: the run ended as planned
    summary = read_json(out)
    verdict = summary["verdict"]
    assert verdict["healthy"] is False and verdict["reasons"] == ["1 of 2 robots never received a command (ghost)"]
    assert verdict["thresholds"]["max_never_commanded"] == 0
    assert summary["failures"] == [] and set(summary["exit_codes"]) == {"planner", "controller", "robot-sim"}
    assert summary["robots"]["ghost"]["steps"] == 0 and summary["robots"]["sim"]["steps"] > 0
    # The same run with its threshold raised by its flag is healthy.
    allowed = run_cli(
        "fleet", "launch", str(fleet), "--duration", "5", "--start-delay", "2", "--max-never-commanded", "1",
        "--log-dir", str(tmp_path / "logs-2"), timeout=80,
    )  # fmt: skip
    assert allowed.returncode == 0, allowed.stderr
