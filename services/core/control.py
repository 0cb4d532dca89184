"""The Xu-Yang control law: linear (eqs. 15-16) and steering (eqs. 17-19) control.

The controller keeps one piece of state per robot: the two shunting
activities v_s1 (linear) and ω_s1 (steering) of eq. 14. Everything else is a
function of the current error posture and velocities, so one step is a pure
function ``control_step`` of (activities, inputs, parameters); the robots'
activities are held by their caller (``laws.fleet_law``, ``core.simulation``).

Order of one control step k (a decision the paper leaves open):
1. errors e(k) (eq. 2) and their rates ė(k) (eq. 3) from the postures and
   velocities at k;
2. the shunting activities are advanced over the period with the input of
   step k held (``shunting_step``), and the advanced value enters the
   switching functions, so a new error is felt in the same step;
3. a_c(k), β_c(k) by eqs. 15-16 and 17-19, saturated to the box.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ...schemas.config import ControllerParams
from .angles import FloatArray, broadcast_shape, wrap_angle_inplace
from .error_posture import ErrorPosture, error_dynamics, error_posture
from .landing_curve import landing_curve
from .shunting import shunting_step


class ShuntingActivities(NamedTuple):
    """The controller's state per robot: v_s1 (eq. 15) and ω_s1 (eq. 18)."""

    v_s1: FloatArray
    omega_s1: FloatArray

    @classmethod
    def zeros(cls, n: int) -> ShuntingActivities:
        return cls(np.zeros(n), np.zeros(n))


class ControlInputs(NamedTuple):
    """What the controller needs for N robots at one step, each of shape (N,)."""

    x_t: FloatArray
    y_t: FloatArray
    theta_t: FloatArray
    v_t: FloatArray
    omega_t: FloatArray
    x_c: FloatArray
    y_c: FloatArray
    theta_c: FloatArray
    v_c: FloatArray
    omega_c: FloatArray


class ControlOutput(NamedTuple):
    """The commands of one step and what produced them, each of shape (N,)."""

    linear_accel: FloatArray
    angular_accel: FloatArray
    errors: ErrorPosture
    landing_heading_error: FloatArray  # θ_p − θ_c, wrapped
    omega_p: FloatArray


def saturate(value: FloatArray, bound: float) -> FloatArray:
    """Eqs. 16 and 19: ``value`` clipped to [−bound, bound]."""
    return np.clip(value, -bound, bound)


def forward_only(linear_accel: FloatArray, v_c: FloatArray, *, a_max: float, dt: float) -> FloatArray:
    """Keep v_c ≥ 0: a_c ≥ −v_c/dt, and a robot already reversing accelerates forward.

    a_c ← max(a_c, min(a_max, −v_c/dt)), still inside the box of eq. 16. The
    landing curve (eq. 17) and the Lyapunov argument (section 3.5) assume a
    robot driving forward: reversing along θ_p moves it away from its path.
    Without this bound a robot that starts far ahead of its reference on a
    circle reverses, ends up perpendicular to the path where cos e_θ ≈ 0
    leaves eq. 15 no authority over e_x, and its speed runs away (ERRATA 8).
    With it, such a robot stops, turns onto its landing curve and waits for the
    reference to come by.
    """
    # max(a_c, min(a_max, (−v_c) / dt)), the operands in that order, with out=.
    floor = np.negative(v_c, out=np.empty(broadcast_shape(linear_accel, v_c)))
    floor /= dt
    # v_c + (−v_c/dt)·dt can round to just below zero (an ulp of v_c): raise such a floor an ulp at a
    # time until the robot model's v_c + a_c·dt is ≥ 0 (found by hypothesis with v_c = 2.8e-35).
    speed = np.multiply(floor, dt)
    for _ in range(4):
        speed += v_c
        if not (speed < 0.0).any():
            break
        np.copyto(floor, np.nextafter(floor, np.inf), where=speed < 0.0)
        np.multiply(floor, dt, out=speed)
    np.minimum(a_max, floor, out=floor)
    return np.maximum(linear_accel, floor, out=floor)


