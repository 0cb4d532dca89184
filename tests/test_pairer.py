"""The streaming pairer (``core.pairer``) pairs as ``run_record``, the slow reference, does.

``run_record.robot_run_columns`` rebuilds a run from every message at once;
``Pairer`` is fed the same messages column by column, in random batches
that interleave the robots (a robot may come more than once in a batch),
and must choose the same reference for every odometry: the same rows of the
run and the same reference, bit for bit. Real time with stamps out of order,
repeated stamps, gaps longer than ``reference_timeout`` and odometry before
the first reference; lockstep with repeated steps (the last received counts)
and missing ones. Then the pairer driven as the controller does
(``pair_held`` when odometry arrives, a robot with no reference yet waiting
for its first), on traffic as a fleet sends it: again ``run_record``'s pairs.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zentrack.services.core.pairer import Pairer
from zentrack.services.core.reference_path import ReferenceArrays, advance_reference
from zentrack.services.core.run_record import Columns, robot_run_columns

EPOCH = 1.7e9
DT = 0.02
TIMEOUT = 0.1  # five periods: the gaps drawn below are longer than it as often as not
ROBOTS = 3

PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _posture(rng: np.random.Generator, n: int, stamps: np.ndarray) -> np.ndarray:
    """(n, 6) rows: the stamps, then x, y, θ, v, ω drawn at random (every reference told apart)."""
    return np.column_stack([stamps, rng.uniform(-5, 5, (n, 3)), rng.uniform(-1, 1, (n, 2))])


def _streams(seed: int, clock: str) -> tuple[dict[int, Columns], dict[int, Columns]]:
    """Per robot, its references and odometry as ``robot_run_columns`` takes them, in the order received."""
    rng = np.random.default_rng(seed)
    references, odometry = {}, {}
    for robot in range(ROBOTS):
        steps = int(rng.integers(1, 40))
        if clock == "real-time":
            # References on a coarse grid (equal stamps occur), some left out for stretches (gaps beyond the
            # timeout), shuffled locally (out of order); the odometry on its own grid, some before any reference.
            count = int(rng.integers(0, 30))
            grid = np.sort(rng.integers(0, 2 * steps, count))
            grid = grid[rng.permutation(count)] if rng.random() < 0.5 else grid
            r_stamp = EPOCH + DT * grid
            o_stamp = EPOCH + DT * np.sort(rng.integers(-3, 2 * steps + 10, steps)) + rng.uniform(0, DT, steps)
            r_seq = grid.astype(np.int64) % 17  # a restarted planner counts again: seq orders nothing
        else:
            count = int(rng.integers(0, 2 * steps))
            r_seq = rng.integers(0, steps, count).astype(np.int64)  # repeats and missing steps
            r_stamp = DT * r_seq
            o_stamp = DT * np.arange(steps)
        o_seq = np.arange(steps, dtype=np.int64)
        r_values = _posture(rng, len(r_seq), r_stamp)
        references[robot] = {"seq": r_seq, **{f: r_values[:, j] for j, f in enumerate(FIELDS)}}
        odometry[robot] = {"seq": o_seq, **{f: c for f, c in zip(FIELDS, _posture(rng, steps, o_stamp).T, strict=True)}}
    return references, odometry


FIELDS = ("stamp", "x", "y", "theta", "v", "omega")


def _rows(columns: Columns) -> np.ndarray:
    return np.column_stack([columns[f] for f in FIELDS]) if len(columns["seq"]) else np.zeros((0, 6))


def _interleaved(streams: dict[int, Columns], rng: np.random.Generator) -> list[tuple[np.ndarray, ...]]:
    """Every robot's messages merged in a random interleaving (each robot's own order kept), in batches of
    random sizes: (rows, seq, values) columns as a batch decoder gives them."""
    owners = np.concatenate([np.full(len(c["seq"]), r, dtype=np.intp) for r, c in streams.items()])
    owners = owners[rng.permutation(len(owners))]
    taken = dict.fromkeys(streams, 0)
    index = []
    for r in owners.tolist():
        index.append((r, taken[r]))
        taken[r] += 1
    batches, start = [], 0
    while start < len(index):
        size = int(rng.integers(1, 8))
        chunk = index[start : start + size]
        start += size
        rows = np.array([r for r, _ in chunk], dtype=np.intp)
        seq = np.array([streams[r]["seq"][k] for r, k in chunk], dtype=np.int64)
        values = np.array([_rows(streams[r])[k] for r, k in chunk]).reshape(len(chunk), 6)
        batches.append((rows, seq, values))
    return batches


def _want(references: Columns, odometry: Columns, clock: str) -> dict[int, tuple[float, float, float]]:
    """run_record's reference (x, y, θ brought to the odometry's stamp) of each odometry seq paired."""
    commands = {"seq": odometry["seq"], "linear_accel": np.zeros(len(odometry["seq"])),
                "angular_accel": np.zeros(len(odometry["seq"]))}  # fmt: skip
    run = robot_run_columns(odometry, references, commands, clock=clock, reference_timeout=TIMEOUT, time_origin=0.0)
    seq_of = {float(s): int(q) for s, q in zip(odometry["stamp"], odometry["seq"], strict=True)}
    return {
        seq_of[float(t)]: (x, y, th)
        for t, x, y, th in zip(run["t"].tolist(), run["x_ref"].tolist(), run["y_ref"].tolist(),
                               run["theta_ref"].tolist(), strict=True)
    }  # fmt: skip


def _got(pairer: Pairer, rows: np.ndarray, seq: np.ndarray, stamp: np.ndarray, found: np.ndarray,
         reference: np.ndarray) -> dict[tuple[int, int], tuple[float, float, float]]:  # fmt: skip
    moved = advance_reference(ReferenceArrays(*reference[found, 1:].T), stamp[found] - reference[found, 0])
    return {
        (int(r), int(q)): (x, y, th)
        for r, q, x, y, th in zip(rows[found], seq[found], moved.x.tolist(), moved.y.tolist(), moved.theta.tolist(),
                                  strict=True)
    }  # fmt: skip


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.sampled_from(["real-time", "lockstep"]), st.sampled_from([128, 8]))
def test_pairing_by_stamp_equals_run_record_on_random_interleavings(seed: int, clock: str, window: int) -> None:
    """All of the references fed in a random interleaving, then every odometry asked in random batches."""
    references, odometry = _streams(seed, clock)
    rng = np.random.default_rng(seed + 1)
    pairer = Pairer(ROBOTS, window=window)
    if window < 128:
        # A small window evicts. The pairing is exact for an odometry stamped after every evicted reference
        # (the newest of them is kept), which a tally makes sure of by pairing its steps before: here each
        # robot's references come in stamp order, and only the odometry after the evicted ones is asked.
        for robot, c in references.items():
            order = np.argsort(c["stamp"], kind="stable")
            for f in c:
                c[f] = c[f][order]
            evicted = c["stamp"][: max(len(order) - window, 0)]
            after = odometry[robot]["stamp"] >= (evicted.max() if len(evicted) else -np.inf)
            odometry[robot] = {f: column[after] for f, column in odometry[robot].items()}
    for rows, seq, values in _interleaved(references, rng):
        pairer.references(rows, seq, values)
    got: dict[tuple[int, int], tuple[float, float, float]] = {}
    for rows, seq, values in _interleaved(odometry, rng):
        stamp = values[:, 0]
        found, reference = pairer.pair_by_stamp(
            rows, seq, stamp, lockstep=clock == "lockstep", reference_timeout=TIMEOUT
        )
        got.update(_got(pairer, rows, seq, stamp, found, reference))
    want = {(r, q): p for r in range(ROBOTS) for q, p in _want(references[r], odometry[r], clock).items()}
    assert got == want


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.sampled_from(["real-time", "lockstep"]))
def test_the_held_reference_is_the_newest_by_stamp_received(seed: int, clock: str) -> None:
    """``held`` after any interleaving: per robot the reference of the largest stamp, the last received of
    equal stamps; ``references`` says which replaced the one held before."""
    references, _ = _streams(seed, clock)
    rng = np.random.default_rng(seed + 2)
    pairer = Pairer(ROBOTS)
    newest: dict[int, np.ndarray] = {}
    for rows, seq, values in _interleaved(references, rng):
        before = {r: v[0] for r, v in newest.items()}
        replaced = pairer.references(rows, seq, values)
        assert replaced.tolist() == [
            int(r) not in before or v[0] >= before[int(r)] for r, v in zip(rows, values, strict=True)
        ]
        for r, v in zip(rows.tolist(), values, strict=True):
            if r not in newest or v[0] >= newest[r][0]:
                newest[r] = v
    has, held, _ = pairer.held(np.arange(ROBOTS))
    assert has.tolist() == [r in newest for r in range(ROBOTS)]
    for r, v in newest.items():
        np.testing.assert_array_equal(held[r], v)


def _fleet_traffic(seed: int, clock: str) -> list[tuple[str, int, int, float]]:
    """(kind, robot, seq, stamp) in the order a fleet's controller receives them: the reference of step k
    half a period before the step (real time; lockstep: before or after the odometry, either may win the
    race), some lost for longer than the timeout, some sent twice, a planner restarted (seq from 0 again)."""
    rng = np.random.default_rng(seed)
    traffic = []
    restart = int(rng.integers(10, 40))
    for k in range(45):
        step: list[tuple[str, int, int, float]] = []
        for robot in range(ROBOTS):
            stamp = (EPOCH if clock == "real-time" else 0.0) + k * DT
            lost = clock == "real-time" and k > 0 and 20 <= k < 20 + 8 * robot  # robot 0 never, robot 2 long
            if not lost and not (clock == "lockstep" and rng.random() < 0.1 and k > 0):
                seq = k - restart if clock == "real-time" and k >= restart else k
                copies = 2 if rng.random() < 0.1 else 1
                step.extend([("reference", robot, seq, stamp)] * copies)
            odometry = ("odometry", robot, k, stamp + (rng.uniform(0.0, 0.004) if clock == "real-time" else 0.0))
            if clock == "lockstep" and rng.random() < 0.5:
                step.insert(0, odometry)
            else:
                step.append(odometry)
        traffic.extend(step)
    return traffic


@settings(PROPERTY, max_examples=20)  # a message at a time, as the controller gets them: the slow one here
@given(st.integers(0, 2**32 - 1), st.sampled_from(["real-time", "lockstep"]))
def test_the_controllers_pairing_equals_run_record_on_fleet_traffic(seed: int, clock: str) -> None:
    """The controller's receive path, on the pairer: references in; each odometry paired when it comes with
    the held reference (same step / fresh enough), or waiting while its robot has no reference of the step
    (lockstep) or none at all (real time) and paired as the reference comes; a stale one brakes."""
    traffic = _fleet_traffic(seed, clock)
    rng = np.random.default_rng(seed)
    lockstep = clock == "lockstep"
    pairer = Pairer(ROBOTS)
    waiting: dict[int, tuple[int, float]] = {}
    got: dict[tuple[int, int], tuple[float, float, float]] = {}
    values_of: dict[tuple[int, int, float], np.ndarray] = {}

    def answer(robots: list[int], seqs: list[int], stamps: list[float]) -> None:
        rows, seq, stamp = np.array(robots, dtype=np.intp), np.array(seqs, dtype=np.int64), np.array(stamps)
        found, reference = pairer.pair_held(rows, seq, stamp, lockstep=lockstep, reference_timeout=TIMEOUT)
        got.update(_got(pairer, rows, seq, stamp, found, reference))
        has = pairer.held(rows)[0]
        for r, q, s, f, h in zip(robots, seqs, stamps, found.tolist(), has.tolist(), strict=True):
            if not f and (lockstep or not h):  # not braked: waits for its reference
                waiting[r] = (q, s)

    for kind, robot, seq, stamp in traffic:
        if kind == "reference":
            key = (robot, seq, stamp)
            values_of.setdefault(key, _posture(rng, 1, np.array([stamp]))[0])
            pairer.references(np.array([robot]), np.array([seq]), values_of[key][None, :])
            if robot in waiting:
                q, s = waiting.pop(robot)
                answer([robot], [q], [s])
        else:
            waiting.pop(robot, None)  # a newer odometry replaces the one waiting (the controller's newest)
            answer([robot], [seq], [stamp])
    for robot in range(ROBOTS):
        mine = [m for m in traffic if m[1] == robot]
        refs = [m for m in mine if m[0] == "reference"]
        odos = [m for m in mine if m[0] == "odometry"]
        r_values = np.array([values_of[(robot, q, s)] for _, _, q, s in refs]).reshape(len(refs), 6)
        references = {"seq": np.array([q for _, _, q, _ in refs], dtype=np.int64),
                      **{f: r_values[:, j] for j, f in enumerate(FIELDS)}}  # fmt: skip
        o_values = np.column_stack([[s for *_, s in odos], np.zeros((len(odos), 5))])
        odometry = {"seq": np.array([q for _, _, q, _ in odos], dtype=np.int64),
                    **{f: o_values[:, j] for j, f in enumerate(FIELDS)}}  # fmt: skip
        want = _want(references, odometry, clock)
        assert {q: p for (r, q), p in got.items() if r == robot} == want, robot


def test_pairing_by_stamp_needs_a_window() -> None:
    pairer = Pairer(1)
    try:
        pairer.pair_by_stamp(np.array([0]), np.array([0]), np.array([EPOCH]), lockstep=False, reference_timeout=1.0)
    except ValueError as exc:
        assert "window" in str(exc)
    else:
        raise AssertionError("pair_by_stamp without a window")


def test_growing_keeps_what_is_held() -> None:
    pairer = Pairer(1, window=4)
    pairer.references(np.array([0]), np.array([3]), np.array([[EPOCH, 1, 2, 3, 4, 5]], dtype=float))
    pairer.grow(10)
    has, held, seq = pairer.held(np.arange(10))
    assert has.tolist() == [True] + [False] * 9 and held[0].tolist() == [EPOCH, 1, 2, 3, 4, 5] and seq[0] == 3
    found, reference = pairer.pair_by_stamp(np.array([0]), np.array([9]), np.array([EPOCH + 0.05]), lockstep=False,
                                            reference_timeout=0.1)  # fmt: skip
    assert found.tolist() == [True] and reference[0].tolist() == [EPOCH, 1, 2, 3, 4, 5]
