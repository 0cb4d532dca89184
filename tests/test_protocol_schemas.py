"""The protocol's JSON Schemas, the message decoders and the protocol page agree.

* schemas/jsonschema/ holds exactly the schemas generated from the Structs
  (``zentrack protocol schemas --check``), and the packaged copy is the same;
* a sample message of each kind, and each example of docs/protocol.md,
  validates against its schema with ``jsonschema`` and decodes with msgspec;
* msgspec decoding rejects what the maths must never see: NaN, infinities,
  values out of range, missing fields, wrong types, bad robot ids; the
  schemas refuse the same documents (both come from the Structs' ``Meta``
  constraints), and robot ids, senders and fleet names follow one rule.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import pytest
from fleet_helpers import PROTOCOL_DOC, REPO, run_cli
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas import messages
from zentrack.schemas.columnar import COLUMNAR_KINDS
from zentrack.schemas.config import RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.json_schema import (
    HEALTH_FILE,
    MISSION_FILE,
    MISSION_REPLY_FILE,
    SCHEMA_TOPICS,
    message_schema,
    packaged_schema,
    schema_file_name,
    schema_text,
)
from zentrack.schemas.messages import (
    MAX_BATCH_ITEMS,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    AccelerationCommand,
    Odometry,
    is_valid_name,
)
from zentrack.schemas.missions import MissionReply, MissionStatus, decode_mission
from zentrack.schemas.topics import BATCH_TOPIC_BY_KIND, BATCH_TOPICS, TOPIC_BY_KIND, TOPICS, BatchTopic, Topic
from zentrack.services.runtime.counters import classify_rejection

SCHEMA_DIR = REPO / "schemas" / "jsonschema"

HEADER = {"robot_id": "r-1_a", "seq": 12, "stamp": 1797081557.25}
SAMPLES: dict[str, dict[str, Any]] = {
    "odom": {**HEADER, "x": 1.5, "y": -2.0, "theta": 0.25, "v": 1.0, "omega": -0.1},
    "reference": {**HEADER, "x": 1.4, "y": -2.1, "theta": 0.2, "v": 1.0, "omega": 0.0},
    "cmd": {**HEADER, "linear_accel": 0.3, "angular_accel": -1.2},
    "status": {**HEADER, "state": "braking", "reason": "no valid command for 0.5 s"},
    "mission_state": {
        **HEADER,
        "mission": "m2",
        "kind": "goto",
        "state": "active",
        "progress": 0.25,
        "distance_to_go_m": 7.5,
        "given_step": 12,
        "start_step": 12,
        "spec": {"kind": "goto", "speed": 0.5, "append": False, "x": 3.0, "y": 2.0, "theta": 0.5},
        "path": [[1.0, 1.0], [2.0, 1.5], [3.0, 2.0]],
        "traffic": {
            "waits_for": "r7",
            "reason": "deadlock: waiting for r7",
            "deadlock": ["r-1_a", "r7"],
            "section": [[1.0, 1.0], [1.5, 1.0]],
        },
        "traffic_wait_s": 3.5,
    },
}
ODOM_SAMPLE = SAMPLES["odom"]


def batch_sample(kind: str, robots: int = 3) -> dict[str, Any]:
    return {"sender": "robot-sim-1", "items": [{**SAMPLES[kind], "robot_id": f"r{i}"} for i in range(robots)]}


def test_every_topic_has_a_sample() -> None:
    assert set(SAMPLES) == set(TOPIC_BY_KIND)
    assert {t.schema for t in SCHEMA_TOPICS} == {*MESSAGE_TYPES, MissionStatus}
    assert set(BATCH_TOPIC_BY_KIND) <= set(SAMPLES)


def validator(topic: Topic | BatchTopic) -> jsonschema.protocols.Validator:
    schema = json.loads((SCHEMA_DIR / schema_file_name(topic)).read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def decode(topic: Topic | BatchTopic, document: dict[str, Any] | bytes) -> msgspec.Struct:
    payload = document if isinstance(document, bytes) else json.dumps(document).encode()
    return msgspec.json.decode(payload, type=topic.schema)


# -- the schema files are up to date ---------------------------------------------


@pytest.mark.system
@pytest.mark.timeout(30)
def test_schema_files_are_up_to_date() -> None:
    result = run_cli("protocol", "schemas", "--check", "--out", str(SCHEMA_DIR), timeout=20)
    assert result.returncode == 0, result.stdout + result.stderr
    assert {p.name for p in SCHEMA_DIR.glob("*.json")} == {schema_file_name(t) for t in SCHEMA_TOPICS} | {
        HEALTH_FILE,
        MISSION_FILE,
        MISSION_REPLY_FILE,
    }
    for topic in SCHEMA_TOPICS:
        text = (SCHEMA_DIR / schema_file_name(topic)).read_text()
        assert text == schema_text(topic), f"{schema_file_name(topic)} is stale: run zentrack protocol schemas"
        assert packaged_schema(topic) == text
        schema = json.loads(text)
        chunk = f"@batch/{topic.kind}/<sender>" if isinstance(topic, BatchTopic) else f"<robot>/{topic.kind}"
        assert schema["x-zentrack-key"] == f"zentrack/<fleet>/{chunk}"
        assert "$ref" not in text, "a schema file must stand alone"
        assert schema["x-zentrack-version"] == SCHEMA_VERSION
        assert schema == message_schema(topic)


@pytest.mark.system
@pytest.mark.timeout(30)
def test_check_fails_on_a_stale_schema(tmp_path: Path) -> None:
    for topic in TOPICS:
        (tmp_path / schema_file_name(topic)).write_text(schema_text(topic))
    stale = tmp_path / schema_file_name(TOPICS[0])
    stale.write_text(stale.read_text().replace("finite", "whatever"))
    result = run_cli("protocol", "schemas", "--check", "--out", str(tmp_path), timeout=20)
    assert result.returncode == 1, result.stdout + result.stderr
    assert schema_file_name(TOPICS[0]) in result.stderr
    assert "Traceback" not in result.stderr


def test_check_outside_the_repository_calls_the_files_missing_and_says_where_it_looked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # a folder with no schemas/jsonschema in it
    result = CliRunner().invoke(app, ["protocol", "schemas", "--check"], env={"COLUMNS": "200"})
    assert result.exit_code == 1, result.output
    error = " ".join(result.stderr.split())
    assert f"the JSON Schemas are missing from {tmp_path / 'schemas' / 'jsonschema'} (no such folder)" in error
    assert "stale" not in error and all(schema_file_name(t) in error for t in SCHEMA_TOPICS)
    (tmp_path / "some").mkdir()
    (tmp_path / "some" / schema_file_name(TOPICS[0])).write_text(schema_text(TOPICS[0]).replace("finite", "what"))
    (tmp_path / "some" / schema_file_name(TOPICS[1])).write_text(schema_text(TOPICS[1]))
    partial = CliRunner().invoke(app, ["protocol", "schemas", "--check", "--out", "some"], env={"COLUMNS": "200"})
    error = " ".join(partial.stderr.split())
    assert partial.exit_code == 1 and f"JSON Schemas missing from {tmp_path / 'some'}: " in error, error
    assert f"stale JSON Schemas in {tmp_path / 'some'}: {schema_file_name(TOPICS[0])};" in error
    assert schema_file_name(TOPICS[1]) not in error


@pytest.mark.parametrize("columns", ["80", "120"])
@pytest.mark.parametrize("fleet", ["<fleet>", "a-rather-long-fleet-name"])
def test_protocol_keys_shows_every_key_and_message_whole(columns: str, fleet: str) -> None:
    result = CliRunner().invoke(app, ["protocol", "keys", "--fleet-name", fleet], env={"COLUMNS": columns})
    assert result.exit_code == 0, result.output
    assert "…" not in result.output
    for topic in TOPICS:
        assert topic.key(fleet, "<robot>") in result.output and topic.schema_name in result.output
    for batch in BATCH_TOPICS:
        assert batch.key(fleet, "<sender>") in result.output and COLUMNAR_KINDS[batch.kind].name in result.output


# -- samples validate --------------------------------------------------------------


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_sample_validates_and_decodes(kind: str) -> None:
    topic = TOPIC_BY_KIND[kind]
    sample = SAMPLES[kind]
    validator(topic).validate(sample)
    message = decode(topic, sample)
    assert json.loads(msgspec.json.encode(message)) == sample  # as JSON: a tuple field is an array there
    # What a zentrack service encodes validates too.
    validator(topic).validate(json.loads(msgspec.json.encode(message)))


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_schema_rejects_missing_and_mistyped_fields(kind: str) -> None:
    topic, sample = TOPIC_BY_KIND[kind], SAMPLES[kind]
    check = validator(topic)
    for field in check.schema["required"]:
        assert not check.is_valid({k: v for k, v in sample.items() if k != field}), field
    for field in sample:
        assert not check.is_valid({**sample, field: [1]}), field
    assert not check.is_valid({**sample, "seq": 1.5})


def protocol_doc_examples() -> dict[str, list[dict[str, Any]]]:
    """The JSON examples under each ``### `zentrack/<fleet>/<robot>/<kind>``` heading of docs/protocol.md."""
    examples: dict[str, list[dict[str, Any]]] = {}
    sections = re.split(r"^### ", PROTOCOL_DOC.read_text(), flags=re.MULTILINE)[1:]
    for section in sections:
        heading = section.splitlines()[0]
        found = re.fullmatch(r"`zentrack/<fleet>/(?:<robot>/(\w+)|(@batch)/<kind>/<sender>)`", heading.strip())
        if found is None:
            continue
        blocks = re.findall(r"```json\n(.*?)```", section, flags=re.DOTALL)
        examples[found.group(1) or found.group(2)] = [json.loads(block) for block in blocks]
    return examples


