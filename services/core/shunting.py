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

from zentrack.services.core.angles import FloatArray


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
    s_plus = np.maximum(e, 0.0)
    s_minus = np.maximum(-e, 0.0)
    rate = A + s_plus + s_minus
    equilibrium = (B * s_plus - D * s_minus) / rate
    relaxed = equilibrium + (activity - equilibrium) * np.exp(-rate * dt)
    # The exact solution lies between ζ(t) and ζ∞, both in [−D, B]; the clip only
    # removes the last-ulp rounding of the formula (e.g. ζ = −D, dt = 0, D = 0.523).
    return np.clip(relaxed, -D, B)
