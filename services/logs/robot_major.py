"""One sender's columnar batches of a recording read into robot-major arrays, without a copy per batch.

``log report`` (logs/columns.py) reads a kind carried by one sender's columnar
batches alone this way; any other kind, batch by batch.
"""

from __future__ import annotations

import numpy as np

from ..runtime.columnar import ColumnarError, ColumnarKind, decode
from ..runtime.fleet_step import FleetStep


def _offset(view: np.ndarray, payload: bytes) -> int:
    return int(view.__array_interface__["data"][0] - np.frombuffer(payload, np.uint8).__array_interface__["data"][0])


class RobotMajorStream:
    """One sender's columnar batches of the same robots, ``total`` of them at most, taken one at a time
    into robot-major arrays.

    Joining every payload of a channel to read it as one table would hold a 10-minute recording of 1,000
    robots (1.8 GB a kind) twice over. Here payloads are copied into a reused block of ``block`` rows, and
    each full block is validated in whole-block numpy passes (the same bytes as the first's wherever it
    holds no array value: its sender, robots and counts; every seq ≥ 0; every value within its bound)
    and transposed into its place in (robots, total) arrays allocated once: memory is the result plus
    one block. ``broken`` turns True at the first batch that does not fit the first's layout, fails a
    check or is one too many; the caller then reads that channel one batch at a time instead.
    """

    def __init__(self, kind: ColumnarKind, total: int, *, block: int = 512) -> None:
        self.kind = kind
        self.total = total
        self.block_rows = block
        self.broken = total <= 0
        self.first: FleetStep | None = None
        self.taken = 0  # batches validated and placed
        self._rows = np.zeros((0, 0), dtype=np.uint8)
        self._filled = 0
        self._out: list[np.ndarray] = []  # per field, seq first: (robots, total)
        self._fixed = np.zeros(0, dtype=bool)
        self._starts: list[int] = []

    def add(self, payload: bytes) -> None:
        if self.broken:
            return
        if self.first is None and not self._start(payload):
            return
        if len(payload) != self._rows.shape[1] or self.taken + self._filled >= self.total:
            self.broken = True
            return
        self._rows[self._filled] = np.frombuffer(payload, dtype=np.uint8)
        self._filled += 1
        if self._filled == self.block_rows:
            self._flush()

    def _start(self, payload: bytes) -> bool:
        try:
            first = decode(self.kind, payload)
        except ColumnarError:
            self.broken = True
            return False
        if len(first) == 0 or len(set(first.robot_ids)) != len(first.robot_ids):
            self.broken = True  # robot-major needs each robot once
            return False
        self.first, n = first, len(first)
        self._starts = [_offset(first.seq, payload), *(_offset(v, payload) for v in first.values)]
        self._fixed = np.ones(len(payload), dtype=bool)
        for start in self._starts:
            self._fixed[start : start + 8 * n] = False
        self._rows = np.empty((min(self.block_rows, self.total), len(payload)), dtype=np.uint8)
        self._out = [np.empty((n, self.total), dtype=np.int64 if j == 0 else np.float64)
                     for j in range(len(self._starts))]  # fmt: skip
        return True

    def _flush(self) -> None:
        m, rows = self._filled, self._rows[: self._filled]
        self._filled = 0
        if m == 0 or self.broken or self.first is None:
            return
        if not bool((rows[:, self._fixed] == rows[0, self._fixed]).all()):
            self.broken = True
            return
        n, size = len(self.first), rows.shape[1]

        def field(start: int, dtype: str) -> np.ndarray:
            return np.ndarray((m, n), dtype=dtype, buffer=rows.data, offset=start, strides=(size, 8))

        seq = field(self._starts[0], "<i8")
        values = [field(start, "<f8") for start in self._starts[1:]]
        if int(seq.min()) < 0 or not all(
            bool((np.abs(v) <= bound).all()) for v, bound in zip(values, self.kind.bounds, strict=True)
        ):
            self.broken = True
            return
        for out, column in zip(self._out, [seq, *values], strict=True):
            out[:, self.taken : self.taken + m] = column.T  # the block's transpose, into its place
        self.taken += m

    def robot_major(self) -> dict[str, np.ndarray]:
        """Every field (``seq`` and the kind's) as (robots, batches) arrays; call once, after the last ``add``."""
        self._flush()
        names = ("seq", *self.kind.fields)
        return {name: out[:, : self.taken] for name, out in zip(names, self._out, strict=True)}
