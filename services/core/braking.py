"""The safe stop: the command that brings a robot to rest within its acceleration box.

Used by the robot's command watchdog (no valid command for too long) and by
the controller when a robot's reference is stale. Each velocity is driven to
zero at the largest deceleration the box allows (eq. 6), and never past zero:
in the last period the deceleration is exactly v/dt (resp. ω/dt), so the robot
stops instead of reversing.
"""

from __future__ import annotations

import numpy as np

from zentrack.services.core.angles import FloatArray


def braking_command(
    v: FloatArray, omega: FloatArray, *, a_max: float, beta_max: float, dt: float
) -> tuple[FloatArray, FloatArray]:
    """(a, β) that decelerate (v, ω) towards 0 with |a| ≤ a_max, |β| ≤ β_max."""
    a = -np.sign(v) * np.minimum(a_max, np.abs(v) / dt)
    beta = -np.sign(omega) * np.minimum(beta_max, np.abs(omega) / dt)
    return a, beta


def stopping_time(v: FloatArray, omega: FloatArray, *, a_max: float, beta_max: float) -> FloatArray:
    """Time to rest under ``braking_command``: max(|v|/a_max, |ω|/β_max)."""
    return np.maximum(np.abs(v) / a_max, np.abs(omega) / beta_max)
