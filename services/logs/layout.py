"""The layout of a fleet recording: its channels, schemas, metadata records and the MCAP limits it keeps to.

A recording of fleet ``<fleet>`` holds these channels (docs/logs.md); every
message is JSON (message encoding ``json``) with a ``jsonschema`` schema:

* ``zentrack/<fleet>/<robot>/<kind>`` (``zentrack.<Message>``): what was
  received on that Zenoh key, byte for byte;
* ``zentrack/<fleet>/@batch/<kind>/<sender>`` (``zentrack.<Kind>Batch``):
  the batches received on that key, byte for byte;
* ``zentrack/<fleet>/@rejected`` (``zentrack.RejectedPayload``): every
  payload that failed validation;
* ``/derived/<fleet>/<robot>/tf`` and ``.../reference_tf``
  (``foxglove.FrameTransform``): world → ``<robot>`` per odometry, world →
  ``<robot>/reference`` per reference received on the robot's keys;
* ``/derived/<fleet>/<robot>/errors`` (``zentrack.TrackingErrors``): (e_x,
  e_y, e_θ) of eq. 2, one per control step of odometry on the robot's key;
* ``/derived/<fleet>/tf`` and ``/derived/<fleet>/reference_tf``
  (``foxglove.FrameTransforms``): the same transforms, one message per
  odometry or reference batch;
* ``/derived/<fleet>/errors`` (``zentrack.TrackingErrorsBatch``): the errors
  of batched odometry, one message per step (per message completing it);
* ``/derived/<fleet>/paths`` (``foxglove.SceneUpdate``): reference paths as
  lines, robot markers.

The live viewer (``services/viewer``) serves these derived channels too, and
``/derived/<fleet>/log`` (``foxglove.Log``: the robots' safety states), which
a recording does not have.

The per-robot derived channels are those of robots that talk on per-robot
keys; a batch gets one derived message per batch (not one per robot), on the
fleet-level channels, so that a 1,000-robot fleet costs the recorder a few
hundred MCAP messages a second rather than hundreds of thousands.

Channel metadata says where a channel comes from (``source`` = ``zenoh``,
``derived`` or ``rejected``), and names its ``fleet``, ``robot_id`` (or, for
a batch, ``sender``) and ``kind``. A metadata record ``zentrack`` holds the
fleet file, the clock and the software version; ``zentrack.recording``
(written when the recorder stops) its counters.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import metadata as importlib_metadata
from importlib import resources
from typing import Any

import msgspec
from mcap.well_known import MessageEncoding, SchemaEncoding

from ...schemas.json_schema import packaged_schema, schema_text
from ...schemas.topics import ROOT, BatchTopic, Topic

MESSAGE_ENCODING = MessageEncoding.JSON
SCHEMA_ENCODING = SchemaEncoding.JSONSchema
WORLD_FRAME = "world"

# Schema names of the channels that do not carry a protocol topic.
FRAME_TRANSFORM = "foxglove.FrameTransform"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
TRACKING_ERRORS = "zentrack.TrackingErrors"
TRACKING_ERRORS_BATCH = "zentrack.TrackingErrorsBatch"
REJECTED_PAYLOAD = "zentrack.RejectedPayload"
LOG = "foxglove.Log"

# Metadata record names.
METADATA_RUN = "zentrack"
METADATA_RECORDING = "zentrack.recording"
METADATA_EPOCH = "zentrack.epoch"  # real time, no --epoch: the planner's answer, once it came

# Values of a channel's ``source`` metadata.
SOURCE_ZENOH = "zenoh"
SOURCE_DERIVED = "derived"
SOURCE_REJECTED = "rejected"

REJECTED_KEEP_BYTES = 4096
"""A rejected payload is kept up to this many bytes (its full size is recorded)."""

DEFAULT_CHUNK_SIZE = 4 << 20
MAX_CHANNELS = 0xFFFF
"""Channel ids are uint16 in MCAP."""


# -- versions ----------------------------------------------------------------------


def software_version() -> str:
    try:
        return importlib_metadata.version("zentrack")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def mcap_version() -> str:
    try:
        return importlib_metadata.version("mcap")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def library_name() -> str:
    """The Header record's ``library`` field."""
    return f"zentrack {software_version()} (mcap {mcap_version()})"


# -- channel topics and frames -----------------------------------------------------


def derived_topic(fleet: str, robot_id: str, name: str) -> str:
    return f"/derived/{fleet}/{robot_id}/{name}"


def fleet_derived_topic(fleet: str, name: str) -> str:
    """A derived channel of the whole fleet (one level above the robots', so no robot id can collide with it)."""
    return f"/derived/{fleet}/{name}"


def paths_topic(fleet: str) -> str:
    return fleet_derived_topic(fleet, "paths")


def log_topic(fleet: str) -> str:
    """The live viewer's Log panel channel: the robots' safety states as they change."""
    return fleet_derived_topic(fleet, "log")


def rejected_topic(fleet: str) -> str:
    return f"{ROOT}/{fleet}/@rejected"


def reference_frame(robot_id: str) -> str:
    return f"{robot_id}/reference"


def to_nanoseconds(seconds: float) -> int:
    """A stamp as MCAP time (uint64 ns), clamped into range (stamps are finite but may be negative)."""
    if not seconds > 0.0:
        return 0
    if seconds >= 1.8e10:
        return (1 << 64) - 1
    return round(seconds * 1e9)


# -- schemas -----------------------------------------------------------------------


@cache
def topic_schema(topic: Topic | BatchTopic) -> bytes:
    """The JSON Schema of a protocol topic (per-robot or batch), as shipped with the package."""
    try:
        return packaged_schema(topic).encode()
    except FileNotFoundError:  # a topic newer than the shipped files: generate it
        return schema_text(topic).encode()


@cache
def foxglove_schema(name: str) -> bytes:
    """Foxglove's published JSON Schema for ``foxglove.<Name>`` (vendored under schemas/foxglove/)."""
    file_name = name.removeprefix("foxglove.") + ".json"
    return (resources.files("zentrack.schemas") / "foxglove" / file_name).read_bytes()


@cache
def struct_schema(struct_type: type[msgspec.Struct], title: str) -> bytes:
    """The JSON Schema of one of the recorder's own Structs, with the Structs it nests kept under ``$defs``."""
    schema = msgspec.json.schema(struct_type)
    defs: dict[str, Any] = dict(schema["$defs"])
    body: dict[str, Any] = dict(defs.pop(struct_type.__name__))
    body["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    body["title"] = title
    body["description"] = (struct_type.__doc__ or "").strip().splitlines()[0]
    if defs:
        body["$defs"] = defs
    return (json.dumps(body, indent=2, sort_keys=True) + "\n").encode()
