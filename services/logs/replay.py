"""Replay: a recording's payloads republished on their original Zenoh keys, byte for byte, in recorded order."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import zenoh

from ...schemas.errors import ConfigError
from ..runtime import columnar
from ..runtime.transport import JSON
from .reader import McapLog

CDR = zenoh.Encoding.APPLICATION_CDR


@dataclass
class ReplayResult:
    messages: int
    channels: int
    matched: int  # publishers that had a subscriber when the replay started
    seconds: float


def select_topics(log: McapLog, patterns: Sequence[str] | None) -> list[str]:
    """The raw topics matching any of the Zenoh key expressions ``patterns`` (all when none)."""
    topics = list(dict.fromkeys(c.topic for c in log.raw_channels()))  # a key that carried both wires: once
    if not patterns:
        return topics
    try:
        expressions = [zenoh.KeyExpr(p) for p in patterns]
    except Exception as exc:  # zenoh raises its own error for a malformed key expression
        raise ConfigError(f"--topics: not a Zenoh key expression: {exc}") from None
    return [t for t in topics if any(e.intersects(zenoh.KeyExpr(t)) for e in expressions)]


def replay(
    log: McapLog,
    session: zenoh.Session,
    topics: list[str],
    *,
    speed: float | None,
    wait_for_subscribers: float = 2.0,
    progress: Callable[[int], None] | None = None,
    stop: threading.Event | None = None,
) -> ReplayResult:
    """Republish the messages of ``topics`` on their keys in recorded order; ``speed`` None: as fast as possible.

    Publishers block rather than drop (``CongestionControl.BLOCK``), so a
    subscriber receives every payload, byte for byte, in order. A columnar
    batch goes out as the CDR it was (encoding ``application/cdr``), so a
    columnar recording replays as columnar.
    """
    stop = stop or threading.Event()
    publishers = {
        t: session.declare_publisher(t, encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK) for t in topics
    }
    try:
        deadline = time.monotonic() + wait_for_subscribers
        while time.monotonic() < deadline and not all(p.matching_status for p in publishers.values()):
            if stop.wait(0.02):
                break
        matched = sum(1 for p in publishers.values() if p.matching_status)
        count = 0
        started = time.monotonic()
        first_log: int | None = None
        for item in log.messages(topics):
            if stop.is_set():
                break
            if speed is not None:
                if first_log is None:
                    first_log = item.message.log_time
                due = started + (item.message.log_time - first_log) / 1e9 / speed
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            cdr = item.channel.message_encoding == columnar.MESSAGE_ENCODING
            publishers[item.channel.topic].put(item.message.data, encoding=CDR if cdr else JSON)
            count += 1
            if progress is not None:
                progress(count)
        seconds = time.monotonic() - started
        stop.wait(0.3)  # let the last messages leave before the publishers go
    finally:
        for publisher in publishers.values():
            publisher.undeclare()  # type: ignore[no-untyped-call]
    return ReplayResult(messages=count, channels=len(topics), matched=matched, seconds=seconds)
