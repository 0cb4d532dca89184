"""Counting what a service receives, sends and rejects (by reason), without flooding its log.

No Zenoh here: a service's logic counts its rejections with the same ``Counters`` as its node.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Any

import msgspec

log = logging.getLogger("zentrack")


class Counters:
    """Messages received, sent and rejected (by reason), safe to bump from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.received = 0
        self.sent = 0
        self.rejected: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._unlogged: Counter[str] = Counter()

    def count_received(self, n: int = 1) -> None:
        with self._lock:
            self.received += n

    def count_sent(self, n: int = 1) -> None:
        with self._lock:
            self.sent += n

    def reject(self, reason: str, detail: str, *, log_every: float = 5.0) -> None:
        """Count a rejection; log the first of each reason, then at most one line per ``log_every`` s."""
        now = time.monotonic()
        with self._lock:
            self.rejected[reason] += 1
            last = self._last_log.get(reason)
            if last is not None and now - last < log_every:
                self._unlogged[reason] += 1
                return
            self._last_log[reason] = now
            suppressed = self._unlogged.pop(reason, 0)
        more = f" (and {suppressed} more since the last report)" if suppressed else ""
        log.warning("rejected (%s): %s%s", reason, detail[:300], more)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"received": self.received, "sent": self.sent, "rejected": dict(self.rejected)}


def classify_rejection(payload: bytes, error: Exception) -> str:
    """The reason a payload failed to decode, for counting."""
    # ValidationError is a subclass of DecodeError: test it first, or every reason is not_json.
    if not isinstance(error, msgspec.ValidationError):
        return "not_json"
    text = str(error)
    if "must be finite" in text:
        return "non_finite"
    if "out of range" in text or "must be >= 0" in text:
        return "out_of_range"
    if "robot_id" in text and "missing required field" not in text:
        return "bad_robot_id"
    if ".sender" in text and "must be" in text:
        return "bad_sender"  # a batch's sender is a key chunk, with a robot id's rule
    return "wrong_schema"
