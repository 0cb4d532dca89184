"""The offline simulator equals the plain loop of the public functions, bit for bit.

``simulate`` reorders robots, precomputes references and writes into
preallocated arrays for speed; this checks that none of it changes a value.
"""

from __future__ import annotations

import numpy as np
import pytest

from zentrack.schemas.config import ControllerParams, RobotLimits, RobotSpec, WheelModel
from zentrack.services.core.control import ControlInputs
from zentrack.services.core.laws.xu_yang import TrackingController
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.core.robot_model import robot_step
from zentrack.services.core.simulation import initial_state, simulate_trace


def plain_loop(specs: list[RobotSpec], params: ControllerParams, limits: RobotLimits, steps: int) -> np.ndarray:
    paths = ReferencePaths.from_specs(specs)
    state = initial_state(specs)
    controller = TrackingController(params, [s.id for s in specs])
    rows = []
    for k in range(steps):
        reference = posture_at(paths, k * params.dt)
        output = controller.step(ControlInputs(*reference, *state))
        rows.append(np.stack([*state, output.linear_accel, output.angular_accel, *output.errors]))
        state = robot_step(state, output.linear_accel, output.angular_accel, limits, params.dt)
    return np.stack(rows)


def fleet(seed: int, n: int) -> list[RobotSpec]:
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(n):
        circle = i % 2 == 1
        specs.append(
            RobotSpec(
                id=f"r{i}",
                path="circle" if circle else "line",
                omega_ref=float(rng.uniform(-0.1, 0.1)) if circle else None,
                theta0=float(rng.uniform(-np.pi, np.pi)),
                ex0=float(rng.uniform(-5, 5)),
                ey0=float(rng.uniform(-5, 5)),
                etheta0=float(rng.uniform(-np.pi, np.pi)),
                v0=float(rng.uniform(0, 1.5)),
            )
        )
    return specs


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "limits",
    [None, RobotLimits(a_max=0.2, beta_max=1.0, wheels=WheelModel(radius=0.1, wheel_base=0.5, wheel_accel_max=2.5))],
)
def test_simulate_equals_the_plain_loop(limits: RobotLimits | None) -> None:
    specs = fleet(seed=7, n=24)
    params = ControllerParams()
    box = limits or RobotLimits(a_max=params.a_max, beta_max=params.beta_max)
    trace = simulate_trace(specs, params, duration=10.0, limits=limits)
    expected = plain_loop(specs, params, box, trace.t.size)
    got = np.stack(
        [trace.x, trace.y, trace.theta, trace.v, trace.omega, trace.a, trace.beta, trace.e_x, trace.e_y, trace.e_theta],
        axis=1,
    )
    np.testing.assert_array_equal(got, expected)
