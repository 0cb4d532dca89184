"""A fleet in shared space, offline: every robot's closed loop fed the references the planner publishes.

One traffic clock (``core.traffic``) of the whole fleet serves every set of robots that share parameters
and box (each its own ``ClosedLoop``, as ``zentrack simulate --fleet`` runs them). Its measured discs
(T4, T5) take each robot's odometry of the period before a search, so the sets run step by step together,
each step's states handed to the clock as the planner is handed the robot-sims' odometry in lockstep:
a lockstep fleet equals this run bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...schemas.config import ControllerParams, RobotLimits, RobotSpec
from ...schemas.fleet import FleetConfig
from .angles import FloatArray
from .fit import refuse_unfit
from .missions import scripted_book
from .paths import RobotPaths
from .reference_path import ReferenceArrays, ReferencePaths
from .simulation import ClosedLoop, Trace, TraceColumns, start_loop, step_count
from .traffic import TrafficClock, fleet_clock, refuse_overlapping_starts


class SlowedPaths(RobotPaths):
    """Robots ``rows`` of a fleet's paths as the traffic clock runs them: asked at path time k dt (a step's),
    the reference of step k (T1). Every robot is a piecewise one to the closed loop (no line shortcut)."""

    def __init__(self, paths: RobotPaths, clock: TrafficClock, rows: np.ndarray, dt: float) -> None:
        # Not RobotPaths.__init__: these paths are the fleet's, looked up through the clock.
        self.arcs = ReferencePaths(*(column[rows] for column in paths.arcs))
        self.is_arc = np.zeros(len(rows), dtype=bool)
        self.fleet_rows, self.clock, self.dt = rows, clock, dt

    def __len__(self) -> int:
        return len(self.fleet_rows)

    def at(self, t: FloatArray | float, rows: np.ndarray | None = None) -> ReferenceArrays:
        rows = np.arange(len(self)) if rows is None else rows
        times = np.asarray(t, dtype=np.float64)
        shape = np.broadcast_shapes(times.shape, rows.shape)
        steps = np.rint(np.broadcast_to(times, shape) / self.dt).astype(np.int64).ravel()
        fleet_rows = np.broadcast_to(self.fleet_rows[rows], shape).ravel()
        ref = self.clock.references(steps, fleet_rows)
        return ReferenceArrays(*(np.reshape(column, shape) for column in ref))


def simulate_shared(fleet: FleetConfig, *, duration: float) -> list[tuple[list[RobotSpec], Trace]]:
    """Every robot of ``fleet`` with ``[traffic]`` on: (robots, trace) per set that shares parameters and
    box. ``ConfigError`` if two robots start overlapping."""
    refuse_overlapping_starts(fleet)
    ids = [s.id for s in fleet.robots]
    controllers = fleet.robot_controllers()
    params = [controllers[rid] for rid in ids]
    paths = RobotPaths(list(fleet.robots), params)
    scripted_book(paths, ids, params, [s.v_ref for s in fleet.robots], fleet.missions)
    refuse_unfit(fleet, paths=paths)
    clock = fleet_clock(fleet, paths, params)
    limits = fleet.robot_limits_by_id()
    models = fleet.robot_models()
    groups: dict[tuple[ControllerParams, RobotLimits], list[int]] = {}
    for row, rid in enumerate(ids):
        groups.setdefault((controllers[rid], limits[rid]), []).append(row)
    runs: list[tuple[list[RobotSpec], ClosedLoop, TraceColumns, np.ndarray]] = []
    steps = step_count(duration, fleet.controller.dt)
    for (own, box), rows in groups.items():
        specs: Sequence[RobotSpec] = [fleet.robots[row] for row in rows]
        if clock is None:
            fleet_paths: RobotPaths = RobotPaths(specs, own)
            scripted_book(fleet_paths, [s.id for s in specs], [own] * len(specs), [s.v_ref for s in specs],
                          [m for m in fleet.missions if m.robot in {s.id for s in specs}])  # fmt: skip
        else:
            fleet_paths = SlowedPaths(paths, clock, np.array(rows, dtype=np.intp), own.dt)
        loop = start_loop(specs, own, fleet_paths, limits=box, models=[models[s.id] for s in specs])
        if clock is not None:
            loop.block = 1  # each step's reference once the odometry before it is in (T4)
        runs.append((list(specs), loop, TraceColumns(steps, len(specs)), np.array(rows, dtype=np.intp)))
    for k in range(steps):
        for _, loop, columns, fleet_rows in runs:
            step = loop.step(k, steps)
            columns.write(k, step)
            if clock is not None and (k + 1) % clock.config.check_every == 0:  # the period before a search
                state = step.state
                n = len(fleet_rows)
                clock.observe(fleet_rows[loop.order], np.full(n, k), state.x, state.y, state.theta, state.v,
                              np.full(n, k * loop.dt))  # fmt: skip
    return [(specs, columns.trace(loop, loop.dt)) for specs, loop, columns, _ in runs]


def shared_robot_trace(fleet: FleetConfig, robot_id: str, *, duration: float) -> Trace:
    """Robot ``robot_id``'s trace in a run of the whole fleet (in shared space a robot's reference depends
    on the others')."""
    for specs, trace in simulate_shared(fleet, duration=duration):
        for i, spec in enumerate(specs):
            if spec.id == robot_id:
                return trace.robot(i)
    raise KeyError(robot_id)
