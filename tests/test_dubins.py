"""core/dubins.py: the shortest forward path of bounded curvature between two poses."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zentrack.services.core.dubins import Pose, drive, shortest_path

coordinate = st.floats(-20.0, 20.0)
heading = st.floats(-math.pi, math.pi)
radius = st.floats(0.2, 6.0)


@settings(max_examples=400, deadline=None)
@given(coordinate, coordinate, heading, coordinate, coordinate, heading, radius)
def test_the_path_ends_at_the_goal_with_its_heading(
    x0: float, y0: float, t0: float, x1: float, y1: float, t1: float, r: float
) -> None:
    start, goal = Pose(x0, y0, t0), Pose(x1, y1, t1)
    word, pieces = shortest_path(start, goal, r)
    end = drive(start, pieces)
    assert math.hypot(end.x - goal.x, end.y - goal.y) <= 1e-5 * max(1.0, r)
    assert abs(math.remainder(end.theta - goal.theta, math.tau)) <= 1e-5
    assert len(word) == 3 and set(word) <= {"L", "R", "S"}
    # No turn is tighter than the radius, and no path is shorter than the straight line.
    assert all(k == 0.0 or abs(abs(k) - 1.0 / r) < 1e-12 for _, k in pieces)
    # (A goal within the closure tolerance, 1e-6 R, is the start itself: no path.)
    assert sum(length for length, _ in pieces) >= math.hypot(x1 - x0, y1 - y0) - 1e-6 * r


@settings(max_examples=200, deadline=None)
@given(coordinate, coordinate, heading, coordinate, coordinate, heading, radius)
def test_the_mirror_image_of_a_path_is_as_long(
    x0: float, y0: float, t0: float, x1: float, y1: float, t1: float, r: float
) -> None:
    """Reflected in the x axis, the problem has the reflected answer: its length is the same (a wrong
    word's formula would break the symmetry)."""
    _, pieces = shortest_path(Pose(x0, y0, t0), Pose(x1, y1, t1), r)
    _, mirrored = shortest_path(Pose(x0, -y0, -t0), Pose(x1, -y1, -t1), r)
    assert sum(p[0] for p in pieces) == pytest.approx(sum(p[0] for p in mirrored), rel=1e-9, abs=1e-9)


def test_known_paths() -> None:
    """Straight ahead is one line; the same pose is no path; a goal right behind, facing back, is a turn of
    half a circle either side of a line, or three arcs (RLR, LRL) when it is close."""
    assert shortest_path(Pose(0, 0, 0), Pose(10, 0, 0), 2.0) == ("LSL", [(10.0, 0.0)])
    assert shortest_path(Pose(1, 2, 0.3), Pose(1, 2, 0.3), 2.0)[1] == []
    word, pieces = shortest_path(Pose(0, 0, 0), Pose(0, 4, math.pi), 2.0)  # a U-turn of diameter 2R
    assert [k for _, k in pieces] == [0.5] and pieces[0][0] == pytest.approx(math.pi * 2.0)
    word, pieces = shortest_path(Pose(0, 0, 0), Pose(-1, 0, math.pi), 2.0)
    assert word in ("RLR", "LRL") and len(pieces) == 3


def test_a_word_asked_for_is_kept_where_it_arrives() -> None:
    """A planner that moves its goal by small amounts keeps its first word, not a mirror image of it."""
    start, goal = Pose(0, 0, 0), Pose(-1, 0, math.pi)
    first, _ = shortest_path(start, goal, 2.0)
    other = "LRL" if first == "RLR" else "RLR"
    assert shortest_path(start, goal, 2.0, other)[0] == other
    assert shortest_path(Pose(0, 0, 0), Pose(10, 0, 0), 2.0, "RLR")[0] == "LSL"  # RLR has no path there


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_a_radius_must_be_positive_and_finite(bad: float) -> None:
    with pytest.raises(ValueError, match="radius"):
        shortest_path(Pose(0, 0, 0), Pose(1, 1, 0), bad)
