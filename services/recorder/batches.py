"""A batch as the recorder reads it, from either wire: JSON (``OdometryBatch``, ...) or columnar CDR.

Both come on the same ``@batch`` keys; the first byte tells them apart
(``columnar.is_columnar``). Either is read into one ``BatchStep``: the fleet
places of its robots, their ``seq`` and, for postures, one row per robot of
(stamp, x, y, theta, v, omega) as a numpy array, so that what the recorder
derives from a batch is one code path for both wires (and the same numbers
for the same content). A batch is valid only as a whole: ``RefusedError`` says
why not, with the reason it is counted under.
"""

from __future__ import annotations

import types
import typing
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from zentrack.schemas.columnar import ColumnarError, ColumnarKind
from zentrack.schemas.messages import BAD_ROBOT_ID, is_valid_name
from zentrack.schemas.topics import COMMAND_BATCH, BatchTopic
from zentrack.services.logs.layout import to_nanoseconds
from zentrack.services.recorder.pairing import MAX_SEQ
from zentrack.services.runtime import columnar
from zentrack.services.runtime.counters import classify_rejection

_NO_WINDOW = -(1 << 62)
"""The derived-rate window of a key nothing was derived from yet: before any stamp."""

OTHER, ODOMETRY_KIND, REFERENCE_KIND = 0, 1, 2

_MAX_TIME = (1 << 64) - 1


