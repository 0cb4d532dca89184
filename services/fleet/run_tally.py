"""Every robot's tracking metrics of a run, kept up to date as its messages come, in bounded memory.

``run_record.robot_run`` followed by ``run_metrics`` rebuilds a run from all
of its messages. ``RunTally`` gives the same figures (``metrics.tracking_metrics``:
settle time, final errors, peaks of |a|, |β|, |ω|, RMS position error, steps)
while holding, per robot, a fixed window of recent steps and references and a
few running sums, whatever the length of the run.

A robot's step (one odometry ``seq``) stays *open* while later messages may
still change it: a repeated odometry or command of that seq (the last one
received counts, as in ``robot_run``), or its reference arriving late. Once a
step is ``LAG`` steps older than the newest step heard from its robot, it is
*closed*: paired with a reference by the fleet's streaming pairer
(``core.pairer.Pairer.pair_by_stamp``, ``robot_run``'s rule: in lockstep the
reference of the same seq, in real time the newest by stamp of those stamped
at or before it, ``usable`` if fresh enough), its error posture computed (eq. 2, after
``advance_reference``), and folded into running sums: the count, Σ‖e‖², the
peaks, the errors of the last step and the stamp of the last step outside
the tolerance (the settle time, found online). The open steps are added on
the fly whenever metrics are asked for, and stay open. Closing is vectorised
over every robot due, a batch's step at a time; ``metrics_all`` answers for
the whole fleet in one pass (the launcher's table at the end of a run).

A robot's references are kept by the pairer, in a ring of its ``REFERENCES``
latest, plus two that are never evicted: the newest by stamp of those evicted (what an
odometry stamped before every kept reference pairs with) and the earliest
received (what an odometry stamped before every reference pairs with, as
``held_at`` says). A reference is evicted only once it is older than every
open step; when a robot goes silent (it left, its robot-sim died) while its
references keep coming, its open steps are closed first.

Where the figures can differ from ``robot_run``'s, by design: a message of a
step already closed (``LAG`` or more steps behind its robot's newest; more
than ``RING`` steps jumped at once) is dropped and counted in ``late``; an
odometry stamped before a reference that has already been evicted from the
ring (its stream delayed by more than ``REFERENCES`` reference periods).
The clock of the fleet (lockstep or real time) is the one given (``clock``, as
the launcher knows it and ``log report`` reads it from the recording); without
one, each robot's is guessed from its first odometry's stamp (``UNIX_TIME_FLOOR``),
where ``robot_run`` guesses from its lowest answered seq: a real-time robot that
stamps from 0 (an outside robot with a clock of its own) is told only by ``clock``.

With ``trace_rows`` > 0, each robot's closed rows are also kept for
``columns`` (``fleet launch --trace-dir``), decimated to at most
``trace_rows`` rows: every row until then, then every second, every fourth...
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import Any, Literal, NamedTuple, cast

import numpy as np

from ...schemas.settings import Clock
from ..core.angles import FloatArray
from ..core.error_posture import error_posture
from ..core.metrics import TrackingMetrics, last_outside, outside_band, settle_times
from ..core.pairer import Pairer, ranks
from ..core.reference_path import ReferenceArrays, advance_reference
from ..core.run_record import UNIX_TIME_FLOOR, RunColumns
from ..core.separation import note_closest

Kind = Literal["odometry", "reference", "command"]
KINDS: tuple[Kind, ...] = ("odometry", "reference", "command")

RING = 128
"""Odometry and command slots per robot, by seq modulo RING."""
LAG = 64
"""A step closes once its robot's newest step is LAG steps later: how late a message may come and count."""
SLACK = 16
"""Steps are closed in groups of at least SLACK per robot, so that closing is one numpy pass per few steps."""
REFERENCES = 256
"""References kept per robot (the pairer's window), besides the newest evicted and the earliest one."""
PASS = 16
"""At most PASS messages of a kind per robot are written between two closings (a long pass is split)."""

