"""Robot models: what a real base adds to the ideal robot of eqs. 9-11 (docs/controller.md, "Robot models").

One step k → k + 1 of N robots, each effect off for a robot whose model does
not set it (and then its numbers are those of ``robot_model.robot_step``, bit
for bit):

1. latency and jitter (``command``): the command sent at step k takes effect
   at step k + d_k, d_k = ⌊(latency + jitter·u_k)/dt + ½⌋ whole periods, u_k
   uniform in [0, 1); each period the robot executes the newest command that
   has arrived (zero acceleration before the first);
2. (``move``) the box of eq. 6 (``saturate_command``), then the velocity
   set-point of eq. 9, u(k+1) = u(k) + (a, β) dt, saturated as the wheels
   saturate (eq. 5 inverted, each wheel clipped to ±max_wheel_speed);
3. lag: v(k+1) = v(k) + α (u(k+1) − v(k)), α = 1 − e^(−dt/τ), the exact
   discretisation of τ v̇ = u − v under a set-point held over the period (ω alike);
4. slip: the robot moves on the arc of ((1 − s_k) v, (1 − s_k) ω) (eqs.
   10-11), s_k the slip or drawn in [low, high]; v and ω stay the wheels'
   speeds, which the odometry reports;
5. (``observe``) odometry of step j: dead reckoning with a heading error
   δ_j = drift · j dt, p̂(j) = p̂(j−1) + R(δ_j)(p(j) − p(j−1)) and θ̂ = θ + δ_j,
   plus Gaussian noise of position_noise (x and y) and heading_noise (θ);
   then delayed as the commands are, by odometry_latency + jitter.

The random draws are ``seeded_noise``'s, a function of the robot's key, the
step and the channel alone, so that any split of the robots into processes
draws the same numbers: lockstep equals ``simulate`` bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...schemas.config import RobotLimits
from ...schemas.robot_model import RobotModel
from .angles import FloatArray, wrap_angle
from .robot_model import LimitArrays, RobotState, arc_step, saturate_command
from .seeded_noise import Keys, normal_pair, robot_keys, uniform

COMMAND_JITTER, ODOMETRY_JITTER, POSITION_NOISE, HEADING_NOISE, SLIP = range(5)
"""The channels of ``seeded_noise`` each random part draws from."""
IntArray = NDArray[np.int64]


class DelayLine:
    """Values sent at step k that arrive at step k + d (whole periods); what is read is the newest arrived.

    "Newest" is by the sender's sequence number, so a value overtaken by a
    newer one (a jitter shorter than its predecessor's) is never read, as a
    base drops a command older than the one it executes. Holds ``depth``
    values per robot: a value is read or overtaken within ``depth`` − 1 steps.
    """

    def __init__(self, held: FloatArray, held_seq: IntArray, depth: int, *, constant: bool) -> None:
        channels, n = held.shape
        self.values = np.zeros((depth, channels, n))
        self.seq = np.full((depth, n), -1, dtype=np.int64)
        self.due = np.zeros((depth, n), dtype=np.int64)
        self.held, self.held_seq = held.copy(), held_seq.copy()
        self.constant = constant
        self._robots = np.arange(n)
        self._channel_rows = np.arange(channels)[:, None] * n + self._robots  # flat index of (channel, robot)

    def pass_through(self, k: int, values: FloatArray, seq: IntArray, delay: IntArray) -> FloatArray:
        """Send ``values`` (channels, N) of sequence numbers ``seq`` at step k, to arrive after ``delay``
        steps; returns the newest values arrived by step k (channels, N), kept until the next call."""
        depth, n = self.seq.shape
        slot = k % depth
        self.values[slot], self.seq[slot], self.due[slot] = values, seq, k + delay
        if self.constant:
            # Each robot's delay never changes (no jitter), and sequence numbers only grow: what arrives
            # at k is what was sent at k − d, one gather from its slot.
            arriving = (k - delay) % depth
            sent = self.seq.reshape(-1).take(arriving * n + self._robots)
            newer = sent > self.held_seq
            np.copyto(self.held_seq, sent, where=newer)
            np.copyto(self.held, self.values.reshape(-1).take(arriving * (n * len(self.held)) + self._channel_rows),
                      where=newer)  # fmt: skip
            return self.held
        # Slot by slot (a few): an argmax over slots and a gather cost twice as much at N = 1,000.
        for due, sent, held in zip(self.due, self.seq, self.values, strict=True):
            newer = (due <= k) & (sent > self.held_seq)
            np.copyto(self.held_seq, sent, where=newer)
            np.copyto(self.held, held, where=newer)
        return self.held


@dataclass
class EffectsMemory:
    """What the models remember between steps: the velocity set-point, the delay lines, the odometry's
    dead reckoning and the odometry the robots report now."""

    set_v: FloatArray
    set_omega: FloatArray
    commands: DelayLine | None
    odometry: DelayLine | None
    dead_reckoning: tuple[FloatArray, FloatArray, FloatArray, FloatArray]  # x̂, ŷ, and the true x, y it follows
    start_step: int
    reported: RobotState


def _column(models: Sequence[RobotModel], name: str) -> FloatArray:
    return np.array([float(getattr(m, name) or 0.0) for m in models], dtype=np.float64)


class RobotEffects:
    """The models of N robots as one array per parameter (``of`` builds it; None when every effect is off)."""

    def __init__(self, models: Sequence[RobotModel], ids: Sequence[str], dt: float) -> None:
        self.dt = dt
        self.keys: Keys = robot_keys([m.seed or 0 for m in models], ids)
        lag = _column(models, "lag")
        self.has_lag = lag > 0
        # α = 1 − e^(−dt/τ), written with expm1 for precision at τ ≫ dt; 1 where there is no lag (unused).
        self.alpha = np.where(self.has_lag, -np.expm1(-dt / np.where(self.has_lag, lag, 1.0)), 1.0)
        self.latency, self.odometry_latency = _column(models, "latency"), _column(models, "odometry_latency")
        self.jitter = _column(models, "jitter")
        self.position_noise, self.heading_noise = _column(models, "position_noise"), _column(models, "heading_noise")
        self.drift = _column(models, "drift")
        slips = [m.slip if isinstance(m.slip, tuple) else (m.slip or 0.0, m.slip or 0.0) for m in models]
        self.slip_low = np.array([low for low, _ in slips], dtype=np.float64)
        self.slip_spread = np.array([high - low for low, high in slips], dtype=np.float64)
        self.has_wheels = np.array([m.max_wheel_speed is not None for m in models])
        self.half_base = np.where(self.has_wheels, 0.5 * _column(models, "wheel_base"), 1.0)
        self.radius = np.where(self.has_wheels, _column(models, "wheel_radius"), 1.0)
        self.max_wheel_speed = np.where(self.has_wheels, _column(models, "max_wheel_speed"), np.inf)

    @classmethod
    def of(cls, models: Sequence[RobotModel | None], ids: Sequence[str], dt: float) -> RobotEffects | None:
        """The models of robots ``ids`` (None for a robot without one); None when no robot has an effect."""
        if not any(m is not None and m.fields().keys() - {"seed"} for m in models):
            return None
        return cls([m or RobotModel() for m in models], ids, dt)

    def take(self, rows: NDArray[np.intp]) -> RobotEffects:
        """The models of robots ``rows`` (a reordering or a subset), each robot keeping its own key."""
        taken = object.__new__(RobotEffects)
        for name, value in vars(self).items():
            setattr(taken, name, value[rows] if isinstance(value, np.ndarray) else value)
        return taken

    # Delays

    def _delays(self, latency: FloatArray, k: int, channel: int) -> IntArray:
        """d_k = ⌊(latency + jitter·u_k)/dt + ½⌋: the delay in whole periods of what is sent at step k."""
        seconds = latency + self.jitter * uniform(self.keys, k, channel) if self.jitter.any() else latency
        return np.floor(seconds / self.dt + 0.5).astype(np.int64)

    def _delay_line(self, latency: FloatArray, held: FloatArray, held_seq: IntArray) -> DelayLine | None:
        depth = int(np.floor((latency + self.jitter).max() / self.dt + 0.5)) + 1
        return None if depth == 1 else DelayLine(held, held_seq, depth, constant=not self.jitter.any())

    def start(self, state: RobotState, k: int = 0) -> EffectsMemory:
        """The models of robots in ``state`` at step k: at rest in their set-points, nothing in transit, the
        odometry of step k their state (with its noise)."""
        n = len(state.x)
        memory = EffectsMemory(
            set_v=state.v.copy(), set_omega=state.omega.copy(),
            commands=self._delay_line(self.latency, np.zeros((2, n)), np.full(n, -1, dtype=np.int64)),
            odometry=None, dead_reckoning=(state.x, state.y, state.x, state.y), start_step=k, reported=state,
        )  # fmt: skip
        memory.reported = self._measure(memory, k, state)
        held = np.stack(memory.reported)
        memory.odometry = self._delay_line(self.odometry_latency, held, np.full(n, k, dtype=np.int64))
        return memory

    def command(
        self, memory: EffectsMemory, k: int, a: FloatArray, beta: FloatArray, seq: IntArray
    ) -> tuple[FloatArray, FloatArray]:
        """The command each robot executes at step k, given the newest it was sent (``a``, ``beta``, of
        sequence numbers ``seq``): the newest that has arrived (item 1 of the module's list)."""
        if memory.commands is None:
            return a, beta
        delays = self._delays(self.latency, k, COMMAND_JITTER)
        held = memory.commands.pass_through(k, np.stack((a, beta)), seq, delays)
        return held[0].copy(), held[1].copy()

    # Motion

    def saturate_wheels(self, v: FloatArray, omega: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(v, ω) after each wheel is clipped to ±max_wheel_speed (eq. 5 inverted, then eq. 5)."""
        limit = self.max_wheel_speed
        turn = omega * self.half_base
        right = np.clip((v + turn) / self.radius, -limit, limit)
        left = np.clip((v - turn) / self.radius, -limit, limit)
        v_wheels = 0.5 * self.radius * (right + left)
        omega_wheels = 0.5 * self.radius * (right - left) / self.half_base
        return np.where(self.has_wheels, v_wheels, v), np.where(self.has_wheels, omega_wheels, omega)

    def move(
        self,
        memory: EffectsMemory,
        k: int,
        state: RobotState,
        a: FloatArray,
        beta: FloatArray,
        limits: RobotLimits | LimitArrays,
    ) -> RobotState:
        """The true state at k + 1 of robots at ``state`` executing (a, β) (items 2-4 of the module's list)."""
        dt = self.dt
        a, beta = saturate_command(a, beta, limits)
        set_v, set_omega = memory.set_v + a * dt, memory.set_omega + beta * dt
        if self.has_wheels.any():
            set_v, set_omega = self.saturate_wheels(set_v, set_omega)
        memory.set_v, memory.set_omega = set_v, set_omega
        v, omega = set_v, set_omega
        if self.has_lag.any():
            v = np.where(self.has_lag, state.v + self.alpha * (set_v - state.v), set_v)
            omega = np.where(self.has_lag, state.omega + self.alpha * (set_omega - state.omega), set_omega)
        v_moved, omega_moved = v, omega
        if self.slip_low.any() or self.slip_spread.any():
            kept = 1.0 - (self.slip_low + self.slip_spread * uniform(self.keys, k, SLIP))
            v_moved, omega_moved = v * kept, omega * kept
        x, y, theta = arc_step(state.x, state.y, state.theta, v_moved, omega_moved, dt)
        return RobotState(x, y, theta, v, omega)

    # Odometry

    def _measure(self, memory: EffectsMemory, j: int, state: RobotState) -> RobotState:
        """The odometry measured at step j of robots at ``state``: dead reckoning with the drift, and noise."""
        x, y, theta = state.x, state.y, state.theta
        if self.drift.any():
            drift = np.where(self.drift != 0.0, self.drift * ((j - memory.start_step) * self.dt), 0.0)
            odo_x, odo_y, was_x, was_y = memory.dead_reckoning
            dx, dy = state.x - was_x, state.y - was_y
            cos, sin = np.cos(drift), np.sin(drift)
            odo_x, odo_y = odo_x + (cos * dx - sin * dy), odo_y + (sin * dx + cos * dy)
            memory.dead_reckoning = (odo_x, odo_y, state.x, state.y)
            drifting = self.drift != 0.0
            x, y = np.where(drifting, odo_x, x), np.where(drifting, odo_y, y)
            theta = np.where(drifting, wrap_angle(theta + drift), theta)
        if self.position_noise.any():
            noise_x, noise_y = normal_pair(self.keys, j, POSITION_NOISE)
            noisy = self.position_noise > 0.0
            x = np.where(noisy, x + self.position_noise * noise_x, x)
            y = np.where(noisy, y + self.position_noise * noise_y, y)
        if self.heading_noise.any():
            noise_theta, _ = normal_pair(self.keys, j, HEADING_NOISE)
            noisy = self.heading_noise > 0.0
            theta = np.where(noisy, wrap_angle(theta + self.heading_noise * noise_theta), theta)
        return RobotState(x, y, theta, state.v, state.omega)

    def observe(self, memory: EffectsMemory, j: int, state: RobotState) -> RobotState:
        """The odometry the robots report at step j, their true state being ``state`` (item 5); kept in
        ``memory.reported``."""
        measured = self._measure(memory, j, state)
        if memory.odometry is not None:
            n = len(state.x)
            delays = self._delays(self.odometry_latency, j, ODOMETRY_JITTER)
            held = memory.odometry.pass_through(j, np.stack(measured), np.full(n, j, dtype=np.int64), delays)
            measured = RobotState(*(column.copy() for column in held))
        memory.reported = measured
        return measured
