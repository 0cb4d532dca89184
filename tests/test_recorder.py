"""A lockstep fleet recorded by ``fleet launch --record``, read back with the mcap library.

One recorded run (three robots, 4 s of simulated time, real processes over
Zenoh on loopback) is shared by the tests of this module: every channel has
its schema and the counts the fleet's monitor saw; the Foxglove channels
validate against Foxglove's published JSON Schemas and say what the
odometry and references say; the metadata holds the fleet file; the report's
metrics equal the run summary's; process replay of the run passes.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet
from log_helpers import assert_valid_mcap
from mcap.reader import NonSeekingReader, make_reader

from zentrack.schemas.fleet import decode_fleet, load_fleet
from zentrack.schemas.json_schema import packaged_schema
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.topics import parse_key
from zentrack.services.core.run_record import robot_run
from zentrack.services.mcap_log import foxglove_schema

FLEET = "rec"
DURATION = 4.0
FOXGLOVE_SCHEMAS = Path(__file__).resolve().parents[1] / "schemas" / "foxglove"


def _fleet_file(path: Path, header: str = "") -> Path:
    return write_fleet(
        path,
        FLEET,
        [
            robot_table("line-a", path="line", ex0=0.0, ey0=1.0, etheta0=0.523, v0=1.0),
            robot_table("circle-b", path="circle", y0=30.0, omega_ref=0.2, ex0=0.3, ey0=0.8, etheta0=0.2, v0=0.8),
            robot_table("line-c", path="line", y0=60.0, theta0=0.5, ex0=-0.2, ey0=-0.5, etheta0=-0.3, v0=0.5),
        ],
        header,
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``fleet launch --clock lockstep --record``: the file, the run summary, the fleet file."""
    folder = tmp_path_factory.mktemp("recorded")
    fleet_file = _fleet_file(folder / "fleet.toml")
    mcap_file, summary = folder / "run.mcap", folder / "summary.json"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", str(DURATION),
        "--record", str(mcap_file), "--json", str(summary), "--log-dir", str(folder / "logs"),
        timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    return {"folder": folder, "mcap": mcap_file, "summary": read_json(summary), "fleet": fleet_file}


def _read_all(path: Path) -> tuple[Any, list[tuple[Any, Any, Any]]]:
    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return (summary, metadata), messages


@pytest.mark.timeout(90)
def test_every_channel_has_its_schema_and_the_published_counts(recorded: dict[str, Any]) -> None:
    (summary, _), messages = _read_all(recorded["mcap"])
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(messages)
    assert summary.statistics.chunk_count >= 1 and summary.chunk_indexes
    for channel in summary.channels.values():
        assert channel.message_encoding == "json"
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema" and schema.data and schema.name
    # Typed channels: one per key, schema = the packaged JSON Schema, payloads valid against it.
    counts: Counter[str] = Counter()
    validators: dict[int, jsonschema.protocols.Validator] = {}
    for schema, channel, message in messages:
        parsed = parse_key(channel.topic)
        if parsed is None:
            continue
        fleet, robot_id, topic = parsed
        assert fleet == FLEET and channel.metadata["robot_id"] == robot_id and channel.metadata["source"] == "zenoh"
        assert schema.name == topic.schema_name
        assert schema.data.decode() == packaged_schema(topic)
        if schema.id not in validators:
            validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        validators[schema.id].validate(json.loads(message.data))
        decoded = msgspec.json.decode(message.data, type=topic.schema)
        assert decoded.robot_id == robot_id
        assert message.publish_time == round(decoded.stamp * 1e9)
        assert message.sequence == decoded.seq
        counts[topic.kind] += 1
    # The launcher's monitor subscribed to the same keys: what it received is what was published.
    published = recorded["summary"]["messages"]
    for kind in ("odom", "reference", "cmd"):
        assert counts[kind] == published[kind], kind
    steps = round(DURATION / 0.02)
    assert counts["cmd"] >= 3 * steps
    assert not recorded["summary"]["rejected"]
    assert not any(c.topic.endswith("@rejected") for c in summary.channels.values())


def _check_counts_per_channel(summary: Any, messages: list[tuple[Any, Any, Any]]) -> None:
    by_channel = Counter(channel.id for _, channel, _ in messages)
    assert dict(summary.statistics.channel_message_counts) == {c: by_channel.get(c, 0) for c in summary.channels}


@pytest.mark.timeout(60)
def test_file_is_complete_indexed_and_crc_clean(recorded: dict[str, Any]) -> None:
    path: Path = recorded["mcap"]
    (summary, _), messages = _read_all(path)
    _check_counts_per_channel(summary, messages)
    assert_valid_mcap(path)  # footer, CRC-clean chunks, message indexes pointing at the messages
    with path.open("rb") as handle:
        assert sum(1 for _ in NonSeekingReader(handle, validate_crcs=True).iter_messages()) == len(messages)


