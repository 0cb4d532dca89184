"""One step of a fleet's messages of one kind, as columns: the one type every service, the recorder, the
monitor and the log readers are handed, whatever wire the messages came by.

A ``FleetStep`` holds the messages of one kind (odometry, reference or
command: its ``ColumnarKind``, schemas/columnar.py) of many robots as one
array per field, one entry per message, in the order received. Two edges
make them and nothing past them knows the wire:

* a columnar batch (``runtime.columnar.decode``) is one already: its arrays
  are read-only views of the payload;
* per-robot JSON messages (a robot of another make, or ``--wire robot``) are
  decoded one by one in the Zenoh callback (``runtime.inbox.Inbox``) and
  gathered into one step per run of them (``of_messages``) when the loop
  takes them (``runtime.inbox.drain``).

``via`` keeps, per entry, the wire it came by (``ROBOT``: its own key,
``COLUMNS``: a columnar batch), since the controller answers each robot on
the wire its odometry came by. A service's own rows of the step's robots are
``RowsOf``'s; ``generations`` keeps the order of messages for one robot
within a pass, which a vectorised update would otherwise lose.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import groupby
from operator import attrgetter
from typing import Any

import msgspec
import numpy as np

from ...schemas.columnar import COMMAND_COLUMNS, ODOMETRY_COLUMNS, REFERENCE_COLUMNS, ColumnarKind, join_ids
from ...schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from ...schemas.settings import Wire

ROBOT, COLUMNS = 0, 1
"""``FleetStep.via`` codes: a message on its robot's own key, an entry of a columnar batch."""

VIA_NAMES: dict[int, Wire] = {COLUMNS: "columns", ROBOT: "robot"}
"""The ``--wire`` name of each ``via`` code."""

_CACHE = 64
"""Distinct robot sets remembered: a service hears few senders, each sending the same robots every step."""


@dataclass(frozen=True, eq=False)
class FleetStep:
    """Messages of one ``kind`` of the robots ``robot_ids`` (joined by ``,``: ``ids_key``, what caches key
    on), as ``seq`` and one float array per field of the kind (``values``, in ``kind.fields`` order);
    ``sender`` the batch's sender ("" for per-robot messages), ``via`` each entry's wire code."""

    kind: ColumnarKind
    sender: str
    robot_ids: tuple[str, ...]
    ids_key: bytes
    seq: np.ndarray
    values: tuple[np.ndarray, ...]
    via: np.ndarray

    def __len__(self) -> int:
        return len(self.robot_ids)

    def column(self, name: str) -> np.ndarray:
        return self.values[self.kind.fields.index(name)]

    @property
    def stamp(self) -> np.ndarray:
        return self.values[0]  # every kind's first field

    def take(self, picked: np.ndarray, ids: tuple[str, ...] | None = None, ids_key: bytes | None = None) -> FleetStep:
        """The entries at positions (or where the mask) ``picked``; ``ids`` and ``ids_key`` theirs when the
        caller knows them already (a cached subset)."""
        if ids is None:
            at = np.flatnonzero(picked) if picked.dtype == bool else picked
            ids = tuple(self.robot_ids[i] for i in at.tolist())
        return FleetStep(self.kind, self.sender, ids, join_ids(ids) if ids_key is None else ids_key,
                         self.seq[picked], tuple(v[picked] for v in self.values), self.via[picked])  # fmt: skip

    def messages(self) -> list[msgspec.Struct]:
        """The entries as per-robot messages (``Odometry``, ``ReferencePosture`` or ``AccelerationCommand``),
        for what reads robot by robot (the log tools, a robot's own key); the values are valid already."""
        message: Any = _MESSAGE_TYPES[self.kind.name]
        ids, seq = self.robot_ids, self.seq.tolist()
        # Keywords written out: the log tools expand every batch of a recording, and ``**dict(...)`` costs five
        # times as much.
        if self.kind.fields == ODOMETRY_COLUMNS.fields:  # a reference has the same fields
            stamp, x, y, theta, v, omega = (column.tolist() for column in self.values)
            return [
                message(robot_id=r, seq=k, stamp=t, x=a, y=b, theta=c, v=d, omega=e)
                for r, k, t, a, b, c, d, e in zip(ids, seq, stamp, x, y, theta, v, omega, strict=True)
            ]
        stamp, linear, angular = (column.tolist() for column in self.values)
        return [
            message(robot_id=r, seq=k, stamp=t, linear_accel=a, angular_accel=b)
            for r, k, t, a, b in zip(ids, seq, stamp, linear, angular, strict=True)
        ]

    def first(self) -> msgspec.Struct | None:
        """The first entry as a per-robot message (None for an empty step), without the others."""
        if not len(self):
            return None
        values = {name: float(v[0]) for name, v in zip(self.kind.fields, self.values, strict=True)}
        return _MESSAGE_TYPES[self.kind.name](robot_id=self.robot_ids[0], seq=int(self.seq[0]), **values)


_MESSAGE_TYPES: dict[str, type[msgspec.Struct]] = {
    ODOMETRY_COLUMNS.name: Odometry,
    REFERENCE_COLUMNS.name: ReferencePosture,
    COMMAND_COLUMNS.name: AccelerationCommand,
}
_VIAS: dict[tuple[int, int], np.ndarray] = {}


