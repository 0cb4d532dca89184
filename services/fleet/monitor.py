"""The fleet monitor: every message of a fleet, kept per robot, and who is alive.

The launcher runs one in its own session to draw its progress bar, notice lost
services and robots, and compute each robot's metrics from the messages of
the run, outside robots included.

The Zenoh callback only keeps each sample's key and bytes: the monitor shares
two cores with the services it watches, and decoding every message as it
arrives cost it as much CPU as a service. Messages are decoded and validated
when the metrics are asked for, after the run (or as often as a caller asks).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict
from typing import Any

import msgspec
import zenoh

from zentrack.schemas.columnar import COLUMNAR_KINDS, ColumnarError, is_columnar
from zentrack.schemas.messages import AccelerationCommand, Odometry, OdometryBatch, ReferencePosture
from zentrack.schemas.topics import (
    BATCH,
    COMMAND,
    COMMAND_BATCH,
    ODOMETRY,
    ODOMETRY_BATCH,
    REFERENCE,
    REFERENCE_BATCH,
    alive_all,
    batch_keys,
    fleet_keys,
    parse_batch_key,
    parse_key,
)
from zentrack.services.core.metrics import TrackingMetrics
from zentrack.services.core.run_record import RunColumns, robot_run, run_metrics
from zentrack.services.runtime import columnar
from zentrack.services.runtime.counters import Counters, classify_rejection

log = logging.getLogger("zentrack.monitor")

BATCH_ODOMETRY_CHUNK = f"/{BATCH}/{ODOMETRY.kind}/"
BATCH_COMMAND_CHUNK = f"/{BATCH}/{COMMAND.kind}/"


class FleetMonitor:
    """Subscribes to ``zentrack/<fleet>/*/*``, ``zentrack/<fleet>/@batch/*/*`` and the fleet's liveliness tokens."""

    def __init__(self, session: zenoh.Session, fleet: str, *, reference_timeout: float) -> None:
        self.fleet = fleet
        self.reference_timeout = reference_timeout  # the run's, so its rebuilt steps pair as its controller paired them
        self.counters = Counters()
        self._lock = threading.Lock()
        self.odometry: dict[str, list[Odometry]] = defaultdict(list)
        self.references: dict[str, list[ReferencePosture]] = defaultdict(list)
        self.commands: dict[str, list[AccelerationCommand]] = defaultdict(list)
        self.first_odometry_at: float | None = None  # monotonic receive times, for throughput
        self.last_odometry_at: float | None = None
        self._last_odometry: tuple[bool, bytes] | None = None  # (batched, payload)
        self._raw: list[tuple[str, bytes]] = []  # (key, payload) not yet decoded
        self.last_sample_at = time.monotonic()  # of the newest odometry or command
        self.alive: set[str] = set()
        self.events: list[str] = []
        self.expecting_exits = False  # set once the launcher stops the services itself
        self._decoders: dict[str, msgspec.json.Decoder[Any]] = {
            t.kind: msgspec.json.Decoder(t.schema) for t in (ODOMETRY, REFERENCE, COMMAND)
        }
        self._batch_decoders: dict[str, msgspec.json.Decoder[Any]] = {
            t.kind: msgspec.json.Decoder(t.schema) for t in (ODOMETRY_BATCH, REFERENCE_BATCH, COMMAND_BATCH)
        }
        self._odometry_decoder: msgspec.json.Decoder[Odometry] = msgspec.json.Decoder(Odometry)
        self._odometry_batch_decoder: msgspec.json.Decoder[OdometryBatch] = msgspec.json.Decoder(OdometryBatch)
        self._store: dict[str, dict[str, list[Any]]] = {
            ODOMETRY.kind: self.odometry,
            REFERENCE.kind: self.references,
            COMMAND.kind: self.commands,
        }
        self._subscriber = session.declare_subscriber(fleet_keys(fleet), self._on_sample)
        self._batch_subscriber = session.declare_subscriber(batch_keys(fleet), self._on_sample)
        self._liveliness = session.liveliness().declare_subscriber(alive_all(fleet, "*"), self._on_token, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        batched = BATCH_ODOMETRY_CHUNK in key
        if batched or key.endswith("/odom"):
            now = time.monotonic()
            if self.first_odometry_at is None:
                self.first_odometry_at = now
            self.last_odometry_at = now
            self.last_sample_at = now
            self._last_odometry = (batched, payload)
        elif key.endswith("/cmd") or BATCH_COMMAND_CHUNK in key:
            self.last_sample_at = time.monotonic()
        self._raw.append((key, payload))  # list.append is atomic: no lock on the hot path

    def wait_quiet(self, *, quiet: float, deadline: float) -> bool:
        """Wait until no odometry or command has arrived for ``quiet`` s (False at the monotonic ``deadline``).

        References are left out: a real-time planner goes on publishing until it is stopped.
        """
        while time.monotonic() - self.last_sample_at < quiet:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def _ingest(self) -> None:
        """Decode and validate what arrived since the last call, into the per-robot lists."""
        with self._lock:
            raw, self._raw = self._raw, []
            for key, payload in raw:
                parsed = parse_key(key)
                if parsed is None:
                    self._ingest_batch(key, payload)
                    continue
                _, robot_id, topic = parsed
                decoder = self._decoders.get(topic.kind)
                if decoder is None:
                    continue  # status and other kinds do not enter the metrics
                try:
                    message = decoder.decode(payload)
                except (msgspec.ValidationError, msgspec.DecodeError) as exc:
                    self.counters.reject(classify_rejection(payload, exc), f"{key}: {exc}")
                    continue
                if message.robot_id != robot_id:
                    self.counters.reject("key_mismatch", key)
                    continue
                self.counters.count_received()
                self._store[topic.kind][robot_id].append(message)

    def _ingest_batch(self, key: str, payload: bytes) -> None:
        parsed = parse_batch_key(key)
        if parsed is None:
            return
        decoder = self._batch_decoders.get(parsed[2].kind)
        if decoder is None:
            return
        try:
            if is_columnar(payload):
                batch: Any = columnar.to_batch(columnar.decode(COLUMNAR_KINDS[parsed[2].kind], payload))
            else:
                batch = decoder.decode(payload)
        except ColumnarError as exc:
            self.counters.reject(exc.reason, f"{key}: {exc}")
            return
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            self.counters.reject(classify_rejection(payload, exc), f"{key}: {exc}")
            return
        if batch.sender != parsed[1]:
            self.counters.reject("key_mismatch", key)
            return
        store = self._store[parsed[2].kind]
        for message in batch.items:
            store[message.robot_id].append(message)
        self.counters.count_received(len(batch.items))

    def _newest_odometry(self) -> Odometry | None:
        newest = self._last_odometry
        if newest is None:
            return None
        batched, payload = newest
        try:
            if not batched:
                return self._odometry_decoder.decode(payload)
            if is_columnar(payload):
                first = columnar.first_item(columnar.decode(COLUMNAR_KINDS["odom"], payload))
                return first if isinstance(first, Odometry) else None
            items = self._odometry_batch_decoder.decode(payload).items
            return items[0] if items else None
        except (msgspec.ValidationError, msgspec.DecodeError, ColumnarError):
            return None  # garbage on an odometry key: the progress bar waits for the next one

    @property
    def latest_seq(self) -> int:
        """seq of the newest odometry received (−1 before any): the lockstep progress."""
        newest = self._newest_odometry()
        return -1 if newest is None else newest.seq

    @property
    def latest_stamp(self) -> float:
        newest = self._newest_odometry()
        return float("-inf") if newest is None else newest.stamp

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = "/".join(str(sample.key_expr).split("/")[-2:])  # role/name
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
                if not self.expecting_exits:
                    self.events.append(f"lost {name}")

    def alive_of(self, role: str) -> set[str]:
        with self._lock:
            return {n.split("/", 1)[1] for n in self.alive if n.split("/", 1)[0] == role}

    def latest_odometry(self) -> dict[str, Odometry]:
        """Every robot's odometry of the highest seq heard so far (what a restarted robot-sim resumes from)."""
        self._ingest()
        with self._lock:
            return {rid: max(messages, key=lambda m: m.seq) for rid, messages in self.odometry.items() if messages}

    def robot_columns(self, robot_id: str, *, time_origin: float | None) -> RunColumns:
        self._ingest()
        with self._lock:
            odometry = list(self.odometry.get(robot_id, ()))
            references = list(self.references.get(robot_id, ()))
            commands = list(self.commands.get(robot_id, ()))
        return robot_run(
            odometry, references, commands, time_origin=time_origin, reference_timeout=self.reference_timeout
        )

    def robot_metrics(self, robot_id: str, *, time_origin: float | None) -> TrackingMetrics | None:
        return run_metrics(self.robot_columns(robot_id, time_origin=time_origin))

    def message_counts(self) -> dict[str, int]:
        self._ingest()
        with self._lock:
            return {kind: sum(len(v) for v in store.values()) for kind, store in self._store.items()}

    def stepping_wall_time(self) -> float:
        """Seconds from the first to the last odometry received: the run without start-up."""
        if self.first_odometry_at is None or self.last_odometry_at is None:
            return 0.0
        return self.last_odometry_at - self.first_odometry_at

    def close(self) -> None:
        for entity in (self._subscriber, self._batch_subscriber, self._liveliness):
            try:
                entity.undeclare()  # type: ignore[no-untyped-call]
            except Exception as exc:  # the session may already be closing
                log.debug("undeclare failed: %s", exc)
