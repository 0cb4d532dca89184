"""Robot models (``core.robot_effects``): each effect alone against a case worked by hand, and the models
in the robot-sim's logic equal to ``simulate`` bit for bit.

* lag: the step response of a first-order lag, v(k) = u (1 − e^(−k dt/τ));
* latency: a command takes effect whole periods later, the newest arrived first; jitter stays in its bound;
* wheels: each wheel clipped at max_wheel_speed, v and ω from eq. 5;
* slip: the robot covers (1 − s) of the arc, the odometry reports the wheels' speed;
* drift: dead reckoning with a heading error growing at the drift rate;
* noise: SplitMix64 written out in plain Python gives the same draws, a robot's draws do not depend on
  the other robots, and their spread is the one asked for.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from zentrack.schemas.config import ControllerParams, RobotLimits, RobotSpec
from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.messages import AccelerationCommand
from zentrack.schemas.robot_model import RobotModel
from zentrack.services.core.robot_effects import DelayLine, RobotEffects
from zentrack.services.core.robot_model import RobotState, robot_step
from zentrack.services.core.seeded_noise import normal_pair, robot_keys, uniform
from zentrack.services.core.simulation import simulate_trace
from zentrack.services.robot_sim.logic import RobotSimLogic
from zentrack.services.runtime.counters import Counters

DT = 0.02
WIDE = RobotLimits(a_max=1e3, beta_max=1e3)
"""A box that lets a one-period step of the set-point through whole."""

EVERY_FIELD = RobotModel(
    lag=0.2, latency=0.04, odometry_latency=0.02, jitter=0.03, position_noise=0.01, heading_noise=0.01,
    drift=0.002, slip=(0.0, 0.05), wheel_base=0.5, wheel_radius=0.1, max_wheel_speed=12.0, seed=7,
)  # fmt: skip


def at_rest(n: int = 1, v: float = 0.0, omega: float = 0.0) -> RobotState:
    zeros = np.zeros(n)
    return RobotState(zeros.copy(), zeros.copy(), zeros.copy(), np.full(n, v), np.full(n, omega))


def effects_of(model: RobotModel, n: int = 1) -> RobotEffects:
    effects = RobotEffects.of([model] * n, [f"r{i}" for i in range(n)], DT)
    assert effects is not None
    return effects


def test_no_effect_is_no_model() -> None:
    assert RobotEffects.of([None, RobotModel(seed=3), RobotModel()], ["a", "b", "c"], DT) is None


def test_lag_step_response_is_the_first_order_exponential() -> None:
    """A 1 m/s step of the set-point at k = 0 (one period of a = 50 m/s²): v(k) = 1 − e^(−k dt/τ).

    By hand, τ = 0.2 s: v(10) = 1 − e^(−1) = 0.632121, v(20) = 1 − e^(−2) = 0.864665, v(50) = 0.993262."""
    effects = effects_of(RobotModel(lag=0.2))
    state = at_rest()
    memory = effects.start(state)
    speeds = []
    for k in range(50):
        a = np.array([50.0 if k == 0 else 0.0])
        state = effects.move(memory, k, state, a, np.zeros(1), WIDE)
        speeds.append(float(state.v[0]))
    assert speeds[9] == pytest.approx(0.632121, abs=1e-6)
    assert speeds[19] == pytest.approx(0.864665, abs=1e-6)
    assert speeds[49] == pytest.approx(0.993262, abs=1e-6)
    assert memory.set_v[0] == pytest.approx(1.0, abs=1e-15)
    # The position is the arc of the lagged speed: sum of v(k) dt.
    assert state.x[0] == pytest.approx(sum(speeds) * DT, rel=1e-12)


@pytest.mark.parametrize(("latency", "periods"), [(0.04, 2), (0.03, 2), (0.029, 1), (0.0, 0)])
def test_latency_shifts_the_commands_by_whole_periods(latency: float, periods: int) -> None:
    """Command k (a = k + 1) is executed at step k + ⌊latency/dt + ½⌋; before the first arrives, a = 0."""
    effects = RobotEffects.of([RobotModel(latency=latency, lag=0.1)], ["r0"], DT)
    assert effects is not None
    memory = effects.start(at_rest())
    executed = [
        float(effects.command(memory, k, np.array([k + 1.0]), np.array([-(k + 1.0)]), np.array([k]))[0][0])
        for k in range(8)
    ]
    assert executed == [0.0] * periods + [k + 1.0 for k in range(8 - periods)]


def test_jitter_delays_within_its_bound_and_never_goes_back_to_an_older_command() -> None:
    effects = effects_of(RobotModel(latency=0.02, jitter=0.06), n=50)
    memory = effects.start(at_rest(50))
    lags = []
    newest = np.full(50, -1.0)
    for k in range(400):
        a, _ = effects.command(memory, k, np.full(50, float(k)), np.zeros(50), np.full(50, k, dtype=np.int64))
        assert (a >= newest).all()  # the newest arrived, never an older one
        newest = a
        lags.append(np.where(a > 0, k - a, 0))
    seen = set(np.concatenate(lags[10:]).astype(int).tolist())
    assert seen <= {1, 2, 3, 4} and {1, 4} <= seen  # ⌊(0.02 + 0.06 u)/0.02 + ½⌋ ∈ 1 … 4


def test_wheels_saturate_each_wheel_and_v_and_omega_with_them() -> None:
    """D = 0.5 m, r = 0.1 m, 10 rad/s: v alone saturates at r·10 = 1 m/s; (v, ω) = (1, 1) asks wheels
    (12.5, 7.5) rad/s, clipped to (10, 7.5): v = 0.1·17.5/2 = 0.875 m/s, ω = 0.1·2.5/0.5 = 0.5 rad/s."""
    effects = effects_of(RobotModel(wheel_base=0.5, wheel_radius=0.1, max_wheel_speed=10.0), n=3)
    v, omega = effects.saturate_wheels(np.array([1.5, 1.0, 0.5]), np.array([0.0, 1.0, 0.4]))
    np.testing.assert_allclose(v, [1.0, 0.875, 0.5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(omega, [0.0, 0.5, 0.4], rtol=0, atol=1e-12)
    # In a run: accelerating at a_max from 0.5 m/s, the speed stops at the wheels' 1 m/s.
    state = at_rest(v=0.5)
    memory = effects_of(RobotModel(wheel_base=0.5, wheel_radius=0.1, max_wheel_speed=10.0)).start(state)
    model = effects_of(RobotModel(wheel_base=0.5, wheel_radius=0.1, max_wheel_speed=10.0))
    for k in range(200):
        state = model.move(memory, k, state, np.array([0.3]), np.zeros(1), RobotLimits())
    assert state.v[0] == pytest.approx(1.0, abs=1e-12)


def test_slip_moves_the_robot_less_than_its_wheels() -> None:
    effects = effects_of(RobotModel(slip=0.1))
    state = at_rest(v=1.0)
    memory = effects.start(state)
    for k in range(50):
        state = effects.move(memory, k, state, np.zeros(1), np.zeros(1), RobotLimits())
    assert state.x[0] == pytest.approx(0.9 * 50 * DT, rel=1e-12) and state.v[0] == 1.0
    ranged = effects_of(RobotModel(slip=(0.1, 0.3)), n=200)
    state = at_rest(200, v=1.0)
    moved = ranged.move(ranged.start(state), 0, state, np.zeros(200), np.zeros(200), RobotLimits())
    lost = 1.0 - moved.x / DT
    assert lost.min() >= 0.1 - 1e-12 and lost.max() <= 0.3 + 1e-12 and np.ptp(lost) > 0.15


def test_drift_is_dead_reckoning_with_a_growing_heading_error() -> None:
    """Straight along x at 1 m/s with drift 0.01 rad/s: θ̂(j) = 0.01 j dt, and each step's 2 cm is turned
    by θ̂(j): x̂(J) = Σ 0.02 cos(0.01 j dt), ŷ(J) = Σ 0.02 sin(0.01 j dt)."""
    effects = effects_of(RobotModel(drift=0.01))
    state = at_rest(v=1.0)
    memory = effects.start(state)
    for k in range(500):
        state = effects.move(memory, k, state, np.zeros(1), np.zeros(1), RobotLimits())
        reported = effects.observe(memory, k + 1, state)
    turns = [0.01 * j * DT for j in range(1, 501)]
    assert reported.theta[0] == pytest.approx(0.1, abs=1e-12)
    assert reported.x[0] == pytest.approx(sum(0.02 * math.cos(t) for t in turns), abs=1e-9)
    assert reported.y[0] == pytest.approx(sum(0.02 * math.sin(t) for t in turns), abs=1e-9)
    assert state.y[0] == 0.0 and state.theta[0] == 0.0  # the robot itself went straight


def _splitmix(z: int) -> int:
    """SplitMix64's output function, in plain Python integers."""
    mask = (1 << 64) - 1
    z = (z + 0x9E3779B97F4A7C15) & mask
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    return z ^ (z >> 31)


