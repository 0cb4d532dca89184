"""The one pairing rule (``core.pairing``): which reference goes with an odometry.

The array functions and their scalar twins agree; ``replaces`` orders
references by stamp, not by seq (a restarted planner counts seq from 0
again); ``usable`` is one-sided; ``held_at``, the rule of a run rebuilt from
its streams, is ``replaces`` folded over the references stamped at or before
each odometry.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from zentrack.services.core.pairing import held_at, replaces, replaces_one, same_step, usable, usable_one

STAMPS = st.floats(min_value=1.7e9, max_value=1.7e9 + 100.0, allow_nan=False)
TIMEOUTS = st.floats(min_value=0.01, max_value=5.0, allow_nan=False)


def test_the_newest_reference_is_the_latest_stamp_whatever_its_seq() -> None:
    """A planner restarted with another epoch: seq 0 after seq 500, stamped later, is the newest."""
    held_seq, held_stamp = 500, 1.7e9 + 10.0
    restarted_seq, restarted_stamp = 0, 1.7e9 + 10.02
    assert restarted_seq < held_seq and replaces_one(restarted_stamp, held_stamp)
    assert not replaces_one(held_stamp - 0.02, held_stamp)  # an older one, even with a higher seq
    assert replaces_one(held_stamp, held_stamp)  # equal stamps: the later message
    assert replaces_one(held_stamp - 100.0, None)  # nothing held yet: anything is the newest


def test_freshness_is_one_sided_and_follows_the_timeout() -> None:
    odometry = 1.7e9 + 5.0
    assert usable_one(odometry, odometry - 0.25, 0.25)  # exactly the timeout old (binary-exact): still usable
    assert not usable_one(odometry, odometry - 0.3, 0.25)
    assert usable_one(odometry, odometry - 0.3, 0.5)
    assert usable_one(odometry, odometry + 3.0, 0.25)  # stamped after the odometry: advanced back along its arc


def test_lockstep_pairs_the_same_step_only() -> None:
    np.testing.assert_array_equal(same_step(np.array([3, 4, 5]), np.array([3, 5, 5])), [True, False, True])


@given(st.lists(st.tuples(STAMPS, STAMPS, st.booleans(), TIMEOUTS), min_size=1, max_size=30))
def test_array_functions_equal_their_scalar_twins(rows: list[tuple[float, float, bool, float]]) -> None:
    stamp, other, held, timeout = (np.array(column) for column in zip(*rows, strict=True))
    replaced = replaces(stamp, other, held)
    assert replaced.tolist() == [replaces_one(s, o if h else None) for s, o, h, _ in rows]
    for t in {float(t) for t in timeout}:
        assert usable(stamp, other, t).tolist() == [usable_one(s, o, t) for s, o, _, _ in rows]


def _held_by_folding(references: list[float], odometry: float) -> int:
    """What a robot holds at ``odometry``: ``replaces_one`` over the references stamped at or before it, in the
    order received, or over the earliest-stamped ones when none is; -1 when there is no reference."""
    if not references:
        return -1
    known = [i for i, s in enumerate(references) if s <= odometry]
    if not known:
        earliest = min(references)
        known = [i for i, s in enumerate(references) if s == earliest]
    held: int | None = None
    for i in known:
        if replaces_one(references[i], None if held is None else references[held]):
            held = i
    assert held is not None
    return held


# Stamps on a coarse grid, so that equal stamps (a resent step) occur.
GRID = st.integers(min_value=0, max_value=20).map(lambda k: 1.7e9 + 0.02 * k)


@given(st.lists(GRID, max_size=25), st.lists(GRID, min_size=1, max_size=25))
def test_held_at_is_replaces_folded_over_what_was_published_before(
    references: list[float], odometry: list[float]
) -> None:
    held = held_at(np.array(references), np.array(odometry))
    assert held.tolist() == [_held_by_folding(references, o) for o in odometry]


def test_held_at_after_a_planner_restart_takes_the_new_references() -> None:
    """Old planner's seq 500.. then the new one's seq 0..: the stamps say which is held, never the seqs."""
    references = [1.7e9 + 0.02 * k for k in range(10)] + [1.7e9 + 0.2 + 0.02 * k for k in range(10)]
    odometry = np.array([1.7e9 + 0.19, 1.7e9 + 0.21, 1.7e9 + 0.5])
    assert held_at(np.array(references), odometry).tolist() == [9, 10, 19]
    assert held_at(np.array([]), odometry).tolist() == [-1, -1, -1]
