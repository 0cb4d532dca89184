"""Messages of many robots as columns: what lets a service handle a fleet's step in numpy, not robot by robot.

A service receives a step as a list of decoded messages (a batch's items, or
per-robot messages). Its checks and its bookkeeping then run on columns —
one array per field, one entry per message — so that their cost does not
grow with a Python loop over the fleet. ``generations`` keeps the order of
messages for the same robot within one pass, which a vectorised update
would otherwise lose.

A columnar batch (schemas/columnar.py) arrives as columns already:
``of_entries`` takes it without a per-robot step, its robots' rows looked
up once per distinct set of robots (``RowsOf``); ``IdsOf`` does the reverse
for a batch to send.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

import numpy as np

from zentrack.schemas.columnar import join_ids
from zentrack.services.core.angles import FloatArray
from zentrack.services.runtime.columnar import Columns

_POSTURE = attrgetter("stamp", "x", "y", "theta", "v", "omega")
_COMMAND = attrgetter("stamp", "linear_accel", "angular_accel")


_CACHE = 64
"""Distinct robot sets remembered: a service hears few senders, each sending the same robots every step."""


class RowsOf:
    """The rows (in ``row``) of a columnar batch's robots, remembered by the batch's ``ids_key``."""

    def __init__(self, row: Mapping[str, int]) -> None:
        self.row = row
        self._known: dict[bytes, np.ndarray] = {}

    def __call__(self, batch: Columns) -> np.ndarray:
        rows = self._known.get(batch.ids_key)
        if rows is None:
            row = self.row
            rows = np.fromiter((row[rid] for rid in batch.robot_ids), dtype=np.intp, count=len(batch))
            if len(self._known) >= _CACHE:
                self._known.clear()
            self._known[batch.ids_key] = rows
        return rows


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


def _runs(entries: Sequence[Any]) -> list[Any]:
    """``entries`` (messages and ``Columns``) as runs: each ``Columns`` alone, consecutive messages in a list."""
    runs: list[Any] = []
    for entry in entries:
        if type(entry) is Columns:
            runs.append(entry)
        elif runs and type(runs[-1]) is list:
            runs[-1].append(entry)
        else:
            runs.append([entry])
    return runs


def _gather(
    entries: Sequence[Any], row: Mapping[str, int], rows_of: RowsOf | None, floats: attrgetter[Any], width: int
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """rows, seq and float columns of messages and columnar batches, in the order given."""
    if not any(type(entry) is Columns for entry in entries):
        return _split(entries, row, floats, width)
    rows_of = RowsOf(row) if rows_of is None else rows_of
    parts = [
        (rows_of(run), run.seq, list(run.values)) if type(run) is Columns else _split(run, row, floats, width)
        for run in _runs(entries)
    ]
    if len(parts) == 1:
        return parts[0]
    return (
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        [np.concatenate([p[2][j] for p in parts]) for j in range(width)],
    )


def _split(
    messages: Sequence[Any], row: Mapping[str, int], floats: attrgetter[Any], width: int
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """rows, seq and the float fields ``floats`` of ``messages``, one array each."""
    n = len(messages)
    values = np.array([floats(m) for m in messages], dtype=np.float64).reshape(n, width)
    seq = np.fromiter((m.seq for m in messages), dtype=np.int64, count=n)  # apart: seq can pass 2**53
    rows = np.fromiter((row[m.robot_id] for m in messages), dtype=np.intp, count=n)
    return rows, seq, [values[:, j].copy() for j in range(width)]


@dataclass(frozen=True)
class PostureColumns:
    """seq, stamp, x, y, θ, v, ω of messages, and the row of each message's robot."""

    rows: np.ndarray
    seq: np.ndarray
    stamp: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    v: FloatArray
    omega: FloatArray

    @classmethod
    def of(cls, messages: Sequence[Any], row: Mapping[str, int]) -> PostureColumns:
        """Columns of Odometry or ReferencePosture ``messages`` (validated already)."""
        rows, seq, floats = _split(messages, row, _POSTURE, 6)
        return cls(rows, seq, *floats)

    @classmethod
    def of_entries(
        cls, entries: Sequence[Any], row: Mapping[str, int], rows_of: RowsOf | None = None
    ) -> PostureColumns:
        """Columns of Odometry or ReferencePosture messages and of columnar batches of them, in order."""
        rows, seq, floats = _gather(entries, row, rows_of, _POSTURE, 6)
        return cls(rows, seq, *floats)

    def take(self, picked: np.ndarray) -> PostureColumns:
        """The messages at positions (or where the mask) ``picked``."""
        return PostureColumns(*(column[picked] for column in self.columns()))

    def columns(self) -> tuple[np.ndarray, ...]:
        return (self.rows, self.seq, self.stamp, self.x, self.y, self.theta, self.v, self.omega)


@dataclass(frozen=True)
class CommandColumns:
    """seq, stamp, a_c, β_c of acceleration commands, and the row of each command's robot."""

    rows: np.ndarray
    seq: np.ndarray
    stamp: FloatArray
    linear_accel: FloatArray
    angular_accel: FloatArray

    @classmethod
    def of(cls, messages: Sequence[Any], row: Mapping[str, int]) -> CommandColumns:
        rows, seq, floats = _split(messages, row, _COMMAND, 3)
        return cls(rows, seq, *floats)

    @classmethod
    def of_entries(
        cls, entries: Sequence[Any], row: Mapping[str, int], rows_of: RowsOf | None = None
    ) -> CommandColumns:
        """Columns of AccelerationCommand messages and of columnar batches of them, in order."""
        rows, seq, floats = _gather(entries, row, rows_of, _COMMAND, 3)
        return cls(rows, seq, *floats)

    def take(self, picked: np.ndarray) -> CommandColumns:
        return CommandColumns(
            self.rows[picked], self.seq[picked], self.stamp[picked], self.linear_accel[picked],
            self.angular_accel[picked],
        )  # fmt: skip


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
