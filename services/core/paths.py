"""Every robot's reference path, whatever its kind: lines and circles (one arc) and routes and trajectories
(``core.route``: arcs joined end to end), evaluated together.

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
from .angles import FloatArray
from .reference_path import ReferenceArrays, ReferencePaths, posture_at
from .route import Segments, route_segments, trajectory_segments


def segments_of(spec: RobotSpec, params: ControllerParams) -> Segments | None:
    """The ``Segments`` of a route or a trajectory (None for a line or a circle: one arc)."""
    if spec.path == "route":
        return route_segments(spec, params)
    if spec.path == "trajectory":
        assert spec.trajectory is not None  # RobotSpec's own check
        return trajectory_segments(read_trajectory(Path(spec.trajectory)), params)
    return None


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

    def __len__(self) -> int:
        return len(self.is_arc)

    def at(self, t: FloatArray | float, rows: np.ndarray | None = None) -> ReferenceArrays:
        """p_t, v_t, ω_t of robots ``rows`` (all when None) at path times ``t``: a scalar, one per robot, or a
        grid (T, len(rows))."""
        rows = np.arange(len(self)) if rows is None else rows
        reference = posture_at(ReferencePaths(*(column[rows] for column in self.arcs)), t)
        if not self.piecewise:
            return reference
        times = np.broadcast_to(np.asarray(t, dtype=np.float64), reference.x.shape)
        for column, row in enumerate(rows.tolist()):
            segments = self.piecewise.get(row)
            if segments is None:
                continue
            own = segments.at(times[..., column])
            for name in ReferenceArrays._fields:
                getattr(reference, name)[..., column] = getattr(own, name)
        return reference

    def duration(self, row: int, horizon: float) -> float:
        """How long robot ``row``'s path runs before it repeats or rests (at most ``horizon``)."""
        segments = self.piecewise.get(row)
        return horizon if segments is None else min(horizon, segments.duration)
