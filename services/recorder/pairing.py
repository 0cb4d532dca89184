"""The recorder's pairing of each control step's odometry with its reference, as numpy columns over the fleet.

The rule is ``core.pairing``'s (the controller's): in lockstep odometry k
pairs with reference k, whichever arrives first; in real time with the
robot's newest reference by stamp, when it is at most ``reference_timeout``
older. The reference each robot holds is kept by the fleet's streaming pairer
(``core.pairer.Pairer``, as the controller's); ``PairingTable`` adds what a
recorder needs besides: the odometry waiting for its reference, and in
lockstep the recent steps of each robot, as its reference of step k may come
after the one of step k + 1. It holds every robot's state as arrays indexed by
its place in the fleet, so that a batch of a thousand robots is paired with a
few array operations (``odometry``, ``references``) while a message on a
robot's own key goes through the same state one robot at a time
(``odometry_one``, ``reference_one``): a robot whose odometry comes on its own
keys and whose references come batched is paired as one robot.

The steps paired are kept in ``PairLog`` (in the order they were completed)
until the recorder writes their errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.pairer import Pairer

WINDOW = 256
"""Lockstep steps of a robot remembered for pairing (messages are never this far out of order)."""

POSTURE = 6
"""Columns of a posture row: stamp, x, y, theta, v, omega (the fields of ``ODOMETRY_COLUMNS``)."""

ODOMETRY = 4
"""Columns of an odometry kept for its errors: stamp, x, y, theta."""

Row = tuple[float, float, float, float, float, float]

MAX_SEQ = (1 << 63) - 1
"""The largest ``seq`` paired. The protocol bounds ``seq`` below only; a step numbered beyond int64 (no
fleet counts that far) is recorded, but no errors are derived for it."""


@dataclass(frozen=True, slots=True)
class Pairs:
    """Paired steps as columns: the robot (its place in the fleet), the odometry's seq, its (stamp, x, y, theta),
    its reference's posture row, the receive time and stamp (ns) to log the errors at, whether it came batched."""

    robot: np.ndarray
    seq: np.ndarray
    odometry: np.ndarray
    reference: np.ndarray
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    batched: np.ndarray

    def __len__(self) -> int:
        return len(self.robot)


class PairLog:
    """Steps paired since the recorder last wrote errors, in the order they were completed.

    One robot's pairs are kept as tuples (the per-robot wire makes many, and
    a one-row array each would cost more than the pairing), a batch's as
    arrays; ``take`` joins them, the order kept.
    """

    def __init__(self) -> None:
        self._blocks: list[Pairs] = []
        self._rows: list[tuple[int, int, float, float, float, float, Row, int, int, bool]] = []

    def __bool__(self) -> bool:
        return bool(self._blocks or self._rows)

    def one(self, robot: int, seq: int, odometry: tuple[float, float, float, float], reference: Row,
            receive_ns: int, stamp_ns: int, batched: bool) -> None:  # fmt: skip
        self._rows.append((robot, seq, *odometry, reference, receive_ns, stamp_ns, batched))

    def block(self, pairs: Pairs) -> None:
        if len(pairs):
            self._close_rows()
            self._blocks.append(pairs)

    def _close_rows(self) -> None:
        rows, self._rows = self._rows, []
        if not rows:
            return
        robot, seq, stamp, x, y, theta, reference, receive_ns, stamp_ns, batched = zip(*rows, strict=True)
        self._blocks.append(
            Pairs(
                np.array(robot, dtype=np.intp), np.array(seq, dtype=np.int64),
                np.column_stack((stamp, x, y, theta)).astype(float), np.array(reference, dtype=float),
                np.array(receive_ns, dtype=np.uint64), np.array(stamp_ns, dtype=np.uint64),
                np.array(batched, dtype=bool),
            )
        )  # fmt: skip

    def take(self) -> Pairs | None:
        """Every pair logged, as one ``Pairs``, and the log emptied; None if there is none."""
        self._close_rows()
        blocks, self._blocks = self._blocks, []
        if not blocks:
            return None
        if len(blocks) == 1:
            return blocks[0]
        return Pairs(*(np.concatenate([getattr(b, name) for b in blocks]) for name in Pairs.__slots__))


