"""Lockstep fleets recorded by ``fleet launch --record``, read back with the mcap library; the write path on its own.

One recorded run per wire (three robots, 4 s of simulated time, real
processes over Zenoh on loopback) is shared by the tests of this module: the
default batched wire (``zentrack/<fleet>/@batch/<kind>/<sender>``) and
``--wire robot`` (one key per robot and kind). On both, every channel has its
schema and the counts (robot messages, a batch counting its items) the
fleet's monitor saw; the Foxglove channels validate against Foxglove's
published JSON Schemas and say what the odometry and references say; the
tracking errors are the launcher's; the metadata holds the fleet file; the
report's metrics equal the run summary's; process replay of the run passes.

``FleetRecording`` is also fed batches of our own: a batch is recorded whole
or rejected whole, and both wires derive the same errors for the same steps.
"""

from __future__ import annotations

import io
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
from log_helpers import KINDS, SENDERS, Item, assert_valid_mcap, columnar_batch, step_messages, traffic, wire_items
from mcap.reader import NonSeekingReader, make_reader
from support import approx_metrics

from zentrack.schemas.columnar import COLUMNAR_KINDS, ODOMETRY_COLUMNS
from zentrack.schemas.fleet import FleetConfig, decode_fleet, generated_fleet, load_fleet
from zentrack.schemas.json_schema import packaged_schema
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.missions import Goto, MissionStatus
from zentrack.schemas.settings import ServiceSettings
from zentrack.schemas.topics import MISSION_STATE, TOPIC_BY_KIND, parse_batch_key, parse_key
from zentrack.services.core.run_record import robot_run
from zentrack.services.logs.layout import foxglove_schema, paths_topic
from zentrack.services.logs.reader import McapLog
from zentrack.services.recorder.logic import FleetRecording, default_derived_rate
from zentrack.services.runtime import columnar

FLEET = "rec"
DURATION = 4.0
STEPS = round(DURATION / 0.02)
ROBOTS = ("line-a", "circle-b", "line-c")
FOXGLOVE_SCHEMAS = Path(__file__).resolve().parents[1] / "schemas" / "foxglove"
TYPES: dict[str, type[Any]] = {"odom": Odometry, "reference": ReferencePosture, "cmd": AccelerationCommand}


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