_POSTURE = attrgetter("stamp", "x", "y", "theta", "v", "omega")
_COMMAND = attrgetter("stamp", "linear_accel", "angular_accel")
_WIDTH: dict[Kind, int] = {"odometry": 6, "reference": 6, "command": 3}
TRACE_NAMES = ("x", "y", "theta", "v", "omega", "a", "beta", "e_x", "e_y", "e_theta", "x_ref", "y_ref", "theta_ref")
_METRIC_FIELDS = tuple(TrackingMetrics.__annotations__)
"""settle_time_s, settled, the final errors, the three peaks, the RMS, steps: built as plain dicts, 10,000 at once."""
_NO_SEQ = -1
_LAST_SEQ = np.iinfo(np.int64).max


@dataclass(frozen=True)
class MessageColumns:
    """Messages of one kind as columns: each message's robot, seq, and its float fields.

    ``values`` is (n, 6) for odometry and references (stamp, x, y, θ, v, ω) and
    (n, 3) for commands (stamp, a_c, β_c). A batch decoder fills one of these
    directly; ``of`` makes one from decoded messages.
    """

    kind: Kind
    robot_ids: Sequence[str]
    seq: np.ndarray
    values: FloatArray

    @classmethod
    def of(cls, kind: Kind, messages: Sequence[Any]) -> MessageColumns:
        """Columns of Odometry, ReferencePosture or AccelerationCommand ``messages`` (validated already)."""
        n = len(messages)
        fields = _COMMAND if kind == "command" else _POSTURE
        values = np.array([fields(m) for m in messages], dtype=np.float64).reshape(n, _WIDTH[kind])
        seq = np.fromiter((m.seq for m in messages), dtype=np.int64, count=n)
        return cls(kind, [m.robot_id for m in messages], seq, values)


class Rows(NamedTuple):
    """Complete steps (odometry, its command, its paired reference), sorted by robot slot then seq."""

    slot: np.ndarray
    seq: np.ndarray
    stamp: FloatArray
    values: FloatArray  # (n, 13), the columns TRACE_NAMES

    def take(self, picked: np.ndarray) -> Rows:
        return Rows(self.slot[picked], self.seq[picked], self.stamp[picked], self.values[picked])


class _Trace:
    """One robot's closed rows (stamp + TRACE_NAMES), at most ``limit``: decimated by 2 each time it fills."""

    def __init__(self, limit: int) -> None:
        self.limit = max(2, limit)
        self.rows = np.zeros((min(self.limit, 256), 1 + len(TRACE_NAMES)))
        self.n = 0
        self.stride = 1
        self.offered = 0  # rows offered so far: a row is kept when its index is a multiple of stride

    def extend(self, block: FloatArray) -> None:
        for row in block:  # a robot's rows of one closing: a few dozen
            index, self.offered = self.offered, self.offered + 1
            if index % self.stride:
                continue
            if self.n == self.limit:  # full: keep every second row, and from now on every 2·stride-th
                kept = self.rows[: self.n : 2].copy()
                self.n = len(kept)
                self.rows[: self.n] = kept
                self.stride *= 2
                if index % self.stride:
                    continue
            if self.n == len(self.rows):
                grown = np.zeros((min(self.limit, 2 * len(self.rows)), self.rows.shape[1]))
                grown[: self.n] = self.rows
                self.rows = grown
            self.rows[self.n] = row
            self.n += 1

    def array(self) -> FloatArray:
        return self.rows[: self.n]


