"""A recorded robot message or batch as a ``FleetStep``: the one decoder of the log readers.

A recording holds odometry, references and commands on three wires: a
robot's own key (JSON), a columnar batch (CDR, schemas/columnar.py) and, in
recordings made before the columnar batch was zentrack's only batch wire, a
JSON batch (``OdometryBatch``, ...). ``RecordedSteps.step`` reads any of them
into one ``FleetStep``, so that ``read_streams`` (streams.py) and
``read_columns`` (columns.py) never know the wire. Channels are told by their
key (``channel_kind``), not by their metadata, whose spelling of a kind
changed over versions.
"""

from __future__ import annotations

from typing import Any

import msgspec

from ...schemas.columnar import COLUMNAR_KINDS
from ...schemas.messages import CommandBatch, OdometryBatch, ReferenceBatch
from ...schemas.topics import COMMAND, ODOMETRY, REFERENCE, parse_batch_key, parse_key
from ..runtime import columnar
from ..runtime.fleet_step import FleetStep, of_messages

STEP_KINDS = (ODOMETRY.kind, REFERENCE.kind, COMMAND.kind)
"""The kinds read as steps: odometry, references and commands."""

_JSON_BATCHES: dict[str, type[msgspec.Struct]] = {
    ODOMETRY.kind: OdometryBatch,
    REFERENCE.kind: ReferenceBatch,
    COMMAND.kind: CommandBatch,
}


def channel_kind(topic: str) -> tuple[str, str | None] | None:
    """(kind, robot id; None for a batch) of a channel's key, or None if it carries none of ``STEP_KINDS``."""
    parsed = parse_key(topic)
    if parsed is not None:
        return (parsed[2].kind, parsed[1]) if parsed[2].kind in STEP_KINDS else None
    batch = parse_batch_key(topic)
    if batch is not None and batch[2].kind in STEP_KINDS:
        return batch[2].kind, None
    return None


class RecordedSteps:
    """Decodes recorded payloads of the ``STEP_KINDS`` into steps (the recorder wrote only valid ones)."""

    def __init__(self) -> None:
        topics = (ODOMETRY, REFERENCE, COMMAND)
        self._robot: dict[str, msgspec.json.Decoder[Any]] = {t.kind: msgspec.json.Decoder(t.schema) for t in topics}
        self._batch: dict[str, msgspec.json.Decoder[Any]] = {
            kind: msgspec.json.Decoder(schema) for kind, schema in _JSON_BATCHES.items()
        }

    def step(self, kind: str, batched: bool, message_encoding: str, data: bytes) -> FleetStep:
        """The step of one recorded message of ``kind``: a batch's (``batched``: its key is a batch key) or a
        robot's own message, as a step of one."""
        if message_encoding == columnar.MESSAGE_ENCODING:
            return columnar.decode(COLUMNAR_KINDS[kind], data)
        if batched:  # a JSON batch: an old recording's
            batch = self._batch[kind].decode(data)
            return of_messages(COLUMNAR_KINDS[kind], batch.items)
        return of_messages(COLUMNAR_KINDS[kind], [self._robot[kind].decode(data)])

    def messages(self, kind: str, batched: bool, message_encoding: str, data: bytes) -> list[Any]:
        """The per-robot messages of one recorded message (``step``'s, robot by robot)."""
        if message_encoding == columnar.MESSAGE_ENCODING:
            return columnar.decode(COLUMNAR_KINDS[kind], data).messages()
        # JSON is already messages: no step to make and unmake.
        return list(self._batch[kind].decode(data).items) if batched else [self._robot[kind].decode(data)]
