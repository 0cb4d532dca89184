"""Zenoh sessions and publishers, configured the same way by every service.

The connection flags (``--zenoh-mode``, ``--connect``, ``--listen``,
``--zenoh-config``) become a ``ZenohOptions`` and then a ``zenoh.Config``
here, and nowhere else.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import msgspec
import zenoh

from ...schemas.errors import ConfigError
from ...schemas.topics import BatchTopic, Topic

ZenohMode = Literal["peer", "client", "router"]


class ZenohOptions(msgspec.Struct, frozen=True, kw_only=True):
    """How a process joins Zenoh. The default is a peer that finds others by scouting."""

    mode: ZenohMode | None = None  # None: the config file's mode, or peer without one
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    multicast_scouting: bool = True

    def to_args(self) -> list[str]:
        """The same options as command-line flags, for starting a child process."""
        args = [] if self.mode is None else ["--zenoh-mode", self.mode]
        for endpoint in self.connect:
            args += ["--connect", endpoint]
        for endpoint in self.listen:
            args += ["--listen", endpoint]
        if self.config_file:
            args += ["--zenoh-config", self.config_file]
        if not self.multicast_scouting:
            args.append("--no-multicast-scouting")
        return args


TX_QUEUE_SIZES = (
    '{"control": 2, "real_time": 16, "interactive_high": 16, "interactive_low": 16,'
    ' "data_high": 4, "data": 8, "data_low": 4, "background": 4}'
)


def zenoh_config(options: ZenohOptions) -> zenoh.Config:
    """A ``zenoh.Config`` from a JSON5 file (if given) overridden by the flags."""
    if options.config_file:
        path = Path(options.config_file)
        if not path.is_file():
            raise ConfigError(f"--zenoh-config {path}: no such file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError for any bad JSON5
            raise ConfigError(f"--zenoh-config {path}: {exc}") from None
    else:
        config = zenoh.Config()
    try:
        # An explicit --zenoh-mode wins; otherwise a config file keeps its own
        # mode (a client config must not silently become a peer that bypasses
        # the router's access control), and the default is peer.
        if options.mode is not None or not options.config_file:
            config.insert_json5("mode", json.dumps(options.mode or "peer"))
        if options.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
        if options.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
        if not options.multicast_scouting:
            config.insert_json5("scouting/multicast/enabled", "false")
        if not options.config_file:
            # A fleet publishes in bursts (one message per robot per period); the
            # default queues of one batch per priority drop most of a burst
            # under DROP congestion control when the link is busy for a moment.
            config.insert_json5("transport/link/tx/queue/size", TX_QUEUE_SIZES)
    except Exception as exc:
        raise ConfigError(f"invalid Zenoh option: {exc}") from None
    return config


def open_session(options: ZenohOptions) -> zenoh.Session:
    """Open a session; a bad endpoint or an unreachable peer is a ConfigError, not a traceback."""
    config = zenoh_config(options)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise ConfigError(f"cannot open a Zenoh session ({options.mode}, connect={list(options.connect)}, "
                          f"listen={list(options.listen)}): {exc}") from None  # fmt: skip


JSON = zenoh.Encoding.APPLICATION_JSON
CDR = zenoh.Encoding.APPLICATION_CDR
"""A columnar batch's encoding (schemas/columnar.py); receivers go by its first bytes, not by this."""


class KeyPublisher:
    """Puts on one key through ``session.put``, without declaring a publisher.

    A session that receives must not declare one publisher (or key
    expression) per robot: every declaration is a resource of the session's
    routing table, and zenoh 1.10 then spends time in proportion to them on
    every sample it receives. Measured (bench/bench_transport.py
    ``--declared``): 4.7 µs of the subscriber's CPU per message with no local
    declarations, 118 µs with 1,000 declared publishers and 116 µs with 1,000
    declared key expressions. An undeclared put costs about 8 µs against 4 µs
    for a declared publisher, far less than what the declarations cost the
    receiving side of every service (each service both receives and sends).
    """

    __slots__ = ("_congestion", "_key", "_priority", "_session")

    def __init__(
        self, session: zenoh.Session, key: str, *, congestion: zenoh.CongestionControl, priority: zenoh.Priority
    ) -> None:
        self._session = session
        self._key = key
        self._congestion = congestion
        self._priority = priority

    @property
    def key(self) -> str:
        return self._key

    def put(self, payload: bytes, *, encoding: zenoh.Encoding = JSON) -> None:
        self._session.put(
            self._key, payload, encoding=encoding, congestion_control=self._congestion, priority=self._priority
        )

    def undeclare(self) -> None:
        """Nothing was declared; kept so that services can treat it like a publisher."""


def declare_control_publisher(session: zenoh.Session, topic: Topic | BatchTopic, key: str) -> KeyPublisher:
    """A publisher for control traffic (odometry, references, commands, status).

    * no declared publisher per key: see ``KeyPublisher``.
    * not ``express``: Zenoh's automatic batching packs the burst of one
      message per robot per period into few network writes, and sends as soon
      as the link is free, so it adds no wait. Measured on this machine
      (bench/bench_transport.py): express publishing of 120-byte messages
      reached 32k msg/s against 220k msg/s batched, and a single message's
      round trip was no faster with express (p50 0.73 ms against 0.45 ms).
    * congestion control ``DROP``: in real time a stale posture is worth less
      than the next one, and a blocked publisher would stall the control loop;
      in lockstep a dropped step is resent, while a blocked put could keep a
      service from ever stopping.
    * priority: the topic's, from the registry (commands above odometry above
      references, so that under load the message closing the loop goes first).
    """
    priority = getattr(zenoh.Priority, topic.priority.upper())
    # DROP in both clocks: a put never blocks, so a service can always stop (under BLOCK a put
    # into the queue of a peer that is going away can wait for the link's lease). Lockstep
    # loses nothing to it: a step whose message was dropped is resent (robot_sim.resend_after)
    # and every resend is answered with the same message, so the run stays deterministic.
    congestion = zenoh.CongestionControl.DROP
    return KeyPublisher(session, key, congestion=congestion, priority=priority)
