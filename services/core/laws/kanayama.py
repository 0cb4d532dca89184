"""Kanayama, Kimura, Miyazaki & Noguchi (1990), "A stable tracking control method for an
autonomous mobile robot" (ICRA 1990): the kinematic tracking law, deployed behind a rate limiter.

With the error posture in the robot's frame, p_e = (x_e, y_e, θ_e) = T_e (p_r − p_c)
(``law.robot_frame_error``), the control rule is

    v = v_r cos θ_e + K_x x_e,
    ω = ω_r + v_r (K_y y_e + K_θ sin θ_e),

asymptotically stable for K_x, K_y, K_θ > 0 on a reference with v_r > 0 when the
robot *executes* (v, ω). The law outputs velocities; a robot with an acceleration
box receives them through a rate limiter (``law.rate_limit``), which is where the
Lyapunov argument stops holding: the limiter is outside the law's design.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from ..angles import FloatArray
from ..error_posture import ErrorPosture
from ..reference_path import ReferenceArrays
from .law import (
    AccelBox,
    LawInputs,
    LawOutput,
    StatelessLaw,
    rate_limit,
    robot_frame_error,
)

Gain = float | FloatArray  # one per robot when a gain search runs many candidates at once


class KanayamaGains(NamedTuple):
    k_x: Gain  # 1/s
    k_y: Gain  # 1/m²
    k_theta: Gain  # 1/m


def kanayama_velocity(
    errors: ErrorPosture, reference: ReferenceArrays, gains: KanayamaGains
) -> tuple[FloatArray, FloatArray]:
    """The control rule: (v, ω) from the robot-frame error posture and (v_r, ω_r)."""
    x_e, y_e, theta_e = errors
    v = reference.v * np.cos(theta_e) + gains.k_x * x_e
    omega = reference.omega + reference.v * (gains.k_y * y_e + gains.k_theta * np.sin(theta_e))
    return v, omega


def kanayama_commands(gains: KanayamaGains, inputs: LawInputs, box: AccelBox, dt: float) -> LawOutput:
    """The Kanayama law followed by the rate limiter of the box."""
    v_des, omega_des = kanayama_velocity(robot_frame_error(inputs.reference, inputs.state), inputs.reference, gains)
    return rate_limit(v_des, omega_des, inputs.state, box, dt)


def kanayama_law(gains: KanayamaGains) -> StatelessLaw:
    return StatelessLaw("kanayama", functools.partial(kanayama_commands, gains))
