"""The robot model's configuration: the fleet file's ``[model]`` and ``[robots.model]``, ``fleet launch --model``
and the recording that keeps them.

Bad input is refused with the file and line of the field, before anything starts: a negative or
non-finite value, an unknown field, a wheel geometry given in part, a slip of 1 or more, a delay the
services' timeouts do not allow (the robot-sim's command_timeout, the controller's odometry_timeout).
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from typer.testing import CliRunner

from zentrack.cli.fleet import with_model
from zentrack.cli.main import app
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import decode_fleet, encode_fleet, generated_fleet
from zentrack.schemas.robot_model import RobotModel, parse_model
from zentrack.services.logs.reader import McapLog
from zentrack.services.recorder.logic import FleetRecording

FLEET = """\
name = "models"
[model]
lag = 0.2
{fleet_model}
[[robots]]
id = "r0"
[[robots]]
id = "r1"
[robots.model]
{robot_model}
"""


def fleet_text(fleet_model: str = "", robot_model: str = "seed = 1") -> str:
    return FLEET.format(fleet_model=fleet_model, robot_model=robot_model)


def test_a_robot_takes_the_fleets_model_under_its_own_fields() -> None:
    fleet = decode_fleet(fleet_text("latency = 0.04", "lag = 0.1\nslip = [0.0, 0.1]"))
    assert fleet.model_for("r0") == RobotModel(lag=0.2, latency=0.04)
    assert fleet.model_for("r1") == RobotModel(lag=0.1, latency=0.04, slip=(0.0, 0.1))
    assert fleet.robot_models() == {"r0": fleet.model_for("r0"), "r1": fleet.model_for("r1")}
    assert decode_fleet('name = "plain"\n[[robots]]\nid = "r0"\n').model_for("r0") is None


@pytest.mark.parametrize(
    ("fleet_model", "robot_model", "line", "says"),
    [
        ("", "lag = -0.1", 10, "model.lag must be >= 0"),
        ("jitter = nan", "", 4, "model.jitter must be a finite number"),
        ("", "position_noise = inf", 10, "model.position_noise must be a finite number"),
        ("", "lagg = 0.1", 10, "unknown field `lagg`"),
        ("", "slip = 1.0", 10, "model.slip must be in [0, 1)"),
        ("slip = [0.2, 0.1]", "", 4, "needs low <= high"),
        ("", "seed = -1", 10, "model.seed must be an integer"),
        ("", 'lag = "fast"', 10, "Expected `float | null`"),
        ("wheel_base = 0.5\nwheel_radius = 0.1", "", 4, "needs wheel_base, wheel_radius, max_wheel_speed together"),
        ("", "max_wheel_speed = 0", 10, "model.max_wheel_speed must be > 0"),
        ("", "latency = 0.5", 10, "robots[r1].model.latency = 0.5 s must be below [services] command_timeout"),
        ("latency = 0.3\njitter = 0.25", "", 4, "latency = 0.3 s + jitter = 0.55 s must be below [services] command"),
        ("odometry_latency = 0.6", "", 4, "model.odometry_latency = 0.6 s must be below [services] odometry_timeout"),
    ],
)
def test_bad_model_fields_are_refused_at_their_line(fleet_model: str, robot_model: str, line: int, says: str) -> None:
    with pytest.raises(ConfigError) as error:
        decode_fleet(fleet_text(fleet_model, robot_model), source="fleet.toml")
    message = str(error.value)
    assert message.startswith(f"fleet.toml:{line}: "), message
    assert says in message, message


def test_a_longer_timeout_allows_a_longer_latency() -> None:
    longer = 'name = "models"\n[services]\ncommand_timeout = 1.0'
    text = fleet_text("", "latency = 0.5").replace('name = "models"', longer)
    assert decode_fleet(text).model_for("r1") == RobotModel(lag=0.2, latency=0.5)


def test_only_a_simulated_robot_has_a_model() -> None:
    text = fleet_text().replace('id = "r1"', 'id = "r1"\nexternal = true')
    with pytest.raises(ConfigError, match=r"^fleet.toml:8: robots\[r1\].model: only a simulated robot"):
        decode_fleet(text, source="fleet.toml")


def test_model_option_parses_every_field() -> None:
    text = (
        "lag=0.2,latency=0.04,odometry_latency=0.02,jitter=0.01,position_noise=0.01,heading_noise=0.02,"
        "drift=-0.001,slip=0.05:0.1,wheel_base=0.5,wheel_radius=0.1,max_wheel_speed=12,seed=3"
    )
    assert parse_model(text) == RobotModel(
        lag=0.2, latency=0.04, odometry_latency=0.02, jitter=0.01, position_noise=0.01, heading_noise=0.02,
        drift=-0.001, slip=(0.05, 0.1), wheel_base=0.5, wheel_radius=0.1, max_wheel_speed=12.0, seed=3,
    )  # fmt: skip
    assert parse_model(" lag = 0.1 , slip=0.2 ") == RobotModel(lag=0.1, slip=0.2)
    for bad, says in (
        ("lag", "not FIELD=VALUE"),
        ("lag=", "not FIELD=VALUE"),
        ("lagg=1", "unknown field 'lagg'"),
        ("lag=fast", "model.lag must be a number"),
        ("seed=1.5", "model.seed must be a number"),
        ("lag=-1", "model.lag must be >= 0"),
    ):
        with pytest.raises(ConfigError, match=says):
            parse_model(bad)


@pytest.mark.parametrize(
    ("model", "says"),
    [
        ("lag=-0.2", "model.lag must be >= 0"),
        ("latency=0.6", "must be below [services] command_timeout (0.5 s)"),
        ("lagg=0.2", "unknown field 'lagg'"),
    ],
)
def test_fleet_launch_refuses_a_bad_model_before_starting_anything(model: str, says: str) -> None:
    result = CliRunner().invoke(app, ["fleet", "launch", "--robot-count", "2", "--model", model])
    assert result.exit_code == 2, result.output
    assert f"--model {model!r}: " in result.output and says in result.output, result.output


def test_the_recording_keeps_the_model_settings(tmp_path: Path) -> None:
    fleet = decode_fleet(fleet_text("latency = 0.04\ndrift = -0.002", "slip = [0.0, 0.1]\nseed = 9"))
    assert decode_fleet(encode_fleet(fleet)) == fleet
    stream = io.BytesIO()
    FleetRecording(stream, fleet, clock="lockstep").finish()
    path = tmp_path / "run.mcap"
    path.write_bytes(stream.getvalue())
    with McapLog(path) as log:
        recorded = log.fleet()
    assert (
        recorded.model_for("r1")
        == fleet.model_for("r1")
        == RobotModel(lag=0.2, latency=0.04, drift=-0.002, slip=(0.0, 0.1), seed=9)
    )


def test_generated_fleet_takes_the_model() -> None:
    fleet = with_model(generated_fleet(robots=3, path="line"), "lag=0.2,latency=0.04")
    assert fleet.model_for("r2") == RobotModel(lag=0.2, latency=0.04)
    assert decode_fleet(encode_fleet(fleet)).model == fleet.model