# -- batches -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", sorted(BATCH_TOPIC_BY_KIND))
def test_batch_sample_validates_and_decodes(kind: str) -> None:
    topic = BATCH_TOPIC_BY_KIND[kind]
    sample = batch_sample(kind)
    validator(topic).validate(sample)
    batch = decode(topic, sample)
    assert msgspec.to_builtins(batch) == sample
    assert all(isinstance(item, topic.item.schema) for item in batch.items)  # type: ignore[attr-defined]
    validator(topic).validate(json.loads(msgspec.json.encode(batch)))
    validator(topic).validate({"sender": "planner", "items": []})  # a shard with no robot yet


BATCH_REJECTED: dict[str, dict[str, Any] | bytes] = {
    "one item with NaN": json.dumps(batch_sample("odom")).replace("1.5", "NaN", 1).encode(),
    "one item out of range": {**batch_sample("odom"), "items": [{**ODOM_SAMPLE, "x": 2.0e6}]},
    "one item without seq": {"sender": "s", "items": [{k: v for k, v in ODOM_SAMPLE.items() if k != "seq"}]},
    "one item with a bad robot id": {"sender": "s", "items": [{**ODOM_SAMPLE, "robot_id": "a/b"}]},
    "items not an array": {"sender": "s", "items": {"r0": ODOM_SAMPLE}},
    "no sender": {"items": [ODOM_SAMPLE]},
    "sender with a slash": {"sender": "a/b", "items": [ODOM_SAMPLE]},
    "sender starting with @": {"sender": "@batch", "items": []},
    "an item of another kind": {"sender": "s", "items": [SAMPLES["cmd"]]},
}


