"""Measured discs (docs/traffic.md, *Measured discs*): the traffic rule checked against where the robots are.

The clock's shared sections (``core.traffic``) keep the references apart; a robot off its reference (large
initial errors, an external or ROS 2 robot that ignores it, a fault) is not where its reference is. So at
every search the clock also takes each robot's latest measured posture (its odometry) and grows its disc by
the way it may still cover before it can be at rest (and each reference's disc likewise, with u = |v_ref|
and no age: a robot behind its reference is driven on to it):

    reach_i = radius_i + margin/2 + u_i² / a_max,i + u_i · (age_i + check_every · dt),
    u_i = max(|v_measured,i|, |v_ref,i|)                                                          (T4)

u²/a_max is the braking distance at half the box (a hold brakes the reference at the bound of T2, and the
robot follows it), twice the robot's own u²/(2 a_max); the last term covers the age of the measurement (at
most ``STALE_S``) and the periods until the next search. Two robots whose grown discs overlap,
|p_i − p_k| < reach_i + reach_k, are a *measured conflict* (so are a robot's reference disc and another
robot's measured disc; two references are the shared sections' concern), and one of them gives way
(``give_way``, T5):

1. a pair already in conflict at the previous search keeps its order;
2. else a robot the shared sections already hold back (it waits for someone) gives way to one they do not;
3. else the robot whose motion closes the gap faster gives way: its closing speed is
   c_i = v_i (cos θ_i, sin θ_i) · (p_k − p_i) / |p_k − p_i| (the robot ahead, or one driving away, goes first);
4. closing speeds within ``CLOSING_TIE`` m/s: the higher id gives way.

The robot that gives way is held: its stop point is now (its rate falls at the bound of T2 down to exactly
0, and its reference rests where it is) until no grown disc overlaps its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ON_REFERENCE = 0.5
"""A robot within this share of the margin of its reference (margin/2) is *on its reference* (T6): the shared
sections keep two references radius + radius + margin apart, so two such robots' discs cannot touch, and the
measured check leaves the pair to them (it would hold them back for braking distances they never need)."""
CLOSING_TIE = 1e-3
"""m/s: two closing speeds closer than this are a tie (decided by id)."""
STALE_S = 1.0
"""s: odometry older than this counts as this old in T4 (a robot that stopped reporting has braked: the
robot-sim and the ROS 2 adapter brake a robot whose commands stop), so its disc stops growing."""
MEASURED_SLOTS = 4
"""Searches whose exact odometry is kept (lockstep: the robots of several robot-sims need not be in step)."""


def grown_reach(
    radius: np.ndarray, margin: float, speed: np.ndarray, a_max: np.ndarray, lead: np.ndarray
) -> np.ndarray:
    """Each robot's measured disc grown by its braking at half the box and by ``lead`` s of motion (T4)."""
    return np.asarray(radius + 0.5 * margin + speed * speed / a_max + speed * lead)


def give_way(
    i: np.ndarray, k: np.ndarray, *, x: np.ndarray, y: np.ndarray, theta: np.ndarray, v: np.ndarray,
    robot: np.ndarray, waiting: np.ndarray, rank: np.ndarray, before: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """For each conflicting pair of points (i, k), of robots ``robot[i]`` and ``robot[k]``: True where i's robot
    gives way to k's (T5). ``waiting`` (True for robots the shared sections hold) and ``rank`` are per robot;
    ``before`` holds the previous search's (waiter · n + leader) keys of robots, sorted."""
    n = len(rank)
    ri, rk = robot[i], robot[k]
    dx, dy = x[k] - x[i], y[k] - y[i]
    gap = np.hypot(dx, dy)
    safe = np.where(gap > 0.0, gap, 1.0)  # two centres at one point: any direction will do
    ux, uy = np.where(gap > 0.0, dx / safe, 1.0), np.where(gap > 0.0, dy / safe, 0.0)
    closing_i = v[i] * (np.cos(theta[i]) * ux + np.sin(theta[i]) * uy)
    closing_k = -v[k] * (np.cos(theta[k]) * ux + np.sin(theta[k]) * uy)
    by_motion = np.where(np.abs(closing_i - closing_k) <= CLOSING_TIE, rank[ri] > rank[rk], closing_i > closing_k)
    by_wait = np.where(waiting[ri] != waiting[rk], waiting[ri], by_motion)
    i_before = _member(before, ri * n + rk)
    k_before = _member(before, rk * n + ri)
    return np.asarray(np.where(i_before, True, np.where(k_before, False, by_wait)))


def _member(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), dtype=bool)
    at = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return np.asarray(sorted_keys[at] == keys)


@dataclass
class Measured:
    """Every robot's odometry as the guard sees it: the newest (``latest``), and the exact one of the
    period before each of the last ``MEASURED_SLOTS`` searches (``slots``, what makes lockstep and
    ``simulate --fleet`` take the same numbers). Columns: x, y, θ, v, time on the clock's axis (s)."""

    latest: np.ndarray
    latest_seq: np.ndarray
    slots: np.ndarray
    slot_seq: np.ndarray

    @classmethod
    def empty(cls, n: int) -> Measured:
        return cls(np.zeros((5, n)), np.full(n, -1, dtype=np.int64), np.zeros((MEASURED_SLOTS, 5, n)),
                   np.full((MEASURED_SLOTS, n), -1, dtype=np.int64))  # fmt: skip

    def observe(self, rows: np.ndarray, seq: np.ndarray, values: np.ndarray, check_every: int) -> None:
        """Odometry of robots ``rows``: (5, M) ``values`` (x, y, θ, v, t) numbered ``seq``."""
        seq = np.asarray(seq, dtype=np.int64)
        order = np.argsort(seq, kind="stable")  # of one robot's several, the newest is written last
        rows, seq, values = rows[order], seq[order], values[:, order]
        newer = seq >= self.latest_seq[rows]
        self.latest[:, rows[newer]] = values[:, newer]
        self.latest_seq[rows[newer]] = seq[newer]
        exact = seq % check_every == check_every - 1  # the period before a search
        slot = (seq[exact] // check_every) % MEASURED_SLOTS
        self.slots[slot, :, rows[exact]] = values[:, exact].T
        self.slot_seq[slot, rows[exact]] = seq[exact]

    def at_search(self, k: int, check_every: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The odometry the search of step k takes: each robot's of step k − 1 where it is in, else its
        newest; whether that was exact; whether the robot was measured at all."""
        wanted = k - 1
        slot = (wanted // check_every) % MEASURED_SLOTS
        exact = (self.slot_seq[slot] == wanted) & (wanted >= 0)
        values = np.where(exact, self.slots[slot], self.latest)
        return values, exact, exact | (self.latest_seq >= 0)

    def complete(self, k: int, check_every: int, rows: np.ndarray) -> bool:
        """Whether every robot of ``rows`` has its odometry of step k − 1 in (lockstep waits for it)."""
        wanted = k - 1
        return bool(np.all(self.slot_seq[(wanted // check_every) % MEASURED_SLOTS, rows] == wanted))
