"""Reading a recording: ``McapLog``, an MCAP file with its summary, read front to back with the ``mcap`` library."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, get_args

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from ...schemas.fleet import FleetConfig, decode_fleet
from ...schemas.settings import Clock
from ...schemas.topics import parse_batch_key, parse_key
from .errors import LogError
from .layout import METADATA_EPOCH, METADATA_RECORDING, METADATA_RUN, SOURCE_ZENOH
from .magic import ends_with_magic, read_head, recover_hint, refuse_unless_mcap

CLOCKS: tuple[str, ...] = get_args(Clock)


@dataclass(frozen=True)
class LogMessage:
    """One message of a recording, with its channel and the channel's schema."""

    channel: Channel
    schema: Schema | None
    message: Message


class McapLog:
    """An indexed MCAP recording, read with the ``mcap`` library's seeking reader."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._file: IO[bytes] = path.open("rb")
        except OSError as exc:
            raise LogError(f"cannot read {path}: {exc.strerror}") from None
        try:
            summary, statistics = self._open_summary()
        except BaseException:
            self._file.close()
            raise
        self.summary = summary
        self.statistics: Statistics = statistics
        self.channels: dict[int, Channel] = dict(summary.channels)
        self.schemas: dict[int, Schema] = dict(summary.schemas)
        self._metadata: dict[str, dict[str, str]] | None = None

    def _open_summary(self) -> tuple[Summary, Statistics]:
        """The file's summary, or a ``LogError`` that says what the file is: only a file with MCAP's magic at its
        start but no footer or summary (a recording cut short) is worth ``zentrack log recover``."""
        path = self.path
        refuse_unless_mcap(path, read_head(self._file))
        if not ends_with_magic(self._file):
            raise LogError(
                f"{path} is an MCAP file cut short: MCAP's magic at its start, but no footer and summary at its end; "
                f"{recover_hint(path)}"
            )
        try:
            self._reader = SeekingReader(self._file)
            summary = self._reader.get_summary()
        except (McapError, OSError, ValueError, struct.error) as exc:
            reason = str(exc) or type(exc).__name__
            hint = recover_hint(path)
            raise LogError(f"{path} is an MCAP file with an unreadable summary ({reason}); {hint}") from None
        if summary is None or summary.statistics is None:
            raise LogError(f"{path} has no summary section; {recover_hint(path)}")
        return summary, summary.statistics

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        if self._metadata is None:
            self._metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        return self._metadata

    @property
    def run(self) -> dict[str, str]:
        return self.metadata.get(METADATA_RUN, {})

    def fleet(self) -> FleetConfig:
        text = self.run.get("fleet_toml")
        if text is None:
            raise LogError(f"{self.path} has no '{METADATA_RUN}' metadata with the fleet file")
        return decode_fleet(text, source=f"{self.path} (metadata)")

    @property
    def recorded_clock(self) -> Clock | None:
        """The run's clock, as the recorder wrote it in the ``zentrack`` metadata; None for a recording
        without it, whose readers keep their rules of before: a run is rebuilt as lockstep when its stamps
        are simulated time (``core.run_record``), and ``clock`` is real time."""
        text = self.run.get("clock")
        if text is None:
            return None
        if text not in CLOCKS:
            raise LogError(f"{self.path}: the recorded clock is {text!r}, neither {' nor '.join(map(repr, CLOCKS))}")
        return "lockstep" if text == "lockstep" else "real-time"

    @property
    def clock(self) -> Clock:
        return self.recorded_clock or "real-time"

    @property
    def epoch(self) -> float | None:
        """Real time: the fleet's epoch (Unix time at which the paths start), when the recorder was told it
        (``--epoch``) or heard it from the planner (``zentrack/<fleet>/@epoch``)."""
        text = self.run.get("epoch") or self.metadata.get(METADATA_EPOCH, {}).get("epoch")
        return None if text is None else float(text)

    def schema_of(self, channel: Channel) -> Schema | None:
        return self.schemas.get(channel.schema_id)

    def count(self, channel: Channel) -> int:
        return int(self.statistics.channel_message_counts.get(channel.id, 0))

    def raw_channels(self) -> list[Channel]:
        """The channels of messages received on Zenoh keys, per-robot and batch ones (what replay republishes)."""
        return [
            c
            for c in self.channels.values()
            if c.metadata.get("source", SOURCE_ZENOH) == SOURCE_ZENOH
            and (parse_key(c.topic) is not None or parse_batch_key(c.topic) is not None)
        ]

    def batch_channels(self) -> list[Channel]:
        """The channels of batches received on ``zentrack/<fleet>/@batch/<kind>/<sender>`` keys."""
        return [c for c in self.raw_channels() if parse_batch_key(c.topic) is not None]

    def robots(self) -> list[str]:
        """Every robot with a message in the file: on its own keys, or inside a batch."""
        robots = {c.metadata["robot_id"] for c in self.channels.values() if c.metadata.get("robot_id")}
        if self.batch_channels():
            robots.update(self.batched_robots())
        return sorted(robots)

    def batched_robots(self) -> list[str]:
        """The robots recorded inside batches.

        The recorder lists them when it finishes the file, so that this needs
        no pass over the batches. A file without that record (recovered after
        a kill) gets the fleet's robots instead: every robot in a recorded
        batch is one of them (a batch with any other is rejected whole).
        """
        text = self.metadata.get(METADATA_RECORDING, {}).get("batched_robots")
        if text is None:
            text = self.run.get("robots", "")
        return [r for r in text.split(",") if r]

    def batch_items(self) -> dict[str, int] | None:
        """Items recorded per batch channel (topic), as the recorder counted them; None if the file does not say."""
        text = self.metadata.get(METADATA_RECORDING, {}).get("batch_items")
        if text is None:
            return None
        counts: dict[str, int] = json.loads(text)
        return counts

    @property
    def duration_s(self) -> float:
        if not self.statistics.message_count:
            return 0.0
        return (self.statistics.message_end_time - self.statistics.message_start_time) / 1e9

    def few_messages(self, topics: Iterable[str]) -> Iterator[LogMessage]:
        """The messages of a few sparse channels (a robot's mission states), in log time order: the seeking
        reader reads only the chunks that hold them, by the file's index, not the whole file."""
        wanted = list(topics)
        if not wanted:
            return
        try:
            for schema, channel, message in self._reader.iter_messages(topics=wanted, log_time_order=True):
                yield LogMessage(channel, schema, message)
        except (McapError, struct.error, ValueError) as exc:
            raise LogError(f"{self.path}: cannot read on ({exc})") from None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Messages in the order they were written (the recorder's receive order).

        Read front to back, one chunk at a time (the library's stream reader): the seeking reader's
        ``iter_messages`` held gigabytes of a 10-minute 1,000-robot recording at once and took twice
        as long to go through it.
        """
        wanted = None if topics is None else set(topics)
        if wanted is not None and not wanted:
            return
        self._file.seek(0)
        channels = self.channels
        try:
            for record in StreamReader(self._file, skip_magic=False).records:
                if type(record) is not Message:
                    continue
                channel = channels.get(record.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                yield LogMessage(channel, self.schemas.get(channel.schema_id), record)
        except (McapError, struct.error, ValueError) as exc:
            raise LogError(f"{self.path}: cannot read on ({exc})") from None
