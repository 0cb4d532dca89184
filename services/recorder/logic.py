"""The recorder service: every message of a fleet into an MCAP file that opens in Foxglove.

The Zenoh callback only queues (receive time, key, payload). The service loop
decodes and validates each payload with the topic registry and writes the
*original bytes* of a valid message to the typed channel of its key (so that
replay is byte for byte), with ``log_time`` = receive time and
``publish_time`` = the message's stamp. A payload that does not validate is
counted by reason and kept in the fleet's ``@rejected`` channel, never in a
typed one. From the valid messages it derives what Foxglove shows: a
``foxglove.FrameTransform`` per odometry (world → robot) and per reference
(world → robot/reference), the tracking errors of each control step, and a
``foxglove.SceneUpdate`` with every reference path as a line.

Batches (``zentrack/<fleet>/@batch/<kind>/<sender>``, one payload for the
robots of a whole step) are recorded the same way, as the bytes received, on
a channel of their own key; a batch is valid only as a whole (it decodes, its
sender is its key's, every robot is the fleet's). What is derived from a
batch is one message per batch, not one per robot: a
``foxglove.FrameTransforms`` with every robot's transform, and the tracking
errors of every robot it completes a step for in one ``TrackingErrorsBatch``.
At 1,000 robots and 50 Hz that is 300 MCAP messages a second instead of
300,000, which is what lets one recorder keep up on a shared machine. The
items are paired by the same code as per-robot messages.

Derived rate: the raw channels keep every message, but the derived channels
are for looking at, and a viewer needs no 50 frames a second of 1,000 robots.
With ``derived_rate`` = R Hz (``DEFAULT_DERIVED_RATE``; 0: every step) the
time axis of the *stamps* is cut into windows of 1/R s, and on each key only
the first message whose stamp falls in a new window gets its transforms and,
for odometry, its tracking errors; every reference is still paired, so the
errors of a derived step are exactly those the every-step recording has for
it. Decimating by the data's stamps, not by the receive clock, makes the
derived channels a function of the messages alone: the same messages give the
same recording, in lockstep as in real time.

Durability: the open chunk is closed and handed to the OS at least every
``flush_interval`` seconds, so a SIGKILL loses at most that much (plus what
was still queued); ``zentrack log recover`` rebuilds the index of the cut
file. On SIGINT/SIGTERM the loop ends and the file is finished properly
(summary, indexes, footer).
"""

from __future__ import annotations

import json
import logging
import math
import socket
from collections import Counter
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import IO, Any

import msgspec
import numpy as np

from ...schemas.columnar import COLUMNAR_KINDS
from ...schemas.fleet import FleetConfig, encode_fleet
from ...schemas.messages import SCHEMA_VERSION
from ...schemas.missions import MissionStatus
from ...schemas.settings import Clock
from ...schemas.topics import (
    MISSION_STATE,
    ODOMETRY,
    ODOMETRY_BATCH,
    REFERENCE,
    REFERENCE_BATCH,
    BatchTopic,
    Topic,
    parse_batch_key,
    parse_key,
)
from ..core.error_posture import error_posture
from ..core.reference_path import ReferenceArrays, advance_reference
from ..logs.foxglove import FrameTransform, Quaternion, SceneUpdate, Time, Vector3
from ..logs.json_rows import frame_transforms, tracking_errors_batch
from ..logs.layout import (
    DEFAULT_CHUNK_SIZE,
    FRAME_TRANSFORM,
    FRAME_TRANSFORMS,
    MAX_CHANNELS,
    MESSAGE_ENCODING,
    METADATA_EPOCH,
    METADATA_RECORDING,
    METADATA_RUN,
    REJECTED_KEEP_BYTES,
    REJECTED_PAYLOAD,
    SCENE_UPDATE,
    SCHEMA_ENCODING,
    SOURCE_DERIVED,
    SOURCE_REJECTED,
    SOURCE_ZENOH,
    TRACKING_ERRORS,
    TRACKING_ERRORS_BATCH,
    WORLD_FRAME,
    derived_topic,
    fleet_derived_topic,
    foxglove_schema,
    mcap_version,
    paths_topic,
    reference_frame,
    rejected_topic,
    software_version,
    struct_schema,
    topic_schema,
)
from ..logs.messages import (
    RejectedPayload,
    TrackingErrors,
    TrackingErrorsBatch,
)
from ..logs.mission_scene import mission_deletion, mission_entity
from ..logs.scene import (
    PALETTE,
    PATH_HORIZON_S,
    grow_if_near_end,
    path_duration,
    path_end,
    scene_update,
)
from ..logs.traffic_scene import traffic_deletions, traffic_entities
from ..logs.writer import (
    LogWriter,
)
from ..runtime import columnar
from ..runtime.counters import Counters, classify_rejection
from .batches import (
    _NO_WINDOW,
    BatchReader,
    BatchRoute,
    RefusedError,
    Robots,
    stamp_ns,
    stamps_ns,
)
from .pairing import PairingTable

