"""The safe stop: the command that brings a robot to rest within its acceleration box.

Used by the robot's command watchdog (no valid command for too long) and by
the controller when a robot's reference is stale. Each velocity is driven to
zero at the largest deceleration the box allows (eq. 6), and never past zero:
in the last period the deceleration is v/dt (resp. ω/dt), so the robot stops
instead of reversing.

The bounds are one number for every robot, or one per robot (arrays of the
velocities' shape, by numpy broadcasting): robots with their own
``[robots.controller]`` a_max or β_max brake within their own box.
"""

from __future__ import annotations

import numpy as np

from .angles import FloatArray


def _towards_rest(x: FloatArray, bound: float | FloatArray, dt: float) -> FloatArray:
    """The rate that takes ``x`` towards 0 by at most ``bound`` dt per period, never past 0."""
    rate = -np.sign(x) * np.minimum(bound, np.abs(x) / dt)
    # In floating point, x + (−x/dt)·dt can land one rounding step past 0 (a
    # reversal of ~1e-19); step such rates towards 0 until the change of the
    # period, as eq. 9 computes it, is no larger than x itself.
    for _ in range(8):
        past = np.abs(rate * dt) > np.abs(x)
        if not past.any():
            break
        rate = np.where(past, np.nextafter(rate, 0.0), rate)
    return np.asarray(rate)


def braking_command(
    v: FloatArray, omega: FloatArray, *, a_max: float | FloatArray, beta_max: float | FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """(a, β) that decelerate (v, ω) towards 0 with |a| ≤ a_max, |β| ≤ β_max."""
    return _towards_rest(v, a_max, dt), _towards_rest(omega, beta_max, dt)


def stopping_time(
    v: FloatArray, omega: FloatArray, *, a_max: float | FloatArray, beta_max: float | FloatArray
) -> FloatArray:
    """Time to rest under ``braking_command``: max(|v|/a_max, |ω|/β_max)."""
    return np.maximum(np.abs(v) / a_max, np.abs(omega) / beta_max)
