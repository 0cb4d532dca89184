"""Routes and trajectories in whole fleets: lockstep equals the offline simulator, real time tracks them."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import read_json, run_cli, write_fleet
from test_route import ROUTE, SQUARE, route_samples, write_trajectory

from zentrack.schemas.fleet import load_fleet
from zentrack.services.core.simulation import TRACE_COLUMNS, simulate_trace, step_count

pytestmark = pytest.mark.system  # whole fleets of service processes


def fleet_file(tmp_path: Path, name: str) -> Path:
    write_trajectory(tmp_path / "plan.csv", route_samples(every=0.1, duration=30.0))
    robots = [
        f'[[robots]]\nid = "route"\npath = "route"\nroute = {ROUTE}\n',
        f'[[robots]]\nid = "loop"\npath = "route"\ny0 = 30.0\nloop = true\nroute = [{SQUARE}]\n'
        "ey0 = -0.8\netheta0 = -0.3\n",
        '[[robots]]\nid = "plan"\npath = "trajectory"\ntrajectory = "plan.csv"\nex0 = 0.4\n',
        '[[robots]]\nid = "circle"\npath = "circle"\ny0 = 90.0\nomega_ref = 0.1\n',
    ]
    # route and plan drive one route, on purpose: shared space would hold one behind the other.
    return write_fleet(tmp_path / "fleet.toml", name, robots, header='[traffic]\nmode = "off"\n')


def read_trace(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return {name: np.array([float(r[j]) for r in rows[1:]]) for j, name in enumerate(rows[0])}


@pytest.mark.timeout(150)
def test_a_lockstep_fleet_of_every_path_kind_equals_the_offline_simulator(tmp_path: Path) -> None:
    file = fleet_file(tmp_path, "routes-lockstep")
    fleet = load_fleet(file)
    duration = 20.0
    traces, out = tmp_path / "traces", tmp_path / "out.json"
    result = run_cli(
        "fleet", "launch", str(file), "--clock", "lockstep", "--duration", str(duration), "--trace-dir", str(traces),
        "--json-out", str(out), "--log-dir", str(tmp_path / "logs"), timeout=130,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    expected = simulate_trace(fleet.robots, fleet.controller, duration=duration, limits=fleet.robot_limits)
    steps = step_count(duration, fleet.controller.dt)
    for i, robot in enumerate(fleet.robots):
        got = read_trace(traces / f"{robot.id}.csv")
        assert got["t"].shape == (steps,), robot.id
        for name in TRACE_COLUMNS:
            want = expected.t if name == "t" else getattr(expected, name)[:, i]
            np.testing.assert_allclose(got[name], want, rtol=0, atol=1e-9, err_msg=f"{robot.id}.{name}")


@pytest.mark.timeout(120)
def test_a_real_time_fleet_tracks_routes_and_trajectories(tmp_path: Path) -> None:
    file = fleet_file(tmp_path, "routes-rt")
    out, record = tmp_path / "out.json", tmp_path / "run.mcap"
    result = run_cli(
        "fleet", "launch", str(file), "--duration", "24", "--json-out", str(out), "--record", str(record),
        "--log-dir", str(tmp_path / "logs"), timeout=100,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    for robot_id, metrics in summary["robots"].items():
        assert metrics["final_position_error_m"] < 0.05, (robot_id, metrics)
    info = run_cli("log", "info", str(record), timeout=60)
    assert info.returncode == 0, info.stderr