def test_noise_draws_are_the_seeded_sequence() -> None:
    keys = robot_keys([5, 5], ["r0", "r1"])
    by_hand = _splitmix(_splitmix(5) ^ zlib.crc32(b"r0"))
    assert int(keys[0]) == by_hand
    for step, channel in ((0, 0), (1, 2), (12345, 6)):
        draw = (_splitmix(by_hand ^ _splitmix(step * 8 + channel)) >> 11) * 2.0**-53
        assert uniform(keys, step, channel)[0] == draw
    # A robot's draws are its own: the same alone, beside others, with another seed they differ.
    assert uniform(robot_keys([5], ["r1"]), 3, 2)[0] == uniform(keys, 3, 2)[1]
    assert uniform(robot_keys([6], ["r0"]), 3, 2)[0] != uniform(keys, 3, 2)[0]
    # The reported pose's noise has the spread asked for (10,000 robots, one step).
    ids = [f"r{i}" for i in range(10_000)]
    effects = RobotEffects.of([RobotModel(position_noise=0.01, heading_noise=0.02)] * len(ids), ids, DT)
    assert effects is not None
    reported = effects.start(at_rest(len(ids))).reported
    assert np.std(reported.x) == pytest.approx(0.01, rel=0.03) and np.std(reported.y) == pytest.approx(0.01, rel=0.03)
    assert np.std(reported.theta) == pytest.approx(0.02, rel=0.03)
    x, y = normal_pair(robot_keys([0] * len(ids), ids), 7, 2)
    assert abs(np.corrcoef(x, y)[0, 1]) < 0.05