@pytest.mark.parametrize("case", sorted(BATCH_REJECTED))
def test_batch_decoding_and_schema_reject(case: str) -> None:
    topic = BATCH_TOPIC_BY_KIND["odom"]
    document = BATCH_REJECTED[case]
    with pytest.raises((msgspec.ValidationError, msgspec.DecodeError)):
        decode(topic, document)
    if isinstance(document, dict):
        assert not validator(topic).is_valid(document)


def test_batch_size_is_bounded() -> None:
    topic = BATCH_TOPIC_BY_KIND["cmd"]
    item = json.dumps(SAMPLES["cmd"])
    payload = ('{"sender": "c", "items": [' + ", ".join([item] * (MAX_BATCH_ITEMS + 1)) + "]}").encode()
    with pytest.raises(msgspec.ValidationError, match=rf"of length <= {MAX_BATCH_ITEMS} - at `\$\.items`"):
        decode(topic, payload)
    at_most = ('{"sender": "c", "items": [' + ", ".join([item] * MAX_BATCH_ITEMS) + "]}").encode()
    assert len(decode(topic, at_most).items) == MAX_BATCH_ITEMS  # type: ignore[attr-defined]


def test_protocol_doc_examples_validate_and_decode() -> None:
    examples = protocol_doc_examples()
    assert set(examples) == {*TOPIC_BY_KIND, "@batch"}, "docs/protocol.md needs a section per per-robot key"
    for kind, documents in examples.items():
        assert documents, f"no JSON example for {kind}"
        if kind == "@batch":
            for document in documents:  # a batch of some kind (odometry and reference batches look alike)
                fits = [t for t in BATCH_TOPICS if validator(t).is_valid(document)]
                assert fits, document
                for topic in fits:
                    decode(topic, document)
            continue
        topic = TOPIC_BY_KIND[kind]
        for document in documents:
            validator(topic).validate(document)
            decode(topic, document)


