"""Every robot's reference path, whatever its kind: lines and circles (one arc), routes and trajectories
(``core.route``: arcs joined end to end), an idle robot's rest, and the missions given to a robot since
(``core.mission_plan``: each takes over from the instant it takes effect), evaluated together.

The planner, the offline simulator, the recorder's scene and the robot's
start posture all ask this one object, so a path of any kind is the same
numbers everywhere (a lockstep fleet equals ``zentrack simulate`` bit for bit).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ...schemas.config import ControllerParams, RobotSpec
from ...schemas.trajectory import read_trajectory
from .angles import FloatArray, broadcast_shape
from .reference_path import ReferenceArrays, ReferencePaths, posture_at
from .route import BOUNDARY_S, Segments, route_segments, trajectory_segments
from .segment_table import SegmentTable


def rest_segments(x: float, y: float, theta: float, t: float = 0.0) -> Segments:
    """A reference at rest at (x, y, θ) from time ``t`` on: an idle robot's, until it is given a mission."""

    def one(value: float) -> np.ndarray:
        return np.array([value], dtype=np.float64)

    return Segments(one(t), one(x), one(y), one(theta), one(0.0), one(0.0), period=float("inf"))


def segments_of(spec: RobotSpec, params: ControllerParams) -> Segments | None:
    """The ``Segments`` of a route or a trajectory (None for a line or a circle: one arc)."""
    if spec.path == "route":
        return route_segments(spec, params)
    if spec.path == "trajectory":
        assert spec.trajectory is not None  # RobotSpec's own check
        return trajectory_segments(read_trajectory(Path(spec.trajectory)), params)
    if spec.path == "idle":
        return rest_segments(spec.x0, spec.y0, spec.theta0)
    return None


FEW_ROWS = 8
"""A lookup of at most this many robots while the table is out of date goes robot by robot (``_overlaid``)."""


