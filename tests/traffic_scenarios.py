"""Fleets that share space (docs/traffic.md), and what their runs are judged by."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from zentrack.schemas.config import ControllerOverrides, RobotSpec
from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.traffic import TrafficConfig
from zentrack.services.core.traffic_simulation import simulate_shared


def on_path(robot_id: str, x: float, y: float, heading: float, v: float = 1.0, **fields: object) -> RobotSpec:
    """A robot on a line, starting on its path at its speed (no initial errors)."""
    return RobotSpec(
        id=robot_id, x0=x, y0=y, theta0=heading, v_ref=v, ex0=0.0, ey0=0.0, etheta0=0.0, v0=v,
        **fields,  # type: ignore[arg-type]
    )  # fmt: skip


def fleet_of(robots: list[RobotSpec], mode: str = "reserve") -> FleetConfig:
    return FleetConfig(name="shared", robots=robots, traffic=TrafficConfig(mode=mode))  # type: ignore[arg-type]


def crossing() -> list[RobotSpec]:
    """The issue's two robots: one along x from (−10, 0), one along y from (0, −10), both at 1 m/s."""
    return [on_path("a", -10.0, 0.0, 0.0), on_path("b", 0.0, -10.0, math.pi / 2)]


def four_way() -> list[RobotSpec]:
    """Four robots into one crossing from the four sides, keeping right (lanes 2 m apart: each crosses
    two others' paths; with traffic off e meets n and w meets s), one with its own a_max."""
    return [
        on_path("e", -10.0, -1.0, 0.0),
        on_path("n", 1.0, -12.0, math.pi / 2, controller=ControllerOverrides(a_max=0.4)),
        on_path("w", 10.0, 1.0, math.pi),
        on_path("s", -1.0, 12.0, -math.pi / 2),
    ]


def following() -> list[RobotSpec]:
    """A robot at 1 m/s 5 m behind one at 0.4 m/s, on one line."""
    return [on_path("fast", -10.0, 0.0, 0.0), on_path("slow", -5.0, 0.0, 0.0, v=0.4)]


def head_on() -> list[RobotSpec]:
    """Two robots towards each other on one line: neither can pass."""
    return [on_path("a", -10.0, 0.0, 0.0), on_path("b", 10.0, 0.0, math.pi)]


def lanes(per_axis: int = 5, per_lane: int = 3) -> list[RobotSpec]:
    """A grid of crossing lanes, 6 m apart, ``per_lane`` robots 9 m apart on each (2·per_axis·per_lane)."""
    robots = []
    for lane in range(per_axis):
        across = (lane - (per_axis - 1) / 2) * 6.0
        for place in range(per_lane):
            along = -20.0 - 9.0 * place - 1.3 * lane
            robots.append(on_path(f"x{lane}-{place}", along, across, 0.0))
            robots.append(on_path(f"y{lane}-{place}", across, along - 0.3, math.pi / 2))
    return robots


class Run(NamedTuple):
    """A closed-loop run of a fleet: every robot's positions (K, N) and accelerations, in the fleet's order."""

    x: np.ndarray
    y: np.ndarray
    a: np.ndarray
    beta: np.ndarray


def run(fleet: FleetConfig, duration: float) -> Run:
    """The fleet in closed loop as ``zentrack simulate --fleet`` runs it (the simulated robots' states)."""
    index = {spec.id: i for i, spec in enumerate(fleet.robots)}
    steps = None
    columns: dict[str, np.ndarray] = {}
    for specs, trace in simulate_shared(fleet, duration=duration):
        steps = len(trace.t)
        for name in Run._fields:
            column = columns.setdefault(name, np.empty((steps, len(fleet.robots))))
            for i, spec in enumerate(specs):
                column[:, index[spec.id]] = getattr(trace, name)[:, i]
    assert steps is not None
    return Run(**columns)


def closest(run_: Run) -> np.ndarray:
    """(N, N): the closest the centres of each two robots came (inf on the diagonal)."""
    dx = run_.x[:, :, None] - run_.x[:, None, :]
    dy = run_.y[:, :, None] - run_.y[:, None, :]
    gaps = np.sqrt(dx * dx + dy * dy).min(axis=0)
    np.fill_diagonal(gaps, np.inf)
    return gaps


def contact_sums(fleet: FleetConfig) -> np.ndarray:
    """(N, N): the sum of each two robots' radii (contact when their centres are closer)."""
    radius = np.array([spec.robot_radius for spec in fleet.robots])
    return radius[:, None] + radius[None, :]


def generated_spread() -> list[RobotSpec]:
    """Robots far apart (lines 30 m apart in y, with the paper's initial errors): no shared section."""
    return [
        RobotSpec(id=f"r{i}", y0=30.0 * i, path="circle" if i % 2 else "line", omega_ref=0.1 if i % 2 else None)
        for i in range(4)
    ]