log = logging.getLogger("zentrack.recorder")

_ODOMETRY, _REFERENCE, _MISSION = ODOMETRY.kind, REFERENCE.kind, MISSION_STATE.kind

DEFAULT_DERIVED_RATE = 10.0
"""Hz of the derived channels of a fleet of up to 2,000 robots when no rate is given (``--derived-rate``)."""

DERIVED_ROWS_PER_S = 20_000.0
"""Robot rows a second each derived channel is held to when no rate is given: 10 Hz up to 2,000 robots, then
less (2 Hz at 10,000). The derived channels are for looking at; at 10,000 robots, 10 Hz of them cost the
recorder six times what the raw channels do (bench/bench_recorder.py), more than it can spare beside the fleet."""


def default_derived_rate(robots: int) -> float:
    """The derived channels' rate, Hz, for a fleet of ``robots`` when none is given: ``DEFAULT_DERIVED_RATE``,
    or ``DERIVED_ROWS_PER_S / robots`` when that is less."""
    return min(DEFAULT_DERIVED_RATE, DERIVED_ROWS_PER_S / max(1, robots))


MAX_BATCH = 20_000
"""Items taken from the queue per pass, so that the flush timer is never starved."""

Item = tuple[int, str, bytes]
"""What the Zenoh callback queues: receive time (Unix ns), key, payload."""


@dataclass(eq=False, slots=True)
class RobotLog:
    """What the recorder keeps of one robot besides its pairing state (``pairing.PairingTable``, by ``index``)."""

    robot_id: str
    index: int
    x0: float
    y0: float
    horizon: float
    closed: bool
    path_end: tuple[float, float]
    reference_frame: str = ""
    errors_channel: int = 0


def _derives(window: int, last: int) -> bool:
    """Whether a message in derived-rate ``window`` is derived, the last one derived on its key being in ``last``.

    A later window is derived; the same one is not, nor the one before it (a
    message of the previous window that was overtaken on its way, as lockstep
    messages of neighbouring steps can be). A stamp further back is a new
    timeline (a restarted publisher): derived, so that it is seen at once.
    """
    return window > last or window < last - 1


@dataclass(eq=False, slots=True)
class Route:
    """Where the payloads of one per-robot key go: its channel, and its derived transform's."""

    topic: Topic
    robot: RobotLog
    channel: int
    decoder: msgspec.json.Decoder[Any]
    kind: str = ""  # the topic's kind when something is derived from its messages (odometry, references)
    frame: str = ""
    tf_channel: int = 0
    count: int = 0
    window: int = _NO_WINDOW  # the derived-rate window of the last message derived from this key


_NS = 1_000_000_000
_SEQ = 0xFFFFFFFF


