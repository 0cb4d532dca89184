"""Velocity commands from acceleration commands, within the acceleration box: what a ROS 2 base is sent.

The controller commands accelerations (a_c, β_c), bounded by |a_c| ≤ a_max and
|β_c| ≤ β_max (eqs. 16 and 19); a ROS 2 base takes velocities. The adapter
integrates, once per control period dt, the robot model's eq. 9:

    v_cmd ← v_cmd + a_c dt,    ω_cmd ← ω_cmd + β_c dt,

so that each step of the commanded velocity is within a_max dt and β_max dt:
the paper's bound carried over to the command stream, whatever the base does
with it. Every function here takes and returns arrays over the robots.
"""

from __future__ import annotations

import numpy as np

from ..core.angles import FloatArray
from ..core.braking import braking_command


def integrate(
    v_cmd: FloatArray,
    omega_cmd: FloatArray,
    linear_accel: FloatArray,
    angular_accel: FloatArray,
    *,
    dt: float,
    a_max: FloatArray | float,
    beta_max: FloatArray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9 for the command: (v_cmd + a dt, ω_cmd + β dt), a and β clipped to the box first.

    The controller's commands are already inside the box; clipping again costs nothing and keeps
    the bound a property of this function alone (a command from a controller with other bounds
    cannot make a larger step).
    """
    a = np.clip(linear_accel, np.negative(a_max), a_max)
    beta = np.clip(angular_accel, np.negative(beta_max), beta_max)
    return np.add(v_cmd, a * dt), np.add(omega_cmd, beta * dt)


def ramp_to_zero(
    v_cmd: FloatArray,
    omega_cmd: FloatArray,
    *,
    dt: float,
    a_max: FloatArray | float,
    beta_max: FloatArray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """One period of the safe stop: each velocity moves towards 0 by at most its bound times dt, never past 0.

    The deceleration is ``core.braking``'s (eq. 6), integrated as any command is, so the ramp
    is the stop a simulated robot makes under its command watchdog.
    """
    a, beta = braking_command(
        np.asarray(v_cmd, dtype=np.float64), np.asarray(omega_cmd, dtype=np.float64),
        a_max=a_max, beta_max=beta_max, dt=dt,
    )  # fmt: skip
    v, omega = np.add(v_cmd, a * dt), np.add(omega_cmd, beta * dt)
    # A ramp ends exactly at rest: what is left after the last step is rounding, not motion.
    v[np.abs(v) < 1e-12] = 0.0
    omega[np.abs(omega) < 1e-12] = 0.0
    return v, omega


def seed(measured: FloatArray, last: FloatArray, has_last: np.ndarray, *, step: FloatArray | float) -> np.ndarray:
    """Where the command integration starts when a robot joins or resumes after a stop.

    From the measured velocity: the law's state is the robot's velocity (eq. 9), and integrating
    from anything else would carry an offset the controller never sees (a base that lagged or
    saturated during the stop, or a robot that was moving when it joined). Where a command was
    already published, the seed is held within one step of it, so the step bound holds across
    the seed too.
    """
    measured = np.asarray(measured, dtype=np.float64)
    bounded = np.clip(measured, np.subtract(last, step), np.add(last, step))
    return np.where(has_last, bounded, measured)
