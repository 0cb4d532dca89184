"""JSON Schemas of the protocol messages, generated from the Structs.

The files under ``schemas/jsonschema/`` are these, written by
``zentrack protocol schemas``; a test fails when they are stale. The recorder
embeds them in MCAP files as each channel's ``jsonschema``.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec

from zentrack.schemas.messages import (
    MAX_ABS_ANGLE,
    MAX_ABS_POSITION_M,
    MAX_ABS_SPEED,
    MAX_ABS_STAMP,
    MAX_BATCH_ITEMS,
    ROBOT_STATES,
    SCHEMA_VERSION,
)
from zentrack.schemas.topics import BATCH_TOPICS, TOPICS, BatchTopic, Topic

SCHEMA_TOPICS: tuple[Topic | BatchTopic, ...] = (*TOPICS, *BATCH_TOPICS)
"""Every topic with a schema file: the per-robot ones, then the batches."""

FIELD_DOCS = {
    "robot_id": "the robot's id: 1-64 letters, digits, '-' or '_'; equals the <robot> chunk of the key",
    "seq": "control period counter of the publisher, >= 0; a command repeats the seq of the odometry it answers",
    "stamp": "s; Unix time (real-time fleet) or seq * dt (lockstep fleet); finite",
    "x": "m, world frame; finite, |x| <= 1e6",
    "y": "m, world frame; finite, |y| <= 1e6",
    "theta": "rad, heading counter-clockwise from the x axis; finite, |theta| <= 4 pi",
    "v": "m/s, linear velocity; finite, |v| <= 100",
    "omega": "rad/s, angular velocity, counter-clockwise positive; finite, |omega| <= 100",
    "linear_accel": "m/s^2, a_c to apply for the next period; finite",
    "angular_accel": "rad/s^2, beta_c to apply for the next period; finite",
    "state": "tracking | braking | stopped | waiting",
    "reason": "why the state changed, for people",
    "sender": "the sending service's name: 1-64 letters, digits, '-' or '_'; equals the <sender> chunk of the key",
}


FIELD_BOUNDS: dict[str, dict[str, Any]] = {
    "robot_id": {"pattern": "^[A-Za-z0-9_-]{1,64}$"},
    "seq": {"minimum": 0},
    "stamp": {"minimum": -MAX_ABS_STAMP, "maximum": MAX_ABS_STAMP},
    "x": {"minimum": -MAX_ABS_POSITION_M, "maximum": MAX_ABS_POSITION_M},
    "y": {"minimum": -MAX_ABS_POSITION_M, "maximum": MAX_ABS_POSITION_M},
    "theta": {"minimum": -MAX_ABS_ANGLE, "maximum": MAX_ABS_ANGLE},
    "v": {"minimum": -MAX_ABS_SPEED, "maximum": MAX_ABS_SPEED},
    "omega": {"minimum": -MAX_ABS_SPEED, "maximum": MAX_ABS_SPEED},
    "linear_accel": {"minimum": -MAX_ABS_SPEED, "maximum": MAX_ABS_SPEED},
    "angular_accel": {"minimum": -MAX_ABS_SPEED, "maximum": MAX_ABS_SPEED},
    "state": {"enum": list(ROBOT_STATES)},
    "sender": {"pattern": "^[A-Za-z0-9_-]{1,64}$"},
}
"""The bounds the Structs' validation enforces, stated in the schemas too."""


def _annotated(body: dict[str, Any]) -> dict[str, Any]:
    for name, field in body.get("properties", {}).items():
        if name in FIELD_DOCS:
            field["description"] = FIELD_DOCS[name]
        field.update(FIELD_BOUNDS.get(name, {}))
    return body


def message_schema(topic: Topic | BatchTopic) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) for the messages of ``topic``.

    A batch's schema holds its item's schema inline (no ``$ref``), so that a
    file read alone, or embedded in an MCAP channel, is complete.
    """
    schema = msgspec.json.schema(topic.schema)
    name = topic.schema.__name__
    body: dict[str, Any] = _annotated(dict(schema["$defs"][name]))
    if isinstance(topic, BatchTopic):
        item_name = topic.item.schema.__name__
        item = _annotated(dict(schema["$defs"][item_name]))
        item["title"] = topic.item.schema_name
        body["properties"]["items"] = {
            "type": "array",
            "items": item,
            "maxItems": MAX_BATCH_ITEMS,
            "description": f"one {topic.item.schema_name} per robot",
        }
        key = f"zentrack/<fleet>/@batch/{topic.kind}/<sender>"
    else:
        key = f"zentrack/<fleet>/<robot>/{topic.kind}"
    body.update(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://zentrack.dev/schemas/v{SCHEMA_VERSION}/{name}.json",
            "title": topic.schema_name,
            "description": (topic.schema.__doc__ or "").strip().splitlines()[0],
            "x-zentrack-key": key,
            "x-zentrack-version": SCHEMA_VERSION,
        }
    )
    return body


def schema_text(topic: Topic | BatchTopic) -> str:
    return json.dumps(message_schema(topic), indent=2, sort_keys=True) + "\n"


def schema_file_name(topic: Topic | BatchTopic) -> str:
    return f"{topic.schema.__name__}.json"


def write_schemas(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for topic in SCHEMA_TOPICS:
        path = directory / schema_file_name(topic)
        path.write_text(schema_text(topic))
        written.append(path)
    return written


def packaged_schema(topic: Topic | BatchTopic) -> str:
    """The schema file shipped with the package (what the recorder embeds)."""
    return (resources.files("zentrack.schemas") / "jsonschema" / schema_file_name(topic)).read_text()
