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

import math
from collections.abc import Callable, Sequence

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
        self.layer_t = np.zeros(0)
        self.layer_period = np.zeros(0)
        self.layer_start = np.zeros(0, dtype=np.intp)
        self.layer_end = np.zeros(0, dtype=np.intp)
        self.rows: list[list[int]] = [[] for _ in range(robots)]
        self.has_base = np.zeros(robots, dtype=bool)
        self.count = np.zeros(robots, dtype=np.intp)
        self.matrix = np.zeros((robots, 1), dtype=np.intp)  # row -> its layers, in order
        self._stale = True  # the layer arrays and the matrix are behind ``rows``

    def set_row(self, row: int, base: Segments | None, missions: Sequence[Segments]) -> None:
        """Robot ``row``'s layers are now ``base`` (None: its plain arc) and then ``missions``."""
        own = [base] if base is not None else []
        self.rows[row] = [self._layer(segments) for segments in [*own, *missions]]
        self.has_base[row] = base is not None
        self._stale = True

    def _layer(self, segments: Segments) -> int:
        known = self._layer_of.get(id(segments))
        if known is not None and self._layers[known][0] is segments:
            return known
        n = len(segments.t0)
        if self.size + n > len(self.columns["t0"]):
            capacity = max(2 * len(self.columns["t0"]), self.size + n)
            for name in FIELDS:
                grown = np.zeros(capacity)
                grown[: self.size] = self.columns[name][: self.size]
                self.columns[name] = grown
        for name in FIELDS:
            self.columns[name][self.size : self.size + n] = getattr(segments, name)
        self._layers.append((segments, self.size, self.size + n))
        self._layer_of[id(segments)] = len(self._layers) - 1
        self.size += n
        return len(self._layers) - 1

    def _refresh(self) -> None:
        """The arrays of the layers and of each robot's layers, from ``rows`` (dropping unused arcs first)."""
        used = {layer for own in self.rows for layer in own}
        live = sum(self._layers[i][2] - self._layers[i][1] for i in used)
        if self.size - live >= max(COMPACT_AT, live):
            self._compact(sorted(used))
        width = max([1, *(len(own) for own in self.rows)])
        self.matrix = np.zeros((len(self.rows), width), dtype=np.intp)
        for row, own in enumerate(self.rows):
            self.matrix[row, : len(own)] = own
            self.count[row] = len(own)
        self.layer_start = np.array([start for _, start, _ in self._layers], dtype=np.intp)
        self.layer_end = np.array([end for _, _, end in self._layers], dtype=np.intp)
        self.layer_t = np.array([float(s.t0[0]) for s, _, _ in self._layers], dtype=np.float64)
        self.layer_period = np.array([s.period for s, _, _ in self._layers], dtype=np.float64)
        self._stale = False

    def _compact(self, used: list[int]) -> None:
        kept = [self._layers[i][0] for i in used]
        renumber = {old: new for new, old in enumerate(used)}
        self._layers, self._layer_of, self.size = [], {}, 0
        for segments in kept:
            self._layer(segments)
        self.rows = [[renumber[layer] for layer in own] for own in self.rows]

    def covers(self, rows: np.ndarray) -> np.ndarray:
        """Which of ``rows`` follow a layer at some time (the others are plain arcs)."""
        if self._stale:
            self._refresh()
        return np.asarray(self.count[rows] > 0)

    def arcs_at(self, rows: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For robots ``rows`` at path times ``t`` (1-D, equal lengths): the index of the arc that holds each
        (-1: none, the robot's plain arc) and the time since that arc's start.

        A mission holds from BOUNDARY_S before its t0[0] (the instant it takes effect is its own); within a
        layer the arc is ``Segments.at``'s: the last whose t0 is at most t + BOUNDARY_S, or the first.
        """
        if self._stale:
            self._refresh()
        count, base = self.count[rows], self.has_base[rows]
        # The missions begun by t: a binary search over each robot's mission layers (their starts ascend).
        starts = self.layer_t[self.matrix[rows]] - BOUNDARY_S  # (n, width): row i's layers' starts
        lo, every = base.astype(np.intp), np.arange(len(rows))
        latest = _first_above(lambda k: starts[every, k], lo, count, t) - 1  # the last mission begun, if any
        slot = np.where(latest >= lo, latest, np.where(base, 0, -1))
        found = slot >= 0
        arc = np.full(len(rows), -1, dtype=np.intp)
        since = np.zeros(len(rows))
        if not np.any(found):
            return arc, since
        layer = self.matrix[rows[found], slot[found]]
        when = t[found]
        period = self.layer_period[layer]
        repeats = np.isfinite(period) & (when >= 0.0)
        if np.any(repeats):
            when = when.copy()
            when[repeats] = np.mod(when[repeats], period[repeats])
        first, end = self.layer_start[layer], self.layer_end[layer]
        t0 = self.columns["t0"]
        j = np.maximum(_first_above(lambda k: t0[k], first, end, when + BOUNDARY_S) - 1, first)
        arc[found] = j
        since[found] = when - t0[j]
        return arc, since


def _first_above(
    value_at: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray, bound: np.ndarray
) -> np.ndarray:
    """For each i, the first k in [lo[i], hi[i]) whose value is > ``bound[i]`` (hi[i] if none), the values
    ascending in k: ``searchsorted(..., side="right")`` of every range at once. ``value_at(k)`` gives the
    values at indices ``k`` (one per i)."""
    lo, hi = lo.copy(), hi.copy()
    widest = int(np.max(hi - lo, initial=0))
    for _ in range(math.ceil(math.log2(widest + 1)) + 1):
        open_ = lo < hi
        if not np.any(open_):
            break
        mid = np.where(open_, (lo + hi) // 2, lo)
        below = open_ & (value_at(np.where(open_, mid, np.minimum(mid, hi - 1).clip(0))) <= bound)
        lo = np.where(below, mid + 1, lo)
        hi = np.where(open_ & ~below, mid, hi)
    return lo
