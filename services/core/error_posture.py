"""The error posture (eq. 2), its dynamics (eq. 3) and its inverse.

Errors are expressed in the reference frame: e_x along the reference heading
(positive when the reference is ahead), e_y to its left, e_θ = θ_t − θ_c
wrapped to (−π, π].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from zentrack.services.core.angles import FloatArray, wrap_angle


class ErrorPosture(NamedTuple):
    """(e_x, e_y, e_θ) of eq. 2, each of shape (N,)."""

    e_x: FloatArray
    e_y: FloatArray
    e_theta: FloatArray


def error_posture(
    x_t: FloatArray,
    y_t: FloatArray,
    theta_t: FloatArray,
    x_c: FloatArray,
    y_c: FloatArray,
    theta_c: FloatArray,
) -> ErrorPosture:
    """Eq. 2: the current posture's error in the frame of the reference posture."""
    return error_posture_from_trig(x_t, y_t, theta_t, np.cos(theta_t), np.sin(theta_t), x_c, y_c, theta_c)


def error_posture_from_trig(
    x_t: FloatArray,
    y_t: FloatArray,
    theta_t: FloatArray,
    cos_t: FloatArray,
    sin_t: FloatArray,
    x_c: FloatArray,
    y_c: FloatArray,
    theta_c: FloatArray,
) -> ErrorPosture:
    """Eq. 2 given cos θ_t and sin θ_t, which the offline simulator computes ahead.

    The reference posture does not depend on the robots, so its cos and sin can
    be evaluated for many steps at once (see simulation.py); the values are the
    same, bit for bit, as ``error_posture`` computes.
    """
    dx = x_t - x_c
    dy = y_t - y_c
    return ErrorPosture(
        e_x=dx * cos_t + dy * sin_t,
        e_y=-dx * sin_t + dy * cos_t,
        e_theta=wrap_angle(theta_t - theta_c),
    )


def error_dynamics(
    errors: ErrorPosture,
    v_t: FloatArray,
    omega_t: FloatArray,
    v_c: FloatArray,
    omega_c: FloatArray,
) -> ErrorPosture:
    """Eq. 3: (ė_x, ė_y, ė_θ) for reference velocities (v_t, ω_t), current (v_c, ω_c)."""
    return ErrorPosture(
        e_x=v_t - v_c * np.cos(errors.e_theta) + omega_t * errors.e_y,
        e_y=-omega_t * errors.e_x + v_c * np.sin(errors.e_theta),
        e_theta=omega_t - omega_c,
    )


def posture_from_error(
    x_t: FloatArray,
    y_t: FloatArray,
    theta_t: FloatArray,
    errors: ErrorPosture,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Invert eq. 2: the current posture whose error to (x_t, y_t, θ_t) is ``errors``.

    Used to place a robot at given initial errors (section 4).
    """
    cos_t = np.cos(theta_t)
    sin_t = np.sin(theta_t)
    x_c = x_t - (errors.e_x * cos_t - errors.e_y * sin_t)
    y_c = y_t - (errors.e_x * sin_t + errors.e_y * cos_t)
    theta_c = wrap_angle(theta_t - errors.e_theta)
    return x_c, y_c, theta_c