def test_protocol_doc_names_every_key_and_field() -> None:
    text = PROTOCOL_DOC.read_text()
    for topic in TOPICS:
        assert f"`zentrack/<fleet>/<robot>/{topic.kind}`" in text
        assert topic.schema.__name__ in text
        assert topic.rate in text, f"rate of {topic.kind}"
        for field in topic.schema.__struct_fields__:
            assert f"`{field}`" in text, f"{topic.schema.__name__}.{field}"
    for key in ("zentrack/<fleet>/@alive/<role>/<name>", "zentrack/<fleet>/@health/<role>/<name>"):
        assert key in text
    for batch in BATCH_TOPICS:
        assert f"`{batch.key('<fleet>', '<sender>')}`" in text
        assert batch.schema.__name__ in text
        assert batch.rate in text, f"rate of the {batch.kind} batch"
        for field in batch.schema.__struct_fields__:
            assert f"`{field}`" in text, f"{batch.schema.__name__}.{field}"


# -- msgspec refuses what the maths must never see -------------------------------------

ODOM = SAMPLES["odom"]
REJECTED: dict[str, tuple[str, dict[str, Any] | bytes]] = {
    # name: (topic kind, document)
    "NaN literal": ("odom", json.dumps(ODOM).replace("1.5", "NaN").encode()),
    "Infinity literal": ("odom", json.dumps(ODOM).replace("1.5", "Infinity").encode()),
    "overflow to inf": ("odom", json.dumps(ODOM).replace("1.5", "1e999").encode()),
    "-inf stamp": ("cmd", json.dumps(SAMPLES["cmd"]).replace("1797081557.25", "-1e400").encode()),
    "x out of range": ("odom", {**ODOM, "x": 2.0e6}),
    "y out of range": ("reference", {**SAMPLES["reference"], "y": -1.5e6}),
    "v out of range": ("odom", {**ODOM, "v": 101.0}),
    "omega out of range": ("reference", {**SAMPLES["reference"], "omega": -250.0}),
    "theta out of range": ("odom", {**ODOM, "theta": 13.0}),
    "accel out of range": ("cmd", {**SAMPLES["cmd"], "linear_accel": 1e3}),
    "negative seq": ("cmd", {**SAMPLES["cmd"], "seq": -1}),
    "stamp out of range": ("reference", {**SAMPLES["reference"], "stamp": 2.0e12}),
    "empty robot id": ("odom", {**ODOM, "robot_id": ""}),
    "robot id with a slash": ("odom", {**ODOM, "robot_id": "a/b"}),
    "robot id starting with @": ("cmd", {**SAMPLES["cmd"], "robot_id": "@alive"}),
    "robot id too long": ("odom", {**ODOM, "robot_id": "r" * 65}),
    "robot id ending in a newline": ("odom", {**ODOM, "robot_id": "r1\n"}),
    "status state ending in a newline": ("status", {**SAMPLES["status"], "state": "braking\n"}),
    "string for a number": ("odom", {**ODOM, "x": "1.5"}),
    "bool for a number": ("cmd", {**SAMPLES["cmd"], "angular_accel": True}),
    "null for a number": ("reference", {**SAMPLES["reference"], "theta": None}),
    "float seq": ("odom", {**ODOM, "seq": 1.5}),
    "unknown status state": ("status", {**SAMPLES["status"], "state": "dancing"}),
    "not an object": ("odom", b"[1, 2, 3]"),
    "not JSON": ("cmd", b"{robot_id: r1"),
}
for kind, sample in SAMPLES.items():
    schema = TOPIC_BY_KIND[kind].schema
    required = set(schema.__struct_fields__[: len(schema.__struct_fields__) - len(schema.__struct_defaults__)])
    for field in TOPIC_BY_KIND[kind].schema.__struct_fields__:
        if field in sample and field in required:  # a field with a default may be left out
            REJECTED[f"{kind} without {field}"] = (kind, {k: v for k, v in sample.items() if k != field})