def test_odometry_latency_reports_the_state_of_earlier_steps() -> None:
    effects = effects_of(RobotModel(odometry_latency=0.06))
    state = at_rest(v=1.0)
    memory = effects.start(state)
    truth, reported = [0.0], [float(memory.reported.x[0])]
    for k in range(10):
        state = effects.move(memory, k, state, np.zeros(1), np.zeros(1), RobotLimits())
        truth.append(float(state.x[0]))
        reported.append(float(effects.observe(memory, k + 1, state).x[0]))
    assert reported == [0.0, 0.0, 0.0, *truth[:-3]]


def test_a_model_without_effects_on_some_robots_leaves_them_bit_for_bit() -> None:
    specs = [RobotSpec(id="a"), RobotSpec(id="b", path="circle", omega_ref=0.1, y0=30.0)]
    params = ControllerParams()
    plain = simulate_trace(specs, params, duration=4.0)
    mixed = simulate_trace(specs, params, duration=4.0, models=[EVERY_FIELD, None])
    alone = simulate_trace(specs[:1], params, duration=4.0, models=[EVERY_FIELD])
    for name in ("x", "y", "theta", "v", "omega", "a", "beta"):
        assert np.array_equal(getattr(mixed, name)[:, 1], getattr(plain, name)[:, 1]), name
        assert np.array_equal(getattr(mixed, name)[:, 0], getattr(alone, name)[:, 0]), name
    assert not np.array_equal(mixed.x[:, 0], plain.x[:, 0])


def test_the_model_off_moves_as_robot_step() -> None:
    """An effect on another robot only: this one's step is robot_step's, bit for bit."""
    effects = RobotEffects.of([RobotModel(lag=0.2), None], ["a", "b"], DT)
    assert effects is not None
    state = RobotState(*(np.array([0.1, 0.7]) for _ in range(5)))
    memory = effects.start(state)
    a, beta = np.array([0.2, -0.25]), np.array([0.4, 1.1])
    moved = effects.move(memory, 0, state, a, beta, RobotLimits())
    plain = robot_step(state, a, beta, RobotLimits(), DT)
    assert all(m[1] == p[1] for m, p in zip(moved, plain, strict=True))
    assert moved.v[0] != plain.v[0]


def test_robot_sim_with_every_model_field_equals_simulate() -> None:
    """The robot-sim's logic, given simulate's commands step by step as a lockstep controller would send
    them, publishes simulate's odometry to the last bit: the same models, the same draws."""
    robots = [
        RobotSpec(id="line", path="line", model=RobotModel(lag=0.3)),
        RobotSpec(id="circle", path="circle", y0=30.0, omega_ref=0.1, ex0=0.3),
        RobotSpec(id="plain", path="line", y0=60.0, model=RobotModel(seed=1)),
    ]
    fleet = FleetConfig(name="m", model=EVERY_FIELD, robots=robots)
    models = fleet.robot_models()
    trace = simulate_trace(
        fleet.robots, fleet.controller, duration=3.0, limits=fleet.robot_limits, models=[models[r.id] for r in robots]
    )
    logic = RobotSimLogic(fleet, clock="lockstep", counters=Counters(), epoch=0.0)
    for k in range(trace.t.size):
        sent = logic.odometry(0.0)
        for i, message in enumerate(sent):
            for name in ("x", "y", "theta", "v", "omega"):
                assert getattr(message, name) == getattr(trace, name)[k, i], (k, message.robot_id, name)
        a, beta = trace.a[k].tolist(), trace.beta[k].tolist()
        commands = [
            AccelerationCommand(robot_id=r.id, seq=k, stamp=k * DT, linear_accel=a[i], angular_accel=beta[i])
            for i, r in enumerate(robots)
        ]
        assert logic.take_commands(commands, 0.0) == len(robots)
        logic.advance(0.0)


def test_the_delay_lines_gather_equals_its_slot_by_slot_search() -> None:
    """Without jitter the line reads one slot per robot; the general search over the slots agrees."""
    rng = np.random.default_rng(3)
    delays = rng.integers(0, 5, size=40)
    start = np.zeros((2, 40))
    lines = [DelayLine(start, np.full(40, -1, dtype=np.int64), 5, constant=constant) for constant in (True, False)]
    for k in range(60):
        values = rng.normal(size=(2, 40))
        seq = np.full(40, k, dtype=np.int64)
        fast, general = (line.pass_through(k, values, seq, delays).copy() for line in lines)
        assert np.array_equal(fast, general), k
