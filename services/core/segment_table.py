"""Every robot's piecewise references in one table, looked up for a whole fleet at once.

A robot on a route, a trajectory, at rest (idle) or given missions follows
``Segments``: arcs that start at times t0. Looking each robot up on its own
costs a dozen numpy calls per robot and step (70 ms a step for 1,000 robots
on missions); here every robot's layers live in flat arrays and one
vectorised binary search finds, for each (robot, time), the layer that
holds that time and the arc within it. The arc is then evaluated with the
same formula (eqs. 10-11, ``posture_at``) and the same index rule as
``Segments.at``: the same numbers, bit for bit.

A robot's layers, in order: its route, trajectory or rest (its ``base``,
which may repeat with its period), then its missions, each from its own
t0[0] on (the latest that has begun holds). A mission's arcs are appended
once, when it is given (a goto is a thousand arcs or more: the table is
never rebuilt per mission); arcs no layer uses any more are dropped when
they outnumber the used ones.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .route import BOUNDARY_S, Segments

FIELDS = ("t0", "x0", "y0", "theta0", "v", "omega")
COMPACT_AT = 100_000
"""Arcs no layer uses are dropped once there are this many and as many as the used ones."""


class SegmentTable:
    """The arcs of every robot's layers, and which layers each robot has."""

    def __init__(self, robots: int) -> None:
        self.columns = {name: np.zeros(1024) for name in FIELDS}
        self.size = 0
        self._layers: list[tuple[Segments, int, int]] = []  # (segments, first arc, end arc)
        self._layer_of: dict[int, int] = {}  # id(segments) -> its layer
        self.layer_t = np.zeros(64)  # per layer: its start, period, first arc and end arc
        self.layer_period = np.zeros(64)
        self.layer_start = np.zeros(64, dtype=np.intp)
        self.layer_end = np.zeros(64, dtype=np.intp)
        self.rows: list[list[int]] = [[] for _ in range(robots)]
        self._live = np.zeros(robots, dtype=np.int64)  # arcs of each robot's layers
        self.has_base = np.zeros(robots, dtype=bool)
        self.count = np.zeros(robots, dtype=np.intp)
        self.matrix = np.zeros((robots, 1), dtype=np.intp)  # row -> its layers, in order
        self._changed: set[int] = set()  # rows whose layers the matrix does not show yet

    def set_row(self, row: int, base: Segments | None, missions: Sequence[Segments]) -> None:
        """Robot ``row``'s layers are now ``base`` (None: its plain arc) and then ``missions``."""
        own = [base] if base is not None else []
        self.rows[row] = [self._layer(segments) for segments in [*own, *missions]]
        self._live[row] = sum(self._layers[k][2] - self._layers[k][1] for k in self.rows[row])
        self.has_base[row] = base is not None
        self._changed.add(row)
        live = int(self._live.sum())
        if self.size - live >= max(COMPACT_AT, live):
            self._compact()

    def _layer(self, segments: Segments) -> int:
        known = self._layer_of.get(id(segments))
        if known is not None and self._layers[known][0] is segments:
            return known
        n, k = len(segments.t0), len(self._layers)
        if self.size + n > len(self.columns["t0"]):
            capacity = max(2 * len(self.columns["t0"]), self.size + n)
            self.columns = {name: _grown(column, capacity) for name, column in self.columns.items()}
        for name in FIELDS:
            self.columns[name][self.size : self.size + n] = getattr(segments, name)
        if k >= len(self.layer_t):
            capacity = 2 * len(self.layer_t)
            self.layer_t, self.layer_period = _grown(self.layer_t, capacity), _grown(self.layer_period, capacity)
            self.layer_start, self.layer_end = _grown(self.layer_start, capacity), _grown(self.layer_end, capacity)
        self.layer_t[k], self.layer_period[k] = float(segments.t0[0]), segments.period
        self.layer_start[k], self.layer_end[k] = self.size, self.size + n
        self._layers.append((segments, self.size, self.size + n))
        self._layer_of[id(segments)] = k
        self.size += n
        return k

    def _refresh(self) -> None:
        """The matrix rows of the robots whose layers changed."""
        width = max([self.matrix.shape[1], *(len(self.rows[row]) for row in self._changed)])
        if width > self.matrix.shape[1]:
            self.matrix = np.concatenate(
                [self.matrix, np.zeros((len(self.rows), width - self.matrix.shape[1]), dtype=np.intp)], axis=1
            )
        for row in self._changed:
            own = self.rows[row]
            self.matrix[row, : len(own)] = own
            self.count[row] = len(own)
        self._changed.clear()

    def _compact(self) -> None:
        """Drop the arcs no robot's layer uses: every used layer copied again, in order."""
        kept = sorted({layer for own in self.rows for layer in own})
        segments = [self._layers[k][0] for k in kept]
        self._layers, self._layer_of, self.size = [], {}, 0
        renumber = {old: self._layer(s) for old, s in zip(kept, segments, strict=True)}
        self.rows = [[renumber[layer] for layer in own] for own in self.rows]
        self._changed.update(range(len(self.rows)))

    def covers(self, rows: np.ndarray) -> np.ndarray:
        """Which of ``rows`` follow a layer at some time (the others are plain arcs)."""
        if self._changed:
            self._refresh()
        return np.asarray(self.count[rows] > 0)

    def arcs_at(self, rows: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For robots ``rows`` at path times ``t`` (1-D, equal lengths): the index of the arc that holds each
        (-1: none, the robot's plain arc) and the time since that arc's start.

        A mission holds from BOUNDARY_S before its t0[0] (the instant it takes effect is its own); within a
        layer the arc is ``Segments.at``'s: the last whose t0 is at most t + BOUNDARY_S, or the first.
        """
        if self._changed:
            self._refresh()
        base = self.has_base[rows]
        # The missions begun by t: each robot's mission layers are few and their starts ascend, so the last
        # begun is its first mission slot plus the number of them begun, less one (no search needed). Each
        # slot's start per robot (inf where the robot has no mission there), then looked up per query.
        lo = base.astype(np.intp)
        latest = lo - 1
        for k in range(self.matrix.shape[1]):
            own = (k >= self.has_base) & (k < self.count)
            start = np.where(own, self.layer_t[self.matrix[:, k]] - BOUNDARY_S, np.inf)
            latest += start[rows] <= t
        slot = np.where(latest >= lo, latest, np.where(base, 0, -1))
        found = slot >= 0
        arc = np.full(len(rows), -1, dtype=np.intp)
        since = np.zeros(len(rows))
        if not np.any(found):
            return arc, since
        width = self.matrix.shape[1]
        layer = self.matrix.ravel()[rows[found] * width + slot[found]]
        when = t[found]
        period = self.layer_period[layer]
        repeats = np.isfinite(period) & (when >= 0.0)
        if np.any(repeats):
            when = when.copy()
            when[repeats] = np.mod(when[repeats], period[repeats])
        t0 = self.columns["t0"]
        j = _last_at_most(t0, self.layer_start[layer], self.layer_end[layer], when + BOUNDARY_S)
        arc[found] = j
        since[found] = when - t0[j]
        return arc, since


def _grown(column: np.ndarray, capacity: int) -> np.ndarray:
    grown = np.zeros(capacity, dtype=column.dtype)
    grown[: len(column)] = column
    return grown


def _last_at_most(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """For each i, the last k in [lo[i], hi[i]) with ``values[k]`` ≤ ``bound[i]``, or lo[i] if there is none
    (each range non-empty, its values ascending): ``max(searchsorted(values[lo:hi], bound, "right") − 1, 0)``
    of every range at once, as ``Segments.at`` finds its arc.

    A branchless binary search: k moves up by 2^m, 2^(m−1), … 1 wherever the value there (the range's last,
    if that is nearer) is still ≤ the bound. Five array operations a halving, where a search that narrows
    both ends of each range takes a dozen; the arcs of a fleet's missions are looked up for every robot
    each step and for a grid of samples ahead of each in shared space (docs/traffic.md).
    """
    k, last = lo.copy(), hi - 1
    step = 1 << max(int(np.max(hi - lo, initial=1)) - 1, 0).bit_length()
    while step > 1:
        step >>= 1
        candidate = np.minimum(k + step, last)
        k = np.where(values[candidate] <= bound, candidate, k)
    return k