def _frame_transform_ok(message: dict[str, Any], *, parent: str, child: str, x: float, y: float, theta: float) -> None:
    assert message["parent_frame_id"] == parent and message["child_frame_id"] == child
    assert message["translation"] == {"x": x, "y": y, "z": 0.0}
    rotation = message["rotation"]
    assert rotation["x"] == 0.0 and rotation["y"] == 0.0
    assert math.isclose(rotation["z"], math.sin(theta / 2), abs_tol=1e-15)
    assert math.isclose(rotation["w"], math.cos(theta / 2), abs_tol=1e-15)
    assert set(message["timestamp"]) == {"sec", "nsec"} and 0 <= message["timestamp"]["nsec"] < 10**9


@pytest.mark.timeout(60)
def test_foxglove_channels_validate_against_foxglove_published_schemas(recorded: dict[str, Any]) -> None:
    (_, _), messages = _read_all(recorded["mcap"])
    published = {
        name: (FOXGLOVE_SCHEMAS / f"{name.split('.')[1]}.json").read_bytes()
        for name in ("foxglove.FrameTransform", "foxglove.SceneUpdate")
    }
    for name, data in published.items():
        assert json.loads(data)["title"] == name  # Foxglove's own file for that name
        assert foxglove_schema(name) == data
    validators = {n: jsonschema.Draft202012Validator(json.loads(d)) for n, d in published.items()}
    fleet = load_fleet(recorded["fleet"])
    ids = [r.id for r in fleet.robots]
    latest_odometry: dict[str, Odometry] = {}
    latest_reference: dict[str, ReferencePosture] = {}
    transforms: Counter[str] = Counter()
    scenes = []
    for schema, channel, message in messages:
        if schema.name in validators:
            assert schema.data == published[schema.name] and schema.encoding == "jsonschema"
            body = json.loads(message.data)
            validators[schema.name].validate(body)
        topic = channel.topic
        parsed = parse_key(topic)
        if parsed is not None and parsed[2].kind == "odom":
            latest_odometry[parsed[1]] = msgspec.json.decode(message.data, type=Odometry)
        elif parsed is not None and parsed[2].kind == "reference":
            latest_reference[parsed[1]] = msgspec.json.decode(message.data, type=ReferencePosture)
        elif topic.endswith("/tf") or topic.endswith("/reference_tf"):
            assert schema.name == "foxglove.FrameTransform"
            robot_id = channel.metadata["robot_id"]
            if topic.endswith("/reference_tf"):
                source: Odometry | ReferencePosture = latest_reference[robot_id]
                child = f"{robot_id}/reference"
            else:
                source, child = latest_odometry[robot_id], robot_id
            _frame_transform_ok(body, parent="world", child=child, x=source.x, y=source.y, theta=source.theta)
            assert body["timestamp"]["sec"] * 10**9 + body["timestamp"]["nsec"] == message.log_time
            transforms[topic] += 1
        elif topic.endswith("/paths"):
            assert schema.name == "foxglove.SceneUpdate"
            scenes.append(body)
    # One transform per odometry and per reference received.
    counts = Counter(c.topic for _, c, _ in messages)
    for robot_id in ids:
        assert transforms[f"/derived/{FLEET}/{robot_id}/tf"] == counts[f"zentrack/{FLEET}/{robot_id}/odom"]
        ref_tf = f"/derived/{FLEET}/{robot_id}/reference_tf"
        assert transforms[ref_tf] == counts[f"zentrack/{FLEET}/{robot_id}/reference"]
    # The scene: each robot's reference path as a line from its start, and markers that follow its frames.
    assert scenes
    entities = {e["id"]: e for e in scenes[-1]["entities"]}
    for spec in fleet.robots:
        path = entities[f"{spec.id}/path"]
        assert path["frame_id"] == "world" and len(path["lines"]) == 1
        points = path["lines"][0]["points"]
        assert len(points) >= 2 and math.isclose(points[0]["x"], spec.x0) and math.isclose(points[0]["y"], spec.y0)
        assert entities[f"{spec.id}/body"]["frame_id"] == spec.id and entities[f"{spec.id}/body"]["frame_locked"]
        assert entities[f"{spec.id}/reference"]["frame_id"] == f"{spec.id}/reference"
    circle = entities["circle-b/path"]["lines"][0]["points"]
    radius = 1.0 / 0.2
    centre = (0.0, 30.0 + radius)
    assert all(math.isclose(math.hypot(p["x"] - centre[0], p["y"] - centre[1]), radius, rel_tol=1e-9) for p in circle)


