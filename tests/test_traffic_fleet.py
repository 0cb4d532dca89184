"""Shared space in closed loop (docs/traffic.md): crossing, four-way, following, head-on and a grid of
crossing lanes, judged from the simulated robots' positions (not the planner's belief); the same fleets
with traffic off touch; a lockstep fleet over Zenoh equals ``zentrack simulate --fleet``."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fleet_helpers import read_json, run_cli
from traffic_scenarios import (
    Run,
    closest,
    contact_sums,
    crossing,
    fleet_of,
    following,
    four_way,
    head_on,
    lanes,
    run,
)
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.config import RobotSpec
from zentrack.schemas.fleet import encode_fleet
from zentrack.services.core.simulation import TRACE_COLUMNS
from zentrack.services.core.traffic_simulation import simulate_shared
from zentrack.services.logs.layout import paths_topic
from zentrack.services.logs.reader import McapLog
from zentrack.services.planner.logic import PlannerLogic

pytestmark = pytest.mark.system  # closed loops of seconds each, and a launched fleet

DT = 0.02


def travelled(fleet_robots: list[RobotSpec], result: Run) -> np.ndarray:
    """How far along its own line each robot ended, from its start."""
    heading = np.array([s.theta0 for s in fleet_robots])
    start = np.array([[s.x0, s.y0] for s in fleet_robots])
    return (result.x[-1] - start[:, 0]) * np.cos(heading) + (result.y[-1] - start[:, 1]) * np.sin(heading)


def reference_steps(fleet_robots: list[RobotSpec], steps: int) -> tuple[np.ndarray, PlannerLogic]:
    """(K − 1, 2, N): every period's change of the planner's v_ref and ω_ref, and the planner after."""
    planner = PlannerLogic(fleet_of(fleet_robots), epoch=0.0)
    velocities = np.stack([np.stack(planner.step(k, wire="columns").values[3:]) for k in range(steps)])
    return np.abs(np.diff(velocities, axis=0)), planner


SCENARIOS: dict[str, tuple[Callable[[], list[RobotSpec]], float, float]] = {
    # name: (robots, duration s, the distance every robot must have driven by then, m)
    "crossing": (crossing, 40.0, 20.0),
    "four-way": (four_way, 70.0, 20.0),
    "following": (following, 40.0, 14.0),
    "lanes": (lanes, 90.0, 50.0),
}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_robots_in_shared_space_never_touch_and_all_pass(name: str) -> None:
    make, duration, distance = SCENARIOS[name]
    robots = make()
    fleet = fleet_of(robots)
    result = run(fleet, duration)
    sums = contact_sums(fleet)
    gaps = closest(result)
    assert np.all(gaps >= sums), f"{name}: closest {gaps.min():.3f} m, contact below {sums.min():.3f} m"
    assert np.all(travelled(robots, result) >= distance), travelled(robots, result)
    # Every command inside the box, every reference step inside half of it.
    params = [fleet.controller_for(s.id) for s in robots]
    assert np.all(np.abs(result.a) <= np.array([p.a_max for p in params]) * (1 + 1e-9))
    assert np.all(np.abs(result.beta) <= np.array([p.beta_max for p in params]) * (1 + 1e-9))
    steps, planner = reference_steps(robots, round(duration / DT))
    assert np.all(steps[:, 0] <= 0.5 * np.array([p.a_max for p in params]) * DT * (1 + 1e-8))
    assert np.all(steps[:, 1] <= 0.5 * np.array([p.beta_max for p in params]) * DT * (1 + 1e-8))
    assert planner.deadlocks() == []
    # Traffic off: the same fleet touches (so the checks above can fail).
    off = closest(run(fleet_of(robots, "off"), duration))
    assert np.any(off < sums), f"{name}: with traffic off the closest is {off.min():.3f} m"


@pytest.mark.timeout(120)
def test_head_on_rests_apart_as_a_deadlock() -> None:
    robots = head_on()
    fleet = fleet_of(robots)
    result = run(fleet, 40.0)
    gap = float(closest(result)[0, 1])
    assert gap >= 0.6 + 0.1, gap
    final = np.hypot(result.x[-1, 0] - result.x[-1, 1], result.y[-1, 0] - result.y[-1, 1])
    assert final >= 0.7, final
    _, planner = reference_steps(robots, 2000)
    assert planner.deadlocks() == [["a", "b"]]
    assert planner.robot_states()["a"].traffic == "deadlock: waiting for b"
    assert float(closest(run(fleet_of(robots, "off"), 40.0))[0, 1]) < 0.6


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return {name: np.array([float(row[j]) for row in rows[1:]]) for j, name in enumerate(rows[0])}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("shards", [1, 2], ids=["one planner", "--shards 2"])
def test_a_lockstep_fleet_in_shared_space_equals_simulate_fleet(tmp_path: Path, shards: int) -> None:
    """Four robots into one crossing (one with its own a_max: two sets of parameters share one traffic
    clock), as planner, controller and robot-sim processes, or two shards of them (each planner runs
    the whole fleet's clock): every robot's trace equals the offline run."""
    fleet = fleet_of(four_way())
    fleet_file = tmp_path / "four-way.toml"
    fleet_file.write_text(encode_fleet(fleet))
    duration = 30.0
    out, traces = tmp_path / "out.json", tmp_path / "traces"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", str(duration),
        "--trace-dir", str(traces), "--json-out", str(out), "--log-dir", str(tmp_path / "logs"),
        *(["--shards", str(shards)] if shards > 1 else []), timeout=100,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["failures"] == [] and summary["events"] == [], summary
    assert summary["deadlocks"] == []
    slowed = {rid for rid, row in summary["robots"].items() if row.get("traffic_wait_s", 0.0) > 0}
    assert slowed and slowed < {s.id for s in fleet.robots}, summary["robots"]  # some wait, one goes first
    for specs, expected in simulate_shared(fleet, duration=duration):
        for i, spec in enumerate(specs):
            got = read_csv(traces / f"{spec.id}.csv")
            for name in TRACE_COLUMNS:
                want = expected.t if name == "t" else getattr(expected, name)[:, i]
                np.testing.assert_allclose(got[name], want, rtol=0, atol=1e-9, err_msg=f"{spec.id}.{name}")


@pytest.mark.timeout(90)
def test_a_launched_head_on_pair_is_reported_as_a_deadlock(tmp_path: Path) -> None:
    fleet_file = tmp_path / "head-on.toml"
    fleet_file.write_text(encode_fleet(fleet_of(head_on())))
    out = tmp_path / "out.json"
    recording = tmp_path / "head-on.mcap"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", "12", "--json-out", str(out),
        "--log-dir", str(tmp_path / "logs"), "--record", str(recording), timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["deadlocks"] == [["a", "b"]], summary["deadlocks"]
    assert summary["services"]["planner"]["deadlocks"] == [["a", "b"]]  # its final health
    assert summary["robots"]["a"]["traffic_wait_s"] > 5.0 and summary["robots"]["b"]["traffic_wait_s"] > 5.0
    # The closest the two came, from their odometry: apart (more than the sum of their radii), and the same
    # for both; in the table of the shared space too.
    gap = summary["robots"]["a"]["min_separation_m"]
    assert gap == summary["robots"]["b"]["min_separation_m"] and 0.6 < gap < 20.0, gap
    assert "Shared space: the closest robots" in result.stdout and "min separation m" in result.stdout
    # log report finds the same from the recording, step by step.
    report = run_cli("log", "report", str(recording), "--out", str(tmp_path / "report"), timeout=60)
    assert report.returncode == 0, report.stderr
    metrics = read_json(tmp_path / "report" / "metrics.json")
    reported = metrics["robots"]
    assert reported["a"]["min_separation_m"] == pytest.approx(gap, abs=0.05)
    assert "Shared space: the closest robots" in report.stdout
    # The recording holds the deadlock, from when to when, and each robot's wait: the planner's last
    # statuses say what its final health said.
    (deadlock,) = metrics["deadlocks"]
    assert deadlock["robots"] == ["a", "b"] and not deadlock["resolved"], deadlock
    assert 3.0 < deadlock["from_s"] < deadlock["to_s"] <= 12.0 + 0.1, deadlock
    assert "deadlock: a, b from" in report.stdout
    for rid in ("a", "b"):
        assert reported[rid]["traffic_wait_s"] == pytest.approx(summary["robots"][rid]["traffic_wait_s"], abs=0.05)
    # Its scene draws both robots held, in the deadlock's colour, with why.
    with McapLog(recording) as log:
        scene = [msgspec.json.decode(m.message.data) for m in log.few_messages([paths_topic("shared")])]
    held = {e["id"]: e for update in scene for e in update["entities"] if e["id"].endswith("/traffic")}
    assert held["a/traffic"]["texts"][0]["text"] == "deadlock: waiting for b"
    assert held["b/traffic"]["texts"][0]["text"] == "deadlock: waiting for a"


@pytest.mark.timeout(120)
def test_simulate_one_robot_of_a_shared_fleet_runs_the_whole_fleet(tmp_path: Path) -> None:
    """``simulate --fleet F --robot b``: b's reference depends on a's, so it is b's row of the whole run."""
    fleet_file = tmp_path / "crossing.toml"
    fleet_file.write_text(encode_fleet(fleet_of(crossing())))
    runner = CliRunner()
    alone, whole = tmp_path / "b.csv", tmp_path / "whole"
    for args in (["--robot", "b", "--trace", str(alone)], ["--trace", str(whole)]):
        result = runner.invoke(app, ["simulate", "--fleet", str(fleet_file), "--duration", "20", "--json", *args])
        assert result.exit_code == 0, result.output
    assert alone.read_text() == (whole / "b.csv").read_text()
    off = tmp_path / "off.toml"
    off.write_text(encode_fleet(fleet_of(crossing(), "off")))
    result = runner.invoke(app, ["simulate", "--fleet", str(off), "--robot", "b", "--duration", "20", "--trace",
                                 str(tmp_path / "b-off.csv")])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert (tmp_path / "b-off.csv").read_text() != alone.read_text()  # a held b back
