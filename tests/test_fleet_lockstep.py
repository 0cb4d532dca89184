"""A lockstep fleet run over Zenoh equals the offline simulator, step for step.

Three robots (one on a line, two on circles turning either way, each with its
own initial errors) run as planner, controller and robot-sim processes (or two
shards of them, ``--shards 2``); each
robot's CSV trace from ``fleet launch --trace-dir`` must equal
``simulate_trace`` row for row to 1e-9, and the JSON metrics must equal
``Trace.metrics``; with robot models too, every field set (``[model]`` and a
``[robots.model]``), split into two shards: each robot's random draws are its
own, whichever process simulates it.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet
from support import approx_metrics

from zentrack.schemas.fleet import load_fleet
from zentrack.services.core.simulation import TRACE_COLUMNS, simulate_trace, step_count

pytestmark = pytest.mark.system  # launches whole fleets of service processes

DURATION = 6.0
EVERY_MODEL_FIELD = """[model]
lag = 0.2
latency = 0.04
odometry_latency = 0.02
jitter = 0.03
position_noise = 0.01
heading_noise = 0.01
drift = 0.002
slip = [0.0, 0.05]
wheel_base = 0.5
wheel_radius = 0.1
max_wheel_speed = 12.0
seed = 7
"""


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    header, body = rows[0], rows[1:]
    assert tuple(header) == TRACE_COLUMNS
    return {name: np.array([float(row[j]) for row in body]) for j, name in enumerate(header)}


@pytest.mark.timeout(90)
@pytest.mark.parametrize(
    ("wire", "shards", "models"),
    [("columns", 1, False), ("robot", 1, False), ("columns", 2, False), ("columns", 2, True)],
    ids=["columnar", "per-robot", "columnar, --shards 2", "robot models, --shards 2"],
)
def test_lockstep_fleet_equals_offline_simulator(tmp_path: Path, wire: str, shards: int, models: bool) -> None:
    """On every wire, and split into two shards (a planner, a controller and a robot-sim each), the same
    run to the last digit; with robot models as well."""
    own_model = "[robots.model]\nlag = 0.3\nseed = 2\n" if models else ""
    fleet_file = write_fleet(
        tmp_path / "fleet.toml",
        "lockstep3",
        [
            robot_table("line-a", path="line", ex0=0.0, ey0=1.0, etheta0=0.523, v0=1.0),
            robot_table("circle-b", path="circle", y0=30.0, omega_ref=0.1, ex0=0.3, ey0=0.8, etheta0=0.2, v0=0.8)
            + own_model,
            robot_table(
                "circle-c", path="circle", y0=60.0, theta0=0.5, radius=-8.0, ex0=-0.4, ey0=-0.6, etheta0=-0.3, v0=0.5
            ),
        ],
        header=EVERY_MODEL_FIELD if models else "",
    )
    fleet = load_fleet(fleet_file)
    out, traces = tmp_path / "out.json", tmp_path / "traces"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", str(DURATION),
        "--trace-dir", str(traces), "--json-out", str(out), "--log-dir", str(tmp_path / "logs"),
        "--wire", wire, *(["--shards", str(shards)] if shards > 1 else []),
        timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "lost" not in result.stderr, result.stderr
    summary = read_json(out)
    assert summary["failures"] == [] and summary["events"] == [], summary

    robot_models = fleet.robot_models()
    expected = simulate_trace(
        fleet.robots, fleet.controller, duration=DURATION, limits=fleet.robot_limits,
        models=[robot_models[r.id] for r in fleet.robots],
    )  # fmt: skip
    assert any(robot_models.values()) == models
    steps = step_count(DURATION, fleet.controller.dt)
    assert expected.t.shape == (steps,)
    for i, robot in enumerate(fleet.robots):
        got = read_csv(traces / f"{robot.id}.csv")
        assert got["t"].shape == (steps,), f"{robot.id}: {got['t'].size} rows, expected every one of {steps} steps"
        for name in TRACE_COLUMNS:
            want = expected.t if name == "t" else getattr(expected, name)[:, i]
            np.testing.assert_allclose(got[name], want, rtol=0, atol=1e-9, err_msg=f"{robot.id}.{name}")

        metrics, want_metrics = summary["robots"][robot.id], expected.metrics(i)
        assert set(metrics) == set(want_metrics)
        assert metrics["steps"] == want_metrics["steps"] == steps
        assert metrics == approx_metrics(want_metrics, rel=0, abs=1e-9), robot.id
    if shards > 1:
        # Controller i hears only planner i's reference batches and robot-sim i's odometry batches
        # (--references-from, --odometry-from), and planner i's batch holds only shard i's robots: what
        # it received is its own robots' odometry and references, each step, plus a few resends. Another
        # shard's reference or odometry would add a robot's step count at least.
        for i in range(shards):
            received = summary["services"][f"controller-{i}"]["received"]
            own = len(fleet.robots[i::shards])
            assert steps * 2 * own <= received <= steps * 2 * own * 1.05, (i, received, steps, own)
            assert summary["services"][f"planner-{i}"]["sent"] <= steps * own * 1.05, summary["services"]
            # And robot-sim i hears only controller i's command batches (--commands-from).
            assert summary["services"][f"robot-sim-{i}"]["received"] <= steps * own * 1.05, summary["services"]