def vias(code: int, count: int) -> np.ndarray:
    """``via`` of ``count`` entries that came by ``code`` (read-only, shared: a sender repeats its size)."""
    known = _VIAS.get((code, count))
    if known is None:
        known = np.full(count, code, dtype=np.int8)
        known.flags.writeable = False
        if len(_VIAS) >= _CACHE:
            _VIAS.clear()
        _VIAS[(code, count)] = known
    return known


def of_messages(kind: ColumnarKind, messages: Sequence[Any]) -> FleetStep:
    """Per-robot messages of ``kind`` (decoded and validated already), in order, as one step (``via``: ROBOT)."""
    n = len(messages)
    width = len(kind.fields)
    values = np.array([_fields(kind)(m) for m in messages], dtype=np.float64).reshape(n, width)
    seq = np.fromiter((m.seq for m in messages), dtype=np.int64, count=n)  # apart: seq can pass 2**53
    ids = tuple(m.robot_id for m in messages)
    columns = tuple([values[:, j].copy() for j in range(width)])  # a list: as in columnar.decode
    return FleetStep(kind, "", ids, join_ids(ids), seq, columns, vias(ROBOT, n))


def as_steps(kind: ColumnarKind, entries: Sequence[FleetStep | Any]) -> list[FleetStep]:
    """``entries`` (steps, or per-robot messages of ``kind``) as steps: a caller with messages (process
    replay, tests) hands them as they are, each run of them one step that came by the robots' own keys."""
    if all(type(e) is FleetStep for e in entries):
        return list(entries)
    steps: list[FleetStep] = []
    for is_step, run in groupby(entries, key=lambda e: type(e) is FleetStep):
        if is_step:
            steps.extend(run)
        else:
            steps.append(of_messages(kind, list(run)))
    return steps


_GETTERS: dict[str, attrgetter[Any]] = {}


def _fields(kind: ColumnarKind) -> attrgetter[Any]:
    getter = _GETTERS.get(kind.name)
    if getter is None:
        getter = _GETTERS[kind.name] = attrgetter(*kind.fields)
    return getter


def joined(steps: Sequence[FleetStep]) -> FleetStep:
    """Steps of one kind as one, in order (``sender`` and ``ids_key`` those of the first when it is alone)."""
    if len(steps) == 1:
        return steps[0]
    if not steps:
        raise ValueError("no step to join")
    kind = steps[0].kind
    ids = tuple(rid for step in steps for rid in step.robot_ids)
    return FleetStep(
        kind, "", ids, b"", np.concatenate([s.seq for s in steps]),
        tuple(np.concatenate([s.values[j] for s in steps]) for j in range(len(kind.fields))),
        np.concatenate([s.via for s in steps]),
    )  # fmt: skip


class RowsOf:
    """The rows (in ``row``) of a step's robots, remembered by the step's ``ids_key`` for a batch's (a
    sender repeats its robots; per-robot messages come in any order, so theirs are not kept)."""

    def __init__(self, row: Mapping[str, int]) -> None:
        self.row = row
        self._known: dict[bytes, np.ndarray] = {}

    def __call__(self, step: FleetStep) -> np.ndarray:
        if step.sender:
            rows = self._known.get(step.ids_key)
            if rows is not None:
                return rows
        row = self.row
        rows = np.fromiter((row[rid] for rid in step.robot_ids), dtype=np.intp, count=len(step))
        if step.sender:
            if len(self._known) >= _CACHE:
                self._known.clear()
            self._known[step.ids_key] = rows
        return rows

    def of(self, steps: Sequence[FleetStep]) -> tuple[np.ndarray, FleetStep]:
        """The rows of every entry of ``steps`` and the steps joined (``joined``)."""
        if len(steps) == 1:
            return self(steps[0]), steps[0]
        return np.concatenate([self(s) for s in steps]), joined(steps)


class IdsOf:
    """The ids of rows of ``ids``, and their ``ids_key`` for a columnar batch, remembered by the rows."""

    def __init__(self, ids: Sequence[str]) -> None:
        self.ids = ids
        self._known: dict[bytes, tuple[tuple[str, ...], bytes]] = {}

    def __call__(self, rows: np.ndarray) -> tuple[tuple[str, ...], bytes]:
        key = np.ascontiguousarray(rows, dtype=np.intp).tobytes()
        known = self._known.get(key)
        if known is None:
            ids = self.ids
            chosen = tuple(ids[i] for i in rows.tolist())
            known = (chosen, join_ids(chosen))
            if len(self._known) >= _CACHE:
                self._known.clear()
            self._known[key] = known
        return known


def generations(rows: np.ndarray) -> list[np.ndarray]:
    """Positions of ``rows`` in groups where each row appears once, in order: the first message of
    every robot, then the second of those that sent two, and so on.

    A pass applies its groups one after the other, so two messages of one robot in the same pass
    are taken in the order they came, as a loop over the messages would.
    """
    if len(rows) == 0:
        return []
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    starts = np.flatnonzero(np.r_[True, sorted_rows[1:] != sorted_rows[:-1]])
    if len(starts) == len(rows):
        return [np.arange(len(rows))]  # the usual case: one message per robot
    rank = np.empty(len(rows), dtype=np.intp)
    run_start = np.repeat(starts, np.diff(np.r_[starts, len(rows)]))
    rank[order] = np.arange(len(rows)) - run_start
    return [np.flatnonzero(rank == g) for g in range(int(rank.max()) + 1)]
