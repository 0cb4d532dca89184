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
    ROBOT_STATES,
    SCHEMA_VERSION,
)
from zentrack.schemas.topics import TOPICS, Topic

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
}
"""The bounds the Structs' validation enforces, stated in the schemas too."""


def message_schema(topic: Topic) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) for the messages of ``topic``."""
    schema = msgspec.json.schema(topic.schema)
    name = topic.schema.__name__
    body: dict[str, Any] = dict(schema["$defs"][name])
    body.update(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://zentrack.dev/schemas/v{SCHEMA_VERSION}/{name}.json",
            "title": topic.schema_name,
            "description": (topic.schema.__doc__ or "").strip().splitlines()[0],
            "x-zentrack-key": f"zentrack/<fleet>/<robot>/{topic.kind}",
            "x-zentrack-version": SCHEMA_VERSION,
        }
    )
    for name_, field in body.get("properties", {}).items():
        if name_ in FIELD_DOCS:
            field["description"] = FIELD_DOCS[name_]
        field.update(FIELD_BOUNDS.get(name_, {}))
    return body


def schema_text(topic: Topic) -> str:
    return json.dumps(message_schema(topic), indent=2, sort_keys=True) + "\n"


def schema_file_name(topic: Topic) -> str:
    return f"{topic.schema.__name__}.json"


def write_schemas(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for topic in TOPICS:
        path = directory / schema_file_name(topic)
        path.write_text(schema_text(topic))
        written.append(path)
    return written


def packaged_schema(topic: Topic) -> str:
    """The schema file shipped with the package (what the recorder embeds)."""
    return (resources.files("zentrack.schemas") / "jsonschema" / schema_file_name(topic)).read_text()