@pytest.mark.timeout(60)
def test_error_channels_equal_the_run_rebuilt_from_its_messages(recorded: dict[str, Any]) -> None:
    """The plotted errors are eq. 2 of each step, the same numbers the report and the launcher use."""
    _, messages = _read_all(recorded["mcap"])
    streams: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    types = {"odom": Odometry, "reference": ReferencePosture, "cmd": AccelerationCommand}
    errors: dict[str, dict[int, dict[str, Any]]] = defaultdict(dict)
    for _, channel, message in messages:
        parsed = parse_key(channel.topic)
        if parsed is not None and parsed[2].kind in types:
            streams[parsed[1]][parsed[2].kind].append(msgspec.json.decode(message.data, type=types[parsed[2].kind]))
        elif channel.topic.endswith("/errors"):
            body = json.loads(message.data)
            assert body["seq"] not in errors[body["robot_id"]], "one errors message per step"
            errors[body["robot_id"]][body["seq"]] = body
    for robot_id, stream in streams.items():
        columns = robot_run(stream["odom"], stream["reference"], stream["cmd"], time_origin=0.0)
        seqs = sorted(errors[robot_id])
        assert len(seqs) == len(columns["t"])
        for name in ("e_x", "e_y", "e_theta"):
            np.testing.assert_array_equal(np.array([errors[robot_id][s][name] for s in seqs]), columns[name])


@pytest.mark.timeout(30)
def test_metadata_holds_the_fleet_file_and_the_software_version(recorded: dict[str, Any]) -> None:
    (_, metadata), _ = _read_all(recorded["mcap"])
    run = metadata["zentrack"]
    fleet = load_fleet(recorded["fleet"])
    assert decode_fleet(run["fleet_toml"]) == fleet
    assert run["clock"] == "lockstep" and run["fleet_name"] == FLEET
    assert run["software"] == "zentrack" and run["software_version"]
    finished = metadata["zentrack.recording"]
    assert json.loads(finished["rejected"]) == {}
    assert sum(json.loads(finished["recorded"]).values()) > 0


@pytest.mark.timeout(60)
def test_log_info_lists_robots_channels_and_counts(recorded: dict[str, Any]) -> None:
    result = run_cli("log", "info", str(recorded["mcap"]), "--json", timeout=30)
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["robots"] == sorted(["line-a", "circle-b", "line-c"]) and info["fleet"] == FLEET
    assert 0 < info["duration_s"] < 60
    by_topic = {c["topic"]: c for c in info["channels"]}
    for kind, count in recorded["summary"]["messages"].items():
        recorded_count = sum(
            c["messages"] for t, c in by_topic.items() if t.startswith("zentrack/") and t.endswith(f"/{kind}")
        )
        assert recorded_count == count
    assert by_topic[f"zentrack/{FLEET}/line-a/odom"]["schema"] == "zentrack.Odometry"
    assert by_topic[f"/derived/{FLEET}/line-a/tf"]["schema"] == "foxglove.FrameTransform"
    assert by_topic[f"/derived/{FLEET}/paths"]["schema"] == "foxglove.SceneUpdate"
    assert info["messages"] == sum(c["messages"] for c in info["channels"])
    text = run_cli("log", "info", str(recorded["mcap"]), timeout=30)
    assert text.returncode == 0 and "foxglove.FrameTransform" in text.stdout


@pytest.mark.timeout(90)
def test_report_metrics_equal_the_run_summary(recorded: dict[str, Any]) -> None:
    out = recorded["folder"] / "report"
    result = run_cli("log", "report", str(recorded["mcap"]), "--out", str(out), timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    report = read_json(out / "metrics.json")
    assert report["robots"] == recorded["summary"]["robots"]
    assert all(report["robots"][r]["steps"] == round(DURATION / 0.02) for r in report["robots"])
    for name in ("line-a", "circle-b", "line-c", "fleet"):
        png = (out / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000
    markdown = (out / "metrics.md").read_text()
    assert markdown.count("\n| ") == 1 + 3  # the header row and one row per robot
    assert "| circle-b |" in markdown


@pytest.mark.timeout(60)
def test_log_check_passes_on_the_recorded_run(recorded: dict[str, Any]) -> None:
    result = run_cli("log", "check", str(recorded["mcap"]), "--json", timeout=45)
    assert result.returncode == 0, result.stdout + result.stderr
    check = json.loads(result.stdout)
    assert check["passed"] and check["max_difference"] <= 1e-9
    assert check["steps"] == 3 * round(DURATION / 0.02)
    assert all(r["unanswered"] == 0 and r["no_reference"] == 0 for r in check["robots"].values())
    # A changed controller is caught, at once.
    changed = run_cli("log", "check", str(recorded["mcap"]), "--ce", "0.7", timeout=45)
    assert changed.returncode == 1, changed.stdout + changed.stderr
    assert "FAIL" in changed.stdout
