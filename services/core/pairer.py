"""The streaming pairer: every robot's references as they come, and the reference of each odometry.

``core.pairing`` states the rule; ``Pairer`` keeps the state it needs, for a
whole fleet in arrays indexed by a robot's row, fed columns of messages
(robot rows, seq, stamp and values) in the order received:

* ``references`` takes references. Each robot *holds* the newest by stamp
  (``pairing.replaces``: equal stamps replace; in the controller's lockstep,
  ``by_stamp`` False, the last received), what ``held`` answers; with
  ``window`` > 0 it also keeps its ``window`` latest received, plus the
  newest by stamp of those evicted and the earliest, so that odometry
  that comes late still finds the reference it had.
* ``pair_held`` pairs odometry as the controller does when it arrives: with
  the reference held (lockstep: only if of the same step, ``same_step``;
  real time: only if ``usable``, fresh enough at the odometry's stamp).
* ``pair_by_stamp`` pairs as a run rebuilt from its messages does
  (``run_record``, which has no receive times): in lockstep the last
  received of the same seq; in real time the newest by stamp of those stamped
  at or before the odometry, the earliest when there is none
  (``pairing.held_at``), if ``usable``. Needs ``window`` > 0; where a
  reference it needs was evicted, it pairs with what is kept.

A message is one row of a column; a batch may hold a robot more than once,
its messages taken in order. Lockstep or real time is chosen per odometry
(``lockstep``, a bool or one per row), as a tally that learns a robot's clock
from its stamps needs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from .angles import FloatArray
from .pairing import replaces, replaces_one, same_step, usable, usable_one

POSTURE = 6
"""Columns of a reference's row: stamp, x, y, theta, v, omega."""

Evicting = Callable[[np.ndarray, FloatArray], None]
"""Told, before references are evicted, the robots (distinct rows) and the newest stamp evicted of each."""


class Paired(NamedTuple):
    """Per odometry: whether it has a usable reference, and that reference's row (stamp, x, y, θ, v, ω)."""

    found: np.ndarray
    reference: FloatArray


