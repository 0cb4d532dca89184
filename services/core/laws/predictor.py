"""The Xu–Yang law behind a state predictor: for a base that lags and whose commands arrive late.

Why the law limit-cycles on such a base. Eqs. 16 and 19 are deadbeat: a_c =
v_s/dt and β_c = ω_s/dt ask for the acceleration that cancels the switching
function in *one* period, which assumes that the command changes (v_c, ω_c)
by (a_c, β_c)·dt before the next step (eq. 9). A base with a first-order lag
τ moves its velocity only α = 1 − e^(−dt/τ) of the way in a period (0.095 at
τ = 0.2 s, dt = 0.02 s), and a latency of d periods shows nothing for d
periods. The law then sees ω_s still unmet, commands β_max again, and winds
the base's set-point far past what it needs: a loop gain of about 1/α with
d + τ/dt periods of phase lag, which the box's saturation bounds into a
limit cycle (the relay oscillation of a bang-bang loop around a dead time).
Heading noise enters through sqrt(2 β_max |θ_p − θ_c|), whose gain is
unbounded at zero error.

The predictor (``Predicted``) gives the law, instead of the odometry, the
robot's state at the step its command will take effect, and the reference at
that step:

1. an internal model of the base, z, driven by the law's own commands as the
   base executes them: the set-point u ← u + (a, β) dt (eq. 9), the velocity
   v ← v + α (u − v) (the lag, ``robot_effects`` M4), the pose along the arc
   of (v, ω) (eqs. 10-11); the commands act on z at once, so z_k stands for
   the robot at k + d_c (d_c: the command latency in periods);
2. the odometry of step k is the robot at k − d_o (d_o: the odometry's
   latency), i.e. z at k − d with d = d_c + d_o; the model is corrected by
   its error there, z ← z + L (odometry − z_{k−d}), every held step of z
   alike, and the set-point by the velocity's error (a fixed-gain observer,
   Luenberger 1964). With L = 1 this is the prediction of Smith (1957) and
   of Artstein (1982) for delayed inputs: the measured state rolled forward
   through the commands already sent; L < 1 also low-passes the odometry's
   noise (the state between measurements is the model's, which the commands
   drive exactly);
3. the law is given the predicted state z_k, with (v_c, ω_c) the set-point u
   (what its command moves in one period, as eq. 9 assumes), and the
   reference at t + d_c dt (read ahead along the path, ``LawInputs.trajectory``),
   with the error posture (eq. 2) between the two.

Its memory is the law's (v_s1, ω_s1) followed by the model: the pose and
velocities held for the last d + 1 steps, the set-point, and whether it has
started (the first odometry a robot reports starts its model).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ....schemas.config import Predictor
from ..angles import FloatArray, wrap_angle
from ..error_posture import error_posture
from ..robot_model import RobotState, arc_step
from .law import AccelBox, LawInputs, LawOutput, Memory, TrackingLaw

POSE = 5
"""Entries of one held step of the model: x, y, θ, v, ω."""


class PredictorSettings(NamedTuple):
    """The base the predictor models: its lag τ (s), its command and odometry latencies (whole periods),
    and the observer's gain L in (0, 1]."""

    lag: float
    command_periods: int
    odometry_periods: int
    gain: float

    @classmethod
    def of(cls, predictor: Predictor, dt: float) -> PredictorSettings:
        """``[controller.predictor]`` at the period dt."""
        return cls(
            predictor.lag,
            predictor.periods(predictor.latency, dt),
            predictor.periods(predictor.odometry_latency, dt),
            predictor.gain,
        )


class Predicted(NamedTuple):
    """``law`` (Xu–Yang's) given the state predicted at the step its command takes effect (module docstring)."""

    law: TrackingLaw
    settings: PredictorSettings
    name: str = "xu-yang-predicted"

    @property
    def held(self) -> int:
        """Steps of the model held: z_{k−d} … z_k."""
        return self.settings.command_periods + self.settings.odometry_periods + 1

    def start(self, n: int) -> Memory:
        law = self.law.start(n)
        return (*law, *(np.zeros(n) for _ in range(POSE * self.held + 2)), np.zeros(n))

    def _model_step(self, now: FloatArray, set_v: FloatArray, set_omega: FloatArray, dt: float) -> FloatArray:
        """The model one period on from ``now`` (x, y, θ, v, ω) under the set-point (``robot_effects`` M4,
        then eqs. 10-11)."""
        lag = self.settings.lag
        alpha = -np.expm1(-dt / lag) if lag > 0 else 1.0
        v = now[3] + alpha * (set_v - now[3])
        omega = now[4] + alpha * (set_omega - now[4])
        x, y, theta = arc_step(now[0], now[1], now[2], v, omega, dt)
        return np.stack((x, y, theta, v, omega))

    def step(self, memory: Memory, inputs: LawInputs, box: AccelBox, dt: float) -> tuple[Memory, LawOutput]:
        settings = self.settings
        law_size = len(memory) - POSE * self.held - 3
        law_memory, model = memory[:law_size], memory[law_size:]
        held = np.stack(model[: POSE * self.held]).reshape(self.held, POSE, -1)  # oldest first
        set_v, set_omega, started = model[-3], model[-2], model[-1]
        odometry = np.stack(inputs.state)
        new = started == 0.0
        if new.any():
            # A robot's first odometry starts its model, at rest in its set-point; until its first command
            # arrives the base executes no acceleration (robot_effects M1), so the model runs on without.
            set_v, set_omega = np.where(new, inputs.state.v, set_v), np.where(new, inputs.state.omega, set_omega)
            held[0] = np.where(new, odometry, held[0])
            for j in range(1, self.held):
                rolled = self._model_step(held[j - 1], set_v, set_omega, dt)
                held[j] = np.where(new, rolled, held[j])
        # (2) the correction at the odometry's step, z_{k−d}, applied to every held step.
        error = odometry - held[0]
        error[2] = wrap_angle(error[2])
        held += settings.gain * error
        held[:, 2] = wrap_angle(held[:, 2])
        # The set-point too, by the velocity's error: a command the base dropped or executed twice (a jitter
        # that lets a newer command overtake one) leaves its set-point off the model's, which the velocity,
        # settling on its set-point, shows.
        set_v, set_omega = set_v + settings.gain * error[3], set_omega + settings.gain * error[4]
        now = held[-1]
        predicted = RobotState(now[0], now[1], now[2], set_v, set_omega)
        # (3) the reference when the command takes effect, and the error posture to it (eq. 2).
        ahead = settings.command_periods * dt
        reference = inputs.trajectory(np.full(now[0].shape, inputs.t + ahead)) if ahead else inputs.reference
        errors = error_posture(reference.x, reference.y, reference.theta, predicted.x, predicted.y, predicted.theta)
        predicted_inputs = inputs._replace(reference=reference, state=predicted, errors=errors)
        law_memory, output = self.law.step(law_memory, predicted_inputs, box, dt)
        # (1) the model moves with the command sent, as the base will execute it (eq. 9, the lag, eqs. 10-11).
        a = np.clip(output.linear_accel, -box.a_max, box.a_max)
        beta = np.clip(output.angular_accel, -box.beta_max, box.beta_max)
        set_v, set_omega = set_v + a * dt, set_omega + beta * dt
        following = self._model_step(now, set_v, set_omega, dt)
        held = np.concatenate((held[1:], following[None]))
        model_memory = (*held.reshape(POSE * self.held, -1), set_v, set_omega, np.ones_like(set_v))
        return (*law_memory, *model_memory), output
