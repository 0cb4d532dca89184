"""The comparison's scenario sets: robots on reference paths with initial errors.

* ``paper``: the paper's section 4 cases, a line and a circle (ω_t = 0.1 rad/s,
  radius 10 m), e(0) = (0, 1 m, 0.523 rad), v(0) = 1 m/s. The Xu–Yang law runs
  them with A = 1 and A = 5 (section 5); A is the shunting decay of eq. 14 and
  has no counterpart in the baselines, which run each path once.
* ``random``: large initial errors, |e_x|, |e_y| ≤ 5 m, |e_θ| ≤ π, v(0) ∈ [0, 1] m/s,
  half on lines, half on circles with |ω_t| ∈ [0.05, 0.1] rad/s, either way round,
  at random headings.
* ``tight``: the same errors on tight circles, |ω_t| ∈ [0.1, 0.3] rad/s (radius
  3.3-10 m at v_t = 1 m/s).
* ``routes``: the paper's initial errors on three routes (``core.route``): a
  warehouse route (straights joined by a left quarter turn and a right U-turn,
  then a stop), a square loop with rounded corners, and a slalom of arcs
  turning either way (every join ramped).
* a fleet file's robots (``fleet_set``).

Random sets are drawn from ``numpy.random.default_rng((seed, set))``: the
evaluation seed and the training seed of the gain search (``TRAINING_SEED``)
give different robots.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ....schemas.config import PathKind, RobotSpec, RouteSegment
from ....schemas.fleet import FleetConfig
from ....schemas.robot_model import RobotModel

TRAINING_SEED = 1
EVALUATION_SEED = 2026
SET_NAMES = ("paper", "random", "tight", "routes")
MAX_POSITION_ERROR_M = 5.0
PAPER_PATHS: tuple[PathKind, ...] = ("line", "circle")
PAPER_A = (1.0, 5.0)


class ScenarioSet(NamedTuple):
    name: str
    specs: tuple[RobotSpec, ...]
    models: tuple[RobotModel | None, ...] = ()  # a fleet file's [robots.model], one per robot (or none)

    def robot_models(self) -> list[RobotModel | None]:
        """Each robot's own model (None: the comparison's, if any)."""
        return list(self.models) if self.models else [None] * len(self.specs)


def paper_sets() -> list[ScenarioSet]:
    """One set per paper path, one robot each (the defaults of ``RobotSpec`` are the paper's errors)."""
    return [
        ScenarioSet(f"paper-{path}", (RobotSpec(id=path, path=path, omega_ref=0.1 if path == "circle" else None),))
        for path in PAPER_PATHS
    ]


def random_set(name: str, robots: int, seed: int, *, tight: bool) -> ScenarioSet:
    """``robots`` robots with large random initial errors (module docstring)."""
    if robots < 1:
        raise ValueError(f"a scenario set needs at least 1 robot, got {robots}")
    rng = np.random.default_rng((seed, SET_NAMES.index("tight" if tight else "random")))
    ex, ey = rng.uniform(-MAX_POSITION_ERROR_M, MAX_POSITION_ERROR_M, (2, robots))
    etheta = rng.uniform(-np.pi, np.pi, robots)
    v0 = rng.uniform(0.0, 1.0, robots)
    theta0 = rng.uniform(-np.pi, np.pi, robots)
    turn = rng.uniform(0.1, 0.3, robots) if tight else rng.uniform(0.05, 0.1, robots)
    turn *= rng.choice((-1.0, 1.0), robots)
    line = np.zeros(robots, dtype=bool) if tight else rng.random(robots) < 0.5
    width = len(str(robots - 1))
    specs = tuple(
        RobotSpec(
            id=f"{name}-{i:0{width}d}",
            path="line" if line[i] else "circle",
            theta0=float(theta0[i]),
            omega_ref=None if line[i] else float(turn[i]),
            ex0=float(ex[i]),
            ey0=float(ey[i]),
            etheta0=float(etheta[i]),
            v0=float(v0[i]),
        )
        for i in range(robots)
    )
    return ScenarioSet(name, specs)


ROUTES = {
    "warehouse": ((10.0, None, None), (None, 90.0, 3.0), (5.0, None, None), (None, -180.0, 2.0), (10.0, None, None)),
    "square": ((4.0, None, None), (None, 90.0, 2.0)) * 4,
    "slalom": ((3.0, None, None), (None, 60.0, 4.0), (None, -120.0, 4.0), (None, 120.0, 4.0), (None, -60.0, 4.0),
               (6.0, None, None)),
}  # fmt: skip
"""(line m, arc degrees, radius m) of each piece."""


def routes_set() -> ScenarioSet:
    """One robot per route of ``ROUTES``, at the paper's initial errors (``RobotSpec``'s defaults)."""
    specs = tuple(
        RobotSpec(
            id=name, path="route", y0=30.0 * i, loop=name == "square",
            route=tuple(RouteSegment(line=line, arc=arc, radius=radius) for line, arc, radius in pieces),
        )
        for i, (name, pieces) in enumerate(ROUTES.items())
    )  # fmt: skip
    return ScenarioSet("routes", specs)


def evaluation_sets(names: Sequence[str], robots: int, seed: int) -> list[ScenarioSet]:
    """The sets ``names`` (of ``SET_NAMES``) in that order; the paper's gives two sets."""
    sets: list[ScenarioSet] = []
    for name in names:
        if name == "paper":
            sets.extend(paper_sets())
        elif name in ("random", "tight"):
            sets.append(random_set(name, robots, seed, tight=name == "tight"))
        elif name == "routes":
            sets.append(routes_set())
        else:
            raise ValueError(f"unknown scenario set {name!r}: choose from {', '.join(SET_NAMES)}")
    return sets


def training_set(robots: int) -> ScenarioSet:
    """The gain search's robots: half ``random``, half ``tight``, from ``TRAINING_SEED``."""
    half = max(1, robots // 2)
    wide = random_set("train", half, TRAINING_SEED, tight=False)
    tight = random_set("train-tight", max(1, robots - half), TRAINING_SEED, tight=True)
    return ScenarioSet("training", wide.specs + tight.specs)


def fleet_set(fleet: FleetConfig) -> ScenarioSet:
    """Every robot of a fleet file (external and ROS 2 robots too: here they are all simulated), with its
    own ``[robots.model]`` (the file's ``[model]`` is the comparison's, ``compare``'s ``model``)."""
    return ScenarioSet(fleet.name, tuple(fleet.robots), tuple(r.model for r in fleet.robots))
