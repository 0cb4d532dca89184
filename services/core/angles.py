"""Angle wrapping: every angle difference lives in (−π, π] (ERRATA, Symbols)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

TWO_PI = 2.0 * np.pi

_SINC_AT_ZERO = float(np.finfo(np.float64).eps)
"""What np.sinc puts in place of 0 before sin(y)/y (sin(eps)/eps is exactly 1.0)."""


def broadcast_shape(*values: FloatArray | float) -> tuple[int, ...]:
    """``np.broadcast_shapes`` of the values' shapes (a Python number is shape ()).

    The in-place implementations of the core allocate their outputs with this
    shape; the usual case, arrays of one shape and scalars, costs about 1 µs
    instead of broadcast_shapes' 5 µs, which matters for the services' small N.
    """
    shape: tuple[int, ...] | None = None
    for value in values:
        if isinstance(value, np.ndarray):
            if shape is None:
                shape = value.shape
            elif value.shape != shape:
                break
        elif not isinstance(value, (int, float)):
            break
    else:
        return () if shape is None else shape
    return np.broadcast_shapes(*(np.shape(value) for value in values))


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap angles to (−π, π]; π stays π and −π becomes π.

    Angles already in range are returned unchanged, bit for bit, so wrapping is
    idempotent (a posture that goes through it twice does not drift).
    """
    wrapped = np.array(angle, dtype=np.float64, copy=True)
    wrap_angle_inplace(wrapped)
    return wrapped


def wrap_angle_inplace(angle: FloatArray) -> None:
    """``wrap_angle`` written into ``angle`` itself, bit for bit the same values.

    np.mod costs about 15 ns an element, and almost every angle of a step is
    already in range, so only the elements outside (−π, π) go through
    π − mod(π − a, 2π); a whole array in range costs two reductions.
    """
    if angle.size == 0:
        return
    # A NaN fails both comparisons and takes the slow path, where it stays NaN.
    if angle.max() <= np.pi and angle.min() > -np.pi:
        return
    # |a| ≥ π also selects a = π, which the formula maps to π exactly.
    outside = np.abs(angle) >= np.pi
    wrapped = np.pi - np.mod(np.pi - angle[outside], TWO_PI)
    # np.mod may round up to exactly 2π (e.g. a = nextafter(π, 4)), giving −π: map it to π.
    wrapped[wrapped <= -np.pi] = np.pi
    angle[outside] = wrapped


def sinc(x: FloatArray | float) -> FloatArray:
    """np.sinc(x) = sin(πx)/(πx), bit for bit, with fewer temporaries."""
    x = np.asarray(x, dtype=np.float64)
    # Explicit outputs keep 0-d inputs arrays (a ufunc would return a scalar).
    out = np.empty(x.shape)
    sinc_inplace(np.array(x, copy=True), out)
    return out


def sinc_inplace(x: FloatArray, out: FloatArray) -> None:
    """``out`` = np.sinc(x), bit for bit; ``x`` is overwritten (with πx).

    np.sinc evaluates ``where(πx, πx, eps)`` on every element; here the
    replacement is done only when some πx is zero (it never is for a turning arc).
    """
    np.multiply(np.pi, x, out=x)
    if not x.all():
        x[x == 0.0] = _SINC_AT_ZERO
    np.sin(x, out=out)
    np.divide(out, x, out=out)