class PairingTable:
    """Every robot's pairing state; ``log`` collects the steps completed."""

    def __init__(self, robots: int, *, lockstep: bool, reference_timeout: float) -> None:
        self.lockstep = lockstep
        self.reference_timeout = reference_timeout
        self.log = PairLog()
        self.held = Pairer(robots)  # the newest reference of each robot, by stamp
        if lockstep:
            # Step k of robot i in slot k % WINDOW; a slot's seq says whose it is (-1: nobody's).
            self.ring = np.zeros((robots, WINDOW, POSTURE))
            self.ring_seq = np.full((robots, WINDOW), -1, dtype=np.int64)
            self.paired_seq = np.full((robots, WINDOW), -1, dtype=np.int64)
            shape: tuple[int, ...] = (robots, WINDOW)
        else:
            self.last_paired = np.full(robots, -1, dtype=np.int64)
            shape = (robots,)
        # The odometry waiting for its reference (lockstep: per step; real time: the newest one).
        self.waiting = np.zeros((*shape, ODOMETRY))
        self.waiting_seq = np.full(shape, -1, dtype=np.int64)
        self.waiting_receive = np.zeros(shape, dtype=np.uint64)
        self.waiting_stamp_ns = np.zeros(shape, dtype=np.uint64)
        self.waiting_batched = np.zeros(shape, dtype=bool)

    @property
    def reference(self) -> np.ndarray:
        """Each robot's held reference, (robots, 6): stamp, x, y, theta, v, omega."""
        return self.held.held_values

    @property
    def has_reference(self) -> np.ndarray:
        return self.held.has

    # -- one robot (a message on its own key) ------------------------------------------------

    def odometry_one(self, i: int, seq: int, odometry: tuple[float, float, float, float], receive_ns: int,
                     stamp_ns: int, batched: bool) -> None:  # fmt: skip
        if seq > MAX_SEQ:
            return
        if self.lockstep:
            s = seq % WINDOW
            if self.paired_seq[i, s] == seq:
                return  # a resent step: its errors are written already
            if self.ring_seq[i, s] == seq:
                self.log.one(i, seq, odometry, tuple(self.ring[i, s].tolist()), receive_ns, stamp_ns, batched)
                self.paired_seq[i, s] = seq
                return
            at: tuple[int, ...] = (i, s)
        else:
            if seq == self.last_paired[i]:
                return
            if self.held.pair_held_one(i, seq, odometry[0], lockstep=False, reference_timeout=self.reference_timeout):
                self.log.one(i, seq, odometry, tuple(self.reference[i].tolist()), receive_ns, stamp_ns, batched)
                self.last_paired[i] = seq
                self.waiting_seq[i] = -1
                return
            at = (i,)
        self.waiting[at] = odometry
        self.waiting_seq[at] = seq
        self.waiting_receive[at] = receive_ns
        self.waiting_stamp_ns[at] = stamp_ns
        self.waiting_batched[at] = batched

    def reference_one(self, i: int, seq: int, row: Row, receive_ns: int) -> None:
        if seq > MAX_SEQ:
            return
        newest = self.held.reference_one(i, seq, row)
        if self.lockstep:
            s = seq % WINDOW
            self.ring[i, s] = row
            self.ring_seq[i, s] = seq
            if self.waiting_seq[i, s] != seq:
                return
            self.waiting_seq[i, s] = -1
            if self.paired_seq[i, s] == seq:
                return
            self.paired_seq[i, s] = seq
            at: tuple[int, ...] = (i, s)
            paired = seq
        else:
            if not newest:
                return  # older than the one held (seq says nothing across a planner's restart): nothing changes
            waiting = int(self.waiting_seq[i])
            if waiting < 0 or not self.held.pair_held_one(
                i, waiting, float(self.waiting[i, 0]), lockstep=False, reference_timeout=self.reference_timeout
            ):
                return
            self.last_paired[i] = waiting
            self.waiting_seq[i] = -1
            at = (i,)
            paired = waiting
        self.log.one(
            i, paired, tuple(self.waiting[at].tolist()), row, receive_ns,
            int(self.waiting_stamp_ns[at]), bool(self.waiting_batched[at]),
        )  # fmt: skip

    # -- a batch (robots each at most once) --------------------------------------------------

    def odometry(self, idx: np.ndarray, seq: np.ndarray, odometry: np.ndarray, receive_ns: int,
                 stamp_ns: np.ndarray) -> None:  # fmt: skip
        """A batch's odometry: robots ``idx`` (distinct), their ``seq``, (stamp, x, y, theta) rows, stamps in ns."""
        if self.lockstep:
            s = seq % WINDOW
            fresh = self.paired_seq[idx, s] != seq
            found = fresh & (self.ring_seq[idx, s] == seq)
            references = self.ring[idx[found], s[found]]
            self.paired_seq[idx[found], s[found]] = seq[found]
            wait = fresh & ~found
            at: tuple[np.ndarray, ...] = (idx[wait], s[wait])
        else:
            fresh = seq != self.last_paired[idx]
            paired = self.held.pair_held(idx, seq, odometry[:, 0], lockstep=False,
                                         reference_timeout=self.reference_timeout)  # fmt: skip
            found = fresh & paired.found
            references = paired.reference[found]
            self.last_paired[idx[found]] = seq[found]
            self.waiting_seq[idx[found]] = -1
            wait = fresh & ~found
            at = (idx[wait],)
        count = int(found.sum())
        self.log.block(
            Pairs(idx[found], seq[found], odometry[found], references, np.full(count, receive_ns, dtype=np.uint64),
                  stamp_ns[found], np.ones(count, dtype=bool))
        )  # fmt: skip
        self.waiting[at] = odometry[wait]
        self.waiting_seq[at] = seq[wait]
        self.waiting_receive[at] = receive_ns
        self.waiting_stamp_ns[at] = stamp_ns[wait]
        self.waiting_batched[at] = True

    def references(self, idx: np.ndarray, seq: np.ndarray, rows: np.ndarray, receive_ns: int) -> None:
        """A batch's references: robots ``idx`` (distinct), their ``seq`` and posture rows."""
        replacing = self.held.references(idx, seq, rows, distinct=True)
        if self.lockstep:
            s = seq % WINDOW
            self.ring[idx, s] = rows
            self.ring_seq[idx, s] = seq
            waited = self.waiting_seq[idx, s] == seq
            self.waiting_seq[idx[waited], s[waited]] = -1
            done = waited & (self.paired_seq[idx, s] != seq)
            at: tuple[np.ndarray, ...] = (idx[done], s[done])
            self.paired_seq[at] = seq[done]
            completing = rows[done]
            paired_seq = seq[done]
        else:
            waiting = replacing & (self.waiting_seq[idx] >= 0)  # few robots wait: only those are paired again
            w = np.flatnonzero(waiting)
            done = w[self.held.pair_held(idx[w], seq[w], self.waiting[idx[w], 0], lockstep=False,
                                         reference_timeout=self.reference_timeout).found]  # fmt: skip
            at = (idx[done],)
            paired_seq = self.waiting_seq[at]
            self.last_paired[at] = paired_seq
            self.waiting_seq[at] = -1
            completing = rows[done]
        count = len(paired_seq)
        if count:
            self.log.block(
                Pairs(at[0], paired_seq, self.waiting[at], completing, np.full(count, receive_ns, dtype=np.uint64),
                      self.waiting_stamp_ns[at], self.waiting_batched[at].copy())
            )  # fmt: skip