@pytest.mark.parametrize("case", sorted(REJECTED))
def test_decoding_rejects(case: str) -> None:
    kind, document = REJECTED[case]
    with pytest.raises((msgspec.ValidationError, msgspec.DecodeError)):
        decode(TOPIC_BY_KIND[kind], document)


def test_decoding_ignores_unknown_fields() -> None:
    """A newer publisher may add fields: older subscribers decode the rest."""
    for kind, sample in SAMPLES.items():
        message = decode(TOPIC_BY_KIND[kind], {**sample, "covariance": [0.1, 0.2], "frame": "map"})
        assert json.loads(msgspec.json.encode(message)) == sample


def test_decoding_accepts_the_edges_of_the_ranges() -> None:
    edge = {**ODOM, "seq": 0, "x": 1.0e6, "y": -1.0e6, "v": -100.0, "omega": 100.0, "theta": -12.566}
    assert msgspec.to_builtins(decode(TOPIC_BY_KIND["odom"], edge)) == edge
    assert decode(TOPIC_BY_KIND["cmd"], {**SAMPLES["cmd"], "linear_accel": 0, "angular_accel": -100})


@pytest.mark.parametrize("case", sorted(c for c, (_, d) in REJECTED.items() if isinstance(d, dict)))
def test_schema_rejects_what_decoding_rejects(case: str) -> None:
    """The schema files state the Structs' own bounds: a document msgspec refuses, the schema refuses."""
    kind, document = REJECTED[case]
    assert isinstance(document, dict)
    assert not validator(TOPIC_BY_KIND[kind]).is_valid(document)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["stamp", "x", "y", "theta", "v", "omega"])
def test_a_bound_refuses_nan_and_infinities(field: str, value: float) -> None:
    """JSON has no literal for them, but a decoder of Python values (``msgspec.convert``) could see
    one: no bound holds for NaN or ±inf, so the Struct's own constraints refuse them."""
    with pytest.raises(msgspec.ValidationError, match=rf"at `\$\.{field}`"):
        msgspec.convert({**ODOM, field: value}, Odometry)


def test_bounds_are_checked_on_decode_not_on_construction() -> None:
    """A service builds its messages from values of its own without paying for checks; the
    receiver's decoding refuses what is out of range, whoever built it."""
    built = Odometry(**{**ODOM, "x": 2.0e6})  # type: ignore[arg-type]
    with pytest.raises(msgspec.ValidationError, match=r"<= 1000000.0 - at `\$\.x`"):
        decode(TOPIC_BY_KIND["odom"], msgspec.json.encode(built))