class FleetRecording:
    """The recorder's write path, without Zenoh: items in, MCAP records out.

    ``write`` takes what the Zenoh callback queued; ``flush`` is called on a
    timer; ``finish`` completes the file. The benchmark drives this class
    directly.
    """

    def __init__(
        self,
        stream: IO[bytes],
        fleet: FleetConfig,
        *,
        clock: Clock,
        counters: Counters | None = None,
        name: str = "recorder",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        fsync: bool = False,
        derived: bool = True,
        derived_rate: float | None = None,
        epoch: float | None = None,
    ) -> None:
        if derived_rate is None:  # none given: the fleet's size sets it (``default_derived_rate``)
            derived_rate = default_derived_rate(len(fleet.robots))
        if not (derived_rate >= 0.0 and math.isfinite(derived_rate)):
            raise ValueError(f"derived_rate must be a finite number of Hz >= 0, got {derived_rate!r}")
        self.fleet = fleet
        self.clock = clock
        self.with_derived = derived
        self.derived_rate = derived_rate
        # Stamp windows of 1/derived_rate s, in ns; 0 derives every message.
        self._window_ns = round(1e9 / derived_rate) if derived_rate > 0.0 else 0
        self.counters = counters or Counters()
        self.writer = LogWriter(stream, chunk_size=chunk_size, fsync=fsync)
        self.derived = 0
        self.rejected = 0
        self._encoder = msgspec.json.Encoder()
        self._schemas: dict[str, int] = {}
        self._routes: dict[str, Route] = {}
        self._batch_routes: dict[str, BatchRoute] = {}
        self._ignored: set[str] = set()
        self._held: set[str] = set()  # robots whose hold by shared space the scene draws
        self._robots: dict[str, RobotLog] = {}
        for i, spec in enumerate(fleet.robots):
            duration, closed = path_duration(spec, PATH_HORIZON_S)
            self._robots[spec.id] = RobotLog(
                spec.id, i, spec.x0, spec.y0, PATH_HORIZON_S, closed, path_end(spec, duration), reference_frame(spec.id)
            )
        self._robot_list = list(self._robots.values())  # by index
        self._ids_json = [msgspec.json.encode(r.robot_id) for r in self._robot_list]
        self._batched = np.zeros(len(self._robot_list), dtype=bool)  # seen inside a batch (listed when finished)
        self._batches = BatchReader(fleet.name, [r.robot_id for r in self._robot_list],
                                    [r.reference_frame for r in self._robot_list])  # fmt: skip
        self._pairing = PairingTable(
            len(self._robot_list), lockstep=clock == "lockstep", reference_timeout=fleet.services.reference_timeout
        )
        self._fleet_channels: dict[str, int] = {}
        self._rejected_channel = 0
        self._paths_channel = 0
        self._last_receive_ns = 0
        self.writer.start()
        self.writer.add_metadata(
            METADATA_RUN,
            {
                "fleet_name": fleet.name,
                "fleet_toml": encode_fleet(fleet),
                "services": msgspec.json.encode(fleet.services).decode(),
                "clock": clock,
                "robots": ",".join(r.id for r in fleet.robots),
                "software": "zentrack",
                "software_version": software_version(),
                "mcap_version": mcap_version(),
                "schema_version": str(SCHEMA_VERSION),
                "recorder": name,
                "host": socket.gethostname(),
                "started_at": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                "layout": "docs/logs.md",
                "derived": "yes" if derived else "no",
                # Hz of the derived channels, "0" for every step (docs/logs.md, *Derived rate*).
                **({"derived_rate": repr(derived_rate)} if derived else {}),
                **({} if epoch is None else {"epoch": repr(epoch)}),
            },
        )

    def note_epoch(self, epoch: float) -> None:
        """The fleet's epoch, heard after the file began (a recorder without --epoch asks the planner)."""
        self.writer.add_metadata(METADATA_EPOCH, {"epoch": repr(epoch), "source": "planner"})

    # -- channels ---------------------------------------------------------------

    def _schema(self, name: str, data: bytes, encoding: str = SCHEMA_ENCODING) -> int:
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._schemas[name] = self.writer.add_schema(name, encoding, data)
        return schema_id

    def _derived_channel(self, robot: RobotLog, name: str, schema: str, data: bytes) -> int:
        return self.writer.add_channel(
            derived_topic(self.fleet.name, robot.robot_id, name),
            MESSAGE_ENCODING,
            self._schema(schema, data),
            {"source": SOURCE_DERIVED, "fleet": self.fleet.name, "robot_id": robot.robot_id, "kind": name},
        )

    def _fleet_channel(self, name: str, schema: str, data: bytes) -> int:
        """A derived channel of the whole fleet (``/derived/<fleet>/<name>``), shared by every batch sender."""
        channel = self._fleet_channels.get(name)
        if channel is None:
            channel = self._fleet_channels[name] = self.writer.add_channel(
                fleet_derived_topic(self.fleet.name, name),
                MESSAGE_ENCODING,
                self._schema(schema, data),
                {"source": SOURCE_DERIVED, "fleet": self.fleet.name, "kind": name},
            )
        return channel

    def _new_route(self, receive_ns: int, key: str, payload: bytes) -> Route | None:
        """The route of a key seen for the first time; None (the payload counted and kept) if it has none.

        A batch key gets no ``Route``: its payload is written here (see ``_first_batch``), and None returned.
        """
        if key in self._ignored:
            return None
        parsed = parse_key(key)
        if parsed is None:
            batch_key = parse_batch_key(key)
            if batch_key is not None and batch_key[0] == self.fleet.name:
                self._first_batch(receive_ns, key, payload, batch_key[1], batch_key[2])
                return None
        if parsed is None or parsed[0] != self.fleet.name:
            self._reject(receive_ns, key, payload, "bad_key", "not a per-robot or batch key of a known kind")
            return None
        _, robot_id, topic = parsed
        robot = self._robots.get(robot_id)
        if robot is None:
            self._reject(
                receive_ns, key, payload, "unknown_robot", f"robot {robot_id!r} is not in fleet {self.fleet.name!r}"
            )
            return None
        if not topic.recorded:
            self._ignored.add(key)  # a fleet robot's key (so a bounded set): valid, just not recorded
            return None
        if not self._room_for_channels(receive_ns, key, payload):
            return None
        if self.with_derived and not self._paths_channel:
            self._write_paths(receive_ns)
        channel = self.writer.add_channel(
            key,
            MESSAGE_ENCODING,
            self._schema(topic.schema_name, topic_schema(topic)),
            {"source": SOURCE_ZENOH, "fleet": self.fleet.name, "robot_id": robot_id, "kind": topic.kind},
        )
        route = Route(topic, robot, channel, msgspec.json.Decoder(topic.schema))
        if self.with_derived and topic is MISSION_STATE:
            route.kind = MISSION_STATE.kind  # drawn in the scene (logs/mission_scene.py)
        if self.with_derived and (topic is ODOMETRY or topic is REFERENCE):
            transform = foxglove_schema(FRAME_TRANSFORM)
            if topic is ODOMETRY:
                route.kind, route.frame = ODOMETRY.kind, robot_id
                route.tf_channel = self._derived_channel(robot, "tf", FRAME_TRANSFORM, transform)
                if not robot.errors_channel:
                    robot.errors_channel = self._derived_channel(
                        robot, "errors", TRACKING_ERRORS, struct_schema(TrackingErrors, TRACKING_ERRORS)
                    )
            else:
                route.kind, route.frame = REFERENCE.kind, robot.reference_frame
                route.tf_channel = self._derived_channel(robot, "reference_tf", FRAME_TRANSFORM, transform)
        self._routes[key] = route
        return route

    def _room_for_channels(self, receive_ns: int, key: str, payload: bytes) -> bool:
        if self.writer.channel_count + 8 <= MAX_CHANNELS:  # room kept for @rejected, the scene and the fleet's
            return True
        self._ignored.add(key)
        self._reject(receive_ns, key, payload, "too_many_channels", f"an MCAP file holds {MAX_CHANNELS} at most")
        return False

    def _first_batch(self, receive_ns: int, key: str, payload: bytes, sender: str, topic: BatchTopic) -> None:
        """A batch on a key not recorded yet: its route, kept once a batch on it is valid."""
        route = BatchRoute(topic, sender, COLUMNAR_KINDS[topic.kind])
        if self._write_batch(route, receive_ns, key, payload):
            self._batch_routes[key] = route

    def _open_batch_channel(self, route: BatchRoute, receive_ns: int, key: str, payload: bytes) -> bool:
        """The key's channel, for its first valid batch, and the fleet's derived channels it feeds; False if
        the file has no room for it."""
        if not self._room_for_channels(receive_ns, key, payload):
            return False
        if self.with_derived and not self._paths_channel:
            self._write_paths(receive_ns)
        topic = route.topic
        metadata = {"source": SOURCE_ZENOH, "fleet": self.fleet.name, "sender": route.sender, "kind": topic.kind}
        # The received CDR as it is, with its ros2msg definition: Foxglove and `mcap cat` decode it.
        kind = route.columns
        schema = self._schema(kind.name, kind.definition().encode(), columnar.SCHEMA_ENCODING)
        route.channel = self.writer.add_channel(key, columnar.MESSAGE_ENCODING, schema, {**metadata, "wire": "columns"})
        if self.with_derived and (topic is ODOMETRY_BATCH or topic is REFERENCE_BATCH):
            transforms = foxglove_schema(FRAME_TRANSFORMS)
            if topic is ODOMETRY_BATCH:
                route.kind = ODOMETRY.kind
                route.tf_channel = self._fleet_channel("tf", FRAME_TRANSFORMS, transforms)
                self._fleet_channel(
                    "errors", TRACKING_ERRORS_BATCH, struct_schema(TrackingErrorsBatch, TRACKING_ERRORS_BATCH)
                )
            else:
                route.kind = REFERENCE.kind
                route.tf_channel = self._fleet_channel("reference_tf", FRAME_TRANSFORMS, transforms)
        return True

    # -- the write path -----------------------------------------------------------

    def write(self, items: list[Item]) -> None:
        """Record a batch of received payloads, in order.

        This is the recorder's hot loop (150,000 messages a second for a
        1,000-robot fleet at 50 Hz on per-robot keys), so it is written out in
        one function; a batch key's payload goes to ``_write_batch``.
        """
        if not items:
            return
        routes = self._routes
        batch_routes = self._batch_routes
        write_batch = self._write_batch
        add = self.writer.add_message
        encode = self._encoder.encode
        pair_odometry, pair_reference = self._pairing.odometry_one, self._pairing.reference_one
        sin, cos = math.sin, math.cos
        window_ns = self._window_ns
        transforms = 0
        for receive_ns, key, payload in items:
            route = routes.get(key)
            if route is None:
                batch_route = batch_routes.get(key)
                if batch_route is not None:
                    write_batch(batch_route, receive_ns, key, payload)
                    continue
                route = self._new_route(receive_ns, key, payload)
                if route is None:
                    continue
            try:
                message = route.decoder.decode(payload)
            except Exception as exc:  # ValidationError, DecodeError, or anything a payload could provoke
                self._reject(receive_ns, key, payload, classify_rejection(payload, exc), str(exc))
                continue
            robot = route.robot
            if message.robot_id != robot.robot_id:
                self._reject(receive_ns, key, payload, "key_mismatch", f"robot_id {message.robot_id!r}")
                continue
            seq = message.seq
            stamp = message.stamp
            message_ns = stamp_ns(stamp)
            add(route.channel, receive_ns, message_ns, payload, seq & _SEQ)
            route.count += 1
            kind = route.kind
            if not kind:
                continue
            if kind == _MISSION:  # a mission given, done or cancelled: a few a robot, drawn as they come
                self._draw_mission(robot.robot_id, message, receive_ns)
                continue
            if kind == _REFERENCE:
                row = (stamp, message.x, message.y, message.theta, message.v, message.omega)
            if window_ns:
                window = message_ns // window_ns
                if not (window > route.window or window < route.window - 1):  # _derives, inline
                    if kind == _REFERENCE:  # every reference is paired: it may be the one a derived step uses
                        pair_reference(robot.index, seq, row, receive_ns)
                    continue
                route.window = window
            # world -> robot (odometry) or world -> robot/reference, for Foxglove's 3D panel.
            half = 0.5 * message.theta
            transform = FrameTransform(
                Time(receive_ns // _NS, receive_ns % _NS), WORLD_FRAME, route.frame,
                Vector3(message.x, message.y, 0.0), Quaternion(0.0, 0.0, sin(half), cos(half)),
            )  # fmt: skip
            add(route.tf_channel, receive_ns, message_ns, encode(transform), seq & _SEQ)
            transforms += 1
            # Pair each control step's odometry with its reference as the controller does.
            if kind == _ODOMETRY:
                pair_odometry(robot.index, seq, (stamp, message.x, message.y, message.theta), receive_ns, message_ns,
                              False)  # fmt: skip
            else:
                pair_reference(robot.index, seq, row, receive_ns)
        self.derived += transforms
        self._last_receive_ns = items[-1][0]
        if self._pairing.log:
            self._write_errors()

    def _write_batch(self, route: BatchRoute, receive_ns: int, key: str, payload: bytes) -> bool:
        """Record one batch whole, or reject it whole; True if it was recorded.

        Read as every service reads it (``batches.BatchReader``): its exact
        bytes go to the key's channel (``publish_time`` and ``sequence`` those
        of its first entry); the transforms of all its robots go in one
        ``foxglove.FrameTransforms``; its robots are paired at once
        (``PairingTable``), from the step's columns.
        """
        try:
            step = self._batches.read(route, payload, receive_ns)
        except RefusedError as refused:  # as for a per-robot payload: whatever it is, it is counted and kept
            self._reject(receive_ns, key, payload, refused.reason, refused.detail)
            return False
        if not route.channel and not self._open_batch_channel(route, receive_ns, key, payload):
            return False
        robots = step.robots
        self.writer.add_message(route.channel, receive_ns, step.stamp_ns, payload, step.first_seq & _SEQ)
        route.count += len(step)
        self._batched[robots.idx] = True
        kind = route.kind
        if not kind or not len(step):
            return True
        odometry = kind == _ODOMETRY
        pairing = self._pairing
        if self._window_ns:
            window = step.stamp_ns // self._window_ns
            if not _derives(window, route.window):
                if not odometry:  # every reference is paired: it may be the one a derived step uses
                    seq, rows = step.posture() or (None, None)
                    self._pair_references(robots, seq, rows, receive_ns)
                return True
            route.window = window
        posture = step.posture()
        if posture is None:
            return True
        seq, rows = posture
        # One FrameTransforms for the whole batch: world -> each robot, or world -> each robot/reference.
        frames = robots.frames if odometry else robots.reference_frames
        data = frame_transforms(receive_ns, frames, rows[:, 1], rows[:, 2], rows[:, 3])
        self.writer.add_message(route.tf_channel, receive_ns, step.stamp_ns, data, step.first_seq & _SEQ)
        self.derived += 1
        if not odometry:
            self._pair_references(robots, seq, rows, receive_ns)
        elif robots.distinct:
            pairing.odometry(robots.idx, seq, rows[:, :4], receive_ns, stamps_ns(rows[:, 0]))
        else:  # a robot twice in one batch: item by item, as the rule reads
            for i, k, row in zip(robots.idx.tolist(), seq.tolist(), rows[:, :4].tolist(), strict=True):
                pairing.odometry_one(i, k, tuple(row), receive_ns, stamp_ns(row[0]), True)
        return True

    def _pair_references(
        self, robots: Robots, seq: np.ndarray | None, rows: np.ndarray | None, receive_ns: int
    ) -> None:
        if seq is None or rows is None:
            return
        if robots.distinct:
            self._pairing.references(robots.idx, seq, rows, receive_ns)
            return
        for i, k, row in zip(robots.idx.tolist(), seq.tolist(), rows.tolist(), strict=True):
            self._pairing.reference_one(i, k, tuple(row), receive_ns)

    def _write_errors(self) -> None:
        """The error posture of every step paired in this pass, computed at once with the core's eq. 2.

        A step whose odometry came on the robot's own key is written to the
        robot's errors channel; the steps of batched odometry that one message
        completed (same receive time) go together in one ``TrackingErrorsBatch``.
        """
        pairs = self._pairing.log.take()
        if pairs is None:
            return
        odometry, ref = pairs.odometry, pairs.reference
        reference = ReferenceArrays(ref[:, 1], ref[:, 2], ref[:, 3], ref[:, 4], ref[:, 5])
        elapsed = odometry[:, 0] - ref[:, 0]
        if elapsed.any():  # lockstep pairs the same step: nothing to advance
            reference = advance_reference(reference, elapsed)
        errors = error_posture(reference.x, reference.y, reference.theta, odometry[:, 1], odometry[:, 2],
                               odometry[:, 3])  # fmt: skip
        position = np.hypot(errors.e_x, errors.e_y)
        encode = self._encoder.encode
        add = self.writer.add_message
        single = np.flatnonzero(~pairs.batched)
        robots = self._robot_list
        for j in single.tolist():
            robot = robots[int(pairs.robot[j])]
            seq = int(pairs.seq[j])
            step = TrackingErrors(robot.robot_id, seq, float(odometry[j, 0]), float(errors.e_x[j]),
                                  float(errors.e_y[j]), float(errors.e_theta[j]), float(position[j]))  # fmt: skip
            add(robot.errors_channel, int(pairs.receive_ns[j]), int(pairs.stamp_ns[j]), encode(step), seq & _SEQ)
        batched = np.flatnonzero(pairs.batched)
        groups = 0
        if len(batched):
            # One message per receive time of the completing message, in the order first completed.
            receive = pairs.receive_ns[batched]
            times, first = np.unique(receive, return_index=True)
            channel = self._fleet_channels["errors"]
            ids = self._ids_json
            for at in times[np.argsort(first)].tolist():
                rows = batched[receive == at]
                head = int(rows[0])
                data = tracking_errors_batch(
                    [ids[i] for i in pairs.robot[rows].tolist()], pairs.seq[rows], odometry[rows, 0],
                    errors.e_x[rows], errors.e_y[rows], errors.e_theta[rows], position[rows],
                )  # fmt: skip
                add(channel, at, int(pairs.stamp_ns[head]), data, int(pairs.seq[head]) & _SEQ)
                groups += 1
        self.derived += len(single) + groups

    def _reject(self, receive_ns: int, key: str, payload: bytes, reason: str, detail: str) -> None:
        self.counters.reject(reason, f"{key}: {detail}")
        self.rejected += 1
        if not self._rejected_channel:
            self._rejected_channel = self.writer.add_channel(
                rejected_topic(self.fleet.name),
                MESSAGE_ENCODING,
                self._schema(REJECTED_PAYLOAD, struct_schema(RejectedPayload, REJECTED_PAYLOAD)),
                {"source": SOURCE_REJECTED, "fleet": self.fleet.name},
            )
        kept = payload[:REJECTED_KEEP_BYTES]
        record = RejectedPayload(
            key=key[:1000], reason=reason, detail=detail[:500], size=len(payload),
            truncated=len(kept) < len(payload), payload=kept,
        )  # fmt: skip
        self.writer.add_message(self._rejected_channel, receive_ns, receive_ns, self._encoder.encode(record))

    # -- Foxglove's scene ---------------------------------------------------------

    def _write_paths(self, stamp_ns: int) -> None:
        if not self._paths_channel:
            self._paths_channel = self.writer.add_channel(
                paths_topic(self.fleet.name),
                MESSAGE_ENCODING,
                self._schema(SCENE_UPDATE, foxglove_schema(SCENE_UPDATE)),
                {"source": SOURCE_DERIVED, "fleet": self.fleet.name, "kind": "paths"},
            )
        horizons = {rid: robot.horizon for rid, robot in self._robots.items()}
        update = scene_update(self.fleet, horizons, stamp_ns)
        self.writer.add_message(self._paths_channel, stamp_ns, stamp_ns, self._encoder.encode(update))
        self.derived += 1

    def _draw_mission(self, robot_id: str, status: MissionStatus, receive_ns: int) -> None:
        """The robot's mission on the paths scene, as the live view draws it: its goal (and its points) while
        it is queued or active, deleted when it is done or cancelled; and, while shared space holds the robot
        back, its disc, why, and the section it waits for (``logs/traffic_scene.py``)."""
        if not self._paths_channel:
            self._write_paths(receive_ns)
        stamp = Time(receive_ns // _NS, receive_ns % _NS)
        robot = self._robots[robot_id]
        rgb = PALETTE[robot.index % len(PALETTE)]
        entity = mission_entity(robot_id, rgb, status, stamp)
        update = SceneUpdate([mission_deletion(robot_id, stamp)], []) if entity is None else SceneUpdate([], [entity])
        held = traffic_entities(robot_id, self.fleet.robots[robot.index].robot_radius, status, stamp)
        if robot_id in self._held:
            update.deletions += traffic_deletions(robot_id, stamp, keep=held)
        update.entities += held
        if held:
            self._held.add(robot_id)
        else:
            self._held.discard(robot_id)
        self.writer.add_message(self._paths_channel, receive_ns, receive_ns, self._encoder.encode(update))
        self.derived += 1

    def _extend_paths(self) -> None:
        """Draw open paths (lines) further once a reference gets near the end of what is drawn."""
        pairing, specs, robots = self._pairing, self.fleet.robots, self._robot_list
        grown = False
        for i in np.flatnonzero(pairing.has_reference).tolist():  # the rule of scene.grow_if_near_end, from the columns
            x, y = pairing.reference[i, 1:3].tolist()
            grown |= grow_if_near_end(specs[i], robots[i], x, y)
        if grown:
            self._write_paths(self._last_receive_ns)

    # -- timing -------------------------------------------------------------------

    def flush(self) -> None:
        """A chunk boundary: everything recorded so far goes to the OS."""
        if self._paths_channel:
            self._extend_paths()
        self.writer.flush()

    def summary(self) -> dict[str, Any]:
        return {
            "recorded": dict(self.recorded_counts()),
            "derived": self.derived,
            "rejected": self.rejected,
            "messages": self.writer.message_count,
        }

    def recorded_counts(self) -> Counter[str]:
        """Robot messages recorded, by kind: a batch counts its items, so both wires count alike."""
        counts: Counter[str] = Counter()
        for route in list(self._routes.values()):  # also asked from Zenoh's threads (health)
            counts[route.topic.kind] += route.count
        for batch_route in list(self._batch_routes.values()):
            counts[batch_route.topic.kind] += batch_route.count
        return counts

    def _ids_of(self, places: np.ndarray) -> list[str]:
        return [self._robot_list[i].robot_id for i in places.tolist()]

    def finish(self) -> None:
        """Write the recording's counters and complete the file (summary, indexes, footer)."""
        snapshot = self.counters.snapshot()
        self.writer.close_chunk()  # the counters come after every message they count
        self.writer.add_metadata(
            METADATA_RECORDING,
            {
                "stopped_at": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                "received": str(snapshot["received"]),
                "recorded": json.dumps(dict(self.recorded_counts()), sort_keys=True),
                "derived": str(self.derived),
                "rejected": json.dumps(snapshot["rejected"], sort_keys=True),
                # What a reader cannot see without decoding every batch (McapLog.robots, log info):
                "batched_robots": ",".join(
                    self._robot_list[i].robot_id for i in np.flatnonzero(self._batched).tolist()
                ),
                "batch_items": json.dumps({k: r.count for k, r in self._batch_routes.items()}, sort_keys=True),
            },
        )
        self.writer.finish()
