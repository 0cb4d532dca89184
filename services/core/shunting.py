"""The Grossberg shunting model (eq. 14), integrated exactly over a control period.

    dζ/dt = −A ζ + (B − ζ) S⁺ − (D + ζ) S⁻,   S⁺ = max(0, e), S⁻ = max(0, −e)

For an input e held constant over the period (zero-order hold, which is what
a sampled controller sees), eq. 14 is linear in ζ:

    dζ/dt = −(A + S⁺ + S⁻) ζ + (B S⁺ − D S⁻)

so its solution over dt is exact:

    ζ∞ = (B S⁺ − D S⁻) / (A + |e|),   ζ(t + dt) = ζ∞ + (ζ(t) − ζ∞) exp(−(A + |e|) dt).

Unlike an Euler step, this is stable for any dt and keeps ζ in [−D, B] exactly,
which the bang-bang argument of section 3.5 relies on.
"""

from __future__ import annotations

import numpy as np

from .angles import FloatArray, broadcast_shape


def shunting_equilibrium(excitation: FloatArray, *, A: float, B: float, D: float) -> FloatArray:
    """The steady state ζ∞ of eq. 14 for a constant input e."""
    e = np.asarray(excitation, dtype=np.float64)
    s_plus = np.maximum(e, 0.0)
    s_minus = np.maximum(-e, 0.0)
    return (B * s_plus - D * s_minus) / (A + s_plus + s_minus)


def shunting_step(
    activity: FloatArray, excitation: FloatArray, *, A: float, B: float, D: float, dt: float
) -> FloatArray:
    """Advance the shunting activity ζ by one period dt of eq. 14 with input e held."""
    e = np.asarray(excitation, dtype=np.float64)
    # One of S⁺ = max(e, 0), S⁻ = max(−e, 0) is zero, so, exactly in floating
    # point too, A + S⁺ + S⁻ = A + |e| and B S⁺ − D S⁻ = B e (e > 0) or D e
    # (e < 0); at e = 0 only the sign of a zero ζ∞ can differ, which no result
    # sees. Fewer passes than the plain formula, with out= instead of temporaries.
    shape = broadcast_shape(e, activity, A, B, D, dt)
    rate = np.abs(e, out=np.empty(shape))
    rate += A
    same_bounds = np.ndim(B) == 0 and np.ndim(D) == 0 and B == D
    if same_bounds and B == 1.0:  # the paper's B = D = 1: 1·e is e
        equilibrium = np.divide(e, rate, out=np.empty(shape))
    else:
        drive = np.multiply(e, B if same_bounds else np.where(e > 0.0, B, D), out=np.empty(shape))
        equilibrium = np.divide(drive, rate, out=drive)
    decay = np.exp(np.multiply(rate, np.negative(dt), out=rate), out=rate)  # exp(−rate dt)
    relaxed = np.subtract(activity, equilibrium, out=np.empty(shape))
    relaxed *= decay
    relaxed += equilibrium
    # The exact solution lies between ζ(t) and ζ∞, both in [−D, B]; the clip only
    # removes the last-ulp rounding of the formula (e.g. ζ = −D, dt = 0, D = 0.523).
    return np.clip(relaxed, -D, B, out=relaxed)
