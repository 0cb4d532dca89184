"""The interface every tracking law follows: the fleet's controller, ``zentrack simulate`` and ``compare``.

A law turns, for N robots at step k, the reference, the robot's state and the
error posture (eq. 2 of Xu & Yang) into acceleration commands for the robot
model (eq. 9). It reports two commands:

* ``commanded_*``: what the law asks for before any limiter. For a velocity
  law (Kanayama, pure pursuit) that is (v_des − v)/dt, the acceleration that
  reaches its velocity in one period; for an acceleration law (backstepping,
  Xu–Yang) it is the law's output. This is what the paper's claim is about:
  Xu–Yang's commands lie in the box by construction (eqs. 16, 19).
* ``linear_accel``/``angular_accel``: what is sent to the robot, after the
  law's own limiter, rate limiter or smoother; always inside the box, and
  ``step_law`` clamps them to it once more (``in_box``) for any law, so the
  box of eq. 6 holds whatever law runs: the controller and the closed loop
  both step a law through it.

A law may keep state between steps (Xu–Yang's shunting activities); it is a
tuple of (N,) arrays, one entry per robot, and ``()`` for a stateless law. The
law itself is pure: its robots' state is held by the caller (``FleetLaw`` for
the controller, the closed loop for a simulation), which can therefore start
it (``start``), select robots' rows of it, copy it and append to it without
the law knowing.

What a law may read ahead (``LawInputs.trajectory``) is the caller's choice:
the controller knows only each robot's newest reference, so it looks ahead
along that reference's arc (``newest_reference_inputs``, eqs. 10-11), and so
does ``zentrack simulate``; ``compare`` gives the planned path itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np

from ..angles import FloatArray, wrap_angle
from ..error_posture import ErrorPosture
from ..reference_path import ReferenceArrays, advance_reference
from ..robot_model import RobotState

Trajectory = Callable[[FloatArray], ReferenceArrays]
"""The reference of each robot at its own time τ (shape (N,)): what a look-ahead law reads ahead on."""

Memory = tuple[FloatArray, ...]


class AccelBox(NamedTuple):
    """The acceleration box of eq. 6: |a| ≤ a_max, |β| ≤ β_max."""

    a_max: float
    beta_max: float


class LawInputs(NamedTuple):
    """What a law sees at step k, for N robots."""

    t: float
    reference: ReferenceArrays  # p_t(t), v_t, ω_t
    state: RobotState  # p_c, v_c, ω_c
    errors: ErrorPosture  # eq. 2, in the reference frame
    trajectory: Trajectory


class LawOutput(NamedTuple):
    """The commands of one step, each of shape (N,)."""

    commanded_linear_accel: FloatArray
    commanded_angular_accel: FloatArray
    linear_accel: FloatArray
    angular_accel: FloatArray


class StatelessLaw(NamedTuple):
    """A law that keeps nothing between steps (its memory is ``()``): ``commands`` of each step's inputs,
    the box and dt. Kanayama's, pure pursuit's and backstepping's, each with its gains bound in."""

    name: str
    commands: Callable[[LawInputs, AccelBox, float], LawOutput]

    def start(self, n: int) -> Memory:
        return ()

    def step(self, memory: Memory, inputs: LawInputs, box: AccelBox, dt: float) -> tuple[Memory, LawOutput]:
        return memory, self.commands(inputs, box, dt)


class TrackingLaw(Protocol):
    """A tracking law: the controller's (``FleetLaw``) and the closed loop's (``core.simulation``)."""

    @property
    def name(self) -> str: ...

    def start(self, n: int) -> Memory:
        """The state of N robots at t = 0."""
        ...

    def step(self, memory: Memory, inputs: LawInputs, box: AccelBox, dt: float) -> tuple[Memory, LawOutput]:
        """One control step: the next state and the commands."""
        ...


def in_box(output: LawOutput, box: AccelBox) -> LawOutput:
    """The commands sent, clamped to the box of eq. 6 (eqs. 16 and 19 for Xu–Yang, whose are already in it).

    Every law's own limiter already keeps them there, so this changes no value
    (a clip of a value inside its bounds is that value, bit for bit); it is
    the one place that makes the box a property of the controller, not of
    each law."""
    return output._replace(
        linear_accel=np.clip(output.linear_accel, -box.a_max, box.a_max),
        angular_accel=np.clip(output.angular_accel, -box.beta_max, box.beta_max),
    )


def step_law(law: TrackingLaw, memory: Memory, inputs: LawInputs, box: AccelBox, dt: float) -> tuple[Memory, LawOutput]:
    """One step of ``law``, its commands in the box (``in_box``)."""
    memory, output = law.step(memory, inputs, box, dt)
    return memory, in_box(output, box)


def newest_reference_inputs(reference: ReferenceArrays, state: RobotState, errors: ErrorPosture) -> LawInputs:
    """What a law sees from each robot's newest reference alone (the controller's view): time 0 is now,
    and the path ahead is that reference carried along its arc (``advance_reference``, eqs. 10-11)."""

    def along_the_arc(tau: FloatArray) -> ReferenceArrays:
        return advance_reference(reference, tau)

    return LawInputs(0.0, reference, state, errors, along_the_arc)


def robot_frame_error(reference: ReferenceArrays, state: RobotState) -> ErrorPosture:
    """Kanayama's error posture p_e = T_e (p_r − p_c): the reference in the *robot's* frame.

    x_e = cos θ_c Δx + sin θ_c Δy, y_e = −sin θ_c Δx + cos θ_c Δy, θ_e = θ_r − θ_c
    (wrapped). Xu & Yang's eq. 2 uses the reference frame instead (θ_t for θ_c).
    """
    dx = reference.x - state.x
    dy = reference.y - state.y
    cos_c, sin_c = np.cos(state.theta), np.sin(state.theta)
    theta_e = wrap_angle(reference.theta - state.theta)
    return ErrorPosture(cos_c * dx + sin_c * dy, -sin_c * dx + cos_c * dy, theta_e)


def rate_limit(
    v_des: FloatArray, omega_des: FloatArray, state: RobotState, box: AccelBox | tuple[float, float], dt: float
) -> LawOutput:
    """Reach (v_des, ω_des) as fast as the box allows: the usual rate limiter of a velocity law.

    The commanded accelerations are (v_des − v)/dt and (ω_des − ω)/dt (one
    period to the target); the limiter clamps each to the box, i.e. it clamps
    the change of velocity per period to a_max·dt and β_max·dt. Feedback is the
    robot's measured (v, ω) (Nav2's velocity smoother in closed-loop mode).
    """
    a_max, beta_max = box
    commanded_a = (v_des - state.v) / dt
    commanded_beta = (omega_des - state.omega) / dt
    return LawOutput(
        commanded_a,
        commanded_beta,
        np.clip(commanded_a, -a_max, a_max),
        np.clip(commanded_beta, -beta_max, beta_max),
    )