@pytest.fixture(scope="module", params=["columns", "robot"])
def recorded(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``fleet launch --clock lockstep --record --wire W``: the file, the run summary, the fleet file, the wire.

    Recorded with ``--derived-rate 0``: these tests check the derived channels of every step; the default
    rate is checked on the write path (``test_derived_rate_*``) and by the log tools' tests."""
    wire = request.param
    folder = tmp_path_factory.mktemp(f"recorded-{wire}")
    fleet_file = _fleet_file(folder / "fleet.toml")
    mcap_file, summary = folder / "run.mcap", folder / "summary.json"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", str(DURATION), "--wire", wire,
        "--record", str(mcap_file), "--derived-rate", "0", "--json-out", str(summary),
        "--log-dir", str(folder / "logs"),
        timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    return {"folder": folder, "mcap": mcap_file, "summary": read_json(summary), "fleet": fleet_file, "wire": wire}


def _read_all(path: Path) -> tuple[Any, list[tuple[Any, Any, Any]]]:
    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return (summary, metadata), messages


def _robot_messages(messages: list[tuple[Any, Any, Any]]) -> dict[str, dict[str, list[Any]]]:
    """Each robot's odometry, references and commands in file order, from its own channels and from batches."""
    streams: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for _, channel, message in messages:
        parsed = parse_key(channel.topic)
        if parsed is not None and parsed[2].kind in TYPES:
            streams[parsed[1]][parsed[2].kind].append(msgspec.json.decode(message.data, type=TYPES[parsed[2].kind]))
        batch = parse_batch_key(channel.topic)
        if batch is not None:
            for item in columnar.decode(COLUMNAR_KINDS[batch[2].kind], message.data).messages():
                streams[item.robot_id][batch[2].kind].append(item)  # type: ignore[attr-defined]
    return streams


@pytest.mark.system
@pytest.mark.timeout(120)
def test_every_channel_has_its_schema_and_the_published_counts(recorded: dict[str, Any]) -> None:
    (summary, metadata), messages = _read_all(recorded["mcap"])
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(messages)
    assert summary.statistics.chunk_count >= 1 and summary.chunk_indexes
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        if parse_batch_key(channel.topic) is not None:  # a columnar batch, with its message definition
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert schema.data.decode() == COLUMNAR_KINDS[channel.metadata["kind"]].definition()
            continue
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema" and schema.data and schema.name
    # Typed channels: one per key, schema = the packaged JSON Schema, payloads valid against it.
    counts: Counter[str] = Counter()
    channels_by_wire: Counter[str] = Counter()
    validators: dict[int, jsonschema.protocols.Validator] = {}
    for schema, channel, message in messages:
        parsed, batch = parse_key(channel.topic), parse_batch_key(channel.topic)
        if parsed is None and batch is None:
            continue
        topic = parsed[2] if parsed is not None else batch[2]  # type: ignore[index]
        assert channel.metadata["source"] == "zenoh" and channel.metadata["kind"] == topic.kind
        if parsed is not None:
            assert schema.name == topic.schema_name
            assert schema.data.decode() == packaged_schema(topic)
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[schema.id].validate(json.loads(message.data))
            decoded = msgspec.json.decode(message.data, type=topic.schema)
        else:
            assert schema.name == COLUMNAR_KINDS[topic.kind].name
            step = columnar.decode(COLUMNAR_KINDS[topic.kind], message.data)
        if parsed is not None:
            fleet, robot_id, _ = parsed
            assert fleet == FLEET and channel.metadata["robot_id"] == robot_id
            assert decoded.robot_id == robot_id
            first = decoded
            counts[topic.kind] += 1
        else:
            fleet, sender, _ = batch  # type: ignore[misc]
            assert fleet == FLEET and channel.metadata["sender"] == sender == step.sender
            assert len(step) and set(step.robot_ids) <= set(ROBOTS)
            first = step.first()
            counts[topic.kind] += len(step)
        # publish_time and sequence: the message's (a batch's first item's) stamp and seq
        assert message.publish_time == round(first.stamp * 1e9)
        assert message.sequence == first.seq
        channels_by_wire["batch" if batch is not None else f"robot {topic.kind}"] += 1
    # The wire asked for is the one recorded; status always goes per robot.
    if recorded["wire"] == "columns":
        assert set(channels_by_wire) == {"batch", "robot status"}
        batch_topics = {c.topic for c in summary.channels.values() if parse_batch_key(c.topic) is not None}
        assert batch_topics == {f"zentrack/{FLEET}/@batch/odom/robot-sim", f"zentrack/{FLEET}/@batch/reference/planner",
                                f"zentrack/{FLEET}/@batch/cmd/controller"}  # fmt: skip
    else:
        assert "batch" not in channels_by_wire and channels_by_wire["robot odom"] >= 3 * STEPS
    # The launcher's monitor subscribed to the same keys: what it received is what was published.
    published = recorded["summary"]["messages"]
    for kind in ("odom", "reference", "cmd"):
        assert counts[kind] == published[kind], kind
    assert counts["cmd"] >= 3 * STEPS
    recorded_counts = json.loads(metadata["zentrack.recording"]["recorded"])
    assert {k: recorded_counts[k] for k in ("odom", "reference", "cmd")} == {k: counts[k] for k in published}
    assert not recorded["summary"]["rejected"]
    assert not any(c.topic.endswith("@rejected") for c in summary.channels.values())


def _check_counts_per_channel(summary: Any, messages: list[tuple[Any, Any, Any]]) -> None:
    by_channel = Counter(channel.id for _, channel, _ in messages)
    assert dict(summary.statistics.channel_message_counts) == {c: by_channel.get(c, 0) for c in summary.channels}


@pytest.mark.system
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


FOXGLOVE_NAMES = ("foxglove.FrameTransform", "foxglove.FrameTransforms", "foxglove.SceneUpdate")


@pytest.mark.system
@pytest.mark.timeout(60)
def test_foxglove_channels_validate_against_foxglove_published_schemas(recorded: dict[str, Any]) -> None:
    (summary, _), messages = _read_all(recorded["mcap"])
    published = {name: (FOXGLOVE_SCHEMAS / f"{name.split('.')[1]}.json").read_bytes() for name in FOXGLOVE_NAMES}
    for name, data in published.items():
        assert json.loads(data)["title"] == name  # Foxglove's own file for that name
        assert foxglove_schema(name) == data
    validators = {n: jsonschema.Draft202012Validator(json.loads(d)) for n, d in published.items()}
    fleet = load_fleet(recorded["fleet"])
    latest: dict[str, dict[str, Any]] = {"odom": {}, "reference": {}}  # kind -> robot -> newest message
    transforms: Counter[tuple[str, str]] = Counter()  # (robot, child frame kind)
    scenes = []
    for schema, channel, message in messages:
        if schema.name in validators:
            assert schema.data == published[schema.name] and schema.encoding == "jsonschema"
            body = json.loads(message.data)
            validators[schema.name].validate(body)
        topic = channel.topic
        parsed, batch = parse_key(topic), parse_batch_key(topic)
        if parsed is not None and parsed[2].kind in latest:
            latest[parsed[2].kind][parsed[1]] = msgspec.json.decode(message.data, type=TYPES[parsed[2].kind])
        elif batch is not None and batch[2].kind in latest:
            for item in columnar.decode(COLUMNAR_KINDS[batch[2].kind], message.data).messages():
                latest[batch[2].kind][item.robot_id] = item  # type: ignore[attr-defined]
        elif schema.name in ("foxglove.FrameTransform", "foxglove.FrameTransforms"):
            # One transform per robot message: per robot (its own channel) or per batch (the fleet's).
            if schema.name == "foxglove.FrameTransform":
                assert topic.startswith(f"/derived/{FLEET}/{channel.metadata['robot_id']}/")
                bodies = [body]
            else:
                assert topic in (f"/derived/{FLEET}/tf", f"/derived/{FLEET}/reference_tf")
                assert channel.metadata == {"source": "derived", "fleet": FLEET, "kind": topic.rsplit("/", 1)[1]}
                bodies = body["transforms"]
                assert bodies, "no empty FrameTransforms"
            kind = "reference" if topic.endswith("/reference_tf") else "odom"
            for transform in bodies:
                robot_id = transform["child_frame_id"].removesuffix("/reference")
                source = latest[kind][robot_id]
                child = f"{robot_id}/reference" if kind == "reference" else robot_id
                _frame_transform_ok(transform, parent="world", child=child, x=source.x, y=source.y, theta=source.theta)
                assert transform["timestamp"]["sec"] * 10**9 + transform["timestamp"]["nsec"] == message.log_time
                transforms[(robot_id, kind)] += 1
        elif topic.endswith("/paths"):
            assert schema.name == "foxglove.SceneUpdate"
            scenes.append(body)
    # One transform per odometry and per reference received, whichever the wire.
    streams = _robot_messages(messages)
    for robot_id in ROBOTS:
        for kind in ("odom", "reference"):
            assert transforms[(robot_id, kind)] == len(streams[robot_id][kind]) >= STEPS
    names = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
    batched = recorded["wire"] == "columns"
    assert ("foxglove.FrameTransforms" in names) == batched and ("foxglove.FrameTransform" in names) != batched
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


def _errors(messages: list[tuple[Any, Any, Any]]) -> tuple[dict[str, dict[int, dict[str, Any]]], list[Any]]:
    """Each robot's errors by seq (from its own channel or the fleet's), and the fleet channel's messages."""
    errors: dict[str, dict[int, dict[str, Any]]] = defaultdict(dict)
    fleet_messages = []
    validators: dict[int, jsonschema.protocols.Validator] = {}
    for schema, channel, message in messages:
        if schema.name not in ("zentrack.TrackingErrors", "zentrack.TrackingErrorsBatch"):
            continue
        if schema.id not in validators:
            validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        body = json.loads(message.data)
        validators[schema.id].validate(body)  # the schema embedded with the channel
        if schema.name == "zentrack.TrackingErrors":
            steps = [body]
        else:
            assert channel.topic.endswith("/errors") and "robot_id" not in channel.metadata
            steps = body["items"]
            fleet_messages.append(message)
        for body in steps:
            assert body["seq"] not in errors[body["robot_id"]], "one errors entry per robot and step"
            errors[body["robot_id"]][body["seq"]] = body
    return errors, fleet_messages


@pytest.mark.system
@pytest.mark.timeout(60)
def test_error_channels_equal_the_run_rebuilt_from_its_messages(recorded: dict[str, Any]) -> None:
    """The plotted errors are eq. 2 of each step, the same numbers the report and the launcher use."""
    (summary, _), messages = _read_all(recorded["mcap"])
    streams = _robot_messages(messages)
    errors, fleet_messages = _errors(messages)
    assert set(streams) == set(errors) == set(ROBOTS)
    for robot_id, stream in streams.items():
        columns = robot_run(stream["odom"], stream["reference"], stream["cmd"], time_origin=0.0)
        seqs = sorted(errors[robot_id])
        assert len(seqs) == len(columns["t"]) >= STEPS
        for name in ("e_x", "e_y", "e_theta"):
            np.testing.assert_array_equal(np.array([errors[robot_id][s][name] for s in seqs]), columns[name])
        position = np.array([errors[robot_id][s]["position_error"] for s in seqs])
        np.testing.assert_array_equal(position, np.hypot(columns["e_x"], columns["e_y"]))
    if recorded["wire"] == "columns":
        # One message per lockstep step on the fleet's channel, holding every robot of it, none per robot.
        assert not any(c.topic.endswith("/errors") and c.metadata.get("robot_id") for c in summary.channels.values())
        assert len(fleet_messages) == len(errors["line-a"])
        for message in fleet_messages:
            items = json.loads(message.data)["items"]
            assert sorted(e["robot_id"] for e in items) == sorted(ROBOTS)
            assert {e["seq"] for e in items} == {message.sequence}
            assert message.publish_time == round(items[0]["stamp"] * 1e9)
    else:
        assert not fleet_messages


@pytest.mark.system
@pytest.mark.timeout(30)
def test_metadata_holds_the_fleet_file_and_the_software_version(recorded: dict[str, Any]) -> None:
    (_, metadata), _ = _read_all(recorded["mcap"])
    run = metadata["zentrack"]
    fleet = load_fleet(recorded["fleet"])
    assert decode_fleet(run["fleet_toml"]) == fleet
    assert msgspec.json.decode(run["services"], type=ServiceSettings) == fleet.services  # the settings, explicitly
    assert run["clock"] == "lockstep" and run["fleet_name"] == FLEET
    assert run["software"] == "zentrack" and run["software_version"]
    finished = metadata["zentrack.recording"]
    assert json.loads(finished["rejected"]) == {}
    assert sum(json.loads(finished["recorded"]).values()) > 0
    batched = recorded["wire"] == "columns"
    assert finished["batched_robots"] == (",".join(ROBOTS) if batched else "")
    assert bool(json.loads(finished["batch_items"])) == batched


@pytest.mark.system
@pytest.mark.timeout(60)
def test_log_info_lists_robots_channels_and_counts(recorded: dict[str, Any]) -> None:
    result = run_cli("log", "info", str(recorded["mcap"]), "--json", timeout=30)
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["robots"] == sorted(ROBOTS) and info["fleet"] == FLEET
    assert 0 < info["duration_s"] < 60
    by_topic = {c["topic"]: c for c in info["channels"]}
    for kind, count in recorded["summary"]["messages"].items():
        on_own_keys = sum(c["messages"] for t, c in by_topic.items() if t.startswith("zentrack/") and t.endswith(kind))
        in_batches = sum(c["items"] for t, c in by_topic.items() if t.startswith(f"zentrack/{FLEET}/@batch/{kind}/"))
        assert on_own_keys + in_batches == count, kind
    if recorded["wire"] == "columns":
        assert by_topic[f"zentrack/{FLEET}/@batch/odom/robot-sim"]["schema"] == "zentrack_msgs/msg/OdometryColumns"
        assert by_topic[f"zentrack/{FLEET}/@batch/odom/robot-sim"]["messages"] >= STEPS
        assert by_topic[f"/derived/{FLEET}/tf"]["schema"] == "foxglove.FrameTransforms"
        assert by_topic[f"/derived/{FLEET}/errors"]["schema"] == "zentrack.TrackingErrorsBatch"
    else:
        assert by_topic[f"zentrack/{FLEET}/line-a/odom"]["schema"] == "zentrack.Odometry"
        assert by_topic[f"/derived/{FLEET}/line-a/tf"]["schema"] == "foxglove.FrameTransform"
        assert not any("items" in c for c in info["channels"])
    assert by_topic[f"/derived/{FLEET}/paths"]["schema"] == "foxglove.SceneUpdate"
    assert info["messages"] == sum(c["messages"] for c in info["channels"])
    text = run_cli("log", "info", str(recorded["mcap"]), timeout=30)
    assert text.returncode == 0 and "foxglove.FrameTransform" in text.stdout


@pytest.mark.system
@pytest.mark.timeout(90)
def test_report_metrics_equal_the_run_summary(recorded: dict[str, Any]) -> None:
    out = recorded["folder"] / "report"
    result = run_cli("log", "report", str(recorded["mcap"]), "--out", str(out), timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    report = read_json(out / "metrics.json")
    assert set(report["robots"]) == set(recorded["summary"]["robots"])
    for robot, figures in recorded["summary"]["robots"].items():
        # The launcher sums as the run goes, the report at once: equal to the last few ulps (float sums).
        assert report["robots"][robot] == approx_metrics(figures, rel=1e-12, abs=0), robot
    assert all(report["robots"][r]["steps"] == STEPS for r in report["robots"])
    for name in (*ROBOTS, "fleet"):
        png = (out / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000
    markdown = (out / "metrics.md").read_text()
    assert markdown.count("\n| ") == 1 + 3  # the header row and one row per robot
    assert "| circle-b |" in markdown


@pytest.mark.system
@pytest.mark.timeout(60)
def test_log_check_passes_on_the_recorded_run(recorded: dict[str, Any]) -> None:
    result = run_cli("log", "check", str(recorded["mcap"]), "--json", timeout=45)
    assert result.returncode == 0, result.stdout + result.stderr
    check = json.loads(result.stdout)
    assert check["passed"] and check["max_difference"] == 0.0
    assert check["steps"] == 3 * STEPS
    assert all(r["unanswered"] == 0 and r["no_reference"] == 0 for r in check["robots"].values())
    # A changed controller is caught, at once.
    changed = run_cli("log", "check", str(recorded["mcap"]), "--ce", "0.7", timeout=45)
    assert changed.returncode == 1, changed.stdout + changed.stderr
    assert "FAIL" in changed.stdout


# -- the write path fed directly -------------------------------------------------------


def _record(
    fleet: FleetConfig, clock: str, items: list[Item], *, passes: int = 3, derived_rate: float = 0.0
) -> tuple[FleetRecording, bytes]:
    """``items`` through a ``FleetRecording`` in a few ``write`` passes (as the service's loop takes them).

    Every step derived unless ``derived_rate`` says otherwise: most tests here check each step's errors."""
    stream = io.BytesIO()
    recording = FleetRecording(stream, fleet, clock=clock, derived_rate=derived_rate)  # type: ignore[arg-type]
    size = -(-len(items) // passes)
    for start in range(0, len(items), size):
        recording.write(items[start : start + size])
    recording.finish()
    return recording, stream.getvalue()


def _file_messages(data: bytes) -> list[tuple[Any, Any, Any]]:
    return list(make_reader(io.BytesIO(data)).iter_messages(log_time_order=False))


def _batch(sender: str, items: list[Any], ids: bytes | None = None) -> bytes:
    """A columnar odometry batch of ``items`` (``ids``: its robot_ids field as sent, if not theirs)."""
    if ids is None:
        return columnar_batch("odom", items, sender)
    values = tuple(np.array([getattr(m, f) for m in items], dtype=float) for f in ODOMETRY_COLUMNS.fields)
    return columnar.encode(ODOMETRY_COLUMNS, sender, ids, np.array([m.seq for m in items]), values)


@pytest.mark.timeout(30)
def test_a_batch_is_recorded_whole_or_rejected_whole(tmp_path: Path) -> None:
    fleet = generated_fleet(robots=3, path="mixed", name="unit")
    at = 1_700_000_000_000_000_000
    valid = [wire_items("unit", kind, step_messages(fleet, 0, stamp=0.0)[kind], at + j, batched=True)[0]
             for j, kind in enumerate(KINDS)]  # fmt: skip
    later = [wire_items("unit", kind, step_messages(fleet, 1, stamp=0.02)[kind], at + 100 + j, batched=True)[0]
             for j, kind in enumerate(KINDS)]  # fmt: skip
    odometry: list[Any] = step_messages(fleet, 0, stamp=0.0)["odom"]
    replace = msgspec.structs.replace
    key = "zentrack/unit/@batch/odom/robot-sim"
    garbage: list[tuple[str, bytes, str]] = [
        (key, _batch("robot-sim", [*odometry[:2], replace(odometry[0], robot_id="ghost")]), "unknown_robot"),
        (key, b"not cdr", "malformed"),
        (key, b'{"sender": "robot-sim", "items": []}', "malformed"),  # a JSON batch: the retired wire
        (key, _batch("robot-sim", [odometry[0], replace(odometry[1], x=1e7)]), "out_of_range"),
        (key, _batch("robot-sim", [odometry[0], replace(odometry[1], stamp=float("nan"))]), "non_finite"),
        (key, _batch("robot-sim", odometry[:1], b"bad id"), "bad_robot_id"),
        (key, _batch("robot-sim-2", odometry), "key_mismatch"),  # the sender is the key's
        ("zentrack/unit/@batch/odom/ghost-sim", b"[1, 2]", "malformed"),  # a new key: no channel for it
        ("zentrack/other/@batch/odom/robot-sim", _batch("robot-sim", odometry), "bad_key"),
        ("zentrack/unit/@batch/status/robot-sim", b"{}", "bad_key"),
    ]
    empty = ("zentrack/unit/@batch/cmd/controller", columnar_batch("cmd", [], "controller"))
    items: list[Item] = [*valid]
    items += [(at + 10 + i, k, p) for i, (k, p, _) in enumerate(garbage)]
    items += [(at + 50, *empty), *later]
    recording, data = _record(fleet, "lockstep", items, passes=2)
    # Counted by reason, kept in @rejected; the recording counts robot messages (items), not payloads.
    assert recording.counters.snapshot()["rejected"] == Counter(reason for _, _, reason in garbage)
    assert recording.recorded_counts() == {"odom": 6, "reference": 6, "cmd": 6}
    assert recording.rejected == len(garbage)
    messages = _file_messages(data)
    rejected = [json.loads(m.data) for _, c, m in messages if c.topic == "zentrack/unit/@rejected"]
    assert [(r["key"], r["reason"], r["size"]) for r in rejected] == [(k, r, len(p)) for k, p, r in garbage]
    # Typed channels hold exactly the valid batches, as received; no ghost anywhere.
    raw = [(c.topic, m.data, m.log_time, m.publish_time, m.sequence) for _, c, m in messages if c.topic.startswith(
        "zentrack/unit/@batch/")]  # fmt: skip
    expected = [*valid, (at + 50, *empty), *later]
    assert [(t, p, r) for t, p, r, _, _ in raw] == [(k, p, r) for r, k, p in expected]
    assert [(pub, seq) for *_, pub, seq in raw] == [(0, 0)] * 3 + [(at + 50, 0)] + [(20_000_000, 1)] * 3
    assert not any(b"ghost" in m.data for _, c, m in messages if not c.topic.endswith("@rejected"))
    topics = Counter(c.topic for _, c, _ in messages)
    assert topics["/derived/unit/tf"] == topics["/derived/unit/reference_tf"] == 2
    assert topics["/derived/unit/errors"] == 2  # one per step, each holding every robot
    errors = [json.loads(m.data)["items"] for _, c, m in messages if c.topic == "/derived/unit/errors"]
    assert [[(e["robot_id"], e["seq"]) for e in step] for step in errors] == [
        [(r.id, k) for r in fleet.robots] for k in (0, 1)
    ]
    assert not [c for _, c, _ in messages if "ghost-sim" in c.topic]
    path = tmp_path / "unit.mcap"
    path.write_bytes(data)
    assert_valid_mcap(path)
    with McapLog(path) as log:
        assert log.robots() == ["r0", "r1", "r2"] and log.batched_robots() == ["r0", "r1", "r2"]
        assert log.batch_items() == {
            "zentrack/unit/@batch/odom/robot-sim": 6, "zentrack/unit/@batch/reference/planner": 6,
            "zentrack/unit/@batch/cmd/controller": 6,
        }  # fmt: skip
        assert sorted(c.topic for c in log.raw_channels()) == sorted({k for _, k, _ in valid})


@pytest.mark.timeout(30)
@pytest.mark.parametrize("clock", ["lockstep", "real-time"])
def test_both_wires_derive_the_same_errors_and_transforms(clock: str) -> None:
    """The pairing is one piece of code for both wires: the same steps give the same errors, wherever they go."""
    fleet = generated_fleet(robots=3, path="mixed", name="pairs")
    ids = [r.id for r in fleet.robots]
    results = {}
    for name, wire in (("robot", dict.fromkeys(ids, False)), ("batch", dict.fromkeys(ids, True)),
                       ("mixed", {"r0": True, "r1": True, "r2": False})):  # fmt: skip
        recording, data = _record(fleet, clock, traffic(fleet, clock, wire))
        messages = _file_messages(data)
        errors, fleet_messages = _errors(messages)
        transforms: dict[str, list[dict[str, Any]]] = defaultdict(list)  # child frame -> translations
        for schema, _, message in messages:
            if schema.name in ("foxglove.FrameTransform", "foxglove.FrameTransforms"):
                body = json.loads(message.data)
                for transform in body.get("transforms", [body]):
                    transforms[transform["child_frame_id"]].append(transform["translation"])
        per_robot_errors = {c.metadata["robot_id"] for _, c, _ in messages if c.topic.endswith("/errors") and
                            c.metadata.get("robot_id")}  # fmt: skip
        assert per_robot_errors == {rid for rid in ids if not wire[rid]}, name
        assert bool(fleet_messages) == any(wire.values()), name
        assert recording.recorded_counts() == {"odom": 13 * 3, "reference": 12 * 3, "cmd": 12 * 3}, name
        results[name] = (errors, transforms)
    assert results["robot"] == results["batch"] == results["mixed"]
    errors = results["robot"][0]
    assert {rid: sorted(steps) for rid, steps in errors.items()} == {rid: list(range(12)) for rid in ids}


def _derived_seqs(clock: str, steps: int, rate: float) -> list[int]:
    """The steps a recording at ``rate`` Hz derives: the first of each window of 1/rate s of stamps."""
    windows: dict[int, int] = {}
    for k in range(steps):
        stamp = 0.02 * k if clock == "lockstep" else 1.7e9 + 0.02 * k
        windows.setdefault(round(stamp * 1e9) // round(1e9 / rate), k)
    return sorted(windows.values())


@pytest.mark.timeout(30)
@pytest.mark.parametrize("clock", ["lockstep", "real-time"])
def test_derived_rate_keeps_every_raw_message_and_derives_each_window_once(clock: str) -> None:
    """At 10 Hz the raw channels are those of every step; the derived ones hold the first step of each 0.1 s of
    stamps, with the same numbers the every-step recording has for it, the same from the same messages."""
    fleet = generated_fleet(robots=3, path="mixed", name="pairs")
    ids = [r.id for r in fleet.robots]
    steps = 30
    derived = _derived_seqs(clock, steps, 10.0)
    assert len(derived) == 6  # 30 steps of 0.02 s
    for name, wire in (("robot", dict.fromkeys(ids, False)), ("batch", dict.fromkeys(ids, True)),
                       ("mixed", {"r0": True, "r1": True, "r2": False})):  # fmt: skip
        items = traffic(fleet, clock, wire, steps=steps)
        every, every_data = _record(fleet, clock, items)
        decimated, data = _record(fleet, clock, items, derived_rate=10.0)
        assert decimated.recorded_counts() == every.recorded_counts(), name
        messages, every_messages = _file_messages(data), _file_messages(every_data)

        def records(found: list[tuple[Any, Any, Any]], source: str) -> list[tuple[str, int, int, int, bytes]]:
            return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data) for _, c, m in found
                    if c.metadata["source"] == source]  # fmt: skip

        assert records(messages, "zenoh") == records(every_messages, "zenoh"), name
        # Deterministic: the same messages make the same derived channels.
        assert records(_file_messages(_record(fleet, clock, items, derived_rate=10.0)[1]), "derived") == records(
            messages, "derived"
        ), name
        errors, _ = _errors(messages)
        every_errors, _ = _errors(every_messages)
        assert {rid: sorted(e) for rid, e in errors.items()} == {rid: derived for rid in ids}, name
        assert errors == {rid: {k: every_errors[rid][k] for k in derived} for rid in ids}, name
        frames: Counter[str] = Counter()
        for schema, _, message in messages:
            if schema.name in ("foxglove.FrameTransform", "foxglove.FrameTransforms"):
                body = json.loads(message.data)
                frames.update(t["child_frame_id"] for t in body.get("transforms", [body]))
        assert frames == {frame: len(derived) for rid in ids for frame in (rid, f"{rid}/reference")}, name
        # The schemas and names of the derived channels are those of every step's recording.
        assert {(c.topic, s.name) for s, c, _ in messages} == {(c.topic, s.name) for s, c, _ in every_messages}
        run = make_reader(io.BytesIO(data)).get_summary()
        assert run is not None and run.metadata_indexes
        meta = {m.name: m for m in make_reader(io.BytesIO(data)).iter_metadata()}
        assert meta["zentrack"].metadata["derived_rate"] == "10.0"
        every_meta = {m.name: m for m in make_reader(io.BytesIO(every_data)).iter_metadata()}
        assert every_meta["zentrack"].metadata["derived_rate"] == "0.0"


def test_with_no_rate_given_the_derived_rate_is_10_hz_up_to_2000_robots_then_20000_rows_a_second() -> None:
    assert [default_derived_rate(n) for n in (1, 1000, 2000, 4000, 10_000, 20_000)] == [10, 10, 10, 5, 2, 1]
    for robots, rate in ((3, "10.0"), (4000, "5.0")):
        stream = io.BytesIO()
        FleetRecording(stream, generated_fleet(robots=robots, path="line"), clock="lockstep").finish()
        meta = {m.name: m for m in make_reader(io.BytesIO(stream.getvalue())).iter_metadata()}
        assert meta["zentrack"].metadata["derived_rate"] == rate, robots
    # A rate given is kept, whatever the fleet's size.
    given = FleetRecording(io.BytesIO(), generated_fleet(robots=4000, path="line"), clock="lockstep", derived_rate=10)
    given.finish()
    assert given.derived_rate == 10


def test_derived_rate_is_a_finite_rate() -> None:
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="derived_rate"):
            FleetRecording(io.BytesIO(), generated_fleet(robots=1, path="line"), clock="lockstep", derived_rate=bad)


@pytest.mark.timeout(30)
def test_per_robot_keys_keep_their_channels_next_to_batches() -> None:
    """An outside robot on its own keys among batched robots: its channels and derived channels are per robot."""
    fleet = generated_fleet(robots=3, path="mixed", name="mix")
    _, data = _record(fleet, "lockstep", traffic(fleet, "lockstep", {"r0": True, "r1": True, "r2": False}))
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    for kind in KINDS:
        assert topics[f"zentrack/mix/r2/{kind}"] == TOPIC_BY_KIND[kind].schema_name
        assert topics[f"zentrack/mix/@batch/{kind}/{SENDERS[kind]}"] == COLUMNAR_KINDS[kind].name
    assert topics["/derived/mix/r2/tf"] == topics["/derived/mix/r2/reference_tf"] == "foxglove.FrameTransform"
    assert topics["/derived/mix/r2/errors"] == "zentrack.TrackingErrors"
    assert topics["/derived/mix/tf"] == topics["/derived/mix/reference_tf"] == "foxglove.FrameTransforms"
    assert topics["/derived/mix/errors"] == "zentrack.TrackingErrorsBatch"
    assert not any(t.startswith(("zentrack/mix/r0/", "/derived/mix/r0/")) for t in topics)


# -- real time: the pairing rule of core.pairing -----------------------------------------


T0 = 1.7e9
"""Unix time of step 0 in the real-time tests below (step k is stamped T0 + 0.02 k)."""


def _real_time_step(fleet: FleetConfig, k: int, reference: tuple[int, float] | None, *, batched: bool) -> list[Item]:
    """Step ``k`` of every robot as the recorder receives it on one wire: the reference (seq, y offset from the
    odometry's y), if any, then the odometry and the command. The robots drive along x at 1 m/s."""
    stamp, at = T0 + 0.02 * k, round((T0 + 0.02 * k) * 1e9) + 1_000_000
    ids = [r.id for r in fleet.robots]
    items: list[Item] = []
    if reference is not None:
        seq, offset = reference
        refs = [ReferencePosture(robot_id=r, seq=seq, stamp=stamp, x=0.02 * k, y=offset, theta=0.0, v=1.0, omega=0.0)
                for r in ids]  # fmt: skip
        items += wire_items(fleet.name, "reference", refs, at, batched=batched)
    odometry = [Odometry(robot_id=r, seq=k, stamp=stamp, x=0.02 * k, y=0.0, theta=0.0, v=1.0, omega=0.0) for r in ids]
    items += wire_items(fleet.name, "odom", odometry, at + 100_000, batched=batched)
    commands = [AccelerationCommand(robot_id=r, seq=k, stamp=stamp, linear_accel=0.0, angular_accel=0.0) for r in ids]
    return items + wire_items(fleet.name, "cmd", commands, at + 200_000, batched=batched)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("batched", [False, True])
def test_derived_errors_follow_a_restarted_planner(tmp_path: Path, batched: bool) -> None:
    """A planner restarted with another epoch counts seq from 0 again, stamped later: the newest reference is the
    latest by stamp, so the errors go on after the restart and are those against the new planner's references.

    Steps 0-19: the old planner's references (seq 500..) 1 m to the robots' left; steps 20-24: none (the planner
    restarting; the last old reference is still fresh); steps 25-59: the new planner's (seq 0..) 0.5 m to the left.
    """
    fleet = generated_fleet(robots=2, path="line", name="restart")
    steps = 60
    items: list[Item] = []
    for k in range(steps):
        reference = (500 + k, 1.0) if k < 20 else None if k < 25 else (k - 25, 0.5)
        items += _real_time_step(fleet, k, reference, batched=batched)
    recording, data = _record(fleet, "real-time", items, passes=4)
    path = tmp_path / "restart.mcap"
    path.write_bytes(data)
    assert_valid_mcap(path)
    messages = _file_messages(path.read_bytes())
    errors, _ = _errors(messages)
    for robot in fleet.robots:
        steps_of = errors[robot.id]
        assert sorted(steps_of) == list(range(steps)), "a control step without its errors"
        e_y = np.array([steps_of[k]["e_y"] for k in range(steps)])
        np.testing.assert_allclose(e_y, [1.0] * 25 + [0.5] * 35, atol=1e-6)  # eq. 2 with theta = 0: e_y = y_r - y
        np.testing.assert_allclose([steps_of[k]["e_x"] for k in range(steps)], 0.0, atol=1e-6)
    # The run rebuilt from the recorded messages pairs them alike.
    for robot_id, stream in _robot_messages(messages).items():
        columns = robot_run(stream["odom"], stream["reference"], stream["cmd"], time_origin=T0)
        np.testing.assert_array_equal(columns["e_y"], [errors[robot_id][k]["e_y"] for k in range(steps)])
    assert recording.counters.snapshot()["rejected"] == {}


@pytest.mark.timeout(30)
@pytest.mark.parametrize("reference_timeout", [0.25, 0.35])
def test_derived_errors_stop_when_the_reference_is_older_than_the_fleets_timeout(reference_timeout: float) -> None:
    """One-sided freshness with ``fleet.services.reference_timeout``: references at steps 0-4 only, so step k's
    odometry is 0.02 (k - 4) s newer than the last; it is paired while that is within the fleet's timeout. The
    recording's ``zentrack`` metadata holds the settings the run used."""
    fleet = msgspec.structs.replace(
        generated_fleet(robots=2, path="line", name="fresh"),
        services=ServiceSettings(reference_timeout=reference_timeout),
    )
    items: list[Item] = []
    for k in range(26):
        items += _real_time_step(fleet, k, (k, 1.0) if k < 5 else None, batched=False)
    _, data = _record(fleet, "real-time", items)
    errors, _ = _errors(_file_messages(data))
    last = 4 + math.floor(reference_timeout / 0.02)  # no step is exactly at the timeout (0.25: 16, 0.35: 21)
    for robot in fleet.robots:
        assert sorted(errors[robot.id]) == list(range(last + 1))
    run = next(m for m in make_reader(io.BytesIO(data)).iter_metadata() if m.name == "zentrack").metadata
    assert msgspec.json.decode(run["services"], type=ServiceSettings) == fleet.services
    assert decode_fleet(run["fleet_toml"]).services == fleet.services


def test_a_mission_is_drawn_on_the_paths_scene_while_it_runs_and_deleted_when_done() -> None:
    """A robot's mission_state, recorded: its goal is an entity of the paths scene while the mission is
    active, as the live view draws it, and is deleted once the status says done."""
    fleet = generated_fleet(robots=2, path="line", name="drawn")
    goto = Goto(x=3.0, y=2.0, theta=0.5)
    at = 1_700_000_000_000_000_000
    statuses = [
        MissionStatus(robot_id="r1", seq=10, stamp=0.2, mission="m1", kind="goto", state="active",
                      given_step=10, start_step=10, spec=goto),
        MissionStatus(robot_id="r1", seq=900, stamp=18.0, mission="m1", kind="goto", state="done", progress=1.0,
                      given_step=10, start_step=10, spec=goto),
    ]  # fmt: skip
    items = [(at + i, MISSION_STATE.key("drawn", "r1"), msgspec.json.encode(s)) for i, s in enumerate(statuses)]
    _, data = _record(fleet, "lockstep", items, passes=1)
    scene = [json.loads(m.data) for _, c, m in _file_messages(data) if c.topic == paths_topic("drawn")]
    drawn = [e for update in scene for e in update["entities"] if e["id"] == "r1/mission"]
    assert len(drawn) == 1 and drawn[0]["arrows"][0]["pose"]["position"]["x"] == 3.0
    deleted = [d for update in scene for d in update["deletions"] if d["id"] == "r1/mission"]
    assert len(deleted) == 1
    recorded = [m for _, c, m in _file_messages(data) if c.topic == MISSION_STATE.key("drawn", "r1")]
    assert [msgspec.json.decode(m.data, type=MissionStatus).start_step for m in recorded] == [10, 10]