def test_a_robot_id_is_checked_even_after_many_valid_ones() -> None:
    """Valid ids are remembered so that a fleet's ids cost a set lookup; the memory is bounded, and a
    malformed id is refused (``bad_robot_id``) however many valid ones came before it."""
    for i in range(messages._KNOWN_NAMES_MAX + 10):  # more distinct names than are remembered
        AccelerationCommand(robot_id=f"n{i}", seq=0, stamp=0.0, linear_accel=0.0, angular_accel=0.0)
    assert len(messages._KNOWN_NAMES) <= messages._KNOWN_NAMES_MAX
    assert decode(TOPIC_BY_KIND["cmd"], {**SAMPLES["cmd"], "robot_id": f"n{messages._KNOWN_NAMES_MAX + 5}"}) is not None
    for bad in ("r1\n", "a/b", "@alive", "r 1"):
        payload = msgspec.json.encode({**SAMPLES["cmd"], "robot_id": bad})
        with pytest.raises(msgspec.ValidationError, match=re.escape(messages.BAD_ROBOT_ID)) as raised:
            msgspec.json.decode(payload, type=AccelerationCommand)
        assert classify_rejection(payload, raised.value) == "bad_robot_id"
        with pytest.raises(ValueError, match=re.escape(messages.BAD_ROBOT_ID)):
            Odometry(**{**ODOM, "robot_id": bad})  # type: ignore[arg-type]
        assert bad not in messages._KNOWN_NAMES


@pytest.mark.parametrize("name", ["r1", "a-b_C9", "r" * 64, "", "r" * 65, "a/b", "@alive", "r 1", "r1\n", "\nr1"])
def test_one_name_rule_for_ids_senders_and_fleets(name: str) -> None:
    """The robot id, the batch sender and the fleet name share NAME_PATTERN, read alike everywhere."""
    valid = re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name) is not None
    assert is_valid_name(name) == valid
    odometry = validator(TOPIC_BY_KIND["odom"]).is_valid({**ODOM, "robot_id": name})
    batch = validator(BATCH_TOPIC_BY_KIND["odom"]).is_valid({"sender": name, "items": []})
    assert odometry == batch == valid
    try:
        decode(TOPIC_BY_KIND["odom"], {**ODOM, "robot_id": name})
        decode(BATCH_TOPIC_BY_KIND["odom"], {"sender": name, "items": []})
        decoded = True
    except msgspec.ValidationError:
        decoded = False
    assert decoded == valid
    try:
        generated_fleet(robots=1, path="line", name=name)
        RobotSpec(id=name)
        configured = True
    except ConfigError:
        configured = False
    assert configured == valid


def test_the_mission_examples_of_the_protocol_doc_validate_and_decode() -> None:
    """docs/protocol.md, *Missions*: each mission example decodes and fits Mission.json, the reply
    MissionReply.json; a mission the schema refuses is one the planner refuses too."""
    text = PROTOCOL_DOC.read_text()
    section = text[text.index("## Missions") : text.index("### `zentrack/<fleet>/<robot>/mission_state`")]
    documents = [json.loads(block) for block in re.findall(r"```json\n(.*?)```", section, flags=re.DOTALL)]
    missions = [d for d in documents if "kind" in d and "accepted" not in d]
    replies = [d for d in documents if "accepted" in d]
    assert {d["kind"] for d in missions} == {"goto", "waypoints", "route", "trajectory", "stop"}
    assert len(replies) == 1
    check_mission = jsonschema.Draft202012Validator(json.loads((SCHEMA_DIR / MISSION_FILE).read_text()))
    check_reply = jsonschema.Draft202012Validator(json.loads((SCHEMA_DIR / MISSION_REPLY_FILE).read_text()))
    for document in missions:
        check_mission.validate(document)
        decode_mission(json.dumps(document).encode())
    for document in replies:
        check_reply.validate(document)
        msgspec.json.decode(json.dumps(document).encode(), type=MissionReply)
    for bad in ({"kind": "goto", "x": 1.0, "y": 2.0}, {"kind": "waypoints", "points": []}, {"kind": "fly"},
                {"kind": "stop", "speed": -1.0}, {"kind": "trajectory", "samples": [[0, 0, 0, 0, 0, 0]]},
                {"kind": "trajectory", "samples": [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0]]}):  # fmt: skip
        assert not check_mission.is_valid(bad), bad
        with pytest.raises(msgspec.ValidationError):
            decode_mission(json.dumps(bad).encode())