def linear_switching(e_x: FloatArray, e_x_rate: FloatArray, v_s1: FloatArray, *, a_max: float) -> FloatArray:
    """Eq. 15: v_s = ė_x + sqrt(2 a_max |e_x|) · v_s1."""
    # ė_x + sqrt((2 a_max) |e_x|) v_s1, the same operations with out=.
    v_s = np.abs(e_x, out=np.empty(broadcast_shape(e_x, e_x_rate, v_s1)))
    v_s *= 2.0 * a_max
    np.sqrt(v_s, out=v_s)
    v_s *= v_s1
    v_s += e_x_rate
    return v_s


def angular_switching(
    heading_error: FloatArray,
    omega_p: FloatArray,
    omega_c: FloatArray,
    omega_s1: FloatArray,
    *,
    beta_max: float,
) -> FloatArray:
    """Eq. 18 with β_max for ω_max (ERRATA note 4).

    ω_s = (ω_p − ω_c) + sqrt(2 β_max |θ_p − θ_c|) · ω_s1, with θ_p − θ_c wrapped.
    """
    # (ω_p − ω_c) + sqrt((2 β_max) |θ_p − θ_c|) ω_s1, the same operations with out=.
    shape = broadcast_shape(heading_error, omega_p, omega_c, omega_s1)
    omega_s = np.abs(heading_error, out=np.empty(shape))
    omega_s *= 2.0 * beta_max
    np.sqrt(omega_s, out=omega_s)
    omega_s *= omega_s1
    omega_s += np.subtract(omega_p, omega_c, out=np.empty(shape))
    return omega_s


def control_step(
    activities: ShuntingActivities, inputs: ControlInputs, params: ControllerParams
) -> tuple[ShuntingActivities, ControlOutput]:
    """One control step for N robots: new activities and the acceleration commands."""
    errors = error_posture(inputs.x_t, inputs.y_t, inputs.theta_t, inputs.x_c, inputs.y_c, inputs.theta_c)
    return control_step_from_errors(activities, inputs, errors, params)


def control_step_from_errors(
    activities: ShuntingActivities,
    inputs: ControlInputs,
    errors: ErrorPosture,
    params: ControllerParams,
) -> tuple[ShuntingActivities, ControlOutput]:
    """``control_step`` after eq. 2: ``errors`` must be ``error_posture`` of ``inputs``.

    The offline simulator computes the error posture from cos θ_t and sin θ_t
    evaluated ahead (``error_posture_from_trig``) and enters here, so the
    control law itself has one implementation.
    """
    rates = error_dynamics(errors, inputs.v_t, inputs.omega_t, inputs.v_c, inputs.omega_c)
    landing = landing_curve(
        errors.e_y,
        rates.e_y,
        inputs.omega_t,
        c_e=params.c_e,
        omega_p_max=params.omega_p_max,
    )
    # θ_p − θ_c = (θ_t − θ_c) + (θ_p − θ_t), wrapped (ERRATA, Symbols).
    heading_error = np.add(
        errors.e_theta, landing.landing_angle, out=np.empty(broadcast_shape(errors.e_theta, landing.landing_angle))
    )
    wrap_angle_inplace(heading_error)  # no copy: the sum is a new array

    shunt = {"A": params.A, "B": params.B, "D": params.D, "dt": params.dt}
    v_s1 = shunting_step(activities.v_s1, errors.e_x, **shunt)
    omega_s1 = shunting_step(activities.omega_s1, heading_error, **shunt)

    v_s = linear_switching(errors.e_x, rates.e_x, v_s1, a_max=params.a_max)
    omega_s = angular_switching(heading_error, landing.omega_p, inputs.omega_c, omega_s1, beta_max=params.beta_max)
    linear_accel = saturate(v_s / params.dt, params.a_max)
    if not params.allow_reverse:
        linear_accel = forward_only(linear_accel, inputs.v_c, a_max=params.a_max, dt=params.dt)
    output = ControlOutput(
        linear_accel=linear_accel,
        angular_accel=saturate(omega_s / params.dt, params.beta_max),
        errors=errors,
        landing_heading_error=heading_error,
        omega_p=landing.omega_p,
    )
    return ShuntingActivities(v_s1, omega_s1), output
