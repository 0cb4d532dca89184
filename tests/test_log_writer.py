"""The MCAP writer's summary of a long recording waits on disk, not in memory, and the file reads whole.

A recording lists every chunk in its summary (a ChunkIndex each, with where
every channel's message index is): at 1,000 robots about 1 MB a minute.
Past ``CHUNK_INDEXES_IN_MEMORY`` those records go to a temporary file until
``finish``; the file then reads with the mcap library, every chunk indexed,
every message in its place.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from zentrack.services.logs import writer as writer_module
from zentrack.services.logs.writer import LogWriter

CHANNELS = 40
CHUNKS = 300


def test_a_long_recordings_chunk_indexes_spill_to_disk_and_the_file_reads_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(writer_module, "CHUNK_INDEXES_IN_MEMORY", 4096)  # a few dozen chunks' worth
    path = tmp_path / "long.mcap"
    with path.open("wb") as stream:
        log = LogWriter(stream, chunk_size=4096)
        log.start(profile="")
        schema = log.add_schema("s", "jsonschema", b"{}")
        channels = [log.add_channel(f"/c{i}", "json", schema, {}) for i in range(CHANNELS)]
        sent = 0
        for _ in range(CHUNKS):
            for channel in channels:
                log.add_message(channel, 10**9 + 1000 * sent, 10**9 + 1000 * sent, b'{"k": %d}' % sent)
                sent += 1
            log.close_chunk()
        assert log._chunk_indexes._rolled  # type: ignore[attr-defined]  # on disk by now, not in memory
        log.finish()
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count == CHUNKS
        assert summary.statistics.message_count == sent == CHUNKS * CHANNELS
        assert all(len(index.message_index_offsets) == CHANNELS for index in summary.chunk_indexes)
        values = [int(message.data[6:-1]) for _, _, message in reader.iter_messages(log_time_order=True)]
    assert values == list(range(sent))
