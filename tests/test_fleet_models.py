"""A real-time fleet with robot models: ``fleet launch --model`` runs, and the recording keeps the model.

Real time cannot equal ``simulate`` (the wall clock decides which command a period executes); lockstep
does, bit for bit, with every model field set (tests/test_fleet_lockstep.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fleet_helpers import read_json, run_cli

from zentrack.schemas.robot_model import RobotModel
from zentrack.services.logs.reader import McapLog

pytestmark = pytest.mark.system  # launches a fleet of service processes

MODEL = "lag=0.1,latency=0.04,position_noise=0.002,seed=4"


@pytest.mark.timeout(60)
def test_realtime_fleet_with_a_model_runs_and_records_the_model(tmp_path: Path) -> None:
    out, recording = tmp_path / "out.json", tmp_path / "run.mcap"
    result = run_cli(
        "fleet", "launch", "--robot-count", "2", "--path", "line", "--model", MODEL, "--duration", "8",
        "--json-out", str(out), "--record", str(recording), "--log-dir", str(tmp_path / "logs"),
        timeout=50,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["failures"] == [] and summary["events"] == [], summary
    assert len(summary["robots"]) == 2
    for robot_id, metrics in summary["robots"].items():
        assert metrics["steps"] >= 350, (robot_id, metrics)
        # A lagging, late base still lands near its line (the limit cycle of issue 25 stays within 0.2 m).
        assert metrics["final_position_error_m"] < 0.2, (robot_id, metrics)
    with McapLog(recording) as log:
        fleet = log.fleet()
    assert fleet.model == RobotModel(lag=0.1, latency=0.04, position_noise=0.002, seed=4)
    assert fleet.model_for("r0") == fleet.model
