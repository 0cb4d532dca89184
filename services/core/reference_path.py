"""Reference paths: lines and circles as arcs of constant (v_t, ω_t).

A line is the arc with ω_t = 0. Every reference posture p_t(t) is the start
posture moved along that arc for a time t, by the same exact formula as the
robot model (eqs. 10-11), so one vectorised function serves both kinds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ...schemas.config import RobotSpec
from .angles import FloatArray, broadcast_shape, sinc_inplace, wrap_angle_inplace


class ReferenceArrays(NamedTuple):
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


def posture_at(paths: ReferencePaths, t: FloatArray | float) -> ReferenceArrays:
    """p_t, v_t, ω_t of every path at time ``t`` (s since the path's start)."""
    # turn = ω t, chord = v t sinc(turn/2), p_t = p0 + chord (cos, sin)(θ0 + turn/2),
    # θ_t = wrap(θ0 + turn): the operations of the plain expressions, in the same
    # order (so the same values, bit for bit), written with out= into a few
    # arrays of the broadcast shape instead of one temporary per operation.
    shape = broadcast_shape(*paths, t)
    turn = np.multiply(paths.omega, t, out=np.empty(shape))
    half_turn = np.multiply(0.5, turn, out=np.empty(shape))
    chord = np.empty(shape)
    scratch = np.divide(half_turn, np.pi, out=np.empty(shape))
    sinc_inplace(scratch, chord)
    np.multiply(np.multiply(paths.v, t, out=scratch), chord, out=chord)  # (v t) sinc
    mid_heading = np.add(paths.theta0, half_turn, out=half_turn)
    x = np.cos(mid_heading, out=np.empty(shape))
    x *= chord
    x += paths.x0
    y = np.sin(mid_heading, out=scratch)
    y *= chord
    y += paths.y0
    theta = np.add(paths.theta0, turn, out=turn)
    wrap_angle_inplace(theta)
    return ReferenceArrays(
        x=x,
        y=y,
        theta=theta,
        v=np.broadcast_to(paths.v, shape).astype(np.float64),
        omega=np.broadcast_to(paths.omega, shape).astype(np.float64),
    )


def advance_reference(reference: ReferenceArrays, elapsed: FloatArray | float) -> ReferenceArrays:
    """Move reference postures ``elapsed`` seconds along their arcs.

    Lets a consumer bring a reference to the stamp of an odometry message; an
    elapsed time of 0 returns the same values exactly.
    """
    start = ReferencePaths(reference.x, reference.y, reference.theta, reference.v, reference.omega)
    return posture_at(start, elapsed)
