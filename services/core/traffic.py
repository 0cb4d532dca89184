"""Shared space: every robot keeps its path and is slowed along it, so that no two discs meet.

Path–velocity decomposition (Kant & Zucker, 1986): robot i's reference is its path q_i(s) at a path
time s_i that advances at a rate r_i ∈ [0, 1] per period,

    s_i(k+1) = s_i(k) + r_i(k) dt,   p_ref = q_i(s_i),   v_ref = v_i(s_i) r_i,   ω_ref = ω_i(s_i) r_i.   (T1)

With r ≡ 1 this is the path itself, bit for bit (s_i(k) = k dt − lag_i, and lag_i stays 0.0). Every
period's step of the reference's velocities stays within half the box, the path's own steps included:

    |v_i(s') r' − v_ref(k)| ≤ ½ a_max dt,   |ω_i(s') r' − ω_ref(k)| ≤ ½ β_max dt,                (T2)

an interval of r' for each (``rate_interval``); since the path itself steps by at most that much
(docs/controller.md), r' = r is always in it. Braking from r to rest at the largest step the box
leaves, ρ = min(½ a_max dt / max|v|, ½ β_max dt / max|ω|) per period, covers the path time

    covered(r) ≤ dt · (r (r + ρ) / (2ρ) + ρ/8)                                                    (T3)

so a robot that must stop by path time s_stop runs at most the r with covered(r) = s_stop − s_i.

Shared sections (critical sections, Pecora et al., coordination_oru): each robot's path is sampled
ahead over ``horizon`` s of path time; two robots' samples closer than the sum of their reaches (radius
+ margin/2 + half the sample spacing) are a shared section, found through a grid of cells
(``shared_sections``). Who goes first (``precedence``): a robot that cannot stop before the section any
more (it is inside, or its braking covers the way to it) goes first; of two such robots, or of two
free ones, the one inside, else the one nearer the section (in path time); a tie, the lower id. The
other stops before its first sample in the section and goes on when the section is gone from its
samples. Two robots each inside the other's section (head-on on one line), and every cycle of waits,
are deadlocks: held at rest, reported. Every search also checks the robots' measured discs
(``core.traffic_guard``, T4, T5): the robot that gives way to another's is held at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...schemas.config import ControllerParams
from ...schemas.errors import ConfigError
from ...schemas.fleet import FleetConfig
from ...schemas.traffic import TrafficConfig
from .paths import RobotPaths
from .reference_path import ReferenceArrays
from .simulation import initial_state
from .traffic_guard import ON_REFERENCE, STALE_S, Measured, give_way, grown_reach

SAMPLE_S = 0.25
"""s of path time between two samples of a robot's path ahead (25 cm at 1 m/s)."""
STEP_TOLERANCE = 1e-9
"""Relative slack of the half-box interval (T2), for the rounding of its division."""
_HALF_NEIGHBOURS = ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1))


