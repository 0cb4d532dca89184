"""A recording's clock comes from its metadata, not from the size of its stamps.

The clock decides how a recorded run is rebuilt (``core.run_record``): in lockstep an odometry is paired with
the reference of the same step, in real time with the newest by stamp. A real-time robot of another make may
stamp with its own clock from 0, stamps a guess by size would call simulated time; the recorder writes the
run's clock into the ``zentrack`` metadata, and the log tools read it there. A recording without that field
(not written by zentrack's recorder) keeps the rule of before: lockstep when its stamps are simulated time.
The recordings are real MCAP files written by the recorder's write path (``FleetRecording``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import pytest
from log_helpers import Item, wire_items
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.settings import Clock
from zentrack.services.logs.columns import read_columns, run_of, time_origin_of
from zentrack.services.logs.errors import LogError
from zentrack.services.logs.layout import METADATA_RUN
from zentrack.services.logs.reader import McapLog
from zentrack.services.logs.writer import LogWriter
from zentrack.services.recorder.logic import FleetRecording

STEPS = 40
OWN_CLOCK_START = 12.0
"""s: where the robot's own clock stood at step 0 (time since it booted), far below any Unix time."""
SEQ_OFFSET = 1000
"""The planner's seq runs ahead of the robot's (a planner restarted with another epoch): only the stamps pair."""


def _items(fleet: FleetConfig) -> list[Item]:
    """A real-time run stamped by the robot's own clock: reference k (seq k + SEQ_OFFSET), odometry k and its
    command, in the order a controller answers them."""
    rid, dt = fleet.robots[0].id, fleet.controller.dt
    items: list[Item] = []
    at = 1_800_000_000_000_000_000
    for k in range(STEPS):
        stamp = OWN_CLOCK_START + k * dt
        reference = ReferencePosture(robot_id=rid, seq=k + SEQ_OFFSET, stamp=stamp, x=k * dt, y=0.0, theta=0.0,
                                     v=1.0, omega=0.0)  # fmt: skip
        odometry = Odometry(robot_id=rid, seq=k, stamp=stamp, x=k * dt - 0.1, y=0.2, theta=0.05, v=0.9, omega=0.0)
        command = AccelerationCommand(robot_id=rid, seq=k, stamp=stamp, linear_accel=0.1, angular_accel=-0.1)
        for j, (kind, message) in enumerate((("reference", reference), ("odom", odometry), ("cmd", command))):
            items += wire_items(fleet.name, kind, [message], at + k * 20_000_000 + j * 1_000_000, batched=False)
    return items


def _record(path: Path, fleet: FleetConfig, clock: Clock) -> None:
    with path.open("wb") as handle:
        recording = FleetRecording(handle, fleet, clock=clock, epoch=None)
        recording.write(_items(fleet))
        recording.finish()


@pytest.fixture
def fleet() -> FleetConfig:
    return generated_fleet(robots=1, path="line", name="ownclock")


def _rebuilt_steps(path: Path) -> int:
    """Rows of the robot's run as ``log report`` rebuilds it (``cli/log.py``'s ``_report_runs``)."""
    with McapLog(path) as log:
        fleet = log.fleet()
        streams = read_columns(log)
        origin = time_origin_of(streams, log.clock, epoch=log.epoch, dt=fleet.controller.dt)
        run = run_of(streams[fleet.robots[0].id], origin=origin, reference_timeout=0.5, clock=log.recorded_clock)
    return len(run["t"])


def test_a_real_time_run_stamped_from_zero_is_paired_by_stamp(tmp_path: Path, fleet: FleetConfig) -> None:
    """The metadata says real time: every step pairs by stamp, though the stamps look like simulated time."""
    path = tmp_path / "own-clock.mcap"
    _record(path, fleet, "real-time")
    with McapLog(path) as log:
        assert log.recorded_clock == "real-time" and log.clock == "real-time"
    assert _rebuilt_steps(path) == STEPS


@pytest.mark.system  # matplotlib's figures: a second or two
def test_log_report_of_such_a_run_counts_every_step(tmp_path: Path, fleet: FleetConfig) -> None:
    path = tmp_path / "own-clock.mcap"
    _record(path, fleet, "real-time")
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["log", "report", str(path), "--out", str(out)], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert '"steps": 40' in (out / "metrics.json").read_text()


def test_a_lockstep_run_is_paired_by_step(tmp_path: Path, fleet: FleetConfig) -> None:
    """The same messages recorded as lockstep: no reference has its odometry's seq, so no step pairs."""
    path = tmp_path / "lockstep.mcap"
    _record(path, fleet, "lockstep")
    with McapLog(path) as log:
        assert log.recorded_clock == "lockstep"
    assert _rebuilt_steps(path) == 0


def test_a_recording_without_the_clock_field_keeps_the_rule_of_before(
    tmp_path: Path, fleet: FleetConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No ``clock`` in the metadata: the stamps below 10⁸ s are taken for simulated time (lockstep pairing, so
    no step pairs here), and ``log info``/``log check`` call the run real time, as they did."""
    add_metadata = LogWriter.add_metadata

    def without_clock(self: LogWriter, name: str, data: Mapping[str, str]) -> None:
        add_metadata(self, name, {k: v for k, v in data.items() if not (name == METADATA_RUN and k == "clock")})

    monkeypatch.setattr(LogWriter, "add_metadata", without_clock)
    path = tmp_path / "older.mcap"
    _record(path, fleet, "real-time")
    monkeypatch.undo()
    with McapLog(path) as log:
        assert "clock" not in log.run and log.recorded_clock is None and log.clock == "real-time"
    assert _rebuilt_steps(path) == 0
    info = CliRunner().invoke(app, ["log", "info", str(path)], env={"COLUMNS": "200"})
    assert info.exit_code == 0, info.output


def test_a_clock_that_is_neither_is_refused_by_name(
    tmp_path: Path, fleet: FleetConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    add_metadata = LogWriter.add_metadata

    def odd_clock(self: LogWriter, name: str, data: Mapping[str, str]) -> None:
        add_metadata(self, name, {**data, "clock": "sundial"} if name == METADATA_RUN else data)

    monkeypatch.setattr(LogWriter, "add_metadata", odd_clock)
    path = tmp_path / "odd.mcap"
    _record(path, fleet, "real-time")
    monkeypatch.undo()
    with McapLog(path) as log, pytest.raises(LogError, match="the recorded clock is 'sundial'"):
        _ = log.clock
