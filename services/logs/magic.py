"""What a file given as a recording is, from its first and last bytes: empty, not MCAP, or an MCAP file cut short.

The ``mcap`` library's errors on such files name neither (``invalid magic: (110, 97, ...)``, or nothing at all
for an empty file), and a cut-short file makes it read a footer out of whatever bytes end the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO

from mcap.writer import MCAP0_MAGIC

from .errors import LogError

SHOWN_BYTES = 16
"""How many of a file's first bytes an error shows: enough to recognise a text file or another format."""


def refuse_unless_mcap(path: Path, head: bytes) -> None:
    """Raise a ``LogError`` that says what the file is, unless ``head`` (its first bytes) starts with MCAP's magic."""
    if head.startswith(MCAP0_MAGIC):
        return
    if not head:
        raise LogError(f"{path} is empty (0 bytes), not an MCAP recording")
    if MCAP0_MAGIC.startswith(head):
        raise LogError(f"{path} holds only {len(head)} bytes, the start of MCAP's magic: it ends before any record")
    shown = head[:SHOWN_BYTES]
    raise LogError(f"{path} is not an MCAP file: it starts with {shown!r}, not MCAP's magic {MCAP0_MAGIC!r}")


def read_head(handle: IO[bytes]) -> bytes:
    """The first bytes of an open file (enough to show), the file then read again from its start."""
    handle.seek(0)
    head = handle.read(SHOWN_BYTES)
    handle.seek(0)
    return head


def ends_with_magic(handle: IO[bytes]) -> bool:
    """Whether an open file ends with MCAP's closing magic (after its footer): a file cut short does not."""
    handle.seek(0, 2)
    size = handle.tell()
    if size < 2 * len(MCAP0_MAGIC):
        return False
    handle.seek(size - len(MCAP0_MAGIC))
    closing = handle.read(len(MCAP0_MAGIC))
    handle.seek(0)
    return closing == MCAP0_MAGIC


def recover_hint(path: Path) -> str:
    return f"run: zentrack log recover {path} -o FIXED.mcap"
