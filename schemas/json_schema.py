"""JSON Schemas of the protocol messages, generated from the Structs.

Everything a schema states comes from the Structs of ``schemas/messages.py``
(and the health answer's, ``schemas/health.py``): types, required fields,
bounds (their msgspec ``Meta`` constraints) and descriptions. The files under
``schemas/jsonschema/`` are these, written by ``zentrack protocol schemas``; a
test fails when they are stale. The recorder embeds the messages' in MCAP
files as each channel's ``jsonschema``.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec

from .health import HealthAnswer
from .messages import SCHEMA_VERSION
from .missions import Mission, MissionReply
from .topics import BATCH_TOPICS, TOPICS, BatchTopic, Topic

SCHEMA_TOPICS: tuple[Topic | BatchTopic, ...] = (*TOPICS, *BATCH_TOPICS)
"""Every topic with a schema file: the per-robot ones, then the batches."""


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``$ref`` replaced by its definition, titled and described as in a file of its own."""
    if isinstance(node, list):
        return [_inline(item, defs) for item in node]
    if not isinstance(node, dict):
        return node
    ref = node.get("$ref")
    if isinstance(ref, str):
        name = ref.removeprefix("#/$defs/")
        return _inline(defs[name], defs)
    inlined = {key: _inline(value, defs) for key, value in node.items()}
    if inlined.get("type") == "object" and "title" in inlined:
        # A Struct's definition: its docstring's first line, and the protocol's name for it.
        inlined["title"] = f"zentrack.{inlined['title']}"
        inlined["description"] = str(inlined.get("description", "")).strip().splitlines()[0]
    return inlined


def message_schema(topic: Topic | BatchTopic) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) for the messages of ``topic``.

    A batch's schema holds its item's schema inline (no ``$ref``), so that a
    file read alone, or embedded in an MCAP channel, is complete.
    """
    schema = msgspec.json.schema(topic.schema)
    body: dict[str, Any] = _inline(schema, schema["$defs"])
    if isinstance(topic, BatchTopic):
        key = f"zentrack/<fleet>/@batch/{topic.kind}/<sender>"
    else:
        key = f"zentrack/<fleet>/<robot>/{topic.kind}"
    body.update(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://zentrack.dev/schemas/v{SCHEMA_VERSION}/{topic.schema.__name__}.json",
            "x-zentrack-key": key,
            "x-zentrack-version": SCHEMA_VERSION,
        }
    )
    return body


def schema_text(topic: Topic | BatchTopic) -> str:
    return json.dumps(message_schema(topic), indent=2, sort_keys=True) + "\n"


def schema_file_name(topic: Topic | BatchTopic) -> str:
    return f"{topic.schema.__name__}.json"


HEALTH_FILE = "HealthAnswer.json"


def health_schema() -> dict[str, Any]:
    """A self-contained JSON Schema of any service's health answer: one branch per role, told apart by
    ``service`` (each branch's one allowed value)."""
    schema = msgspec.json.schema(HealthAnswer)
    schema.pop("discriminator", None)  # OpenAPI's keyword, pointing into $defs: each branch's enum says the same
    body: dict[str, Any] = _inline({k: v for k, v in schema.items() if k != "$defs"}, schema["$defs"])
    body.update(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://zentrack.dev/schemas/v{SCHEMA_VERSION}/HealthAnswer.json",
            "title": "zentrack.HealthAnswer",
            "description": "A service's answer to a get on its health key, by its role (service).",
            "x-zentrack-key": "zentrack/<fleet>/@health/<role>/<name>",
            "x-zentrack-version": SCHEMA_VERSION,
        }
    )
    return body


MISSION_FILE, MISSION_REPLY_FILE = "Mission.json", "MissionReply.json"


def query_schema(kind: Any, title: str, description: str, key: str) -> dict[str, Any]:
    """A self-contained JSON Schema of what a queryable takes or answers (a union's branches each with its
    one allowed tag value)."""
    schema = msgspec.json.schema(kind)
    schema.pop("discriminator", None)  # OpenAPI's keyword, pointing into $defs: each branch's enum says the same
    body: dict[str, Any] = _inline({k: v for k, v in schema.items() if k != "$defs"}, schema.get("$defs", {}))
    body.update(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://zentrack.dev/schemas/v{SCHEMA_VERSION}/{title}.json",
            "title": f"zentrack.{title}",
            "description": description,
            "x-zentrack-key": key,
            "x-zentrack-version": SCHEMA_VERSION,
        }
    )
    return body


def schema_texts() -> dict[str, str]:
    """Every schema file ``zentrack protocol schemas`` writes, by name: the messages', the health answer's,
    and a mission's and its reply's."""
    texts = {schema_file_name(topic): schema_text(topic) for topic in SCHEMA_TOPICS}
    texts[HEALTH_FILE] = json.dumps(health_schema(), indent=2, sort_keys=True) + "\n"
    key = "zentrack/<fleet>/<robot>/mission"
    queries = {
        MISSION_FILE: query_schema(
            Mission, "Mission", "A mission: the payload of a get on a robot's mission key.", key
        ),
        MISSION_REPLY_FILE: query_schema(
            MissionReply, "MissionReply", "A planner's answer to a mission sent to one of its robots.", key
        ),
    }
    for name, schema in queries.items():
        texts[name] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return texts


def write_schemas(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in schema_texts().items():
        path = directory / name
        path.write_text(text)
        written.append(path)
    return written


def packaged_schema(topic: Topic | BatchTopic) -> str:
    """The schema file shipped with the package (what the recorder embeds)."""
    return (resources.files("zentrack.schemas") / "jsonschema" / schema_file_name(topic)).read_text()
