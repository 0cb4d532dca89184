"""The fleet-wide lookup of piecewise references (core/segment_table.py) against the robot-by-robot one.

``RobotPaths.at`` looks every robot up in one ``SegmentTable``; ``RobotPaths._overlaid`` asks each robot's
layers in turn with ``Segments.at``, the slow reference. Over routes (a closed loop among them), idle
robots, plain arcs and missions given, replaced, queued and forgotten, they give the same numbers, bit
for bit, at scalar times, one time per robot, grids of times, and any subset of robots.
"""

from __future__ import annotations

import numpy as np
import pytest

from zentrack.schemas.config import ControllerParams, RobotSpec, RouteSegment
from zentrack.schemas.missions import Goto, Stop, Waypoints
from zentrack.services.core import segment_table
from zentrack.services.core.mission_plan import State, plan_mission
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.reference_path import ReferenceArrays, ReferencePaths, posture_at

PARAMS = ControllerParams()
LOOP = [RouteSegment(line=8.0), *[RouteSegment(arc=90.0, radius=4.0), RouteSegment(line=8.0)] * 3,
        RouteSegment(arc=90.0, radius=4.0)]  # fmt: skip


def fleet() -> list[RobotSpec]:
    specs = []
    for i in range(24):
        kind = ("line", "circle", "idle", "route", "loop")[i % 5]
        extra: dict[str, object] = {}
        if kind == "route":
            extra = {"route": [RouteSegment(line=8.0), RouteSegment(arc=90.0, radius=4.0), RouteSegment(line=8.0)]}
        elif kind == "loop":
            kind, extra = "route", {"route": LOOP, "loop": True}
        specs.append(RobotSpec(id=f"r{i}", path=kind, x0=float(i), y0=float(-i), **extra))  # type: ignore[arg-type]
    return specs


def one_by_one(paths: RobotPaths, t: np.ndarray, rows: np.ndarray) -> ReferenceArrays:
    reference = posture_at(ReferencePaths(*(column[rows] for column in paths.arcs)), t)
    return paths._overlaid(reference, t, rows)


def assert_same(paths: RobotPaths, rng: np.random.Generator) -> None:
    n = len(paths)
    every = np.arange(n)
    some = rng.choice(n, 10)  # repeats too
    for t, rows in ((np.array(3.7), every), (rng.uniform(-5, 200, n), every), (rng.uniform(0, 200, (9, n)), every),
                    (rng.uniform(0, 200, 10), some)):  # fmt: skip
        fast, slow = paths.at(t, rows), one_by_one(paths, t, rows)
        for name in ReferenceArrays._fields:
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)


def test_the_table_gives_what_each_robot_gives_alone_as_missions_come_and_go() -> None:
    rng = np.random.default_rng(11)
    paths = RobotPaths(fleet(), PARAMS)
    assert_same(paths, rng)
    for k in range(45):
        row, t0 = int(rng.integers(len(paths))), float(rng.uniform(0, 120))
        mission = (Goto(x=float(rng.uniform(-5, 5)), y=float(rng.uniform(-5, 5)), theta=1.0), Stop(),
                   Waypoints(points=[(1.0, 2.0), (3.0, -1.0)]))[k % 3]  # fmt: skip
        paths.assign(row, plan_mission(mission, State(*paths.state(row, t0)), t0, PARAMS, 0.6).segments)
        if k % 6 == 0:
            assert_same(paths, rng)
        if k % 15 == 14:
            paths.forget_before(60.0)
            assert_same(paths, rng)
    assert_same(paths, rng)


def test_arcs_no_robot_uses_any_more_are_dropped(monkeypatch: pytest.MonkeyPatch) -> None:
    """A robot given a mission over and over: the table keeps about what its current mission needs (the
    threshold lowered, so that a few dozen missions cross it)."""
    monkeypatch.setattr(segment_table, "COMPACT_AT", 5_000)
    paths = RobotPaths([RobotSpec(id=f"r{i}", path="idle") for i in range(10)], PARAMS)
    given = 0
    for k in range(60):
        t0 = 2.0 * k
        plan = plan_mission(Goto(x=float(k % 5), y=1.0, theta=0.0), State(*paths.state(0, t0)), t0, PARAMS, 0.6)
        paths.assign(0, plan.segments)
        given += len(plan.segments.t0)
        paths.forget_before(t0)
        paths.at(t0)  # every robot: the table's lookup, not the few-robot one
    live = sum(len(s.t0) for s in paths.missions[0])
    assert given > 4 * 5_000 and paths.table.size <= max(2 * live, 5_000) + live
