"""Fierro & Lewis (1997), "Control of a nonholonomic mobile robot: backstepping kinematics
into dynamics" (J. Robotic Systems 14(3)): a dynamic, acceleration-input tracking law.

The kinematic velocity is Kanayama's (``kanayama.kanayama_velocity``), with
Fierro & Lewis's names for the gains:

    v_c = v_r cos e_3 + k_1 e_1,   ω_c = ω_r + k_2 v_r e_2 + k_3 v_r sin e_3,

e = (e_1, e_2, e_3) the robot-frame error posture. Backstepping makes (v_c, ω_c)
the target of the velocity dynamics: with the robot's inertia normalised out
(the input is an acceleration, as for the robot model's eq. 9) the auxiliary
input is

    u = v̇_c + K_4 (v_c − v),  K_4 = k_4 I,

whose derivative term follows the robot-frame error dynamics

    ė_1 = ω e_2 − v + v_r cos e_3,  ė_2 = −ω e_1 + v_r sin e_3,  ė_3 = ω_r − ω,
    v̇_c = −v_r sin e_3 ė_3 + k_1 ė_1,  ω̇_c = k_2 v_r ė_2 + k_3 v_r cos e_3 ė_3

(the reference's v̇_r = ω̇_r = 0: lines and circles at constant speed). The
output u = (a, β) is then saturated to the box; the saturation is outside the
law's design, as the rate limiter is for Kanayama's.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from ..angles import FloatArray
from ..error_posture import ErrorPosture
from ..reference_path import ReferenceArrays
from ..robot_model import RobotState
from .kanayama import Gain, KanayamaGains, kanayama_velocity
from .law import AccelBox, LawInputs, LawOutput, StatelessLaw, robot_frame_error


class BacksteppingGains(NamedTuple):
    k_1: Gain  # 1/s
    k_2: Gain  # 1/m²
    k_3: Gain  # 1/m
    k_4: Gain  # 1/s, the velocity-error gain of the dynamic extension


def backstepping_accel(
    errors: ErrorPosture, reference: ReferenceArrays, state: RobotState, gains: BacksteppingGains
) -> tuple[FloatArray, FloatArray]:
    """u = v̇_c + K_4 (v_c − v): the linear and angular accelerations, unsaturated."""
    e_1, e_2, e_3 = errors
    v_r, omega_r, v, omega = reference.v, reference.omega, state.v, state.omega
    v_c, omega_c = kanayama_velocity(errors, reference, KanayamaGains(gains.k_1, gains.k_2, gains.k_3))
    e_1_rate = omega * e_2 - v + v_r * np.cos(e_3)
    e_2_rate = -omega * e_1 + v_r * np.sin(e_3)
    e_3_rate = omega_r - omega
    v_c_rate = -v_r * np.sin(e_3) * e_3_rate + gains.k_1 * e_1_rate
    omega_c_rate = gains.k_2 * v_r * e_2_rate + gains.k_3 * v_r * np.cos(e_3) * e_3_rate
    return v_c_rate + gains.k_4 * (v_c - v), omega_c_rate + gains.k_4 * (omega_c - omega)


def backstepping_commands(gains: BacksteppingGains, inputs: LawInputs, box: AccelBox, dt: float) -> LawOutput:
    """Fierro & Lewis's law, its output saturated to the box."""
    errors = robot_frame_error(inputs.reference, inputs.state)
    a, beta = backstepping_accel(errors, inputs.reference, inputs.state, gains)
    return LawOutput(a, beta, np.clip(a, -box.a_max, box.a_max), np.clip(beta, -box.beta_max, box.beta_max))


def backstepping_law(gains: BacksteppingGains) -> StatelessLaw:
    return StatelessLaw("backstepping", functools.partial(backstepping_commands, gains))
