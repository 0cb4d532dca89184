"""The recorder's node: subscribes to every key of a fleet and feeds the payloads to ``FleetRecording``.

The Zenoh callback only queues (receive time, key, payload); the loop hands
them to the recording (``logic.py``) and flushes it on a timer. On SIGINT or
SIGTERM the loop ends and the file is finished properly (summary, indexes,
footer).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path

import zenoh

from ...schemas.fleet import FleetConfig
from ...schemas.health import RecorderHealth, Recording, RecordingBacklog
from ...schemas.settings import Clock
from ...schemas.topics import batch_keys, fleet_keys
from ..logs.layout import DEFAULT_CHUNK_SIZE
from ..runtime.epoch import NoEpochError, StoppedWaiting, follower_epoch
from ..runtime.memory import Backlog
from ..runtime.pacing import BoundedQueue
from ..runtime.scheduling import Scheduling
from ..runtime.service import Service
from .logic import MAX_BATCH, FleetRecording, Item

log = logging.getLogger("zentrack.recorder")

CLOSE_DRAIN_S = 3.0
"""At the stop, how long the payloads still queued are recorded before the file is finished: all of them
on a recorder that kept up (a few ms); on one starved for a long time (an overloaded machine, the idle
class) the backlog could take longer than the launcher's grace period (5 s), and a recorder killed there
leaves its file without a summary. The rest is left out and counted in the log."""

QUEUE_BYTES = 512 << 20
"""The most payload bytes the recorder holds queued: about 6 s of 10,000 robots at 20 Hz (some 80 MB/s of
batches), 25 s of 1,000 at 50 Hz. Beyond it the oldest are dropped, counted in its health
(``recording.dropped``) and its log."""

PASS_BYTES = 4 << 20
"""Payload bytes a pass of the loop (and of the drain at the stop) takes at most, so that it looks at its stop
and its deadline often: a 10,000-robot batch with its derived channels takes tens of ms to record, and one
pass of a backlog (20,000 payloads, ``MAX_BATCH``) ran past the grace period. A pass of a fleet that keeps
up takes far less (1,000 robots at 50 Hz: some 0.5 MB a pass)."""

DROP_LOG_INTERVAL_S = 5.0
"""At most one log line about dropped payloads this often."""


def _payload_bytes(item: Item) -> int:
    return len(item[2])


class Recorder(Service):
    """Subscribes to ``zentrack/<fleet>/*/*`` and ``zentrack/<fleet>/@batch/*/*`` and records them to an MCAP file."""

    role = "recorder"
    observer = True

    def __init__(
        self,
        session: zenoh.Session,
        fleet: FleetConfig,
        out: Path,
        *,
        clock: Clock,
        name: str = "recorder",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        fsync: bool = False,
        derived: bool = True,
        derived_rate: float | None = None,
        epoch: float | None = None,
        ask_epoch: bool = False,
        scheduling: Scheduling | None = None,
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.scheduling = scheduling
        self.ask_epoch = ask_epoch and epoch is None
        self._heard_epoch: queue.SimpleQueue[float] = queue.SimpleQueue()  # from the asking thread to the loop
        self.out = out
        self.flush_interval = fleet.services.flush_interval
        out.parent.mkdir(parents=True, exist_ok=True)
        self._file = out.open("wb")
        self.recording = FleetRecording(
            self._file, fleet, clock=clock, counters=self.counters, name=name, chunk_size=chunk_size, fsync=fsync,
            derived=derived, derived_rate=derived_rate, epoch=epoch,
        )  # fmt: skip
        self.recording.flush()  # header and metadata on disk before the first message
        # Bounded: a recorder starved of CPU for long (an overloaded machine, the idle class) keeps the newest
        # QUEUE_BYTES of payloads, not a backlog that grows until memory runs out (docs/reliability.md).
        self.queue = BoundedQueue(QUEUE_BYTES, _payload_bytes)
        self.backlog = Backlog()  # a backlog's freed payloads go back to the system once the queue is empty
        self._finished = False
        self.close_drain_s = CLOSE_DRAIN_S
        self._told_dropped, self._tell_dropped_at = 0, 0.0  # the drops said in the log, and when next
        self.keep(session.declare_subscriber(fleet_keys(fleet.name), self._on_sample))
        # A wildcard never matches the verbatim @batch chunk: the batches need a subscriber of their own.
        self.keep(session.declare_subscriber(batch_keys(fleet.name), self._on_sample))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Nothing but queueing here: a slow disk must never hold up Zenoh's threads.
        self.queue.put((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))

    def _take(self, timeout: float) -> list[Item]:
        items: list[Item] = self.queue.take(timeout=timeout, most=MAX_BATCH, most_bytes=PASS_BYTES)
        dropped = self.queue.dropped
        if dropped > self._told_dropped and time.monotonic() >= self._tell_dropped_at:
            log.warning("%d payloads dropped, the oldest first: the recorder fell %d MB behind (a machine too busy "
                        "to give it time)", dropped - self._told_dropped, QUEUE_BYTES >> 20)  # fmt: skip
            self._told_dropped, self._tell_dropped_at = dropped, time.monotonic() + DROP_LOG_INTERVAL_S
        return items

    def _record(self, items: list[Item]) -> None:
        self.counters.count_received(len(items))
        self.recording.write(items)

    def health(self) -> RecorderHealth:
        recording = Recording(
            file=str(self.out),
            queued=self.queue.qsize(),
            dropped=self.queue.dropped,
            backlog=RecordingBacklog(peak_bytes=self.backlog.peak_bytes, memory_releases=self.backlog.releases),
            **self.recording.summary(),
        )
        return self.answer(RecorderHealth, robots={}, recording=recording)

    def start(self) -> None:
        super().start()
        if self.ask_epoch:
            # Recording starts at once (nothing is missed); the epoch, only metadata here, follows when heard.
            threading.Thread(target=self._ask_epoch, name="recorder-epoch", daemon=True).start()

    def _ask_epoch(self) -> None:
        try:
            epoch = follower_epoch(
                self.session, self.fleet.name, given=None, timeout=self.fleet.services.startup_timeout, stop=self.stop
            )
            self._heard_epoch.put(epoch)
        except NoEpochError as exc:
            log.warning("%s; the time origin of the file will be inferred from its stamps", exc)
        except StoppedWaiting:
            pass

    def _note_epoch(self) -> None:
        try:
            epoch = self._heard_epoch.get_nowait()
        except queue.Empty:
            return
        self.recording.note_epoch(epoch)

    def run(self) -> None:
        log.info("recording fleet %s to %s", self.fleet.name, self.out)
        last_flush = time.monotonic()
        while not self.stop.is_set():
            items = self._take(timeout=0.05)
            self._note_epoch()
            if items:
                taken = sum(len(payload) for _, _, payload in items)
                self._record(items)
                items = []  # the payloads are freed before any memory is handed back
                self.backlog.taken(taken, self.queue.empty())
            if time.monotonic() - last_flush >= self.flush_interval:
                self.recording.flush()
                last_flush = time.monotonic()

    def close(self) -> None:
        super().close()  # the subscriber goes first: nothing more arrives
        if self._finished:
            return
        self._finished = True
        try:
            deadline = time.monotonic() + self.close_drain_s
            while time.monotonic() < deadline:
                items = self._take(timeout=0)
                if not items:
                    break
                self._record(items)
            if left := self.queue.qsize():
                log.warning("stopping: %d payloads still queued after %g s were left out of the recording "
                            "(a backlog the machine gave no time for)", left, self.close_drain_s)  # fmt: skip
            self._note_epoch()
            self.recording.finish()
        finally:
            self._file.close()
        summary = self.recording.summary()
        log.info(
            "recorded %d messages (%s), %d derived, %d rejected, to %s",
            sum(summary["recorded"].values()), ", ".join(f"{k} {v}" for k, v in sorted(summary["recorded"].items())),
            summary["derived"], summary["rejected"], self.out,
        )  # fmt: skip
