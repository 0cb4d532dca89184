"""The differential-drive robot model: velocity update (eq. 9), arc integration
(eqs. 10-11), the acceleration box (eq. 6) and an optional wheel model (eq. 5).

One step k → k+1 of N robots:
1. the commanded accelerations are saturated to the robot's own box
   |a| ≤ a_max, |β| ≤ β_max (and, with a wheel model, scaled down so that
   neither wheel exceeds its angular-acceleration bound, ERRATA note 7);
2. eq. 9: v(k+1) = v(k) + a dt, ω(k+1) = ω(k) + β dt;
3. eqs. 10-11 move the posture along the arc of constant (v(k+1), ω(k+1)).

Eqs. 10 and 11 are one formula: with φ = ω dt,

    sin(θ + φ) − sin θ = 2 cos(θ + φ/2) sin(φ/2),

so Δx = v dt cos(θ + φ/2) sinc(φ/2) and Δy = v dt sin(θ + φ/2) sinc(φ/2),
which equals eq. 10 for ω ≠ 0, eq. 11 at ω = 0, and loses no precision as
ω → 0 where eq. 10 divides two vanishing numbers.

The box is a ``RobotLimits`` shared by every robot, or ``LimitArrays`` of one
a_max and β_max per robot (robots with their own ``[robots.controller]``
bounds); the wheel model, when there is one, is the fleet's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ...schemas.config import RobotLimits, WheelModel
from .angles import FloatArray, broadcast_shape, sinc_inplace, wrap_angle_inplace


class RobotState(NamedTuple):
    """Posture and velocities of N robots, each of shape (N,)."""

    x: FloatArray
    y: FloatArray
    theta: FloatArray
    v: FloatArray
    omega: FloatArray


class LimitArrays(NamedTuple):
    """The box of eq. 6 of N robots: a_max and β_max each a float or an array of shape (N,).

    It reads as a ``RobotLimits`` does (same field names), so ``saturate_command``
    and ``robot_step`` take either; the wheel model is one for all robots.
    """

    a_max: float | FloatArray
    beta_max: float | FloatArray
    wheels: WheelModel | None = None

    @staticmethod
    def of(limits: Sequence[RobotLimits]) -> RobotLimits | LimitArrays:
        """The box of robots whose own boxes are ``limits``: their common ``RobotLimits`` when they all
        share one (so the step is the very same computation as with one box), else their arrays."""
        if not limits:
            return RobotLimits()
        first = limits[0]
        if all(box == first for box in limits):
            return first
        if any(box.wheels != first.wheels for box in limits):
            raise ValueError("robots of one simulator must share the wheel model")
        return LimitArrays(
            np.array([box.a_max for box in limits], dtype=np.float64),
            np.array([box.beta_max for box in limits], dtype=np.float64),
            first.wheels,
        )


def arc_step(
    x: FloatArray,
    y: FloatArray,
    theta: FloatArray,
    v: FloatArray,
    omega: FloatArray,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eqs. 10-11: the posture after dt on the arc of constant (v, ω), θ wrapped."""
    # φ/2 = 0.5 ω dt, chord = v dt sinc(φ/2), heading θ + φ/2, θ' = wrap(θ + ω dt):
    # the operations of the plain expressions in the same order (the same values,
    # bit for bit), written with out= into arrays of the broadcast shape.
    shape = broadcast_shape(x, y, theta, v, omega)
    half_turn = np.multiply(0.5, omega, out=np.empty(shape))
    half_turn *= dt
    # sinc(u) = sin(πu)/(πu) (np.sinc, bit for bit), so sinc(φ/2) in the usual
    # sense is sinc(φ/(2π)).
    chord = np.empty(shape)
    scratch = np.divide(half_turn, np.pi, out=np.empty(shape))
    sinc_inplace(scratch, chord)
    np.multiply(np.multiply(v, dt, out=scratch), chord, out=chord)  # (v dt) sinc
    mid_heading = np.add(theta, half_turn, out=half_turn)
    x_next = np.cos(mid_heading, out=np.empty(shape))
    x_next *= chord
    x_next += x
    y_next = np.sin(mid_heading, out=scratch)
    y_next *= chord
    y_next += y
    theta_next = np.multiply(omega, dt, out=mid_heading)
    theta_next += theta
    wrap_angle_inplace(theta_next)
    return x_next, y_next, theta_next


def wheel_rates(v: FloatArray, omega: FloatArray, wheels: WheelModel) -> tuple[FloatArray, FloatArray]:
    """Eq. 5 inverted: right and left wheel angular velocities (rad/s)."""
    half_base = 0.5 * wheels.wheel_base
    return (v + omega * half_base) / wheels.radius, (v - omega * half_base) / wheels.radius


def wheel_accelerations(a: FloatArray, beta: FloatArray, wheels: WheelModel) -> tuple[FloatArray, FloatArray]:
    """ERRATA note 7: ω̇_r = (a + β D/2)/r and ω̇_l = (a − β D/2)/r, D the wheel base."""
    return wheel_rates(a, beta, wheels)


def wheel_violations(a: FloatArray, beta: FloatArray, wheels: WheelModel) -> np.ndarray:
    """True where either wheel's angular acceleration would exceed its bound."""
    right, left = wheel_accelerations(a, beta, wheels)
    return np.maximum(np.abs(right), np.abs(left)) > wheels.wheel_accel_max * (1.0 + 1e-12)


def saturate_command(
    a: FloatArray, beta: FloatArray, limits: RobotLimits | LimitArrays
) -> tuple[FloatArray, FloatArray]:
    """The command the robot can execute: clipped to the box of eq. 6, then, with a
    wheel model, scaled by one factor so that neither wheel exceeds its bound (the
    scaling keeps the ratio β/a, the curvature of the manoeuvre)."""
    a = np.clip(a, -limits.a_max, limits.a_max)
    beta = np.clip(beta, -limits.beta_max, limits.beta_max)
    if limits.wheels is None:
        return a, beta
    right, left = wheel_accelerations(a, beta, limits.wheels)
    peak = np.maximum(np.abs(right), np.abs(left))
    scale = np.minimum(1.0, limits.wheels.wheel_accel_max / np.maximum(peak, 1e-300))
    return a * scale, beta * scale


def robot_step(
    state: RobotState, a: FloatArray, beta: FloatArray, limits: RobotLimits | LimitArrays, dt: float
) -> RobotState:
    """One period of the robot model: saturate, eq. 9, then eqs. 10-11."""
    a, beta = saturate_command(a, beta, limits)
    v = state.v + a * dt
    omega = state.omega + beta * dt
    x, y, theta = arc_step(state.x, state.y, state.theta, v, omega, dt)
    return RobotState(x, y, theta, v, omega)
