"""The error posture (eq. 2), its dynamics (eq. 3) and its inverse.

Errors are expressed in the reference frame: e_x along the reference heading
(positive when the reference is ahead), e_y to its left, e_θ = θ_t − θ_c
wrapped to (−π, π].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .angles import FloatArray, broadcast_shape, wrap_angle, wrap_angle_inplace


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
    # e_x = dx cos θ_t + dy sin θ_t; e_y = −dx sin θ_t + dy cos θ_t, computed as
    # dy cos θ_t − dx sin θ_t (the same number: (−p) + q is q − p exactly), with
    # out= into arrays of the broadcast shape instead of one temporary per operation.
    shape = broadcast_shape(x_t, y_t, cos_t, sin_t, x_c, y_c)
    dx = np.subtract(x_t, x_c, out=np.empty(shape))
    dy = np.subtract(y_t, y_c, out=np.empty(shape))
    e_x = np.multiply(dx, cos_t, out=np.empty(shape))
    scratch = np.multiply(dy, sin_t, out=np.empty(shape))
    e_x += scratch
    e_y = np.multiply(dy, cos_t, out=dy)
    e_y -= np.multiply(dx, sin_t, out=scratch)
    e_theta = np.subtract(theta_t, theta_c, out=np.empty(broadcast_shape(theta_t, theta_c)))
    wrap_angle_inplace(e_theta)
    return ErrorPosture(e_x=e_x, e_y=e_y, e_theta=e_theta)


def error_dynamics(
    errors: ErrorPosture,
    v_t: FloatArray,
    omega_t: FloatArray,
    v_c: FloatArray,
    omega_c: FloatArray,
) -> ErrorPosture:
    """Eq. 3: (ė_x, ė_y, ė_θ) for reference velocities (v_t, ω_t), current (v_c, ω_c)."""
    # ė_x = (v_t − v_c cos e_θ) + ω_t e_y; ė_y = −ω_t e_x + v_c sin e_θ, computed as
    # v_c sin e_θ − ω_t e_x (the same number), with out= into arrays of the
    # broadcast shape instead of one temporary per operation.
    shape = broadcast_shape(*errors, v_t, omega_t, v_c)
    e_x_rate = np.cos(errors.e_theta, out=np.empty(shape))
    e_x_rate *= v_c
    np.subtract(v_t, e_x_rate, out=e_x_rate)
    scratch = np.multiply(omega_t, errors.e_y, out=np.empty(shape))
    e_x_rate += scratch
    e_y_rate = np.sin(errors.e_theta, out=np.empty(shape))
    e_y_rate *= v_c
    e_y_rate -= np.multiply(omega_t, errors.e_x, out=scratch)
    return ErrorPosture(e_x=e_x_rate, e_y=e_y_rate, e_theta=np.subtract(omega_t, omega_c))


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
