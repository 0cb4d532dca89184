"""Health answers (schemas/health.py): each service answers its role's Struct, on the wire as documented.

* docs/protocol.md's answer decodes as a controller's and encodes back to the same bytes;
* the real nodes on a real Zenoh session answer their role's Struct: its fields in the protocol's order,
  decoded and encoded back byte for byte; the final health leaves the robots out and adds the CPU time;
* the JSON Schema (schemas/jsonschema/HealthAnswer.json) takes every answer and refuses another role's shape;
* a reply that is no health answer gets a clear error, and ``fleet status`` refuses it by name and shows
  the others.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import msgspec
import pytest
import zenoh
from fleet_helpers import free_port
from support import loopback_session, wait_for
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.health import ControllerHealth, Health, decode_health, role_of
from zentrack.schemas.json_schema import HEALTH_FILE, health_schema
from zentrack.schemas.topics import health_key
from zentrack.services.controller.node import Controller
from zentrack.services.fleet.launcher import final_health
from zentrack.services.planner.node import Planner
from zentrack.services.recorder.node import Recorder
from zentrack.services.robot_sim.node import RobotSim
from zentrack.services.runtime.service import FINAL_HEALTH, Service, log_final_health
from zentrack.services.viewer.node import Viewer

REPO = Path(__file__).resolve().parents[1]
FLEET = generated_fleet(robots=2, path="line", name="health")

COMMON = ["service", "name", "fleet", "clock", "scheduling", "uptime_s", "received", "sent", "rejected", "robots"]
FIELDS = {
    "planner": [*COMMON, "missions"],
    "controller": [*COMMON, "peers", "superseded_odometry"],
    "robot-sim": [*COMMON, "peers", "wire", "performance"],
    "recorder": [*COMMON, "recording"],
    "viewer": [*COMMON, "viewer"],
}
"""Each role's answer, key by key in the order it is sent (docs/protocol.md)."""


def documented_answer() -> bytes:
    """The health answer of docs/protocol.md, as it is written there."""
    text = (REPO / "docs" / "protocol.md").read_text()
    section = text[text.index("### `zentrack/<fleet>/@health/<role>/<name>`") :]
    found = re.search(r"```json\n(.*?)\n```", section, re.S)
    assert found is not None
    return found.group(1).encode()


def test_the_documented_answer_is_a_controllers_and_encodes_back_to_the_same_json() -> None:
    payload = documented_answer()
    answer = decode_health(payload)
    assert isinstance(answer, ControllerHealth) and role_of(answer) == "controller"
    assert answer.robots is not None and answer.robots["r0"].state == "tracking"
    assert answer.peers is not None and answer.peers.alive == ["planner/planner"]
    assert msgspec.json.encode(answer) == json.dumps(json.loads(payload), separators=(",", ":")).encode()


@pytest.fixture
def nodes(session: zenoh.Session, tmp_path: Path) -> Iterator[list[Service]]:
    """A planner, controller, robot-sim, recorder and viewer of FLEET on ``session``, started (not run)."""
    made: list[Service] = [
        Planner(session, FLEET, clock="lockstep"),
        Controller(session, FLEET, clock="lockstep"),
        RobotSim(session, FLEET, clock="lockstep"),
        Recorder(session, FLEET, tmp_path / "health.mcap", clock="lockstep"),
        Viewer(session, FLEET, clock="real-time", host="127.0.0.1", port=0),
    ]
    try:
        for node in made:
            node.start()
        yield made
    finally:
        for node in made:
            node.close()


def _asked(session: zenoh.Session, node: Service) -> bytes:
    replies = [r for r in session.get(health_key(FLEET.name, node.role, node.name), timeout=5.0) if r.ok is not None]
    assert len(replies) == 1, node.role
    return replies[0].ok.payload.to_bytes()  # type: ignore[union-attr]


@pytest.mark.timeout(30)
def test_each_service_answers_its_roles_struct(session: zenoh.Session, nodes: list[Service]) -> None:
    validator = jsonschema.Draft202012Validator(health_schema())
    for node in nodes:
        payload = _asked(session, node)
        document = json.loads(payload)
        assert list(document) == FIELDS[node.role], node.role
        answer = decode_health(payload)
        assert role_of(answer) == node.role and answer.name == node.name and answer.fleet == FLEET.name
        assert msgspec.json.encode(answer) == payload, node.role  # nothing lost or added on the way
        validator.validate(document)
        robots = answer.robots if node.role != "recorder" else {r.id: None for r in FLEET.robots}
        assert robots is not None and set(robots) == {r.id for r in FLEET.robots}, node.role
        # Under another role's name, an answer that lacks that role's part is refused, by the decoder and the
        # schema alike.
        other = "controller" if node.role != "controller" else "recorder"
        with pytest.raises(msgspec.ValidationError):
            decode_health(json.dumps({**document, "service": other}))
        assert not validator.is_valid({**document, "service": other}), node.role


