"""Regulated Pure Pursuit (Macenski, Singh, Martín & Ginés, "Regulated pure pursuit for robot
path tracking", Autonomous Robots 2023; Nav2's ``nav2_regulated_pure_pursuit_controller``),
adapted to a moving reference, followed by Nav2's ``nav2_velocity_smoother``.

Pure pursuit (Coulter 1992) steers on the arc through a carrot at look-ahead
distance L: with the carrot at (x_L, y_L) in the robot's frame the curvature is

    κ = 2 y_L / (x_L² + y_L²),   ω = v κ.

Nav2's regulations, as used here:

* velocity-scaled look-ahead L = clip(|v| · lookahead_time, min_lookahead, max_lookahead);
* carrot: the first point of the path at distance L from the robot, searched
  from the robot's closest point on the path; a robot farther than L from the
  path steers at its closest point (Nav2 takes the first pruned pose then);
* curvature regulation: below ``regulated_min_radius`` the speed scales by
  radius/regulated_min_radius, not below ``regulated_min_speed``;
* rotate to heading: when the carrot is more than ``rotate_min_angle`` off the
  robot's heading the robot stops and turns at ``rotate_speed``, slowed to
  sqrt(2 β_max |angle|) near the heading so that it can stop there (a
  stopping-distance bound added here: without it the turn overshoots the
  threshold back and forth under the smoother's β_max).

Adaptation to tracking a *moving* reference (Nav2 follows a path, not a time):
Nav2's approach scaling slows the robot as it nears a fixed goal; here the goal
is the reference point p_t(t), which moves. The speed is the reference's plus a
proportional correction of the along-path lag s_lag (the path distance from the
robot's closest point to p_t(t), positive when the robot is behind):

    v = clip(v_r + k_lag s_lag, 0, v_max),

so a robot behind catches up and a robot ahead slows down or waits, as
approach scaling stops at the goal. Forward only (Nav2's default, no reversing).

The velocity smoother clamps each velocity's change per period to the box
(its ``max_accel``/``max_decel`` set to ±a_max, ±β_max, closed-loop feedback
from odometry), with its ``scale_velocities`` option: when one axis is
limited, the other's change is scaled by the same factor, so a robot starting
from rest keeps pure pursuit's curvature ω/v instead of spinning on the spot
while its speed ramps up (``velocity_smoother``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from ..angles import FloatArray
from ..robot_model import RobotState
from .kanayama import Gain
from .law import (
    AccelBox,
    LawInputs,
    LawOutput,
    StatelessLaw,
    Trajectory,
    rate_limit,
    robot_frame_error,
)

_PROJECTION_ITERATIONS = 4


class PurePursuitGains(NamedTuple):
    lookahead_time: Gain  # s
    min_lookahead: Gain  # m
    max_lookahead: Gain  # m
    k_lag: Gain  # 1/s
    rotate_min_angle: Gain  # rad
    rotate_speed: float = 1.8  # rad/s, Nav2's default rotate_to_heading_angular_vel
    regulated_min_radius: float = 0.9  # m, Nav2's default regulated_linear_scaling_min_radius
    regulated_min_speed: float = 0.25  # m/s, Nav2's default regulated_linear_scaling_min_speed
    v_max: float = 2.0  # m/s, the most the robot may use to catch up
    scale_velocities: bool | np.ndarray = True  # the velocity smoother's option of that name (per robot)


def closest_time(trajectory: Trajectory, t: float, state: RobotState) -> FloatArray:
    """τ* per robot: the time of the reference path's point closest to the robot.

    Newton on the along-path error e_x(τ) (eq. 2 at p_t(τ)), whose derivative
    is v_r + ω_r e_y; τ starts at t. Exact in one step on a line; a few steps on
    an arc, the step bounded to a quarter turn so a robot near a circle's centre
    does not jump around it.
    """
    tau = np.full(state.x.shape, t, dtype=np.float64)
    for _ in range(_PROJECTION_ITERATIONS):
        reference = trajectory(tau)
        cos_t, sin_t = np.cos(reference.theta), np.sin(reference.theta)
        dx, dy = reference.x - state.x, reference.y - state.y
        e_x = dx * cos_t + dy * sin_t
        e_y = -dx * sin_t + dy * cos_t
        slope = np.maximum(reference.v + reference.omega * e_y, 0.2 * reference.v)
        moving = slope > 0.0
        step = np.where(moving, e_x / np.where(moving, slope, 1.0), 0.0)
        quarter_turn = 0.5 * np.pi / np.maximum(np.abs(reference.omega), 1e-9)
        tau = tau - np.clip(step, -quarter_turn, quarter_turn)
    return tau


def pure_pursuit_velocity(
    trajectory: Trajectory, t: float, state: RobotState, gains: PurePursuitGains, beta_max: float
) -> tuple[FloatArray, FloatArray]:
    """(v_des, ω_des) of Regulated Pure Pursuit on a moving reference."""
    tau = closest_time(trajectory, t, state)
    nearest = trajectory(tau)
    distance = np.hypot(nearest.x - state.x, nearest.y - state.y)
    lookahead = np.clip(np.abs(state.v) * gains.lookahead_time, gains.min_lookahead, gains.max_lookahead)
    # The carrot L from the robot along the path: exact on a line, close on an arc of radius ≫ L.
    along = np.sqrt(np.maximum(lookahead**2 - distance**2, 0.0))
    speed_r = np.maximum(nearest.v, 1e-9)
    carrot = trajectory(tau + along / speed_r)
    x_l, y_l, _ = robot_frame_error(carrot, state)
    curvature = 2.0 * y_l / np.maximum(x_l**2 + y_l**2, 1e-12)

    lag = nearest.v * (t - tau)  # path distance from the robot's closest point to p_t(t)
    v = np.clip(nearest.v + gains.k_lag * lag, 0.0, gains.v_max)
    radius = 1.0 / np.maximum(np.abs(curvature), 1e-12)
    regulated = v * np.minimum(1.0, radius / gains.regulated_min_radius)
    v = np.where(v > gains.regulated_min_speed, np.maximum(regulated, gains.regulated_min_speed), v)
    omega = v * curvature

    angle = np.arctan2(y_l, x_l)
    rotate = np.abs(angle) > gains.rotate_min_angle
    v = np.where(rotate, 0.0, v)
    turn_rate = np.minimum(gains.rotate_speed, np.sqrt(2.0 * beta_max * np.abs(angle)))
    omega = np.where(rotate, np.sign(angle) * turn_rate, omega)
    return v, omega


def velocity_smoother(
    v_des: FloatArray,
    omega_des: FloatArray,
    state: RobotState,
    box: AccelBox,
    dt: float,
    *,
    scale_velocities: bool | np.ndarray,
) -> LawOutput:
    """Nav2's velocity smoother: each velocity's change per period clamped to ±a_max·dt, ±β_max·dt.

    With ``scale_velocities`` both changes are multiplied by the factor η ∈ (0, 1]
    of the more limited axis (η = a_max·dt/|Δv| or β_max·dt/|Δω|), which keeps the
    direction of the change (Δv, Δω) and stays in the box.
    """
    limited = rate_limit(v_des, omega_des, state, box, dt)
    if not np.any(scale_velocities):
        return limited
    commanded_a, commanded_beta = limited.commanded_linear_accel, limited.commanded_angular_accel
    eta_a = np.where(np.abs(commanded_a) > box.a_max, box.a_max / np.maximum(np.abs(commanded_a), 1e-300), 1.0)
    eta_beta = np.where(
        np.abs(commanded_beta) > box.beta_max, box.beta_max / np.maximum(np.abs(commanded_beta), 1e-300), 1.0
    )
    eta = np.minimum(eta_a, eta_beta)
    # η scales a value at most as large as the bound's, so the result is in the box; the clip absorbs rounding.
    return LawOutput(
        commanded_a,
        commanded_beta,
        np.where(scale_velocities, np.clip(eta * commanded_a, -box.a_max, box.a_max), limited.linear_accel),
        np.where(scale_velocities, np.clip(eta * commanded_beta, -box.beta_max, box.beta_max), limited.angular_accel),
    )


def pure_pursuit_commands(gains: PurePursuitGains, inputs: LawInputs, box: AccelBox, dt: float) -> LawOutput:
    """Regulated Pure Pursuit and the velocity smoother."""
    v_des, omega_des = pure_pursuit_velocity(inputs.trajectory, inputs.t, inputs.state, gains, box.beta_max)
    return velocity_smoother(v_des, omega_des, inputs.state, box, dt, scale_velocities=gains.scale_velocities)


def pure_pursuit_law(gains: PurePursuitGains) -> StatelessLaw:
    return StatelessLaw("pure-pursuit", functools.partial(pure_pursuit_commands, gains))
