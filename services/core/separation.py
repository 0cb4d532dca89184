"""How close robots came to each other: each robot's closest approach to any other (``min_separation_m``).

The robots' centres at one instant, searched through ``traffic.shared_sections``'
grid (no loop over robots): only pairs closer than ``SEPARATION_REACH_M`` are
measured, so a robot that never came that close to another has no figure.
The launcher keeps it from the odometry as it arrives (``fleet.run_tally``),
``zentrack log report`` from a recording's odometry step by step.
"""

from __future__ import annotations

import numpy as np

from .traffic import shared_sections

SEPARATION_REACH_M = 10.0
"""m: robots closer than this are measured; the figure is for robots that share space, and the search stays
local (cells of this size)."""


def note_closest(closest: np.ndarray, rows: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    """Lower ``closest[rows]`` to each robot's distance to its nearest other robot at (``x``, ``y``) (one
    instant, one entry per row), where that is within ``SEPARATION_REACH_M``."""
    if len(rows) < 2:
        return
    pairs = shared_sections(x[None, :], y[None, :], np.full(len(rows), SEPARATION_REACH_M / 2))
    if not len(pairs.first):
        return
    gap = np.hypot(x[pairs.first] - x[pairs.second], y[pairs.first] - y[pairs.second])
    np.minimum.at(closest, rows[pairs.first], gap)
    np.minimum.at(closest, rows[pairs.second], gap)


def closest_approaches(steps: list[np.ndarray], x: list[np.ndarray], y: list[np.ndarray]) -> np.ndarray:
    """Each robot's closest approach over a run: robot i at ``steps[i]`` (control step numbers) was at
    (``x[i]``, ``y[i]``); robots are compared at the steps they share. inf: never within reach."""
    n = len(steps)
    closest = np.full(n, np.inf)
    if n < 2:
        return closest
    robot = np.concatenate([np.full(len(s), i, dtype=np.intp) for i, s in enumerate(steps)])
    step = np.concatenate(steps).astype(np.int64)
    px, py = np.concatenate(x), np.concatenate(y)
    order = np.lexsort((robot, step))
    robot, step, px, py = robot[order], step[order], px[order], py[order]
    bounds = np.flatnonzero(np.r_[True, step[1:] != step[:-1], True])
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        if b - a > 1:
            note_closest(closest, robot[a:b], px[a:b], py[a:b])
    return closest