@pytest.mark.timeout(30)
def test_the_final_health_leaves_the_robots_out_and_adds_the_cpu_time(
    nodes: list[Service], caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("INFO", logger="zentrack")
    for node in nodes:
        log_final_health(node)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith(FINAL_HEALTH)]
    assert len(lines) == len(nodes)
    for node, line in zip(nodes, lines, strict=True):
        text = line.removeprefix(FINAL_HEALTH)
        answer = decode_health(text)
        assert role_of(answer) == node.role and answer.robots is None and answer.cpu_s is not None
        assert "robots" not in json.loads(text) and list(json.loads(text))[-1] != "robots"


def test_the_schema_file_is_the_generated_one() -> None:
    text = (REPO / "schemas" / "jsonschema" / HEALTH_FILE).read_text()
    assert json.loads(text) == health_schema(), "run zentrack protocol schemas"
    assert "$ref" not in text
    jsonschema.Draft202012Validator.check_schema(health_schema())
    assert jsonschema.Draft202012Validator(health_schema()).is_valid(json.loads(documented_answer()))


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"not json", "malformed"),
        (b"[1, 2]", "Expected `object`"),
        (b'{"service": "toaster", "name": "t"}', "Invalid value 'toaster' - at `$.service`"),
        (b'{"service": "planner", "name": "p"}', "Object missing required field `fleet`"),
    ],
)
def test_what_is_no_health_answer_gets_a_clear_error(payload: bytes, why: str) -> None:
    with pytest.raises(msgspec.DecodeError, match=re.escape(why)):
        decode_health(payload)


def test_the_base_health_is_the_common_part() -> None:
    """What a service of no role of its own answers: the common part, tagged ``service``."""
    answer = Health(name="x", fleet="f", clock="lockstep", scheduling="normal", uptime_s=0.0, received=0, sent=0,
                    rejected={}, robots={})  # fmt: skip
    assert json.loads(msgspec.json.encode(answer))["service"] == "service"


@pytest.mark.system  # fleet status waits for the fleet's tokens to settle: a second
@pytest.mark.timeout(60)
def test_fleet_status_refuses_a_reply_that_is_no_health_answer_and_shows_the_others(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    garbage = {"planner/liar": b"not json", "controller/odd": b'{"service": "toaster"}'}
    with loopback_session(listen=[endpoint]) as session:
        planner = Planner(session, FLEET, clock="lockstep")
        planner.start()
        queryables = [
            session.declare_queryable(key, lambda query, key=key, body=body: query.reply(key, body))
            for key, body in ((f"zentrack/{FLEET.name}/@health/{who}", body) for who, body in garbage.items())
        ]
        try:
            wait_for(lambda: _asked(session, planner) != b"", timeout=5, what="the planner's health")
            args = ["fleet", "status", "--connect", endpoint, "--fleet-name", FLEET.name, "--timeout", "2"]
            result = CliRunner().invoke(app, args, env={"COLUMNS": "200"})
            as_json = CliRunner().invoke(app, [*args, "--json"], env={"COLUMNS": "200"})
        finally:
            for queryable in queryables:
                queryable.undeclare()
            planner.close()
    assert result.exit_code == 0, result.output
    assert "Fleet health" in result.stdout and "planner" in result.stdout and "2 planned" in result.stdout
    for who in garbage:
        assert f"refused a reply that is no health answer: zentrack/{FLEET.name}/@health/{who}: " in result.stderr
    assert "Invalid value 'toaster' - at `$.service`" in result.stderr
    assert as_json.exit_code == 0, as_json.output
    assert [a["service"] for a in json.loads(as_json.stdout)] == ["planner"]


def test_the_launcher_reads_a_final_health_and_tells_one_that_is_none(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A service's log is read as untrusted as any answer: the last final health line decodes into its role's
    Struct; one that is no health answer is told in a warning and read as none, never raised."""
    good = json.loads(documented_answer())
    good = {k: v for k, v in good.items() if k != "robots"} | {"cpu_s": 1.5}
    log = tmp_path / "controller.log"
    log.write_text(f"2026 zentrack INFO started\n2026 zentrack INFO {FINAL_HEALTH}{json.dumps(good)}\n")
    answer = final_health(log)
    assert isinstance(answer, ControllerHealth) and answer.cpu_s == 1.5 and answer.robots is None
    log.write_text(f"2026 zentrack INFO {FINAL_HEALTH}{json.dumps({**good, 'received': -3})}\n")
    assert final_health(log) is None
    assert "its final health is not a health answer: Expected `int` >= 0 - at `$.received`" in caplog.text
    assert final_health(tmp_path / "never-written.log") is None