class RefusedError(Exception):
    """A batch that is not recorded: the reason it is counted under, and what was wrong."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def fleet_checked(batch: type[msgspec.Struct]) -> Any:
    """The Struct of ``batch`` for the recorder's decoder: the same fields and bounds, items without ``__post_init__``.

    Built from the protocol's own Structs, so the two cannot drift apart. What
    it leaves out is an item's robot-id check (``_check_robot_id``, a Python
    call per item, the largest part of decoding a batch after msgspec's own
    work): the recorder checks more than that anyway, every item's robot being
    one of the fleet's, whose ids are names (``BatchReader`` tells a malformed
    id from an unknown one, so a rejection keeps its reason).
    """

    def plain(struct: type[msgspec.Struct]) -> Any:
        config = struct.__struct_config__
        fields: list[Any] = []
        for f in msgspec.structs.fields(struct):
            if f.default is not msgspec.NODEFAULT:
                fields.append((f.name, f.type, f.default))
            elif f.default_factory is not msgspec.NODEFAULT:
                fields.append((f.name, f.type, msgspec.field(default_factory=f.default_factory)))
            else:
                fields.append((f.name, f.type))
        return msgspec.defstruct(
            struct.__name__, fields, frozen=config.frozen, kw_only=True, gc=config.gc,
            forbid_unknown_fields=config.forbid_unknown_fields,
        )  # fmt: skip

    fields: list[Any] = []
    for f in msgspec.structs.fields(batch):
        if f.name == "items":
            items, *bounds = typing.get_args(f.type)  # Annotated[list[Item], Meta(...)]
            (item,) = typing.get_args(items)
            annotated: Any = typing.Annotated  # subscripted with types built at run time
            fields.append((f.name, annotated[(types.GenericAlias(list, (plain(item),)), *bounds)]))
        else:
            fields.append((f.name, f.type))
    config = batch.__struct_config__
    return msgspec.defstruct(batch.__name__, fields, frozen=config.frozen, kw_only=True, gc=config.gc)


@dataclass(eq=False, slots=True)
class BatchRoute:
    """Where the batches of one batch key go; ``count`` counts their items (robot messages), not the batches.

    A key has a channel per wire it has carried (``channel`` for JSON,
    ``cdr_channel`` for columnar batches: a sender restarted on the other
    wire goes on, on the same topic), each opened by the first valid batch
    of its wire, so garbage on a new key opens none.
    """

    topic: BatchTopic
    sender: str
    decoder: msgspec.json.Decoder[Any]
    columns: ColumnarKind
    channel: int = 0
    cdr_channel: int = 0
    derived_open: bool = False  # the key's derived channels are made (with its first valid batch)
    kind: int = OTHER
    tf_channel: int = 0
    count: int = 0
    window: int = _NO_WINDOW


@dataclass(frozen=True, eq=False, slots=True)
class Robots:
    """The robots of a batch, in its order: their places in the fleet and their ids as the derived messages
    write them (JSON strings: the odometry's frame, the reference's frame)."""

    idx: np.ndarray
    distinct: bool
    ids: tuple[str, ...]
    frames: list[bytes]
    reference_frames: list[bytes]


@dataclass(eq=False, slots=True)
class BatchStep:
    """A valid batch, read: its robots, the stamp (ns) and ``seq`` of its first item, the raw message's (an
    empty batch: its receive time and 0), and (``posture``) its ``seq`` and posture rows.

    Its posture rows are made (from a JSON batch's items, or by stacking a
    columnar batch's ``values``) only when asked for: at a derived rate most
    odometry batches need none.
    """

    robots: Robots
    stamp_ns: int
    first_seq: int
    columnar: bool
    seq: np.ndarray | None = None
    rows: np.ndarray | None = None
    items: list[Any] | None = None
    values: tuple[np.ndarray, ...] | None = None

    def __len__(self) -> int:
        return len(self.robots.idx)

    def posture(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``seq`` and the (stamp, x, y, theta, v, omega) rows; None for commands (or an empty batch)."""
        if self.rows is None and self.values is not None:
            self.rows = np.column_stack(self.values)
        if self.rows is None and self.items:
            items = self.items
            seqs = [m.seq for m in items]
            if max(seqs) > MAX_SEQ:
                self.items = None  # a step numbered beyond int64: recorded, nothing derived (pairing.MAX_SEQ)
                return None
            self.seq = np.array(seqs, dtype=np.int64)
            # One list per field: numpy reads a list of floats far faster than a list of rows.
            self.rows = np.column_stack([np.array([getattr(m, f) for m in items], dtype=float) for f in _POSTURE])
        if self.rows is None or self.seq is None:
            return None
        return self.seq, self.rows


_POSTURE = ("stamp", "x", "y", "theta", "v", "omega")


def stamp_ns(stamp: float) -> int:
    """A stamp as MCAP time (uint64 ns): ``layout.to_nanoseconds``, the common case without its call."""
    return round(stamp * 1e9) if 0.0 < stamp < 1.8e10 else to_nanoseconds(stamp)


def stamps_ns(stamps: np.ndarray) -> np.ndarray:
    """``stamp_ns`` of every stamp (uint64), equal to it value for value."""
    out = np.zeros(len(stamps), dtype=np.uint64)
    inside = (stamps > 0.0) & (stamps < 1.8e10)
    out[inside] = np.round(stamps[inside] * 1e9).astype(np.uint64)
    out[stamps >= 1.8e10] = _MAX_TIME
    return out


class BatchReader:
    """Reads batches of a fleet's robots, remembering the robots of each id list (a sender repeats its own)."""

    _CACHE_MAX = 64

    def __init__(self, fleet_name: str, robot_ids: list[str], reference_frames: list[str]) -> None:
        self._fleet_name = fleet_name
        self._index = {rid: i for i, rid in enumerate(robot_ids)}
        self._frames = [msgspec.json.encode(rid) for rid in robot_ids]
        self._reference_frames = [msgspec.json.encode(frame) for frame in reference_frames]
        self._known: dict[object, Robots] = {}

    def _robots(self, key: object, ids: tuple[str, ...]) -> Robots:
        robots = self._known.get(key)
        if robots is not None:
            return robots
        index = self._index
        try:
            places = [index[rid] for rid in ids]
        except KeyError as exc:
            rid = exc.args[0]
            if not is_valid_name(rid):  # what the message's own check says (see fleet_checked)
                raise RefusedError("bad_robot_id", f"{BAD_ROBOT_ID} - at `$.items[{ids.index(rid)}]`") from None
            raise RefusedError(
                "unknown_robot", f"robot {rid!r} is not in fleet {self._fleet_name!r} (the batch is rejected whole)"
            ) from None
        robots = Robots(
            np.array(places, dtype=np.intp), len(set(places)) == len(places), ids,
            [self._frames[i] for i in places], [self._reference_frames[i] for i in places],
        )  # fmt: skip
        if len(self._known) >= self._CACHE_MAX:
            self._known.clear()  # only valid lists are kept; a fleet's few senders fill it again at once
        self._known[key] = robots
        return robots

    def read(self, route: BatchRoute, payload: bytes, receive_ns: int) -> BatchStep:
        """The batch in ``payload`` on ``route``'s key, validated whole; ``RefusedError`` if it is not valid."""
        if columnar.is_columnar(payload):
            return self._columnar(route, payload, receive_ns)
        return self._json(route, payload, receive_ns)

    def _json(self, route: BatchRoute, payload: bytes, receive_ns: int) -> BatchStep:
        try:
            batch = route.decoder.decode(payload)
        except Exception as exc:  # ValidationError, DecodeError, or anything a payload could provoke
            raise RefusedError(classify_rejection(payload, exc), str(exc)) from None
        if batch.sender != route.sender:
            raise RefusedError("key_mismatch", f"sender {batch.sender!r}")
        messages = batch.items
        ids = tuple(m.robot_id for m in messages)
        robots = self._robots(ids, ids)
        if not messages:
            return BatchStep(robots, receive_ns, 0, False)
        first = messages[0]
        step = BatchStep(robots, stamp_ns(first.stamp), first.seq, False)
        if route.topic is not COMMAND_BATCH:
            step.items = messages
        return step

    def _columnar(self, route: BatchRoute, payload: bytes, receive_ns: int) -> BatchStep:
        try:
            columns = columnar.decode(route.columns, payload)
        except ColumnarError as exc:
            raise RefusedError(exc.reason, str(exc)) from None
        if columns.sender != route.sender:
            raise RefusedError("key_mismatch", f"sender {columns.sender!r}")
        robots = self._robots(columns.ids_key, columns.robot_ids)
        if not len(columns):
            return BatchStep(robots, receive_ns, 0, True)
        step = BatchStep(robots, stamp_ns(float(columns.values[0][0])), int(columns.seq[0]), True)
        if route.topic is not COMMAND_BATCH:
            step.seq, step.values = columns.seq, columns.values
        return step
