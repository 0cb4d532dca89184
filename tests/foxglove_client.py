"""A Foxglove WebSocket client for the tests, written from the protocol with the ``websockets`` package.

It connects with the SDK server's subprotocol, reads the server's
``serverInfo`` and ``advertise`` (JSON text frames), subscribes to channels
by topic, and decodes the binary ``messageData`` frames: opcode 1, the
subscription id (uint32 LE), the log time (uint64 LE ns), then the payload.
"""

from __future__ import annotations

import json
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from support import wait_for
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
"""What foxglove-sdk 0.30's server accepts (the Foxglove app offers it and the older foxglove.websocket.v1)."""
MESSAGE_DATA = 1
CLIENT_MESSAGE_DATA = 1
"""The opcode of a client's binary frame carrying a message on a channel it advertised."""


@dataclass(frozen=True)
class Received:
    at: float  # time.monotonic() when it was read
    topic: str
    log_time: int
    payload: bytes


@dataclass
class FoxgloveClient:
    """One connection: the advertised channels by topic, and what was received on the subscribed ones."""

    connection: ClientConnection
    server_info: dict[str, Any]
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    subscribed: dict[int, str] = field(default_factory=dict)

    @classmethod
    def open(cls, url: str, *, timeout: float = 20.0, stuck: bool = False) -> FoxgloveClient:
        """Connect (retrying until the server is up), and read its serverInfo.

        ``stuck``: a client that will never read. Its socket's receive buffer
        is made small and its reading thread takes one frame at most, so the
        TCP window closes within a few frames and the server's queue for it
        fills, as for a client on a link too slow for the stream.
        """
        found: list[ClientConnection] = []
        host, port = url.removeprefix("ws://").rsplit(":", 1)

        def connected() -> bool:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                if stuck:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                sock.connect((host, int(port)))
                # Entered as a context manager (websockets 17.1 wants it so) and left in close().
                opening = connect(
                    url, sock=sock, subprotocols=[SUBPROTOCOL], open_timeout=2.0, close_timeout=1.0,
                    max_queue=1 if stuck else 64,
                )  # fmt: skip
                found.append(opening.__enter__())
            except (OSError, TimeoutError):
                sock.close()
                return False
            return True

        wait_for(connected, timeout=timeout, what=f"a Foxglove server at {url}", interval=0.2)
        connection = found[0]
        info = json.loads(connection.recv(timeout=5.0))
        assert info["op"] == "serverInfo", info
        return cls(connection, info)

    def read_advertised(self, topics: set[str], *, timeout: float = 10.0) -> None:
        """Read text frames until every one of ``topics`` is advertised."""
        deadline = time.monotonic() + timeout
        while not topics <= set(self.channels):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"not advertised: {sorted(topics - set(self.channels))}"
            frame = self.connection.recv(timeout=remaining)
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in message["channels"]})

    def subscribe(self, topics: list[str]) -> None:
        subscriptions = []
        for topic in topics:
            subscription = len(self.subscribed) + 1
            self.subscribed[subscription] = topic
            subscriptions.append({"id": subscription, "channelId": self.channels[topic]["id"]})
        self.connection.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def advertise(self, channel_id: int, topic: str, schema_name: str, *, encoding: str = "json") -> None:
        """Advertise a client channel (the clientPublish capability), as the 3D panel's publish tool does."""
        channel = {"id": channel_id, "topic": topic, "encoding": encoding, "schemaName": schema_name}
        self.connection.send(json.dumps({"op": "advertise", "channels": [channel]}))

    def publish(self, channel_id: int, payload: bytes) -> None:
        """A message on an advertised client channel: opcode 1, the channel id (uint32 LE), the payload."""
        self.connection.send(struct.pack("<BI", CLIENT_MESSAGE_DATA, channel_id) + payload)

    def receive(self, seconds: float) -> list[Received]:
        """Every message of the subscribed channels read within ``seconds``."""
        out: list[Received] = []
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                frame = self.connection.recv(timeout=remaining)
            except TimeoutError:
                break
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                out.append(Received(time.monotonic(), self.subscribed[subscription], log_time, frame[13:]))
        return out

    def close(self) -> None:
        try:
            self.connection.__exit__(None, None, None)
        except ConnectionClosed:
            pass
