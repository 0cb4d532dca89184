"""Counting what a service receives, sends and rejects (by reason), without flooding its log.

No Zenoh here: a service's logic counts its rejections with the same ``Counters`` as its node.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections import Counter
from typing import Any

import msgspec

from ...schemas.messages import BAD_ROBOT_ID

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

    def reject(self, reason: str, detail: str, *, log_every: float = 5.0, count: int = 1) -> None:
        """Count ``count`` rejections of one reason (``detail`` tells the first); log the first of each reason,
        then at most one line per ``log_every`` s. A pass that refuses a whole batch's robots counts them in
        one call: 10,000 calls, each formatting its detail, were most of an overloaded controller's pass."""
        now = time.monotonic()
        with self._lock:
            self.rejected[reason] += count
            last = self._last_log.get(reason)
            if last is not None and now - last < log_every:
                self._unlogged[reason] += count
                return
            self._last_log[reason] = now
            suppressed = self._unlogged.pop(reason, 0)  # a call's own others are in its detail
        more = f" (and {suppressed} more since the last report)" if suppressed else ""
        log.warning("rejected (%s): %s%s", reason, detail[:300], more)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"received": self.received, "sent": self.sent, "rejected": dict(self.rejected)}


_VALIDATION_ERROR = re.compile(r"(?P<what>.*?)(?: - at `(?P<path>\$[^`]*)`)?", re.DOTALL)
"""msgspec's ValidationError text: what is wrong, then where (``$.x``, ``$.items[3].robot_id``), if anywhere."""
_BOUND = re.compile(r"Expected `\w+` (?:[<>]=?|of length [<>]=?) ")
"""A ``Meta`` bound that failed: ``Expected `float` <= 1000000.0``, ``Expected `array` of length <= 100000``."""


def classify_rejection(payload: bytes, error: Exception) -> str:
    """The reason a payload failed to decode, for counting: from the field the error is at and its kind.

    The bounds are the messages' msgspec ``Meta`` constraints (schemas/messages.py), so the
    error is msgspec's own: a type, a bound, a pattern or a missing field, at a path; or a
    robot id's characters (``BAD_ROBOT_ID``, raised by the message itself, at the message's path).
    """
    # ValidationError is a subclass of DecodeError: test it first, or every reason is not_json.
    if not isinstance(error, msgspec.ValidationError):
        return "not_json"  # NaN and Infinity literals too: they are not JSON
    parsed = _VALIDATION_ERROR.fullmatch(str(error))
    what, path = (parsed.group("what"), parsed.group("path") or "") if parsed else (str(error), "")
    if what.startswith("Object missing required field"):
        return "wrong_schema"  # at the path of the object, whichever field it lacks
    if path.endswith(".robot_id") or what == BAD_ROBOT_ID:
        return "bad_robot_id"  # not a string, too long or short (at the field), or not a name (at its message)
    if path == "$.sender":
        return "bad_sender"  # a batch's sender is a key chunk, with a robot id's rule
    if what == "Number out of range":
        return "non_finite"  # beyond the float range (1e400): inf, were it read as a float
    if _BOUND.match(what):
        return "out_of_range"  # NaN and ±inf too, had a decoder let them through: no bound holds for them
    return "wrong_schema"
