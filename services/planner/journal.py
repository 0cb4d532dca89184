"""A planner's mission journal: every accepted mission on disk before its sender hears "accepted".

One JSON line per accepted mission (``schemas.missions.JournalEntry``) after a
header line saying whose journal it is (fleet, planner, clock, epoch). Each
step's new lines are written and ``fsync``-ed before the planner replies, so a
planner killed at any moment (SIGKILL, the machine's power) has on disk every
mission it said yes to; the launcher restarts it with the same command line
and it reads them back (``read_journal``) before its first step. A line cut
short by the kill is the last one, never a mission replied to, and is left
out with a warning.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from ...schemas.errors import ConfigError
from ...schemas.missions import JournalEntry, JournalHeader, JournalLine

log = logging.getLogger("zentrack.planner")

_LINE = msgspec.json.Decoder(JournalLine)


@dataclass
class Journal:
    """The planner's open journal, appended to; ``entries`` are what it held when opened."""

    path: Path
    header: JournalHeader
    entries: list[JournalEntry] = field(default_factory=list)
    _fd: int = -1
    _buffer: list[bytes] = field(default_factory=list)

    @classmethod
    def open(cls, path: Path, header: JournalHeader) -> Journal:
        """Open (or start) the journal at ``path`` for the planner ``header`` describes.

        A journal of another fleet, planner, clock or epoch is refused (``ConfigError``): its steps are of
        another run. A missing or empty file is started with ``header``.
        """
        entries = read_journal(path, header) if path.exists() and path.stat().st_size else None
        path.parent.mkdir(parents=True, exist_ok=True)
        journal = cls(path, header, entries or [])
        journal._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if entries is None:
            journal._write([msgspec.json.encode(header)])
        return journal

    def add(self, entry: JournalEntry) -> None:
        """Keep ``entry`` for the next ``sync`` (one write and one fsync a step, however many missions)."""
        self._buffer.append(msgspec.json.encode(entry))

    def sync(self) -> None:
        """Write what ``add`` kept and wait until it is on disk (OSError if it cannot be)."""
        if self._buffer:
            lines, self._buffer = self._buffer, []
            self._write(lines)

    def _write(self, lines: list[bytes]) -> None:
        data = b"".join(line + b"\n" for line in lines)
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view) :]
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def read_journal(path: Path, expected: JournalHeader) -> list[JournalEntry]:
    """The missions of the journal at ``path``, in the order they were accepted (see the module)."""
    lines = path.read_bytes().split(b"\n")
    torn = lines.pop()  # after the last newline: empty, or a line the kill cut
    if torn:
        log.warning("%s: the last line was cut short (%d bytes), left out", path, len(torn))
    entries: list[JournalEntry] = []
    header: JournalHeader | None = None
    for number, line in enumerate(lines, 1):
        try:
            decoded = _LINE.decode(line)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise ConfigError(f"{path}:{number}: not a mission journal line: {exc}") from None
        if isinstance(decoded, JournalHeader):
            header = decoded
        elif header is None:
            raise ConfigError(f"{path}:{number}: a mission before the journal's header line")
        else:
            entries.append(decoded)
    if header is not None and header != expected:
        raise ConfigError(
            f"{path}: the mission journal of {_whose(header)}, not of this planner ({_whose(expected)}): "
            "remove it, or start the planner as that run was (--epoch, --name, --clock)"
        )
    return entries


def _whose(header: JournalHeader) -> str:
    return f"fleet {header.fleet!r}, planner {header.planner!r}, {header.clock}, epoch {header.epoch!r}"
