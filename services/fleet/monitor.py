"""The fleet monitor: each robot's tracking metrics as the run goes, and who is alive.

The launcher runs one in its own session to draw its progress bar, notice lost
services and robots, and report each robot's metrics from the messages of the
run, outside robots included.

The Zenoh callback only keeps each sample's key and bytes: the monitor shares
two cores with the services it watches, and decoding every message as it
arrives cost it as much CPU as a service. ``ingest`` decodes and validates
what came since, and folds it into a ``fleet.run_tally.RunTally``; the
launcher runs it on a thread of its own (``start_tally``), every
``TALLY_INTERVAL_S``, in the normal class: a launcher thread in the idle
class (``runtime/scheduling.py``) that is preempted while it holds the GIL
stalls the whole launcher, start-up and supervision included, for as long
as the machine is busy. The tally and who is alive have locks of
their own, so a Zenoh callback never waits for the tally thread. In the tally, the metrics are computed
incrementally, in memory bounded by the number of robots, not by the length
of the run (no message is kept). With ``trace_rows`` (``fleet launch
--trace-dir``) each robot's rows are kept too, decimated to that bound.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import msgspec
import numpy as np
import zenoh

from ...schemas.columnar import COLUMNAR_KINDS, ODOMETRY_COLUMNS, ColumnarError
from ...schemas.messages import Odometry
from ...schemas.missions import MissionStatus
from ...schemas.settings import Clock
from ...schemas.topics import (
    BATCH,
    COMMAND,
    ODOMETRY,
    REFERENCE,
    alive_all,
    batch_keys,
    fleet_keys,
    parse_batch_key,
    parse_key,
)
from ..core.metrics import TrackingMetrics
from ..core.run_record import RunColumns
from ..runtime import columnar
from ..runtime.counters import Counters
from ..runtime.fleet_step import FleetStep, of_messages
from ..runtime.inbox import Inbox
from ..runtime.mission_client import mission_states
from ..runtime.pacing import Pace
from .run_tally import Kind, MessageColumns, RunTally

log = logging.getLogger("zentrack.monitor")

BATCH_ODOMETRY_CHUNK = f"/{BATCH}/{ODOMETRY.kind}/"
BATCH_COMMAND_CHUNK = f"/{BATCH}/{COMMAND.kind}/"
TALLY_KINDS: dict[str, Kind] = {ODOMETRY.kind: "odometry", REFERENCE.kind: "reference", COMMAND.kind: "command"}
"""The tally's name of each topic kind that enters the metrics."""


RAW_LIMIT_BYTES = 256 << 20
"""The most payload bytes the monitor holds for its tally (256 MB: 10,000 robots at 20 Hz make about 25 MB a
second, so the tally may fall 10 s behind before anything is dropped). Beyond it, payloads are counted as
``monitor_behind`` rejections and dropped; the services and the recording are not affected."""

TALLY_INTERVAL_S = 0.2
"""How often the tally thread folds in what came: a few steps at once, each pass's fixed cost shared
(1,000 robots at 50 Hz: 2.4 ms of CPU a step every 2 steps, 1.7 every 12)."""


