"""Reference paths: lines and circles as arcs of constant (v_t, ω_t).

A line is the arc with ω_t = 0. Every reference posture p_t(t) is the start
posture moved along that arc for a time t, by the same exact formula as the
robot model (eqs. 10-11), so one vectorised function serves both kinds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from zentrack.schemas.config import RobotSpec
from zentrack.services.core.angles import FloatArray, sinc, wrap_angle


class ReferencePosture(NamedTuple):
    """p_t = (x_t, y_t, θ_t) and (v_t, ω_t) of N robots, each of shape (N,)."""

    x: FloatArray
    y: FloatArray
    theta: FloatArray
    v: FloatArray
    omega: FloatArray


class ReferencePaths(NamedTuple):
    """N constant-curvature paths: start postures and (v_t, ω_t)."""

    x0: FloatArray
    y0: FloatArray
    theta0: FloatArray
    v: FloatArray
    omega: FloatArray

    @classmethod
    def from_specs(cls, specs: Sequence[RobotSpec]) -> ReferencePaths:
        return cls(
            x0=np.array([s.x0 for s in specs], dtype=np.float64),
            y0=np.array([s.y0 for s in specs], dtype=np.float64),
            theta0=np.array([s.theta0 for s in specs], dtype=np.float64),
            v=np.array([s.v_ref for s in specs], dtype=np.float64),
            omega=np.array([s.angular_rate for s in specs], dtype=np.float64),
        )

    def radius(self) -> FloatArray:
        """Signed radius v_t/ω_t (inf for a line), as ERRATA note 6 asks to report."""
        with np.errstate(divide="ignore"):
            return np.where(self.omega == 0.0, np.inf, self.v / np.where(self.omega == 0.0, 1.0, self.omega))


def posture_at(paths: ReferencePaths, t: FloatArray | float) -> ReferencePosture:
    """p_t, v_t, ω_t of every path at time ``t`` (s since the path's start)."""
    turn = paths.omega * t
    half_turn = 0.5 * turn
    chord = paths.v * t * sinc(half_turn / np.pi)
    mid_heading = paths.theta0 + half_turn
    return ReferencePosture(
        x=paths.x0 + chord * np.cos(mid_heading),
        y=paths.y0 + chord * np.sin(mid_heading),
        theta=wrap_angle(paths.theta0 + turn),
        v=np.broadcast_to(paths.v, np.shape(chord)).astype(np.float64),
        omega=np.broadcast_to(paths.omega, np.shape(chord)).astype(np.float64),
    )


def advance_reference(reference: ReferencePosture, elapsed: FloatArray | float) -> ReferencePosture:
    """Move reference postures ``elapsed`` seconds along their arcs.

    Lets a consumer bring a reference to the stamp of an odometry message; an
    elapsed time of 0 returns the same values exactly.
    """
    start = ReferencePaths(reference.x, reference.y, reference.theta, reference.v, reference.omega)
    return posture_at(start, elapsed)
