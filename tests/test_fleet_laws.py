"""A live fleet runs the law its file names: ``[controller] law = "kanayama"`` (or pure pursuit).

A lockstep ``fleet launch`` of a line, a circle and a route equals ``zentrack simulate`` with that law
row for row, its robots track, and process replay (``zentrack log check``) reads the law from the
recorded fleet file: the recording checks with it, and fails with the Xu–Yang law in its place.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet
from support import approx_metrics
from test_fleet_lockstep import read_csv

from zentrack.schemas.fleet import load_fleet
from zentrack.services.core.simulation import TRACE_COLUMNS, simulate_trace

pytestmark = pytest.mark.system  # launches whole fleets of service processes

DURATION = 12.0
ROBOTS = [
    robot_table("line-a", path="line", ey0=1.0, etheta0=0.523, v0=1.0),
    robot_table("circle-b", path="circle", y0=30.0, omega_ref=0.1, ex0=0.4, ey0=-0.7, etheta0=0.3, v0=0.6),
    robot_table("route-c", path="route", y0=60.0, ey0=0.5)
    + "[[robots.route]]\nline = 4.0\n[[robots.route]]\narc = 90.0\nradius = 3.0\n[[robots.route]]\nline = 20.0\n",
]


@pytest.mark.timeout(150)
@pytest.mark.parametrize("law", ["kanayama", "pure-pursuit"])
def test_a_lockstep_fleet_runs_its_law_as_simulate_and_replays_with_it(tmp_path: Path, law: str) -> None:
    fleet_file = write_fleet(tmp_path / "fleet.toml", "laws", ROBOTS, f'[controller]\nlaw = "{law}"\n')
    fleet = load_fleet(fleet_file)
    assert fleet.controller.law == law
    out, traces, recording = tmp_path / "out.json", tmp_path / "traces", tmp_path / "run.mcap"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", str(DURATION),
        "--trace-dir", str(traces), "--json-out", str(out), "--record", str(recording),
        "--log-dir", str(tmp_path / "logs"), timeout=90,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["failures"] == [] and summary["events"] == [], summary

    expected = simulate_trace(fleet.robots, fleet.controller, duration=DURATION, limits=fleet.robot_limits)
    for i, robot in enumerate(fleet.robots):
        got = read_csv(traces / f"{robot.id}.csv")
        for name in TRACE_COLUMNS:
            want = expected.t if name == "t" else getattr(expected, name)[:, i]
            np.testing.assert_allclose(got[name], want, rtol=0, atol=1e-9, err_msg=f"{law} {robot.id}.{name}")
        assert summary["robots"][robot.id] == approx_metrics(expected.metrics(i), rel=0, abs=1e-9), robot.id
        # The robots track: landed inside 5 cm of their references and there at the end.
        assert summary["robots"][robot.id]["settled"], (law, robot.id, summary["robots"][robot.id])
        assert np.hypot(got["e_x"][-1], got["e_y"][-1]) < 0.05, (law, robot.id)

    own = run_cli("log", "check", str(recording), "--json", timeout=60)
    assert own.returncode == 0, own.stdout + own.stderr
    checked = json.loads(own.stdout)
    assert checked["passed"] and checked["params"]["law"] == law and checked["max_difference"] < 1e-9, checked
    xu_yang = write_fleet(tmp_path / "xu-yang.toml", "laws", ROBOTS)
    other = run_cli("log", "check", str(recording), "--params", str(xu_yang), "--json", timeout=60)
    assert other.returncode == 1, other.stdout + other.stderr
    assert json.loads(other.stdout)["params"]["law"] == "xu-yang"
