"""Angle wrapping: every angle difference lives in (−π, π] (ERRATA, Symbols)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

TWO_PI = 2.0 * np.pi


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap angles to (−π, π]; π stays π and −π becomes π.

    Angles already in range are returned unchanged, bit for bit, so wrapping is
    idempotent (a posture that goes through it twice does not drift).
    """
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, TWO_PI)
    # np.mod may round up to exactly 2π (e.g. a = nextafter(π, 4)), giving −π: map it to π.
    wrapped = np.where(wrapped <= -np.pi, np.pi, wrapped)
    return np.where((a > -np.pi) & (a <= np.pi), a, wrapped)
