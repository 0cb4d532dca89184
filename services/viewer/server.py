"""The Foxglove side of the viewer: a WebSocket server (``foxglove-sdk``) and its channels, without Zenoh.

Every channel is JSON with a ``jsonschema`` schema, named and shaped as the
recording's channel of the same topic (``logic.channel_schema``). A channel
is advertised as soon as it exists; a frame is encoded only for the channels
a client subscribes to (``wanted``). The server queues each client's
messages apart and drops its oldest ones when the client does not read, so
logging here never waits on a client.

With ``publish`` the server offers the ``clientPublish`` capability, JSON
only: a client's advertised channels are kept by (client, channel id), and
every message published on one is handed to ``on_publish`` (on the SDK's
thread: the viewer's ``GoalDesk.put`` only queues it). Without it the
capability is not offered, and the SDK refuses any client advertisement.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ClientChannel, ServerListener

from ...schemas.errors import ZentrackError
from ..logs.layout import MESSAGE_ENCODING, SCHEMA_ENCODING, SOURCE_DERIVED
from .logic import Publication, channel_schema, fleet_channels
from .publishing import Published

OnPublish = Callable[[Published], None]
PUBLISH_ENCODINGS = ["json"]
"""What a client may publish in: the goal poses are JSON (``goals.py``)."""
MAX_CLIENT_CHANNELS = 1_000
"""Advertised client channels kept at most: a client advertising more is not followed further."""


class _Listener(ServerListener):
    """Tells the loop when a client subscribes, so that it sends the whole scene once more; and, with
    publishing, hands on what clients publish."""

    def __init__(self, on_publish: OnPublish | None) -> None:
        self._scene_wanted = threading.Event()
        self._scene_wanted.set()  # the first frame carries the whole scene
        self._on_publish = on_publish
        self._client_channels: dict[tuple[int, int], tuple[str, str, str]] = {}
        self._lock = threading.Lock()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._scene_wanted.set()

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        with self._lock:
            if len(self._client_channels) < MAX_CLIENT_CHANNELS:
                self._client_channels[client.id, channel.id] = (channel.topic, channel.encoding, channel.schema_name)

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        with self._lock:
            self._client_channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        if self._on_publish is None:
            return
        with self._lock:
            topic, encoding, schema_name = self._client_channels.get((client.id, client_channel_id), ("", "", ""))
        self._on_publish(Published(client.id, topic or f"<channel {client_channel_id}>", encoding, schema_name, data))

    def scene_wanted(self) -> bool:
        wanted = self._scene_wanted.is_set()
        self._scene_wanted.clear()
        return wanted


class FoxgloveSink:
    """A Foxglove WebSocket server on ``host:port`` (0: a free port) with a fleet's channels."""

    def __init__(self, fleet: str, *, host: str, port: int, on_publish: OnPublish | None = None) -> None:
        self.fleet = fleet
        self._context = foxglove.Context()
        self._listener = _Listener(on_publish)
        publish = on_publish is not None
        self._channels: dict[str, foxglove.Channel] = {}
        for topic, schema in fleet_channels(fleet):
            self._channel(topic, schema)
        try:
            self.server = foxglove.start_server(
                name=f"zentrack {fleet}", host=host, port=port, context=self._context, server_listener=self._listener,
                capabilities=[Capability.ClientPublish] if publish else [],
                supported_encodings=PUBLISH_ENCODINGS if publish else [],
            )  # fmt: skip
        except RuntimeError as exc:  # the SDK's FoxgloveError: the port taken, an address not of this host
            raise ZentrackError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.host, self.port = host, self.server.port

    def _channel(self, topic: str, schema: str) -> foxglove.Channel:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=schema, encoding=SCHEMA_ENCODING, data=channel_schema(schema)),
                message_encoding=MESSAGE_ENCODING,
                context=self._context,
                metadata={"source": SOURCE_DERIVED, "fleet": self.fleet},
            )
        return channel

    def wanted(self, topic: str, schema: str) -> bool:
        """Whether a client subscribes to this channel (made and advertised if it is new)."""
        return self._channel(topic, schema).has_sinks()

    def scene_wanted(self) -> bool:
        """True once after a client subscribed to anything: the next frame carries the whole scene."""
        return self._listener.scene_wanted()

    def send(self, publications: list[Publication], log_time: int) -> None:
        for publication in publications:
            self._channel(publication.topic, publication.schema).log(publication.payload, log_time=log_time)

    def close(self) -> None:
        self.server.stop()
        for channel in self._channels.values():
            channel.close()
