"""A batch as the recorder reads it: a columnar batch, decoded as every service decodes it
(``runtime.columnar.decode_from``, a ``FleetStep``), with the fleet places of its robots.

A ``BatchStep`` is the step, its robots' places in the fleet and, for postures,
one row per robot of (stamp, x, y, theta, v, omega) as a numpy array, made only
when a derived message needs it. A batch is valid only as a whole:
``RefusedError`` says why not, with the reason it is counted under (a JSON batch,
the retired wire, is refused as ``malformed``).
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np

from ...schemas.columnar import ColumnarError, ColumnarKind
from ...schemas.topics import COMMAND_BATCH, BatchTopic
from ..logs.layout import to_nanoseconds
from ..runtime import columnar
from ..runtime.fleet_step import FleetStep

_NO_WINDOW = -(1 << 62)
"""The derived-rate window of a key nothing was derived from yet: before any stamp."""

_MAX_TIME = (1 << 64) - 1


class RefusedError(Exception):
    """A batch that is not recorded: the reason it is counted under, and what was wrong."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


@dataclass(eq=False, slots=True)
class BatchRoute:
    """Where the batches of one batch key go; ``count`` counts their items (robot messages), not the batches.

    A key's channel is opened by its first valid batch, so garbage on a new key opens none.
    """

    topic: BatchTopic
    sender: str
    columns: ColumnarKind
    channel: int = 0
    kind: str = ""  # the topic's kind when something is derived from its batches (odometry, references)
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
    """A valid batch, read: its robots, the stamp (ns) and ``seq`` of its first entry, the raw message's (an
    empty batch: its receive time and 0), and its ``step`` (None for commands: nothing is derived from them).

    Its posture rows are stacked only when asked for (``posture``): at a derived rate most odometry batches
    need none.
    """

    robots: Robots
    stamp_ns: int
    first_seq: int
    step: FleetStep | None = None
    rows: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.robots.idx)

    def posture(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``seq`` and the (stamp, x, y, theta, v, omega) rows; None for commands (or an empty batch)."""
        if self.step is None or not len(self.step):
            return None
        if self.rows is None:
            self.rows = np.column_stack(self.step.values)
        return self.step.seq, self.rows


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
        except KeyError as exc:  # the decoder has checked every id is a name: this one is not the fleet's
            rid = exc.args[0]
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
        try:
            step = columnar.decode_from(route.columns, route.sender, payload)
        except ColumnarError as exc:
            raise RefusedError(exc.reason, str(exc)) from None
        robots = self._robots(step.ids_key, step.robot_ids)
        if not len(step):
            return BatchStep(robots, receive_ns, 0)
        return BatchStep(robots, stamp_ns(float(step.values[0][0])), int(step.seq[0]),
                         None if route.topic is COMMAND_BATCH else step)  # fmt: skip