class RobotPaths:
    """The reference paths of N robots. ``params`` (one for all, or one per robot) sets the ramps of routes
    (dt, β_max, a_max); the default is ``ControllerParams()``, which is enough for a posture at t = 0."""

    def __init__(
        self, specs: Sequence[RobotSpec], params: ControllerParams | Sequence[ControllerParams] | None = None
    ) -> None:
        per_robot = [params] * len(specs) if params is None or isinstance(params, ControllerParams) else params
        self.arcs = ReferencePaths.from_specs(specs)
        self.piecewise: dict[int, Segments] = {}
        for i, (spec, own) in enumerate(zip(specs, per_robot, strict=True)):
            segments = segments_of(spec, own or ControllerParams())
            if segments is not None:
                self.piecewise[i] = segments
        self.is_arc = np.ones(len(specs), dtype=bool)
        self.is_arc[list(self.piecewise)] = False
        self.missions: dict[int, list[Segments]] = {}
        """Per robot, the missions' references in the order they took effect (each from its ``t0[0]``)."""
        self.table = SegmentTable(len(specs))
        """Every robot's segments, for the fleet-wide lookup (``at``)."""
        for row, segments in self.piecewise.items():
            self.table.set_row(row, segments, [])
        self._changed: set[int] = set()  # robots whose missions changed since the table last heard

    def assign(self, row: int, segments: Segments) -> None:
        """Robot ``row`` follows ``segments`` from their first instant on; what it had planned from then on
        (a mission that would have started later) is dropped."""
        start = float(segments.t0[0])
        kept = [own for own in self.missions.get(row, []) if float(own.t0[0]) < start - BOUNDARY_S]
        self.missions[row] = [*kept, segments]
        self.is_arc[row] = False
        self._changed.add(row)

    def forget_before(self, t: float) -> None:
        """Drop the missions' references that no time from ``t`` on reaches (one later took effect by t):
        a planner that is given missions for hours keeps only what it still publishes."""
        for row, own in self.missions.items():
            current = [i for i, segments in enumerate(own) if float(segments.t0[0]) <= t + BOUNDARY_S]
            if len(current) > 1:
                self.missions[row] = own[current[-1] :]
                self._changed.add(row)

    def __len__(self) -> int:
        return len(self.is_arc)

    def at(self, t: FloatArray | float, rows: np.ndarray | None = None) -> ReferenceArrays:
        """p_t, v_t, ω_t of robots ``rows`` (all when None) at path times ``t``: a scalar, one per robot, or a
        grid (T, len(rows))."""
        rows = np.arange(len(self)) if rows is None else rows
        if not self.piecewise and not self.missions:
            return posture_at(ReferencePaths(*(column[rows] for column in self.arcs)), t)
        if self._changed and len(rows) <= FEW_ROWS:
            reference = posture_at(ReferencePaths(*(column[rows] for column in self.arcs)), t)
            return self._overlaid(reference, t, rows)  # a mission's start state, between two changes
        table = self._segment_table()
        covered = table.covers(rows)
        if not np.any(covered):
            return posture_at(ReferencePaths(*(column[rows] for column in self.arcs)), t)
        # Every (time, robot) looked up once, on the table when its robot has layers, else on its plain arc:
        # posture_at is elementwise, so each element is the number it would be in a whole-fleet call.
        times = np.asarray(t, dtype=np.float64)
        shape = broadcast_shape(times, rows.astype(np.float64))
        flat_t = np.broadcast_to(times, shape).ravel()
        flat_rows = np.broadcast_to(rows, shape).ravel()
        arc = np.full(len(flat_t), -1, dtype=np.intp)
        since = np.empty(len(flat_t))
        on_table = np.flatnonzero(covered if len(shape) == 1 else np.broadcast_to(covered, shape).ravel())
        arc[on_table], since[on_table] = table.arcs_at(flat_rows[on_table], flat_t[on_table])
        if 2 * len(on_table) < len(flat_t):
            # Mostly plain arcs (a fleet of lines and circles with a few routes): every element on its plain
            # arc at once, broadcast, then the table's written over those it holds.
            reference = posture_at(ReferencePaths(*(column[rows] for column in self.arcs)), t)
            out = ReferenceArrays(*(column.reshape(-1) for column in reference))
            plain = np.zeros(0, dtype=np.intp)
        else:
            out = ReferenceArrays(*(np.empty(len(flat_t)) for _ in ReferenceArrays._fields))
            plain = np.flatnonzero(arc < 0)
        if len(plain):
            own_rows = flat_rows[plain]
            _put(out, plain, posture_at(ReferencePaths(*(column[own_rows] for column in self.arcs)), flat_t[plain]))
        found = np.flatnonzero(arc >= 0)
        if len(found):
            j, columns = arc[found], table.columns
            arcs = ReferencePaths(columns["x0"][j], columns["y0"][j], columns["theta0"][j], columns["v"][j],
                                  columns["omega"][j])  # fmt: skip
            _put(out, found, posture_at(arcs, since[found]))
        return ReferenceArrays(*(column.reshape(shape) for column in out))

    def _overlaid(self, reference: ReferenceArrays, t: FloatArray | float, rows: np.ndarray) -> ReferenceArrays:
        """``at`` robot by robot, each layer's ``Segments.at`` in turn (what ``SegmentTable`` does for all at
        once, with the same numbers): for a few robots, cheaper than making the table again."""
        times = np.broadcast_to(np.asarray(t, dtype=np.float64), reference.x.shape)
        for column, row in enumerate(rows.tolist()):
            segments = self.piecewise.get(row)
            if segments is not None:
                _overlay(reference, column, segments, times[..., column])
            for own in self.missions.get(row, ()):
                when = times[..., column]
                taken = when >= float(own.t0[0]) - BOUNDARY_S  # the instant a mission takes effect is its own
                if np.any(taken):
                    _overlay(reference, column, own, when, taken)
        return reference

    def _segment_table(self) -> SegmentTable:
        for row in self._changed:
            self.table.set_row(row, self.piecewise.get(row), self.missions.get(row, []))
        self._changed.clear()
        return self.table

    def state(self, row: int, t: float) -> tuple[float, float, float, float, float]:
        """Robot ``row``'s reference (x, y, θ, v, ω) at path time ``t``: where a new mission starts from."""
        reference = self.at(np.array([t]), np.array([row], dtype=np.intp))
        return tuple(float(getattr(reference, name)[0]) for name in ReferenceArrays._fields)  # type: ignore[return-value]

    def duration(self, row: int, horizon: float) -> float:
        """How long robot ``row``'s path runs before it repeats or rests (at most ``horizon``)."""
        missions = self.missions.get(row)
        segments = missions[-1] if missions else self.piecewise.get(row)
        return horizon if segments is None else min(horizon, segments.duration)


def _put(out: ReferenceArrays, where: np.ndarray, values: ReferenceArrays) -> None:
    for column, value in zip(out, values, strict=True):
        column[where] = value


def _overlay(
    reference: ReferenceArrays, column: int, segments: Segments, times: FloatArray, where: np.ndarray | None = None
) -> None:
    """Column ``column`` of ``reference`` from ``segments`` at ``times`` (only where ``where``, when given)."""
    own = segments.at(times)
    for name in ReferenceArrays._fields:
        target = getattr(reference, name)[..., column]
        if where is None:
            target[...] = getattr(own, name)
        else:
            target[where] = getattr(own, name)[where]
