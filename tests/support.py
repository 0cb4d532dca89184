"""What every test module shares: waiting for a condition, and Zenoh sessions that stay on loopback.

Test sessions are configured by the services' own ``zenoh_config`` (the
same queues and defaults as a service), never by hand: peers or routers on
127.0.0.1 only, multicast scouting off (so that a test never reaches a fleet
or another test running on the same host), listening on a port the system
picks unless the test gives one. The ``session`` fixture of conftest.py is
built here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh

from zentrack.schemas.columnar import COLUMNAR_KINDS, join_ids
from zentrack.schemas.topics import COMMAND, ODOMETRY, REFERENCE, BatchTopic
from zentrack.services.runtime import columnar
from zentrack.services.runtime.fleet_step import FleetStep
from zentrack.services.runtime.transport import ZenohMode, ZenohOptions, zenoh_config

ANY_LOOPBACK_PORT = "tcp/127.0.0.1:0"


def approx_metrics(metrics: Mapping[str, Any], *, rel: float | None = None, abs: float | None = None) -> dict[str, Any]:
    """``metrics`` to compare with ``==``: each number as ``pytest.approx(rel, abs)``; ``settled`` and the
    settle time of a robot that has not settled (None) exactly, which ``pytest.approx`` does not take."""
    return {
        key: value if value is None or isinstance(value, bool) else pytest.approx(value, rel=rel, abs=abs)
        for key, value in metrics.items()
    }


def wait_for(condition: Callable[[], bool], *, timeout: float, what: str, interval: float = 0.02) -> float:
    """Poll ``condition`` until it holds (returns the time.monotonic() it did), or fail after ``timeout``.

    ``condition`` may raise to fail early (a process that exited, say); ``what`` names the awaited
    thing in the failure.
    """
    deadline = time.monotonic() + timeout
    while True:
        if condition():
            return time.monotonic()
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


def loopback_options(
    *, mode: ZenohMode = "peer", connect: Sequence[str] = (), listen: Sequence[str] = (ANY_LOOPBACK_PORT,)
) -> ZenohOptions:
    """Options of a test session: loopback endpoints only and no multicast scouting.

    ``listen`` is never empty by default: with no listen endpoint Zenoh listens on every interface.
    """
    for endpoint in (*connect, *listen):
        assert endpoint.startswith(("tcp/127.0.0.1:", "tls/127.0.0.1:")), f"not a loopback endpoint: {endpoint}"
    return ZenohOptions(mode=mode, connect=tuple(connect), listen=tuple(listen), multicast_scouting=False)


@contextmanager
def loopback_session(
    *, mode: ZenohMode = "peer", connect: Sequence[str] = (), listen: Sequence[str] = (ANY_LOOPBACK_PORT,)
) -> Iterator[zenoh.Session]:
    """A session opened with ``loopback_options``; always closed."""
    session = zenoh.open(zenoh_config(loopback_options(mode=mode, connect=connect, listen=listen)))
    try:
        yield session
    finally:
        session.close()


def decode_batch(topic: BatchTopic, payload: bytes) -> FleetStep:
    """A batch payload as the services decode it (``sender``, ``messages()``): what a test that watches a fleet
    reads. Raises ``msgspec.DecodeError`` (a ``ColumnarError`` is turned into one) for a payload that is not a
    valid columnar batch."""
    try:
        return columnar.decode(COLUMNAR_KINDS[topic.kind], payload)
    except columnar.ColumnarError as error:
        raise msgspec.DecodeError(str(error)) from None


TOPIC_KIND_OF = {topic.schema: topic.kind for topic in (ODOMETRY, REFERENCE, COMMAND)}


def batch_payload(messages: Sequence[Any], sender: str = "robot-sim") -> bytes:
    """Per-robot messages of one kind as one columnar batch from ``sender``, as zentrack's services send it."""
    kind = COLUMNAR_KINDS[TOPIC_KIND_OF[type(messages[0])]]
    values = tuple([np.array([getattr(m, f) for m in messages], dtype=float) for f in kind.fields])
    ids = join_ids([m.robot_id for m in messages])
    return columnar.encode(kind, sender, ids, np.array([m.seq for m in messages]), values)


def batch_step(messages: Sequence[Any], sender: str = "robot-sim") -> FleetStep:
    """Per-robot messages of one kind as the step a columnar batch of them decodes to (``via``: COLUMNS)."""
    return columnar.decode(COLUMNAR_KINDS[TOPIC_KIND_OF[type(messages[0])]], batch_payload(messages, sender))