class Pairer:
    """Every robot's references (``references``) and the pairing of its odometry (``pair_held``,
    ``pair_by_stamp``); ``window`` references kept per robot besides the held one (0: only that)."""

    def __init__(self, robots: int = 0, *, window: int = 0) -> None:
        self.window = window
        self.evicted_slot, self.earliest_slot = window, window + 1  # the two slots after the ring
        self._arrivals = 0  # references received so far: their order, for ties between equal stamps
        self.grow(robots)

    def __len__(self) -> int:
        return len(self.has)

    def grow(self, robots: int) -> None:
        """Room for ``robots`` robots (rows), what is held kept."""
        old = dict(self.__dict__)
        w = self.window + 2 if self.window else 0

        def grown(name: str, shape: tuple[int, ...], fill: float, dtype: Any = np.float64) -> np.ndarray:
            array = np.full((robots, *shape), fill, dtype=dtype)
            if name in old:
                kept = min(len(old[name]), robots)
                array[:kept] = old[name][:kept]
            return array

        self.has = grown("has", (), False, bool)
        self.held_values = grown("held_values", (POSTURE,), 0.0)
        self.held_seq = grown("held_seq", (), -1, np.int64)
        self.kept = grown("kept", (w, POSTURE), 0.0)
        self.kept_seq = grown("kept_seq", (w,), -1, np.int64)
        self.kept_arrival = grown("kept_arrival", (w,), -1, np.int64)  # -1: empty
        self.kept_count = grown("kept_count", (), 0, np.int64)

    def copy(self) -> Pairer:
        """A snapshot: every array copied (what a viewer's frame reads while the intake goes on)."""
        out = Pairer.__new__(Pairer)
        out.__dict__.update({k: v.copy() if isinstance(v, np.ndarray) else v for k, v in self.__dict__.items()})
        return out

    def retained_bytes(self) -> int:
        """Bytes of every robot's arrays: sized by the fleet and the window, never by the run."""
        return int(sum(v.nbytes for v in self.__dict__.values() if isinstance(v, np.ndarray)))

    # -- references ----------------------------------------------------------------------------
    def references(
        self,
        rows: np.ndarray,
        seq: np.ndarray,
        values: FloatArray,
        *,
        distinct: bool = False,
        evicting: Evicting | None = None,
        by_stamp: bool = True,
    ) -> np.ndarray:
        """References of robots ``rows``, with their ``seq`` and (n, 6) ``values``, in the order received.

        Returns, per reference, whether it replaces the one its robot held before the call (``replaces``);
        False marks one older than that. ``distinct``: no robot is there twice (the caller knows; a batch
        of the wire), which spares a sort. ``evicting`` is told before kept references are evicted.
        ``by_stamp`` False: every reference replaces, the last received held (the controller in lockstep,
        where a step's reference is the one of its ``seq`` whatever its stamp)."""
        rows = np.asarray(rows, dtype=np.intp)
        if by_stamp:
            newer = replaces(values[:, 0], self.held_values[rows, 0], self.has[rows])
        else:
            newer = np.ones(len(rows), dtype=bool)
        if newer.all() and distinct:
            self.held_values[rows] = values
            self.held_seq[rows] = seq
            self.has[rows] = True
        elif newer.any():
            r, s, v = rows[newer], seq[newer], values[newer]
            # Per robot the newest (by stamp, or the last received), the later received on ties (distinct
            # robots: each its own).
            later = -np.arange(len(r))
            keys = (later, -v[:, 0], r) if by_stamp else (later, r)
            best = np.arange(len(r)) if distinct else _first_of_each(np.lexsort(keys), r)
            self.held_values[r[best]] = v[best]
            self.held_seq[r[best]] = s[best]
            self.has[r[best]] = True
        if self.window:
            self._keep(rows, seq, values, evicting)
        return newer

    def _keep(self, rows: np.ndarray, seq: np.ndarray, values: FloatArray, evicting: Evicting | None) -> None:
        """References into each robot's ring by arrival; the evicted fold into the evicted slot."""
        if not len(seq):
            return
        order = np.argsort(rows, kind="stable")  # per robot, in the order received
        rows, seq, values = rows[order], seq[order], values[order]
        arrival = self._arrivals + order.astype(np.int64)  # arrival numbers follow the original order
        self._arrivals += len(seq)
        position = (self.kept_count[rows] + ranks(rows)) % self.window
        gone = self.kept_arrival[rows, position] >= 0
        if gone.any():
            gone_rows, gone_position = rows[gone], position[gone]
            if evicting is not None:
                newest_gone = np.full(len(self), -np.inf)
                np.maximum.at(newest_gone, gone_rows, self.kept[gone_rows, gone_position, 0])
                robots = np.unique(gone_rows)
                evicting(robots, newest_gone[robots])
            self._fold_evicted(gone_rows, gone_position)
        self.kept[rows, position] = values
        self.kept_seq[rows, position] = seq
        self.kept_arrival[rows, position] = arrival
        np.add.at(self.kept_count, rows, 1)
        # The earliest reference: the smallest stamp, among equal ones the later received (held_at's fallback).
        first = _first_of_each(np.lexsort((-arrival, values[:, 0], rows)), rows)
        r = rows[first]
        e = self.earliest_slot
        earlier = (self.kept_arrival[r, e] < 0) | (values[first, 0] <= self.kept[r, e, 0])
        r, first = r[earlier], first[earlier]
        self.kept[r, e] = values[first]
        self.kept_seq[r, e] = seq[first]
        self.kept_arrival[r, e] = arrival[first]

    def _fold_evicted(self, rows: np.ndarray, position: np.ndarray) -> None:
        """Keep, of the evicted slot's reference and those evicted now, the newest by stamp (later on ties)."""
        stamp, arrival = self.kept[rows, position, 0], self.kept_arrival[rows, position]
        best = _first_of_each(np.lexsort((-arrival, -stamp, rows)), rows)
        r, p = rows[best], position[best]
        e = self.evicted_slot
        replace = replaces(stamp[best], self.kept[r, e, 0], self.kept_arrival[r, e] >= 0)
        r, p = r[replace], p[replace]
        self.kept[r, e] = self.kept[r, p]
        self.kept_seq[r, e] = self.kept_seq[r, p]
        self.kept_arrival[r, e] = self.kept_arrival[r, p]

    def reference_one(self, row: int, seq: int, values: Sequence[float]) -> bool:
        """``references`` of one reference (a message on its robot's own key), without arrays."""
        if self.window:
            return bool(self.references(np.array([row]), np.array([seq]), np.array([values], dtype=float))[0])
        if not replaces_one(values[0], self.held_values[row, 0] if self.has[row] else None):
            return False
        self.held_values[row] = values
        self.held_seq[row] = seq
        self.has[row] = True
        return True

    def held(self, rows: np.ndarray) -> tuple[np.ndarray, FloatArray, np.ndarray]:
        """Each robot's held reference: whether it has one, its row (stamp, x, y, θ, v, ω) and its seq."""
        return self.has[rows], self.held_values[rows], self.held_seq[rows]

    # -- odometry ------------------------------------------------------------------------------
    def pair_held(
        self, rows: np.ndarray, seq: np.ndarray, stamp: FloatArray, *, lockstep: bool, reference_timeout: float
    ) -> Paired:
        """The controller's pairing, at the odometry's arrival: the held reference, of the same step in
        lockstep (``same_step``), fresh enough at the odometry's ``stamp`` in real time (``usable``)."""
        found = self.held_found(rows, seq, stamp, lockstep=lockstep, reference_timeout=reference_timeout)
        return Paired(found, np.take(self.held_values, rows, axis=0))

    def held_found(
        self, rows: np.ndarray, seq: np.ndarray, stamp: FloatArray, *, lockstep: bool, reference_timeout: float
    ) -> np.ndarray:
        """``pair_held``'s ``found`` alone: whether each odometry goes with its robot's held reference."""
        return self._found(rows, seq if lockstep else stamp, lockstep, reference_timeout)[1]

    def pair_held_columns(
        self, rows: np.ndarray, at: np.ndarray, *, lockstep: bool, reference_timeout: float
    ) -> tuple[np.ndarray, np.ndarray, FloatArray]:
        """``pair_held`` for a law vectorised over robots, given ``at``, the odometry's seq (lockstep) or
        stamp (real time): per odometry whether its robot holds a reference and whether that one goes with
        it (``found``), and the found ones' references as (6, found) contiguous columns: stamp, x, y, θ, v, ω."""
        has, found = self._found(rows, at, lockstep, reference_timeout)
        # Rows gathered whole, then turned: quicker than a gather per column.
        return has, found, np.take(self.held_values, rows[found], axis=0).T.copy()

    def _found(
        self, rows: np.ndarray, at: np.ndarray, lockstep: bool, reference_timeout: float
    ) -> tuple[np.ndarray, np.ndarray]:
        has = self.has[rows]
        if lockstep:
            found = has & same_step(at, self.held_seq[rows])
        else:
            found = has & usable(at, np.take(self.held_values[:, 0], rows), reference_timeout)
        return has, np.asarray(found, dtype=bool)

    def pair_held_one(self, row: int, seq: int, stamp: float, *, lockstep: bool, reference_timeout: float) -> bool:
        """``pair_held`` of one odometry: whether its robot's held reference goes with it."""
        if not self.has[row]:
            return False
        if lockstep:
            return bool(self.held_seq[row] == seq)
        return usable_one(stamp, self.held_values[row, 0], reference_timeout)

    def pair_by_stamp(
        self,
        rows: np.ndarray,
        seq: np.ndarray,
        stamp: FloatArray,
        *,
        lockstep: np.ndarray | bool,
        reference_timeout: float,
    ) -> Paired:
        """``run_record``'s pairing of odometry (``rows``, ``seq``, ``stamp``) among the references kept
        (see the module); ``reference`` is zeros where none is found."""
        if not self.window:
            raise ValueError("pairing by stamp needs the references kept: a Pairer with window > 0")
        rows = np.asarray(rows, dtype=np.intp)
        step = np.broadcast_to(np.asarray(lockstep, dtype=bool), rows.shape)
        index = self._index_by_stamp(rows, seq, stamp, step)
        found = index >= 0
        reference = np.where(found[:, None], self.kept[rows, np.maximum(index, 0)], 0.0)
        found[~step] &= usable(stamp[~step], reference[~step, 0], reference_timeout)
        return Paired(found, reference)

    def _index_by_stamp(self, rows: np.ndarray, seq: np.ndarray, stamp: FloatArray, lockstep: np.ndarray) -> np.ndarray:
        """The kept slot of each odometry's reference (-1: none), by ``pair_by_stamp``'s rule.

        One sort of the odometry among their robots' references, not a comparison of every odometry with
        every reference."""
        chosen = np.full(len(seq), -1, dtype=np.intp)
        for mine, key_of_step, key_of_reference in (
            (lockstep, seq, self.kept_seq),
            (~lockstep, stamp, self.kept[:, :, 0]),
        ):
            if not mine.any():
                continue
            s, key = rows[mine], key_of_step[mine]
            robots = np.unique(s)
            arrival = self.kept_arrival[robots]
            # Only the references that can be chosen enter the sort: per robot, from the newest at or
            # below its earliest odometry (with every equal one) up to its latest. The rest of the ring
            # (most of it, as a tally pairs a few steps at a time) would only make the sort long.
            keys = np.asarray(key_of_reference[robots], dtype=np.float64)
            at = np.searchsorted(robots, s)
            lo, hi = np.full(len(robots), np.inf), np.full(len(robots), -np.inf)
            np.minimum.at(lo, at, key)
            np.maximum.at(hi, at, key)
            valid = arrival >= 0
            floor = np.where(valid & (keys <= lo[:, None]), keys, -np.inf).max(axis=1)
            r, position = np.nonzero(valid & (keys >= floor[:, None]) & (keys <= hi[:, None]))
            c_row, c_key, c_arrival = robots[r], key_of_reference[robots[r], position], arrival[r, position]
            n = len(c_row)
            # Sorted by robot, key, references before odometry of an equal key, then arrival: the reference
            # just before an odometry is its robot's newest at or below its key, the later received of equals.
            order = np.lexsort((
                np.r_[c_arrival, np.zeros(len(s), dtype=np.int64)],
                np.r_[np.zeros(n, dtype=np.int8), np.ones(len(s), dtype=np.int8)],
                np.r_[c_key, key],
                np.r_[c_row, s],
            ))  # fmt: skip
            is_reference = order < n
            before = np.maximum.accumulate(np.where(is_reference, np.arange(len(order)), -1))
            step_at = np.flatnonzero(~is_reference)
            step = order[step_at] - n  # which odometry, in mine's order
            at = before[step_at]
            reference = np.where(at >= 0, order[np.maximum(at, 0)], 0)
            found = (at >= 0) & (c_row[reference] == s[step]) if n else np.zeros(len(step), dtype=bool)
            if key_of_step is seq and n:
                found &= c_key[reference] == key[step]  # lockstep: only the same seq
            picked = np.where(found, position[reference] if n else -1, -1)
            if key_of_step is stamp:  # real time with none at or before: the earliest (held_at's fallback)
                earliest = self.kept_arrival[s[step], self.earliest_slot] >= 0
                picked = np.where(~found & earliest, self.earliest_slot, picked)
            result = np.full(len(s), -1, dtype=np.intp)
            result[step] = picked
            chosen[mine] = result
        return chosen


def _first_of_each(order: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """In ``order`` (sorted by ``keys`` first), the first position of each key."""
    ordered = keys[order]
    return order[np.r_[True, ordered[1:] != ordered[:-1]]] if len(order) else order


def ranks(keys: np.ndarray) -> np.ndarray:
    """Each element's count of earlier equal elements: the order of a robot's messages within a batch."""
    if not len(keys):
        return np.zeros(0, dtype=np.intp)
    order = np.argsort(keys, kind="stable")
    ordered = keys[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
    rank = np.empty(len(keys), dtype=np.intp)
    rank[order] = np.arange(len(keys)) - np.repeat(starts, np.diff(np.r_[starts, len(keys)]))
    return rank