class FleetMonitor:
    """Subscribes to ``zentrack/<fleet>/*/*``, ``zentrack/<fleet>/@batch/*/*`` and the fleet's liveliness tokens."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        *,
        reference_timeout: float,
        trace_rows: int = 0,
        clock: Clock | None = None,
        rate_hz: float = 50.0,
    ) -> None:
        """``clock``: the fleet's, as its services were started with it (None: each robot's guessed from
        its first odometry's stamp, which takes a real-time robot stamping from 0 for lockstep); ``rate_hz``
        its control rate, 1/dt (what ``command_rate`` is held against)."""
        self.fleet = fleet
        self.session = session
        self.reference_timeout = reference_timeout  # the run's, so its steps pair as its controller paired them
        self.counters = Counters()
        self._lock = threading.Lock()  # who is alive, and the events
        self._tally_lock = threading.Lock()  # the tally and the counts
        self._tally_stop = threading.Event()
        self._tally_thread: threading.Thread | None = None
        self.tally = RunTally(reference_timeout=reference_timeout, trace_rows=trace_rows, clock=clock)
        self._counts: dict[str, int] = dict.fromkeys(TALLY_KINDS, 0)  # messages received and valid, per kind
        self.first_odometry_at: float | None = None  # monotonic receive times, for throughput
        self.last_odometry_at: float | None = None
        self._last_odometry: tuple[bool, bytes] | None = None  # (batched, payload)
        self._raw: list[tuple[str, bytes]] = []  # (key, payload) not yet decoded
        self._raw_bytes = 0  # about the payload bytes in _raw (reset at each swap; a few may be missed)
        self.last_sample_at = time.monotonic()  # of the newest odometry or command
        self.rate_hz = rate_hz
        self._command_paces: dict[str, Pace] = {}  # each controller's command batches, as they come
        self.alive: set[str] = set()
        self.events: list[str] = []
        self.expecting_exits = False  # set once the launcher stops the services itself
        self._inboxes: dict[str, Inbox[Any]] = {t.kind: Inbox(t, self.counters) for t in (ODOMETRY, REFERENCE, COMMAND)}
        self._odometry_decoder: msgspec.json.Decoder[Odometry] = msgspec.json.Decoder(Odometry)
        self._subscriber = session.declare_subscriber(fleet_keys(fleet), self._on_sample)
        self._batch_subscriber = session.declare_subscriber(batch_keys(fleet), self._on_sample)
        self._liveliness = session.liveliness().declare_subscriber(alive_all(fleet, "*"), self._on_token, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._received(str(sample.key_expr), sample.payload.to_bytes())

    def _received(self, key: str, payload: bytes) -> None:
        """A sample's key and bytes, kept for ``ingest``; the receive times of odometry and commands."""
        batched = BATCH_ODOMETRY_CHUNK in key
        if batched or key.endswith("/odom"):
            now = time.monotonic()
            if self.first_odometry_at is None:
                self.first_odometry_at = now
            self.last_odometry_at = now
            self.last_sample_at = now
            self._last_odometry = (batched, payload)
        elif BATCH_COMMAND_CHUNK in key:
            self.last_sample_at = now = time.monotonic()
            pace = self._command_paces.get(key)
            if pace is None:
                pace = self._command_paces.setdefault(key, Pace(self.rate_hz))
            pace.ran(now)
        elif key.endswith("/cmd"):
            self.last_sample_at = time.monotonic()
        if self._raw_bytes > RAW_LIMIT_BYTES:
            # The tally is behind by more than the bound: the payload is counted and dropped, so the launcher's
            # memory stays bounded whatever the fleet's size or the machine's load (the run's `rejected`).
            self.counters.reject("monitor_behind", f"{key}: the tally is {self._raw_bytes >> 20} MB behind")
            return
        self._raw_bytes += len(payload)
        self._raw.append((key, payload))  # list.append is atomic: no lock on the hot path

    def command_rate(self) -> float | None:
        """Command batches a second over the last window (``pacing.PACE_WINDOW_S``) of the slowest controller
        heard: the rate its robots are commanded at, seen from outside (None before any batch; a robot's own
        commands are not counted). Below the control rate, the fleet is overloaded (the launcher's live line)."""
        paces = list(self._command_paces.values())
        if not paces:
            return None
        now = time.monotonic()
        return min(pace.pacing(now).effective_hz for pace in paces)

    def mission_states(self, *, timeout: float = 1.0) -> list[MissionStatus]:
        """Every served robot's mission as its planner has it now (a get on each robot's mission_state key):
        what ``fleet launch --until-done`` ends the run on."""
        return mission_states(self.session, self.fleet, timeout=timeout, counters=self.counters)

    def wait_quiet(self, *, quiet: float, deadline: float) -> bool:
        """Wait until no odometry or command has arrived for ``quiet`` s (False at the monotonic ``deadline``).

        References are left out: a real-time planner goes on publishing until it is stopped.
        """
        while time.monotonic() - self.last_sample_at < quiet:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def ingest(self) -> None:
        """Decode and validate what arrived since the last call, and fold it into the tally.

        Per-robot messages of a kind are gathered into columns; each batch is one
        chunk (``_ingest_batch``). Within a kind the order received is kept, which
        decides between two messages of the same step.
        """
        with self._tally_lock:
            raw, self._raw = self._raw, []
            self._raw_bytes = 0
            chunks: list[MessageColumns] = []
            singles: dict[str, list[Any]] = {kind: [] for kind in TALLY_KINDS}

            def flush(kind: str) -> None:
                if singles[kind]:
                    chunks.append(_tally_columns(of_messages(COLUMNAR_KINDS[kind], singles[kind])))
                    singles[kind] = []

            for key, payload in raw:
                parsed = parse_key(key)
                if parsed is None:
                    batch = self._ingest_batch(key, payload)
                    if batch is not None:
                        flush(batch[0])  # the robot messages of its kind that came before it go first
                        chunks.append(batch[1])
                    continue
                topic = parsed[2]
                inbox = self._inboxes.get(topic.kind)
                if inbox is None:
                    continue  # status and other kinds do not enter the metrics
                message = inbox.decode(key, payload)  # a robot's own message, decoded as every service does
                if message is None:
                    continue
                self.counters.count_received()
                self._counts[topic.kind] += 1
                singles[topic.kind].append(message)
            for kind in TALLY_KINDS:
                flush(kind)
            if chunks:
                self.tally.add(chunks)

    def start_tally(self, *, interval: float = TALLY_INTERVAL_S) -> None:
        """Fold what arrives into the tally every ``interval`` s, on a thread of its own (normal class)."""
        self._tally_thread = threading.Thread(
            target=self._tally_loop, args=(interval,), name="monitor-tally", daemon=True
        )
        self._tally_thread.start()

    def _tally_loop(self, interval: float) -> None:
        while not self._tally_stop.wait(interval):
            try:
                self.ingest()
            except Exception:  # a bug in the tally must not stop the thread and leave payloads piling up
                log.exception("the monitor's tally failed on a pass; the messages of that pass are not counted")

    def _ingest_batch(self, key: str, payload: bytes) -> tuple[str, MessageColumns] | None:
        """A batch payload's kind and messages as columns; None if it is not one or is refused (counted).

        Decoded as every service decodes it (``runtime.columnar.decode_from``): its arrays are the columns
        already, validated."""
        parsed = parse_batch_key(key)
        if parsed is None:
            return None
        kind = parsed[2].kind
        if kind not in TALLY_KINDS:
            return None
        try:
            step = columnar.decode_from(COLUMNAR_KINDS[kind], parsed[1], payload)
        except ColumnarError as exc:
            self.counters.reject(exc.reason, f"{key}: {exc}")
            return None
        self.counters.count_received(len(step))
        self._counts[kind] += len(step)
        return kind, _tally_columns(step)

    def _newest_odometry(self) -> Odometry | None:
        newest = self._last_odometry
        if newest is None:
            return None
        batched, payload = newest
        try:
            if not batched:
                return self._odometry_decoder.decode(payload)
            first = columnar.decode(ODOMETRY_COLUMNS, payload).first()
            return first if isinstance(first, Odometry) else None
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
        self.ingest()
        with self._tally_lock:
            latest = self.tally.latest_odometry()
        return {
            rid: Odometry(robot_id=rid, seq=seq, stamp=v[0], x=v[1], y=v[2], theta=v[3], v=v[4], omega=v[5])
            for rid, (seq, values) in latest.items()
            for v in [values.tolist()]
        }

    def robot_columns(self, robot_id: str, *, time_origin: float | None) -> RunColumns:
        """``run_record.robot_run``'s columns of the robot, decimated to ``trace_rows`` (needs it > 0)."""
        self.ingest()
        with self._tally_lock:
            return self.tally.columns(robot_id, time_origin=time_origin)

    def robot_metrics(self, robot_id: str, *, time_origin: float | None) -> TrackingMetrics | None:
        """``run_record.run_metrics`` of the robot's run so far, from the tally (None: no complete step)."""
        self.ingest()
        with self._tally_lock:
            return self.tally.metrics(robot_id, time_origin=time_origin)

    def fleet_metrics(self, *, time_origin: float | None) -> dict[str, TrackingMetrics | None]:
        """``robot_metrics`` of every robot heard, in one vectorised pass (the end of a run)."""
        self.ingest()
        with self._tally_lock:
            return self.tally.metrics_all(time_origin=time_origin)

    def separations(self) -> dict[str, float]:
        """Each robot's closest approach to another robot so far, m (``RunTally.separations``)."""
        self.ingest()
        with self._tally_lock:
            return self.tally.separations()

    def commanded(self) -> tuple[set[str], set[str]]:
        """The robots a valid odometry was heard from, and those a valid command was heard for
        (``RunTally.reporting``, ``commanded``): the verdict's robots that never received a command."""
        self.ingest()
        with self._tally_lock:
            return self.tally.reporting(), self.tally.commanded()

    def message_counts(self) -> dict[str, int]:
        """Valid odometry, reference and command messages received, per kind (repeats included)."""
        self.ingest()
        with self._tally_lock:
            return dict(self._counts)

    def stepping_wall_time(self) -> float:
        """Seconds from the first to the last odometry received: the run without start-up."""
        if self.first_odometry_at is None or self.last_odometry_at is None:
            return 0.0
        return self.last_odometry_at - self.first_odometry_at

    def close(self) -> None:
        self._tally_stop.set()
        if self._tally_thread is not None:
            self._tally_thread.join(timeout=10.0)
        for entity in (self._subscriber, self._batch_subscriber, self._liveliness):
            try:
                entity.undeclare()  # type: ignore[no-untyped-call]
            except Exception as exc:  # the session may already be closing
                log.debug("undeclare failed: %s", exc)


def _tally_columns(step: FleetStep) -> MessageColumns:
    """A step as the tally takes it: (messages, fields) values; a batch's robots as their tuple (the tally
    remembers the slots of a sender's robot set), per-robot messages' as a list (a set never seen again)."""
    values = np.column_stack(step.values) if len(step) else np.zeros((0, len(step.values)))
    robot_ids = step.robot_ids if step.sender else list(step.robot_ids)
    return MessageColumns(TALLY_KINDS[step.kind.kind], robot_ids, step.seq, values)
