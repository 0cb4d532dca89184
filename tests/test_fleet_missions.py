"""A lockstep fleet given missions by its fleet file equals ``zentrack simulate --fleet`` bit for bit.

Three robots: an idle one sent to a goal, one on a line re-routed through waypoints with a stop queued
behind them, one on a circle stopped. The planner, controller and robot-sim run as processes over Zenoh;
every column of every robot's trace from ``fleet launch --trace-dir`` equals, to the last bit, the trace
``zentrack simulate --fleet FILE --trace DIR`` writes for the same file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet
from test_fleet_lockstep import read_csv

from zentrack.schemas.fleet import load_fleet
from zentrack.services.core.simulation import TRACE_COLUMNS, step_count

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