class RunTally:
    """Each robot's tracking metrics, updated pass by pass (``add``); memory bounded by the number of robots."""

    def __init__(self, *, reference_timeout: float, trace_rows: int = 0, clock: Clock | None = None) -> None:
        self.reference_timeout = reference_timeout
        self.clock = clock  # None: each robot's guessed from its first odometry
        self.trace_rows = trace_rows
        self.late: dict[Kind, int] = dict.fromkeys(KINDS, 0)
        self.slots: dict[str, int] = {}
        self._known_slots: dict[tuple[str, ...], np.ndarray] = {}  # slots of the robot sets of columnar batches
        self.ids: list[str] = []
        self._traces: list[_Trace] = []
        self.pairer = Pairer(window=REFERENCES)  # the references, and the pairing of closed steps
        self._allocate(0)

    # -- storage -------------------------------------------------------------------------------
    def _allocate(self, robots: int) -> None:
        """Every per-robot array, for ``robots`` robots (kept values copied over on growth)."""
        old = dict(self.__dict__) if robots else {}
        r = robots

        def grown(name: str, shape: tuple[int, ...], fill: float, dtype: Any = np.float64) -> np.ndarray:
            array = np.full((r, *shape), fill, dtype=dtype)
            if name in old:
                array[: len(old[name])] = old[name]
            return array

        self._odo = grown("_odo", (RING, 6), 0.0)  # stamp, x, y, θ, v, ω
        self._odo_seq = grown("_odo_seq", (RING,), _NO_SEQ, np.int64)
        self._cmd = grown("_cmd", (RING, 2), 0.0)  # a_c, β_c
        self._cmd_seq = grown("_cmd_seq", (RING,), _NO_SEQ, np.int64)
        self.pairer.grow(r)
        self._newest = grown("_newest", (), _NO_SEQ, np.int64)  # newest odometry or command seq
        self._closed = grown("_closed", (), _NO_SEQ, np.int64)  # every step up to this seq is closed
        told = -1 if self.clock is None else int(self.clock == "lockstep")
        self._lockstep = grown("_lockstep", (), told, np.int8)  # -1: guessed at the robot's first odometry
        self._latest = grown("_latest", (6,), 0.0)  # the odometry of the highest seq heard
        self._latest_seq = grown("_latest_seq", (), _NO_SEQ, np.int64)
        self._closest = grown("_closest", (), np.inf)  # the closest another robot's centre came (m)
        # The running sums of the closed steps.
        self._steps = grown("_steps", (), 0, np.int64)
        self._sum_pe2 = grown("_sum_pe2", (), 0.0)
        self._peaks = grown("_peaks", (3,), 0.0)  # max |a|, |β|, |ω|
        self._final = grown("_final", (2,), 0.0)  # position and heading error of the last closed step
        self._settle_stamp = grown("_settle_stamp", (), np.nan)  # of the last closed step outside tolerance
        self._first_stamp = grown("_first_stamp", (), np.nan)  # of the first closed step

    def _slot_of(self, robot_ids: Sequence[str]) -> np.ndarray:
        # A columnar batch names its robots with the same tuple step after step: its slots are known.
        known = self._known_slots.get(robot_ids) if type(robot_ids) is tuple else None
        if known is not None:
            return known
        slots = self.slots
        new = [rid for rid in dict.fromkeys(robot_ids) if rid not in slots]
        if new:
            for rid in new:
                slots[rid] = len(self.ids)
                self.ids.append(rid)
                self._traces.append(_Trace(self.trace_rows))
            if len(self.ids) > len(self._newest):
                self._allocate(max(16, 2 * len(self.ids)))
        found = np.fromiter((slots[rid] for rid in robot_ids), dtype=np.intp, count=len(robot_ids))
        if type(robot_ids) is tuple:
            if len(self._known_slots) >= 64:
                self._known_slots.clear()  # a fleet has few senders: only garbage fills it
            self._known_slots[robot_ids] = found
        return found

    def retained_bytes(self) -> int:
        """Bytes held in the per-robot arrays and traces: what grows with the fleet, never with the run."""
        arrays = sum(v.nbytes for v in self.__dict__.values() if isinstance(v, np.ndarray))
        return int(arrays + self.pairer.retained_bytes() + sum(t.rows.nbytes for t in self._traces))

    # -- intake --------------------------------------------------------------------------------
    def add(self, chunks: Sequence[MessageColumns]) -> None:
        """One pass of messages, each kind's chunks in the order received, into the tally."""
        parts: dict[Kind, list[tuple[np.ndarray, np.ndarray, FloatArray]]] = {k: [] for k in KINDS}
        for chunk in chunks:
            if len(chunk.seq):
                parts[chunk.kind].append((self._slot_of(chunk.robot_ids), chunk.seq, chunk.values))
        merged = {
            kind: (
                np.concatenate([p[0] for p in ps]),
                np.concatenate([p[1] for p in ps]),
                np.concatenate([p[2] for p in ps]),
            )
            for kind, ps in parts.items()
            if ps
        }
        if "odometry" in merged:
            self._note_latest(*merged["odometry"])
            self._note_separations()
        passes_of = {kind: ranks(m[0]) // PASS for kind, m in merged.items()}
        passes = max((int(r.max()) + 1 for r in passes_of.values()), default=0)
        for g in range(passes):
            picked = {kind: passes_of[kind] == g for kind in merged}
            for kind in ("odometry", "command"):
                if kind in merged:
                    self._write_step_kind(kind, *_pass_of(merged[kind], picked[kind]))
            if "reference" in merged:
                self._write_references(*_pass_of(merged["reference"], picked["reference"]))
            due = np.flatnonzero(self._newest - self._closed >= LAG + SLACK)
            if due.size:
                self._close(due, self._newest[due] - LAG)

    def _note_latest(self, slots: np.ndarray, seq: np.ndarray, values: FloatArray) -> None:
        """The highest-seq odometry of each robot (the first received of equal seqs), and its clock."""
        order = np.lexsort((np.arange(len(seq)), -seq, slots))
        first = order[np.r_[True, slots[order][1:] != slots[order][:-1]]]
        newer = seq[first] > self._latest_seq[slots[first]]
        self._latest_seq[slots[first[newer]]] = seq[first[newer]]
        self._latest[slots[first[newer]]] = values[first[newer]]
        arrival_first = np.unique(slots, return_index=True)[1]  # each robot's first odometry of the pass
        unknown = arrival_first[self._lockstep[slots[arrival_first]] < 0]
        self._lockstep[slots[unknown]] = values[unknown, 0] <= UNIX_TIME_FLOOR

    def _note_separations(self) -> None:
        """Each robot's closest approach to any other, from every robot's latest odometry (a pass's: the
        robots' steps may differ by one; ``core.separation``)."""
        heard = np.flatnonzero(self._latest_seq[: len(self.ids)] >= 0)
        note_closest(self._closest, heard, self._latest[heard, 1], self._latest[heard, 2])

    def separations(self) -> dict[str, float]:
        """``min_separation_m`` of each robot that came within 10 m of another (``core.separation``)."""
        closest = self._closest[: len(self.ids)]
        return {self.ids[i]: float(closest[i]) for i in np.flatnonzero(np.isfinite(closest)).tolist()}

    def _write_step_kind(self, kind: Kind, slots: np.ndarray, seq: np.ndarray, values: FloatArray) -> None:
        """Odometry or commands into the ring, by seq (the last received of a seq wins)."""
        if not len(seq):
            return
        jumped = seq > self._closed[slots] + RING  # would wrap onto open steps: close what it leaves behind
        if jumped.any():
            far = np.full(len(self._closed), _NO_SEQ, dtype=np.int64)
            np.maximum.at(far, slots[jumped], seq[jumped] - RING)
            due = np.flatnonzero(far > self._closed)
            self._close(due, far[due])
        fresh = seq > self._closed[slots]
        self.late[kind] += int(np.count_nonzero(~fresh))
        slots, seq, values = slots[fresh], seq[fresh], values[fresh]
        position = seq % RING
        keep = _last_of_each(slots * RING + position)
        slots, seq, position, values = slots[keep], seq[keep], position[keep], values[keep]
        if kind == "odometry":
            self._odo[slots, position] = values
            self._odo_seq[slots, position] = seq
        else:
            self._cmd[slots, position] = values[:, 1:]
            self._cmd_seq[slots, position] = seq
        np.maximum.at(self._newest, slots, seq)

    def _write_references(self, slots: np.ndarray, seq: np.ndarray, values: FloatArray) -> None:
        """References into the pairer; an open step that may need one it evicts is closed first."""
        if len(seq):
            self.pairer.references(slots, seq, values, evicting=self._evicting)

    def _evicting(self, robots: np.ndarray, newest_gone: FloatArray) -> None:
        # An open step stamped at or after an evicted reference may need it: close those robots first.
        needs = robots[self._oldest_open_stamp(robots) <= newest_gone]
        if needs.size:
            self._close(needs, np.maximum(self._newest[needs], self._closed[needs]))

    def _oldest_open_stamp(self, slots: np.ndarray) -> FloatArray:
        seqs = self._odo_seq[slots]
        open_ = seqs > self._closed[slots, None]
        return np.asarray(np.where(open_, self._odo[slots, :, 0], np.inf).min(axis=1))

    # -- steps ---------------------------------------------------------------------------------
    def _rows(self, slots: np.ndarray, upto: np.ndarray) -> Rows:
        """The complete steps of ``slots`` with seq in (closed, upto], paired and with their errors."""
        seqs = self._odo_seq[slots]
        answered = (seqs > self._closed[slots, None]) & (seqs <= upto[:, None]) & (self._cmd_seq[slots] == seqs)
        k, position = np.nonzero(answered)
        slot, seq = slots[k], seqs[k, position]
        order = np.lexsort((seq, slot))
        slot, seq, position = slot[order], seq[order], position[order]
        odo, cmd = self._odo[slot, position], self._cmd[slot, position]
        stamp = odo[:, 0]
        # robot_run's pairing; a reference more than reference_timeout older than the odometry is not tracked.
        found, ref = self.pairer.pair_by_stamp(
            slot, seq, stamp, lockstep=self._lockstep[slot] == 1, reference_timeout=self.reference_timeout
        )
        slot, seq, stamp, odo, cmd, ref = slot[found], seq[found], stamp[found], odo[found], cmd[found], ref[found]
        moved = advance_reference(ReferenceArrays(*ref[:, 1:].T), stamp - ref[:, 0])
        errors = error_posture(moved.x, moved.y, moved.theta, odo[:, 1], odo[:, 2], odo[:, 3])
        values = np.column_stack(
            [odo[:, 1:], cmd, errors.e_x, errors.e_y, errors.e_theta, moved.x, moved.y, moved.theta]
        )
        return Rows(slot, seq, stamp, values)

    def _close(self, slots: np.ndarray, upto: np.ndarray) -> None:
        """Fold the steps of ``slots`` up to ``upto`` into the running sums; they are closed from now on."""
        rows = self._rows(slots, upto)
        self._closed[slots] = np.maximum(self._closed[slots], upto)
        if not len(rows.seq):
            return
        s = rows.slot
        position_error, heading_error, outside = _errors(rows)
        r = len(self._steps)
        self._steps += np.bincount(s, minlength=r)
        self._sum_pe2 += np.bincount(s, weights=position_error**2, minlength=r)
        for j, column in enumerate((5, 6, 4)):  # a, β, ω
            np.maximum.at(self._peaks[:, j], s, np.abs(rows.values[:, column]))
        last = np.r_[s[1:] != s[:-1], True]
        self._final[s[last], 0] = position_error[last]
        self._final[s[last], 1] = heading_error[last]
        self._settle_stamp = last_outside(self._settle_stamp, rows.stamp, outside, robot=s)
        first = np.r_[True, s[1:] != s[:-1]]
        unset = first & np.isnan(self._first_stamp[s])
        self._first_stamp[s[unset]] = rows.stamp[unset]
        if self.trace_rows:
            starts = np.flatnonzero(first)
            for begin, end in zip(starts.tolist(), [*starts[1:].tolist(), len(s)], strict=True):
                block = np.column_stack([rows.stamp[begin:end], rows.values[begin:end]])
                self._traces[int(s[begin])].extend(block)

    def _open_rows(self, slot: int) -> Rows:
        return self._rows(np.array([slot], dtype=np.intp), np.array([_LAST_SEQ], dtype=np.int64))

    # -- answers -------------------------------------------------------------------------------
    def metrics(self, robot_id: str, *, time_origin: float | None) -> TrackingMetrics | None:
        """``run_metrics(robot_run(...))`` of the robot's messages so far: closed sums plus its open steps.

        ``time_origin`` as in ``robot_run`` (None: 0 in lockstep, the first step's stamp in real time).
        """
        slot = self.slots.get(robot_id)
        if slot is None:
            return None
        return self._metrics_of(np.array([slot], dtype=np.intp), time_origin)[0]

    def metrics_all(self, *, time_origin: float | None) -> dict[str, TrackingMetrics | None]:
        """``metrics`` of every robot heard, in one pass over the fleet (the launcher's final table)."""
        found = self._metrics_of(np.arange(len(self.ids), dtype=np.intp), time_origin)
        return dict(zip(self.ids, found, strict=True))

    def _metrics_of(self, slots: np.ndarray, time_origin: float | None) -> list[TrackingMetrics | None]:
        """The metrics of robots ``slots`` (distinct, ascending): closed sums and open steps, vectorised."""
        rows = self._rows(slots, np.full(len(slots), _LAST_SEQ, dtype=np.int64))
        at = np.searchsorted(slots, rows.slot)  # each open row's robot, in slots' order
        n = len(slots)
        position_error, heading_error, outside = _errors(rows)
        opened = np.bincount(at, minlength=n)
        steps = self._steps[slots] + opened
        starts = np.flatnonzero(np.r_[True, at[1:] != at[:-1]]) if len(at) else np.zeros(0, dtype=np.intp)
        open_pe2 = np.zeros(n)
        # Each robot's own np.sum (pairwise, where bincount adds in order): the figures of a robot asked alone
        # before, to the last digit; a few microseconds a robot.
        pe2, bounds, add = position_error**2, [*starts.tolist(), len(at)], np.add.reduce  # np.sum's own sum
        open_pe2[at[starts]] = [add(pe2[a:b]) for a, b in itertools.pairwise(bounds)]
        sum_pe2 = self._sum_pe2[slots] + open_pe2
        peaks = self._peaks[slots].copy()
        for j, column in enumerate((5, 6, 4)):  # a, β, ω
            np.maximum.at(peaks[:, j], at, np.abs(rows.values[:, column]))
        final = self._final[slots].copy()
        last = np.r_[at[1:] != at[:-1], True] if len(at) else np.zeros(0, dtype=bool)  # rows: by robot, then seq
        final[at[last], 0] = position_error[last]
        final[at[last], 1] = heading_error[last]
        settle_stamp = last_outside(self._settle_stamp[slots], rows.stamp, outside, robot=at)
        if time_origin is not None:
            origin = np.full(n, time_origin)
        else:
            first_open = np.full(n, np.nan)
            first_open[at[starts]] = rows.stamp[starts]
            first_stamp = self._first_stamp[slots]
            origin = np.where(np.isnan(first_stamp), first_open, first_stamp)
            origin = np.where(self._lockstep[slots] == 1, 0.0, origin)
        at_end = outside_band(final[:, 0], final[:, 1])  # final: the run's last step
        settle = settle_times(settle_stamp - origin, at_end)
        rms = np.sqrt(sum_pe2 / np.maximum(steps, 1))
        return [
            None if count == 0 else cast(TrackingMetrics, dict(zip(_METRIC_FIELDS, (
                None if np.isnan(s) else s, not np.isnan(s), *f, *p, r, count), strict=True)))
            for count, s, f, p, r in zip(
                steps.tolist(), settle.tolist(), final.tolist(), peaks.tolist(), rms.tolist(), strict=True
            )
        ]  # fmt: skip

    def _origin(self, slot: int, rows: Rows, time_origin: float | None) -> float:
        if time_origin is not None:
            return time_origin
        if self._lockstep[slot] == 1:
            return 0.0
        first = self._first_stamp[slot]
        return float(rows.stamp[0]) if np.isnan(first) and len(rows.stamp) else float(first)

    def columns(self, robot_id: str, *, time_origin: float | None) -> RunColumns:
        """``robot_run``'s columns of the robot: its kept (decimated) closed rows, then its open steps.

        Needs ``trace_rows`` > 0: without it no row is kept, and this raises ValueError.
        """
        if not self.trace_rows:
            raise ValueError("this tally keeps no rows (trace_rows=0): only metrics")
        names = ("t", *TRACE_NAMES)
        slot = self.slots.get(robot_id)
        if slot is None:
            return {name: np.zeros(0) for name in names}
        rows = self._open_rows(slot)
        table = np.concatenate([self._traces[slot].array(), np.column_stack([rows.stamp, rows.values])])
        if not len(table):
            return {name: np.zeros(0) for name in names}
        columns = {"t": table[:, 0] - self._origin(slot, rows, time_origin)}
        columns.update({name: table[:, 1 + j].copy() for j, name in enumerate(TRACE_NAMES)})
        return columns

    def commanded(self) -> set[str]:
        """The robots a command of was ever written (a step slot holds one): read off the rings, nothing
        counted on the way. A command of a step already closed when it came (``late``) is not one."""
        heard = np.flatnonzero((self._cmd_seq[: len(self.ids)] >= 0).any(axis=1))
        return {self.ids[i] for i in heard.tolist()}

    def reporting(self) -> set[str]:
        """The robots an odometry of was heard (a reference alone does not make a robot present)."""
        return {self.ids[i] for i in np.flatnonzero(self._latest_seq[: len(self.ids)] >= 0).tolist()}

    def latest_odometry(self) -> dict[str, tuple[int, FloatArray]]:
        """Each robot's highest odometry seq heard and its stamp, x, y, θ, v, ω."""
        return {
            rid: (int(self._latest_seq[i]), self._latest[i].copy())
            for i, rid in enumerate(self.ids)
            if self._latest_seq[i] >= 0
        }


def _errors(rows: Rows) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """‖(e_x, e_y)‖, |e_θ| and whether outside the tolerance, as ``tracking_metrics`` defines them."""
    position_error = np.hypot(rows.values[:, 7], rows.values[:, 8])
    heading_error = np.abs(rows.values[:, 9])
    return position_error, heading_error, outside_band(position_error, heading_error)


def _pass_of(columns: tuple[np.ndarray, ...], picked: np.ndarray) -> list[np.ndarray]:
    """The rows ``picked`` of each of ``columns``, as a list: a call's ``*`` of a generator builds its tuple
    by growing and shrinking one, past CPython's free list of small tuples, whose tuples then went back to
    that free list on every pass, so that it grew with the run (to 2,000 tuples of each size)."""
    return [column[picked] for column in columns]


def _last_of_each(keys: np.ndarray) -> np.ndarray:
    """Positions of the last occurrence of each distinct key (numpy does not say which of repeated
    fancy-index assignments wins)."""
    reversed_keys = keys[::-1]
    _, first_of_reversed = np.unique(reversed_keys, return_index=True)
    return len(keys) - 1 - first_of_reversed