def sample_times(path_time: np.ndarray, *, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """(J, N) path times of every robot's samples ahead, on a grid of SAMPLE_S from the one at or before
    its path time; and each robot's first grid index."""
    count = max(2, math.ceil(horizon / SAMPLE_S) + 1)
    first = np.floor(path_time / SAMPLE_S)
    return (first[None, :] + np.arange(count, dtype=np.float64)[:, None]) * SAMPLE_S, first


@dataclass(frozen=True)
class Sections:
    """The robot pairs (first < second) whose samples come within reach, and each one's first and last
    sample index in the shared section (the last: where it leaves it, what a display draws to)."""

    first: np.ndarray
    second: np.ndarray
    entry_first: np.ndarray
    entry_second: np.ndarray
    exit_first: np.ndarray
    exit_second: np.ndarray


def shared_sections(x: np.ndarray, y: np.ndarray, reach: np.ndarray) -> Sections:
    """The shared sections of robots whose samples are (J, N) ``x``, ``y``: sample j of robot i and sample
    l of robot k are in one when |p_ij − p_kl| < reach_i + reach_k.

    Spatially indexed, no loop over robots: the samples go into square cells of side 2 max(reach); each
    robot's samples in a cell are one record (its first and last index there); records of two robots in
    neighbouring cells are the candidates, and only their samples are measured.
    """
    samples, robots = x.shape
    empty = np.zeros(0, dtype=np.intp)
    if robots < 2:
        return Sections(empty, empty, empty, empty, empty, empty)
    cell = 2.0 * float(np.max(reach))
    # Points in robot-major order, keyed by (cell, robot, index) in one integer: one sort groups them.
    cx, cy = np.floor(x.T / cell).astype(np.int64).ravel(), np.floor(y.T / cell).astype(np.int64).ravel()
    cx -= cx.min() - 1  # a border of empty cells: the neighbours of every cell have keys ≥ 0
    cy -= cy.min() - 1
    rows = int(cy.max()) + 2
    key = (cx * rows + cy) * (robots * samples) + np.arange(robots * samples, dtype=np.int64)
    key.sort()
    point = key % (robots * samples)
    cell_of, robot, index = key // (robots * samples), point // samples, point % samples
    starts = np.flatnonzero(np.r_[True, (cell_of[1:] != cell_of[:-1]) | (robot[1:] != robot[:-1])])
    ends = np.r_[starts[1:], len(key)] - 1
    rec_key, rec_robot, rec_lo, rec_hi = cell_of[starts], robot[starts], index[starts], index[ends]
    cell_starts = np.flatnonzero(np.r_[True, rec_key[1:] != rec_key[:-1]])
    cell_key = rec_key[cell_starts]
    cell_count = np.diff(np.r_[cell_starts, len(rec_key)])
    a_parts, b_parts = [], []
    # Half the neighbourhood (the cell itself and four of its eight neighbours) meets every pair of
    # neighbouring cells once; within a cell, each pair of records once.
    for dx, dy in _HALF_NEIGHBOURS:
        wanted = rec_key + dx * rows + dy
        at = np.minimum(np.searchsorted(cell_key, wanted), len(cell_key) - 1)
        hit = np.flatnonzero(cell_key[at] == wanted)
        count = cell_count[at[hit]]
        a = np.repeat(hit, count)
        b = np.repeat(cell_starts[at[hit]], count) + _ranks(count)
        keep = rec_robot[a] < rec_robot[b] if dx == dy == 0 else rec_robot[a] != rec_robot[b]
        a, b = a[keep], b[keep]
        swap = rec_robot[a] > rec_robot[b]  # each pair as (lower robot, higher robot)
        a_parts.append(np.where(swap, b, a))
        b_parts.append(np.where(swap, a, b))
    a, b = np.concatenate(a_parts), np.concatenate(b_parts)
    if len(a) == 0:
        return Sections(empty, empty, empty, empty, empty, empty)
    width_a, width_b = rec_hi[a] - rec_lo[a] + 1, rec_hi[b] - rec_lo[b] + 1
    count = width_a * width_b
    pair = np.repeat(np.arange(len(a)), count)
    local = _ranks(count)
    ja = rec_lo[a][pair] + local // width_b[pair]
    jb = rec_lo[b][pair] + local % width_b[pair]
    ia, ib = rec_robot[a][pair], rec_robot[b][pair]
    reach_sum = reach[ia] + reach[ib]
    close = (x[ja, ia] - x[jb, ib]) ** 2 + (y[ja, ia] - y[jb, ib]) ** 2 < reach_sum * reach_sum
    if not np.any(close):
        return Sections(empty, empty, empty, empty, empty, empty)
    ia, ib, ja, jb = ia[close], ib[close], ja[close], jb[close]
    pair_key = ia * robots + ib
    unique, inverse = np.unique(pair_key, return_inverse=True)
    entry_a = np.full(len(unique), samples, dtype=np.int64)
    entry_b = np.full(len(unique), samples, dtype=np.int64)
    np.minimum.at(entry_a, inverse, ja)
    np.minimum.at(entry_b, inverse, jb)
    exit_a, exit_b = np.zeros(len(unique), dtype=np.int64), np.zeros(len(unique), dtype=np.int64)
    np.maximum.at(exit_a, inverse, ja)
    np.maximum.at(exit_b, inverse, jb)
    return Sections(unique // robots, unique % robots, entry_a, entry_b, exit_a, exit_b)


def _ranks(count: np.ndarray) -> np.ndarray:
    """0 … count[i] − 1 for each i, concatenated."""
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(np.cumsum(count) - count, count)
    return np.asarray(np.arange(total, dtype=np.int64) - offsets)


def covered(rate: np.ndarray, brake: np.ndarray, dt: float) -> np.ndarray:
    """Path time run from rate r to rest at ρ = ``brake`` per period, this period included (T3): the
    periods' sum dt Σ_j (r − jρ)⁺ is at most dt (r (r + ρ) / (2ρ) + ρ/8)."""
    return np.asarray(dt * (rate * (rate + brake) / (2.0 * brake) + 0.125 * brake))


def allowed_rate(room: np.ndarray, brake: np.ndarray, dt: float) -> np.ndarray:
    """The largest rate r ≤ 1 whose braking (T3) covers at most ``room`` s of path time: the positive
    root of r² + ρ r − 2ρ (room/dt − ρ/8) = 0 (0 when there is no room)."""
    room = np.maximum(room / dt - 0.125 * brake, 0.0)
    root = 0.5 * (-brake + np.sqrt(brake * brake + 8.0 * brake * room))
    return np.asarray(np.minimum(root, 1.0))


def rate_interval(
    v_path: np.ndarray, omega_path: np.ndarray, v_ref: np.ndarray, omega_ref: np.ndarray,
    accel_step: np.ndarray, turn_step: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The rates r' ∈ [0, 1] that keep the reference's velocity steps within half the box (T2)."""
    lo, hi = np.zeros_like(v_path), np.ones_like(v_path)
    for path, ref, step in ((v_path, v_ref, accel_step), (omega_path, omega_ref, turn_step)):
        slack = step * (1.0 + STEP_TOLERANCE)
        moving = path != 0.0
        safe = np.where(moving, path, 1.0)
        a, b = (ref - slack) / safe, (ref + slack) / safe
        lo = np.where(moving, np.maximum(lo, np.minimum(a, b)), lo)
        hi = np.where(moving, np.minimum(hi, np.maximum(a, b)), hi)
    return lo, hi


@dataclass(frozen=True)
class Yields:
    """Per robot: the path time it must stop by (inf: free), the robot it waits for (−1: none), and
    whether it is in a deadlock; the fleet's deadlocks (each a list of rows). ``section_from`` and
    ``section_to``: the path times on a waiting robot's own path where the section it waits for begins
    and ends (nan: it waits for none), what the planner publishes for a display."""

    stop_at: np.ndarray
    waits_for: np.ndarray
    deadlocked: np.ndarray
    deadlocks: list[list[int]]
    section_from: np.ndarray
    section_to: np.ndarray

    @classmethod
    def free(cls, n: int) -> Yields:
        """No robot waits."""
        nan = np.full(n, np.nan)
        return cls(np.full(n, np.inf), np.full(n, -1, dtype=np.intp), np.zeros(n, dtype=bool), [], nan, nan.copy())


def precedence(
    sections: Sections, *, first_index: np.ndarray, path_time: np.ndarray, rate: np.ndarray,
    brake: np.ndarray, rank: np.ndarray, dt: float,
) -> Yields:  # fmt: skip
    """Who goes first through each shared section, and where the other stops (the module's rule)."""
    n = len(path_time)
    free = Yields.free(n)
    stop_at, waits_for, deadlocked = free.stop_at, free.waits_for, free.deadlocked
    if len(sections.first) == 0:
        return free
    i, k = sections.first, sections.second

    def stop_of(rows: np.ndarray, entry: np.ndarray) -> np.ndarray:
        return np.asarray((first_index[rows] + entry - 1) * SAMPLE_S)  # the last sample before the section

    stop_i, stop_k = stop_of(i, sections.entry_first), stop_of(k, sections.entry_second)
    room_i, room_k = stop_i - path_time[i], stop_k - path_time[k]
    # Held: inside, or its braking runs past the section's first sample (a robot braking for its stop
    # point runs up to it, one sample short of the section: not held). Two robots inside each other's
    # section can neither go first: a deadlock. Two held but not both inside: the nearer goes, the
    # other brakes as hard as its box allows.
    inside_i, inside_k = sections.entry_first == 0, sections.entry_second == 0
    held_i = inside_i | (covered(rate[i], brake[i], dt) > room_i + SAMPLE_S)
    held_k = inside_k | (covered(rate[k], brake[k], dt) > room_k + SAMPLE_S)
    both = inside_i & inside_k
    nearer = (room_i < room_k) | ((room_i == room_k) & (rank[i] < rank[k]))
    i_first = np.where(held_i != held_k, held_i, np.where(inside_i != inside_k, inside_i, nearer))
    # Each pair's waits: the second waits for the first; a deadlocked pair waits both ways, held at once.
    first_waiter, first_leader = np.where(i_first, k, i), np.where(i_first, i, k)
    waiter = np.concatenate([first_waiter, first_leader[both]])
    leader = np.concatenate([first_leader, first_waiter[both]])
    stop = np.where(both, -np.inf, np.where(i_first, stop_k, stop_i))
    stop = np.concatenate([stop, np.full(int(both.sum()), -np.inf)])
    # Each wait's section on the waiter's own path (its first and last sample in it), for a display.
    entry_waiter = np.where(i_first, sections.entry_second, sections.entry_first)
    entry_leader = np.where(i_first, sections.entry_first, sections.entry_second)
    exit_waiter = np.where(i_first, sections.exit_second, sections.exit_first)
    exit_leader = np.where(i_first, sections.exit_first, sections.exit_second)
    entry = np.concatenate([entry_waiter, entry_leader[both]])
    leave = np.concatenate([exit_waiter, exit_leader[both]])
    order = np.lexsort((leader, stop, waiter))
    waiter, leader, stop, entry, leave = waiter[order], leader[order], stop[order], entry[order], leave[order]
    firsts = np.flatnonzero(np.r_[True, waiter[1:] != waiter[:-1]])
    stop_at[waiter[firsts]] = stop[firsts]
    waits_for[waiter[firsts]] = leader[firsts]
    free.section_from[waiter[firsts]] = (first_index[waiter[firsts]] + entry[firsts]) * SAMPLE_S
    free.section_to[waiter[firsts]] = (first_index[waiter[firsts]] + leave[firsts]) * SAMPLE_S
    cycles = waiting_cycles(waiter, leader, n)
    for members in cycles:
        deadlocked[members] = True
        stop_at[members] = -np.inf
    return Yields(stop_at, waits_for, deadlocked, cycles, free.section_from, free.section_to)


def waiting_cycles(waiter: np.ndarray, leader: np.ndarray, n: int) -> list[list[int]]:
    """The deadlocks of a wait-for graph (edges waiter → leader): robots no wait can end for, found by
    peeling, vectorised, every robot that waits for none (it will move) and every robot none waits for
    (nothing ahead of it stops); what is left lies on cycles. Returned as groups of rows, each sorted."""
    if len(waiter) == 0:
        return []
    alive = np.ones(n, dtype=bool)
    while True:
        live = alive[waiter] & alive[leader]
        out_degree = np.bincount(waiter[live], minlength=n)
        in_degree = np.bincount(leader[live], minlength=n)
        gone = alive & ((out_degree == 0) | (in_degree == 0))
        if not gone.any():
            break
        alive &= ~gone
    if not alive.any():
        return []
    # Group what is left by the edges among it (few robots: a small union-find).
    parent = {int(r): int(r) for r in np.flatnonzero(alive)}

    def root(r: int) -> int:
        while parent[r] != r:
            parent[r] = parent[parent[r]]
            r = parent[r]
        return r

    live = alive[waiter] & alive[leader]
    for a, b in zip(waiter[live].tolist(), leader[live].tolist(), strict=True):
        parent[root(a)] = root(b)
    groups: dict[int, list[int]] = {}
    for r in sorted(parent):
        groups.setdefault(root(r), []).append(r)
    return sorted(groups.values())


GUARD_LOG_ELEMENTS = 1 << 20
"""(waiter, leader) holds of measured conflicts kept by search step (16 MiB at most): a replay of the clock
takes them again instead of the odometry of then, which is gone; a replay older than they reach holds none."""


HISTORY_ELEMENTS = 1 << 18
"""(step, robot) references kept (14 MiB of columns): a lockstep answer for a step older than they reach
replays the clock from step 0 (the same numbers again)."""


class TrafficClock:
    """Every robot's path time and rate (T1), step by step: a function of the paths and of the odometry of
    the period before each search (``observe``, the measured discs T4, T5), so the planner, a shard of it
    and ``zentrack simulate --fleet`` compute the same numbers."""

    def __init__(
        self, paths: RobotPaths, *, radius: Sequence[float], a_max: Sequence[float], beta_max: Sequence[float],
        dt: float, rank: Sequence[int], config: TrafficConfig,
    ) -> None:  # fmt: skip
        self.paths, self.dt, self.config = paths, dt, config
        n = len(paths)
        self.radius = np.asarray(radius, dtype=np.float64)
        self.a_max = np.asarray(a_max, dtype=np.float64)
        self.accel_step = 0.5 * self.a_max * dt
        self.turn_step = 0.5 * np.asarray(beta_max, dtype=np.float64) * dt
        self.rank = np.asarray(rank, dtype=np.int64)
        self.history = int(np.clip(HISTORY_ELEMENTS // max(n, 1), 64, 1024))
        self._kept = np.zeros((7, self.history, n))  # per step: x, y, θ, v, ω (scaled, T1), path time, rate
        self.measured = Measured.empty(n)
        self._guard_log: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._guard_logged = 0
        self._guard_to = -1  # the latest step whose measured conflicts were computed (not replayed)
        self.reset()

    def reset(self) -> None:
        n = len(self.radius)
        self.k = -1
        self.lag = np.zeros(n)
        self.rate = np.ones(n)
        self.v_ref, self.omega_ref = np.zeros(n), np.zeros(n)
        self.brake = np.ones(n)
        self.yields = Yields.free(n)
        self.waited_steps = np.zeros(n, dtype=np.int64)
        self.guard_waits_for = np.full(n, -1, dtype=np.intp)  # T5: the robot each one gives way to
        self.guard_leads = np.full(n, -1, dtype=np.intp)  # … and one robot giving way to each
        self._guard_keys = np.zeros(0, dtype=np.int64)

    def observe(self, rows: np.ndarray, seq: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray,
                v: np.ndarray, t: np.ndarray) -> None:  # fmt: skip
        """Odometry of robots ``rows`` (numbered ``seq``, measured at ``t`` s on the clock's axis: seq × dt
        in lockstep) for the measured discs (T4)."""
        values = np.stack([np.asarray(c, dtype=np.float64) for c in (x, y, theta, v, t)])
        self.measured.observe(np.asarray(rows, dtype=np.intp), seq, values, self.config.check_every)

    def measured_complete(self, k: int, rows: np.ndarray) -> bool:
        """Whether the search of step k would take the odometry of step k − 1 for every robot of ``rows``
        (true at once for a step without a search, or one not yet due)."""
        ce = self.config.check_every
        if k % ce or k < 1 or k <= self._guard_to:
            return True
        return self.measured.complete(k, ce, rows)

    def path_time(self, k: int) -> np.ndarray:
        return k * self.dt - self.lag

    def advance(self) -> None:
        """Step k → k + 1: its path times (T1), its search for shared sections when due, its rates."""
        self.k += 1
        k = self.k
        s = self.path_time(k)
        ref = self.paths.at(s)
        if k % self.config.check_every == 0:
            self.yields = self._guarded(k, self._search(s), ref)
        if k == 0:
            rate = np.ones_like(s)
        else:
            wanted = allowed_rate(self.yields.stop_at - s, self.brake, self.dt)
            lo, hi = rate_interval(ref.v, ref.omega, self.v_ref, self.omega_ref, self.accel_step, self.turn_step)
            rate = np.where(lo <= hi, np.clip(wanted, lo, hi), self.rate)
            rate = np.where(wanted >= self.rate, np.where(self.rate == 1.0, 1.0, rate), rate)
        self.rate = rate
        self.v_ref, self.omega_ref = ref.v * rate, ref.omega * rate
        self.waited_steps += rate < 1.0
        kept = self._kept[:, k % self.history]
        kept[0], kept[1], kept[2], kept[3], kept[4], kept[5], kept[6] = (
            ref.x, ref.y, ref.theta, self.v_ref, self.omega_ref, s, rate
        )  # fmt: skip
        self.lag = np.where(rate == 1.0, self.lag, self.lag + (1.0 - rate) * self.dt)

    def _search(self, s: np.ndarray) -> Yields:
        times, first = sample_times(s, horizon=self.config.horizon)
        ahead = self.paths.at(times)
        top_v = np.max(np.abs(ahead.v), axis=0)
        top_omega = np.max(np.abs(ahead.omega), axis=0)
        with np.errstate(divide="ignore"):
            brake = np.minimum(self.accel_step / top_v, self.turn_step / top_omega)
        self.brake = np.clip(brake, 1e-6, 1.0)
        reach = self.radius + 0.5 * self.config.margin + 0.5 * top_v * SAMPLE_S
        sections = shared_sections(ahead.x, ahead.y, reach)
        return precedence(sections, first_index=first.astype(np.int64), path_time=s, rate=self.rate,
                          brake=self.brake, rank=self.rank, dt=self.dt)  # fmt: skip

    def _guarded(self, k: int, yields: Yields, ref: ReferenceArrays) -> Yields:
        """``yields`` with the holds of measured conflicts (T4, T5) added: each robot that gives way stops
        now; a cycle of waits through them is a deadlock."""
        n = len(self.radius)
        if k in self._guard_log:
            waiter, leader = self._guard_log[k]
        elif k <= self._guard_to:
            waiter = leader = np.zeros(0, dtype=np.intp)  # a replay older than the log: no odometry of then
        else:
            waiter, leader = self._conflicts(k, yields, ref)
            self._guard_to = k
            if len(waiter):
                self._log(k, waiter, leader)
        self._guard_keys = np.sort(waiter.astype(np.int64) * n + leader)
        self.guard_waits_for = np.full(n, -1, dtype=np.intp)
        self.guard_leads = np.full(n, -1, dtype=np.intp)
        if len(waiter) == 0:
            return yields
        self.guard_waits_for[waiter] = leader  # of several leaders, one is named
        self.guard_leads[leader] = waiter
        stop_at, waits_for = yields.stop_at.copy(), yields.waits_for.copy()
        stop_at[waiter] = -np.inf
        waits_for[waiter] = leader
        before = np.flatnonzero(yields.waits_for >= 0)
        cycles = waiting_cycles(np.concatenate([before, waiter]), np.concatenate([yields.waits_for[before], leader]), n)
        deadlocked = yields.deadlocked.copy()
        groups = {tuple(g) for g in yields.deadlocks}
        for members in cycles:
            deadlocked[members] = True
            stop_at[members] = -np.inf
            groups.add(tuple(members))
        # A robot held for a measured disc waits for no section on its path: none is drawn for it.
        section_from, section_to = yields.section_from.copy(), yields.section_to.copy()
        section_from[waiter] = section_to[waiter] = np.nan
        return Yields(stop_at, waits_for, deadlocked, [list(g) for g in sorted(groups)], section_from, section_to)

    def _conflicts(self, k: int, yields: Yields, ref: ReferenceArrays) -> tuple[np.ndarray, np.ndarray]:
        """(waiter, leader) of each measured conflict at the search of step k (T4, T5): between two robots'
        measured discs, or one's reference disc (``ref``, step k's) and the other's measured disc."""
        empty = np.zeros(0, dtype=np.intp)
        ce, dt, n = self.config.check_every, self.dt, len(self.radius)
        values, exact, known = self.measured.at_search(k, ce)
        rows = np.flatnonzero(known)
        if len(rows) == 0 or n < 2:
            return empty, empty
        x, y, theta, v, t = (column[rows] for column in values)
        margin = self.config.margin
        on_reference = self._on_reference(k, rows, exact[rows], x, y)
        speed = np.maximum(np.abs(v), np.abs(self.v_ref[rows]))
        lead = np.clip(k * dt - t, 0.0, STALE_S) + ce * dt
        measured_reach = grown_reach(self.radius[rows], margin, speed, self.a_max[rows], lead)
        ref_speed = np.abs(self.v_ref)
        ref_reach = grown_reach(self.radius, margin, ref_speed, self.a_max, np.full(n, ce * dt))
        # A reference disc inside its robot's measured disc adds nothing (u ≥ |v_ref|, so the measured one is
        # at least as large): only the others, and those of robots not measured, are points of their own.
        inside = np.zeros(n, dtype=bool)
        inside[rows] = np.hypot(ref.x[rows] - x, ref.y[rows] - y) <= measured_reach - ref_reach[rows]
        refs = np.flatnonzero(~inside)
        # Points: the measured robots, then the references that count (moving at the rate's v_ref).
        robot = np.concatenate([rows, refs])
        is_ref = np.r_[np.zeros(len(rows), dtype=bool), np.ones(len(refs), dtype=bool)]
        reach = np.r_[measured_reach, ref_reach[refs]]
        px, py = np.r_[x, ref.x[refs]], np.r_[y, ref.y[refs]]
        pairs = shared_sections(px[None, :], py[None, :], reach)
        p, q = pairs.first, pairs.second
        # Two points that are each a reference, or a robot on its reference, are the shared sections' concern
        # (T6): their references are kept radius + radius + margin apart, so their centres radius + radius.
        covered = np.r_[on_reference, np.ones(len(refs), dtype=bool)]
        keep = (robot[p] != robot[q]) & ~(covered[p] & covered[q])
        if not keep.any():
            return empty, empty
        p, q = p[keep], q[keep]
        p_gives = give_way(p, q, x=px, y=py, theta=np.r_[theta, ref.theta[refs]], v=np.r_[v, self.v_ref[refs]],
                           robot=robot, waiting=yields.waits_for >= 0, rank=self.rank,
                           before=self._guard_keys)  # fmt: skip
        waiter, leader = np.where(p_gives, robot[p], robot[q]), np.where(p_gives, robot[q], robot[p])
        # One order per pair of robots: that of its measured discs if they meet, else of its first pair.
        low, high = np.minimum(waiter, leader), np.maximum(waiter, leader)
        order = np.lexsort((is_ref[p] | is_ref[q], low * n + high))
        pair_key = (low * n + high)[order]
        first = order[np.r_[True, pair_key[1:] != pair_key[:-1]]]
        return waiter[first], leader[first]

    def _on_reference(self, k: int, rows: np.ndarray, exact: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Which robots of ``rows`` were within margin/2 of their reference at step k − 1 (T6), judged on the
        exact odometry of that step (the same in lockstep and ``simulate --fleet``); False without it."""
        step = k - 1
        if step < 0 or step <= self.k - self.history or step > self.k:
            return np.zeros(len(rows), dtype=bool)
        kept = self._kept[:, step % self.history]
        off = np.hypot(kept[0][rows] - x, kept[1][rows] - y)
        return np.asarray(exact & (off <= ON_REFERENCE * self.config.margin))

    def _log(self, k: int, waiter: np.ndarray, leader: np.ndarray) -> None:
        self._guard_log[k] = (waiter, leader)
        self._guard_logged += len(waiter)
        while self._guard_logged > GUARD_LOG_ELEMENTS:  # the oldest go first (a dict keeps its order)
            oldest = next(iter(self._guard_log))
            self._guard_logged -= len(self._guard_log.pop(oldest)[0])

    def _kept_at(self, k: int) -> np.ndarray:
        """Step k's kept columns (x, y, θ, v, ω, path time, rate of every robot), advancing (or replaying)
        the clock to it."""
        if k <= self.k - self.history:
            self.reset()  # older than the history: the same numbers again from step 0
        while self.k < k:
            self.advance()
        return self._kept[:, k % self.history]

    def scale_at(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's (path time, rate) of step k."""
        kept = self._kept_at(k)
        return kept[5].copy(), kept[6].copy()

    def reference_of(self, row: int, k: int) -> tuple[float, tuple[float, float, float, float, float]]:
        """Robot ``row``'s path time at step k and its reference then (x, y, θ, v, ω, as published)."""
        kept = self._kept_at(k)[:, row].tolist()
        return kept[5], (kept[0], kept[1], kept[2], kept[3], kept[4])

    def references(self, steps: np.ndarray, rows: np.ndarray) -> ReferenceArrays:
        """The references of robots ``rows`` at steps ``steps`` (equal lengths): their paths at their path
        times, with v and ω scaled by their rates (T1). Each step's are computed once, for every robot."""
        steps = np.asarray(steps, dtype=np.int64)
        out = np.empty((5, len(rows)))
        for step in np.unique(steps).tolist():
            here = steps == step
            out[:, here] = self._kept_at(int(step))[:5, rows[here]]
        return ReferenceArrays(*out)

    def earliest_path_time(self) -> float:
        """The earliest path time any robot may still be asked for (what missions must be kept for)."""
        return float(np.min(self.path_time(max(self.k, 0)))) if len(self.lag) else 0.0


def fleet_clock(fleet: FleetConfig, paths: RobotPaths, params: Sequence[ControllerParams]) -> TrafficClock | None:
    """The traffic clock of ``fleet``'s robots (``paths``, ``params`` in its order), None when its
    ``[traffic]`` is off or it has one robot (its references are then the paths' own, bit for bit)."""
    if not fleet.traffic.on or len(fleet.robots) < 2:
        return None
    ids = [s.id for s in fleet.robots]
    rank = np.argsort(np.argsort(np.array(ids, dtype=object)))  # ties go to the lower id
    return TrafficClock(
        paths, radius=[s.robot_radius for s in fleet.robots], a_max=[p.a_max for p in params],
        beta_max=[p.beta_max for p in params], dt=fleet.controller.dt, rank=rank.tolist(), config=fleet.traffic,
    )  # fmt: skip


def refuse_overlapping_starts(fleet: FleetConfig) -> None:
    """A ``ConfigError`` naming two simulated robots whose discs overlap where they start (at their
    initial errors to their paths), when ``[traffic]`` is on. External and ROS 2 robots start wherever
    they are: not known here."""
    if not fleet.traffic.on or len(fleet.robots) < 2:
        return
    rows = np.array([i for i, s in enumerate(fleet.robots) if s.simulated], dtype=np.intp)
    if len(rows) < 2:
        return
    start = initial_state([fleet.robots[i] for i in rows])
    radius = np.array([fleet.robots[i].robot_radius for i in rows])
    found = shared_sections(start.x[None, :], start.y[None, :], radius)
    if len(found.first):
        a, b = int(rows[found.first[0]]), int(rows[found.second[0]])
        gap = math.hypot(*(float(c[found.first[0]] - c[found.second[0]]) for c in (start.x, start.y)))
        first, second = fleet.robots[a], fleet.robots[b]
        raise ConfigError(
            f"robots {first.id!r} and {second.id!r} start overlapping: centres {gap:.3g} m apart, closer than "
            f"their radii {first.robot_radius:g} + {second.robot_radius:g} m; move one, or set [traffic] "
            'mode = "off"'
        )
