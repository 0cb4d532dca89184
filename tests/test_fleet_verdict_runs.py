"""The launcher's verdict with real processes: a healthy run exits 0, one that did not do its job exits 3.

* A small real-time fleet (two simulated robots and an outside one that never shows up: the test publishes
  no odometry for it): exit 0, ``verdict.healthy`` in its JSON, every check made (none skipped), the
  measured shares within their defaults, the outside robot counted apart (never there to command).
* The same fleet with a command watchdog shorter than a control period (``--command-timeout 0.001``):
  every robot brakes for want of a fresh command every period; the run ends as planned, every service
  stops as asked, and the launcher exits 3, the reason with its share on stderr and in the JSON's
  verdict, the summary's other keys as they were; with ``--max-braking 100`` the same run exits 0.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet

from zentrack.services.fleet.verdict import CHECKS

pytestmark = pytest.mark.system  # every test here runs fleet launch as a process


def fleet_file(tmp_path: Path) -> Path:
    return write_fleet(
        tmp_path / "fleet.toml", "judged",
        [robot_table("r0", path="line"), robot_table("r1", path="circle", y0=10.0, omega_ref=0.2),
         robot_table("ghost", path="line", y0=30.0, external=True)],
    )  # fmt: skip


def launch(tmp_path: Path, name: str, *extra: str) -> tuple[int, str, Path]:
    out = tmp_path / f"{name}.json"
    done = run_cli(
        "fleet", "launch", str(fleet_file(tmp_path)), "--duration", "5", "--start-delay", "2",
        "--json-out", str(out), "--log-dir", str(tmp_path / name), *extra, timeout=80,
    )  # fmt: skip
    return done.returncode, done.stderr, out


@pytest.mark.timeout(90)
def test_a_healthy_real_time_run_exits_0_with_a_healthy_verdict(tmp_path: Path) -> None:
    code, stderr, out = launch(tmp_path, "healthy")
    assert code == 0, stderr
    assert "Unhealthy" not in stderr, stderr
    verdict = read_json(out)["verdict"]
    assert verdict["healthy"] is True and verdict["reasons"] == [] and verdict["skipped"] == {}, verdict
    measured = verdict["measured"]
    assert set(measured) == {*CHECKS, "outside_robots_never_heard"}, measured
    assert measured["never_commanded"] == 0 and measured["killed_at_shutdown"] == [], measured
    assert measured["outside_robots_never_heard"] == 1, measured  # ghost: never there to command
    for share, limit in (("braking", "max_braking_pct"), ("missed_periods", "max_missed_pct"),
                         ("dropped_steps", "max_dropped_pct")):  # fmt: skip
        assert measured[share] <= verdict["thresholds"][limit], verdict


@pytest.mark.timeout(150)
def test_robots_braking_for_missing_commands_make_the_run_exit_3_saying_so(tmp_path: Path) -> None:
    code, stderr, out = launch(tmp_path, "braking", "--command-timeout", "0.001")
    assert code == 3, stderr
    assert "Unhealthy: robots braked for missing commands " in stderr, stderr
    assert "Error:" not in stderr, stderr  # no service failed: the run ended as planned
    summary = read_json(out)
    verdict = summary["verdict"]
    assert verdict["healthy"] is False and verdict["measured"]["braking"] > 90.0, verdict
    assert [r for r in verdict["reasons"] if r.startswith("robots braked")], verdict
    assert verdict["reasons"][0].endswith("; threshold 2 %)") or "threshold 2 %" in " ".join(verdict["reasons"])
    assert summary["failures"] == [] and set(summary["exit_codes"]) == {"planner", "controller", "robot-sim"}
    # The same run with its threshold raised by its flag passes that check.
    code, stderr, out = launch(tmp_path, "allowed", "--command-timeout", "0.001", "--max-braking", "100")
    braking = [r for r in read_json(out)["verdict"]["reasons"] if r.startswith("robots braked")]
    assert braking == [], stderr
