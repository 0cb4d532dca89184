"""A backlog's freed memory goes back to the system (``runtime/memory.py``).

The first test shows the reason on this process's own heap: payload-sized
blocks freed between blocks that live on stay resident until
``release_freed_memory`` returns them. The rest drive ``Backlog``'s rule:
memory is handed back once per backlog, only when the queue is empty again,
and a C library that cannot do it is said to once. The last runs a recorder
on a real session with a real backlog of batches.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from zentrack.schemas.columnar import ODOMETRY_COLUMNS, join_ids
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.topics import ODOMETRY_BATCH
from zentrack.services.recorder.node import Recorder
from zentrack.services.runtime import columnar
from zentrack.services.runtime.memory import BACKLOG_BYTES, Backlog, release_freed_memory

glibc_only = pytest.mark.skipif(os.confstr("CS_GNU_LIBC_VERSION") is None, reason="malloc_trim is glibc's")


def resident_mb() -> float:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


@glibc_only
@pytest.mark.timeout(30)
def test_freed_payloads_stay_resident_until_released() -> None:
    release_freed_memory()
    start = resident_mb()
    survivors, payloads = [], []
    payload, survivor = 40_000, 600  # names, not literals: a constant product would be one shared object
    for i in range(3_000):  # 120 MB of 40 kB payloads (a 1,000-robot batch), each followed by a block that stays
        payloads.append(bytes([i % 256]) * payload)
        survivors.append(bytes([i % 256]) * survivor)
    del payloads
    gc.collect()
    freed = resident_mb()
    assert freed > start + 30, f"the heap kept {freed - start:.1f} MB of freed payloads"
    assert release_freed_memory()
    released = resident_mb()
    assert released < freed - 30, f"{freed:.1f} MB before the release, {released:.1f} MB after"
    assert released < start + 20
    assert len(survivors) == 3_000


class Releases:
    def __init__(self, works: bool = True) -> None:
        self.calls = 0
        self.works = works

    def __call__(self) -> bool:
        self.calls += 1
        return self.works


def test_released_once_per_backlog_when_the_queue_is_empty() -> None:
    release = Releases()
    backlog = Backlog(bound=1_000, release=release)
    assert not backlog.taken(999, empty=True)  # an ordinary pass: nothing to hand back
    assert release.calls == 0
    assert not backlog.taken(5_000, empty=False)  # behind, and still more queued: wait
    assert not backlog.taken(200, empty=False)
    assert backlog.pending and release.calls == 0
    assert backlog.taken(200, empty=True)  # caught up
    assert (release.calls, backlog.releases, backlog.pending) == (1, 1, False)
    assert not backlog.taken(200, empty=True)  # once per backlog
    assert backlog.taken(1_000, empty=True)  # a backlog drained in one pass: released at once
    assert (release.calls, backlog.releases, backlog.peak_bytes) == (2, 2, 5_000)


def test_a_library_without_trim_is_said_once(caplog: pytest.LogCaptureFixture) -> None:
    release = Releases(works=False)
    backlog = Backlog(bound=10, release=release)
    with caplog.at_level(logging.INFO, logger="zentrack.memory"):
        for _ in range(3):
            assert not backlog.taken(10, empty=True)
    assert release.calls == 3 and backlog.releases == 0
    assert sum("malloc_trim" in r.getMessage() for r in caplog.records) == 1


def test_bound_must_be_positive() -> None:
    assert BACKLOG_BYTES > 0
    with pytest.raises(ValueError, match="> 0 bytes"):
        Backlog(bound=0)


@glibc_only
@pytest.mark.timeout(60)
def test_the_recorder_hands_a_backlog_back(session: zenoh.Session, tmp_path: Path) -> None:
    """Real batches over a real session pile up before the recorder's loop runs; once it has caught up
    with them, its health says memory was handed back once, and every batch is in the file."""
    fleet = generated_fleet(robots=1_000, path="line", name="backlog")
    ids = [r.id for r in fleet.robots]
    count = len(ids)
    out = tmp_path / "backlog.mcap"
    recorder = Recorder(session, fleet, out, clock="real-time", epoch=0.0, derived=False)
    batches = 6 * BACKLOG_BYTES // (count * 7 * 8) + 1  # a 1,000-robot odometry batch is 56 kB: 1.5 bounds
    key = ODOMETRY_BATCH.key(fleet.name, "robot-sim")
    zeros = np.zeros(count)
    for step in range(batches):
        seq = np.full(count, step, dtype=np.int64)
        columns = (np.full(count, step * 0.02), zeros, zeros, zeros, zeros, zeros)
        session.put(key, columnar.encode(ODOMETRY_COLUMNS, "robot-sim", join_ids(ids), seq, columns))
    deadline = time.monotonic() + 20
    while recorder.queue.qsize() < batches and time.monotonic() < deadline:
        time.sleep(0.01)
    assert recorder.queue.qsize() == batches
    loop = threading.Thread(target=recorder.run)
    loop.start()
    try:
        while time.monotonic() < deadline and recorder.health().recording.backlog.memory_releases < 1:
            time.sleep(0.01)
        backlog = recorder.health().recording.backlog
    finally:
        recorder.stop.set()
        loop.join(timeout=10)
        recorder.close()
    assert backlog.memory_releases == 1, backlog
    assert backlog.peak_bytes >= BACKLOG_BYTES
    with out.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None
    topics = {channel.id: channel.topic for channel in summary.channels.values()}
    recorded = {topics[channel]: n for channel, n in summary.statistics.channel_message_counts.items()}
    assert recorded[key] == batches
