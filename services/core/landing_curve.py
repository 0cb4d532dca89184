"""The cubic-spiral landing curve y_p = c_e x_p³ (eq. 13) and its heading and rate (eq. 17).

The printed eq. 17 cannot be used as it stands (ERRATA notes 1-3). Implemented:

    θ_p = θ_t + sgn(e_y) · arctan(3 c_e |e_y / c_e|^(2/3))
    ω_p = ω_t + clip(2 |e_y / c_e|^(−1/3) · ė_y / (1 + tan²(θ_p − θ_t)), ±ω_p,max)

* The sign of the curve follows e_y (note 2), so one formula covers a robot on
  either side of its path; at e_y = 0, sgn = 0 and θ_p = θ_t.
* ω_p is the time derivative of θ_p, so it multiplies ė_y from eq. 3, not e_y
  (note 1).
* |e_y/c_e|^(−1/3) is singular as e_y → 0 with ė_y ≠ 0 (note 3). The magnitude
  |e_y/c_e| is floored at ``SINGULAR_FLOOR`` before the −1/3 power (θ_p itself
  needs no floor), which defines the term at e_y = 0 by its limit (a saturated
  ±ω_p,max · sgn(ė_y)), and the whole feed-forward is saturated to ±ω_p,max.
  On the landing curve itself ė_y ~ −|e_y|^(2/3), so the term vanishes like
  |e_y|^(1/3) and the bound is only reached when the robot crosses its path
  with a heading error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .angles import FloatArray, broadcast_shape

SINGULAR_FLOOR = 1e-12
"""Floor on |e_y / c_e| before the −1/3 power of eq. 17 (ERRATA note 3)."""


class LandingCurve(NamedTuple):
    """θ_p − θ_t (the landing angle) and ω_p of eq. 17, each of shape (N,)."""

    landing_angle: FloatArray
    omega_p: FloatArray


def landing_curve(
    e_y: FloatArray,
    e_y_rate: FloatArray,
    omega_t: FloatArray,
    *,
    c_e: float,
    omega_p_max: float,
) -> LandingCurve:
    """Eq. 17 as corrected: the landing angle θ_p − θ_t and the landing rate ω_p."""
    # Each line does the operations of the expression in its comment, in the same
    # order (so the same values, bit for bit), with out= into a few arrays of the
    # broadcast shape instead of one temporary per operation.
    shape = broadcast_shape(e_y, e_y_rate, omega_t)
    ratio = np.abs(e_y, out=np.empty(shape))
    ratio /= c_e  # |e_y| / c_e
    root = np.cbrt(ratio, out=np.empty(shape))  # squared after the root: no underflow of ratio² for tiny e_y
    slope = np.multiply(3.0 * c_e, root, out=np.empty(shape))
    slope *= root  # 3 c_e · root · root = tan(θ_p − θ_t) = 3 c_e |e_y/c_e|^(2/3)
    landing_angle = np.arctan(slope, out=root)
    scratch = np.sign(e_y, out=np.empty(shape))
    landing_angle *= scratch  # sign(e_y) · arctan(slope)
    # Only the singular −1/3 power is floored (ERRATA note 3); θ_p needs no floor.
    floored_root = np.cbrt(np.maximum(ratio, SINGULAR_FLOOR, out=ratio), out=ratio)
    denominator = np.multiply(slope, slope, out=scratch)
    denominator += 1.0
    np.multiply(floored_root, denominator, out=denominator)  # floored_root · (1 + slope²)
    feed_forward = np.multiply(2.0, e_y_rate, out=slope)
    feed_forward /= denominator  # 2 ė_y / (floored_root · (1 + slope²))
    np.clip(feed_forward, -omega_p_max, omega_p_max, out=feed_forward)
    omega_p = np.add(omega_t, feed_forward, out=feed_forward)  # ω_t + clip(…, ±ω_p,max)
    return LandingCurve(landing_angle=landing_angle, omega_p=omega_p)
