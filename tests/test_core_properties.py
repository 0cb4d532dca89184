"""Properties of the closed loop and of the fleet controller.

* Over random initial errors, initial speeds and controller parameters, on lines
  and circles (|ω_t| ≤ 0.1): no NaN/Inf, the acceleration box always holds, and
  the robot lands (position error < 5 cm after 120 s, and below the initial one).
* A vectorised run of N robots equals N single-robot runs, bit for bit.
* TrackingController: adding/removing robots keeps the others' activities, and a
  step on a subset of rows equals a full step for those rows.

Each hypothesis example is one vectorised ``simulate_trace`` call with many
robots, so a handful of examples covers hundreds of closed-loop runs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zentrack.schemas.config import ControllerParams, RobotSpec
from zentrack.services.core.control import ControlInputs, forward_only
from zentrack.services.core.laws.xu_yang import TrackingController
from zentrack.services.core.simulation import Trace, simulate_trace

PI = math.pi
LONG_RUN_S = 120.0
LANDED_M = 0.05

# Circles: besides the full box, a disc of initial position errors is drawn
# separately so that the corner cases near |e| = 5 m are not left to chance.
CIRCLE_CONVERGENCE_RADIUS_M = 5.0

PROPERTY_SETTINGS = settings(
    max_examples=10,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

error_xy = st.floats(-5.0, 5.0)
error_theta = st.floats(-PI, PI)
initial_speed = st.floats(0.0, 1.5)
heading0 = st.floats(-PI, PI)
circle_rate = st.floats(-0.1, 0.1)

# (e_x, e_y, e_θ, v0, θ0)
robot_on_line = st.tuples(error_xy, error_xy, error_theta, initial_speed, heading0)
# (e_x, e_y, e_θ, v0, θ0, ω_t)
robot_on_circle = st.tuples(error_xy, error_xy, error_theta, initial_speed, heading0, circle_rate)
# (e_x, e_y) = r (cos φ, sin φ) with r ≤ CIRCLE_CONVERGENCE_RADIUS_M
robot_near_circle = st.builds(
    lambda r, phi, eth, v0, th0, w: (r * math.cos(phi), r * math.sin(phi), eth, v0, th0, w),
    st.floats(0.0, CIRCLE_CONVERGENCE_RADIUS_M),
    st.floats(-PI, PI),
    error_theta,
    initial_speed,
    heading0,
    circle_rate,
)

controller_params = st.builds(
    ControllerParams,
    A=st.floats(0.5, 5.0),
    c_e=st.floats(0.05, 2.0),
    dt=st.floats(0.01, 0.05),
)


def line_spec(i: int, ex: float, ey: float, eth: float, v0: float, th0: float) -> RobotSpec:
    return RobotSpec(id=f"line{i}", path="line", theta0=th0, ex0=ex, ey0=ey, etheta0=eth, v0=v0, x0=3.0 * i)


def circle_spec(i: int, ex: float, ey: float, eth: float, v0: float, th0: float, w: float) -> RobotSpec:
    return RobotSpec(
        id=f"circle{i}", path="circle", omega_ref=w, theta0=th0, ex0=ex, ey0=ey, etheta0=eth, v0=v0, y0=-2.0 * i
    )


def assert_finite_and_bounded(trace: Trace, params: ControllerParams) -> None:
    for name in Trace._fields:
        column = getattr(trace, name)
        assert np.all(np.isfinite(column)), f"{name} has NaN or Inf"
    # The commands are clipped to the box: no tolerance.
    assert np.all(np.abs(trace.a) <= params.a_max)
    assert np.all(np.abs(trace.beta) <= params.beta_max)
    assert np.all(np.abs(trace.e_theta) <= PI)


def assert_landed(trace: Trace, columns: range, specs: list[RobotSpec]) -> None:
    final = np.hypot(trace.e_x[-1], trace.e_y[-1])
    for i in columns:
        spec = specs[i]
        initial = math.hypot(spec.ex0, spec.ey0)
        where = f"{spec} final position error {final[i]:.4g} m"
        assert final[i] < LANDED_M, where
        # "below the initial one": only meaningful when it did not start landed.
        if initial > LANDED_M:
            assert final[i] < initial, where


@pytest.mark.system
@pytest.mark.timeout(300)
@PROPERTY_SETTINGS
@given(
    params=controller_params,
    lines=st.lists(robot_on_line, min_size=12, max_size=12),
    circles=st.lists(robot_on_circle, min_size=12, max_size=12),
    near_circles=st.lists(robot_near_circle, min_size=12, max_size=12),
)
def test_closed_loop_properties(
    params: ControllerParams,
    lines: list[tuple[float, ...]],
    circles: list[tuple[float, ...]],
    near_circles: list[tuple[float, ...]],
) -> None:
    specs = [line_spec(i, *r) for i, r in enumerate(lines)]
    specs += [circle_spec(i, *r) for i, r in enumerate(circles + near_circles)]
    trace = simulate_trace(specs, params, duration=LONG_RUN_S)
    assert trace.t.size == round(LONG_RUN_S / params.dt)
    # The run starts at the drawn initial errors (posture_from_error, eq. 2 inverted).
    np.testing.assert_allclose(trace.e_x[0], [s.ex0 for s in specs], atol=1e-9)
    np.testing.assert_allclose(trace.e_y[0], [s.ey0 for s in specs], atol=1e-9)
    # Every robot (lines, all circles): finite, inside the box.
    assert_finite_and_bounded(trace, params)
    # Every robot lands: lines and circles, from anywhere in the box.
    assert_landed(trace, range(len(specs)), specs)
    # The controller never drives a robot backwards (control.forward_only).
    assert np.all(trace.v >= 0.0)


@given(
    v_c=st.floats(min_value=0.0, max_value=5.0, allow_subnormal=True),
    a_c=st.floats(min_value=-0.3, max_value=0.3),
    dt=st.floats(min_value=1e-3, max_value=0.1),
)
def test_forward_only_never_rounds_below_zero(v_c: float, a_c: float, dt: float) -> None:
    """The robot model's v_c + a_c dt stays ≥ 0 under the bound, tiny speeds included: −v_c/dt times dt
    can round to more than v_c (v_c = 2.78e-35, dt = 0.0208 did, in a closed-loop property run)."""
    a = forward_only(np.array([a_c]), np.array([v_c]), a_max=0.3, dt=dt)
    assert v_c + float(a[0]) * dt >= 0.0
    assert float(a[0]) >= a_c  # the bound only ever raises a command


def test_forward_only_at_the_speed_that_rounded_below_zero() -> None:
    v_c, dt = np.array([2.780105078962284e-35, 5.9394873845440944e-154]), 0.020811276520282203
    a = forward_only(np.full(2, -0.3), v_c, a_max=0.3, dt=dt)
    assert np.all(v_c + a * dt >= 0.0)


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
@pytest.mark.parametrize("allow_reverse", [False, True])
def test_far_ahead_inside_a_circle_lands_only_without_reversing(allow_reverse: bool) -> None:
    """A robot 5 m ahead of and 5 m inside a circle (ω_t = 0.1), facing backwards from rest.

    Allowed to reverse, it backs away, ends up perpendicular to the path where
    eq. 15 has no authority over e_x (cos e_θ ≈ 0) and its speed runs away; the
    forward-only bound (ERRATA 8) makes it stop, turn and land.
    """
    spec = RobotSpec(id="far", path="circle", omega_ref=0.1, ex0=-5.0, ey0=-5.0, etheta0=-3.0, v0=0.0)
    params = ControllerParams(allow_reverse=allow_reverse)
    trace = simulate_trace([spec], params, duration=LONG_RUN_S)
    assert_finite_and_bounded(trace, params)
    final = np.hypot(trace.e_x[-1, 0], trace.e_y[-1, 0])
    if allow_reverse:
        assert final > 10.0 and trace.v.min() < -10.0
    else:
        assert final < LANDED_M and trace.v.min() >= 0.0


# --------------------------------------------------------------------------- vectorisation


def random_fleet(seed: int, n: int) -> list[RobotSpec]:
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(n):
        kind = ("line", "circle", "circle-radius")[i % 3]
        common = {
            "id": f"r{i}",
            "x0": float(rng.uniform(-20, 20)),
            "y0": float(rng.uniform(-20, 20)),
            "theta0": float(rng.uniform(-PI, PI)),
            "v_ref": float(rng.uniform(0.5, 1.5)),
            "ex0": float(rng.uniform(-5, 5)),
            "ey0": float(rng.uniform(-5, 5)),
            "etheta0": float(rng.uniform(-PI, PI)),
            "v0": float(rng.uniform(0, 1.5)),
            "omega0": float(rng.uniform(-0.5, 0.5)),
        }
        if kind == "line":
            specs.append(RobotSpec(path="line", **common))
        elif kind == "circle":
            specs.append(RobotSpec(path="circle", omega_ref=float(rng.uniform(-0.1, 0.1)), **common))
        else:
            specs.append(RobotSpec(path="circle", radius=float(rng.choice([-1, 1]) * rng.uniform(8, 30)), **common))
    return specs


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
@pytest.mark.parametrize(("seed", "dt"), [(0, 0.02), (1, 0.05), (2, 0.013)])
def test_vectorised_run_equals_single_runs(seed: int, dt: float) -> None:
    specs = random_fleet(seed, 9)
    params = ControllerParams(dt=dt, A=1.5, c_e=0.4)
    fleet = simulate_trace(specs, params, duration=15.0)
    for i, spec in enumerate(specs):
        alone = simulate_trace([spec], params, duration=15.0)
        np.testing.assert_array_equal(fleet.t, alone.t)
        for name in Trace._fields[1:]:
            np.testing.assert_array_equal(getattr(fleet, name)[:, i], getattr(alone, name)[:, 0], err_msg=f"{name} {i}")
        robot = fleet.robot(i)
        np.testing.assert_array_equal(robot.x, alone.x)
        assert fleet.metrics(i) == alone.metrics(0)


# --------------------------------------------------------------------------- TrackingController


# dt = 1 s keeps most commands inside the box (v_s/dt, ω_s/dt small), so the
# outputs reveal the shunting activities instead of sitting at ±a_max, ±β_max.
UNSATURATED = ControllerParams(dt=1.0)


def random_inputs(rng: np.random.Generator, n: int) -> ControlInputs:
    """Robots near their references (so that the commands are rarely saturated);
    control_step is a pure function of these, so any values will do."""
    x_t, y_t, theta_t = rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-PI, PI, n)
    v_t, omega_t = rng.uniform(0.5, 1.5, n), rng.uniform(-0.1, 0.1, n)
    return ControlInputs(
        x_t=x_t,
        y_t=y_t,
        theta_t=theta_t,
        v_t=v_t,
        omega_t=omega_t,
        x_c=x_t + rng.uniform(-0.2, 0.2, n),
        y_c=y_t + rng.uniform(-0.2, 0.2, n),
        theta_c=theta_t + rng.uniform(-0.1, 0.1, n),
        v_c=v_t + rng.uniform(-0.1, 0.1, n),
        omega_c=omega_t + rng.uniform(-0.1, 0.1, n),
    )


def take(inputs: ControlInputs, rows: list[int] | np.ndarray) -> ControlInputs:
    return ControlInputs(*(column[rows] for column in inputs))


def assert_outputs_equal(got: object, want: object) -> None:
    for g, w in zip(got, want, strict=True):  # type: ignore[call-overload]
        if isinstance(g, tuple):
            assert_outputs_equal(g, w)
        else:
            np.testing.assert_array_equal(g, w)


def row_output(output: object, rows: list[int] | np.ndarray) -> object:
    fields = []
    for column in output:  # type: ignore[attr-defined]
        fields.append(type(column)(*(c[rows] for c in column)) if isinstance(column, tuple) else column[rows])
    return type(output)(*fields)


def test_add_and_remove_keep_the_other_robots_activities() -> None:
    rng = np.random.default_rng(6)
    params = UNSATURATED
    fleet = TrackingController(params, ["a", "b", "c"])
    pair = TrackingController(params, ["a", "c"])  # the same history for a and c
    for _ in range(25):
        inputs = random_inputs(rng, 3)
        fleet.step(inputs)
        pair.step(take(inputs, [0, 2]))
    fleet.remove("b")
    fleet.add("d")
    fleet.add("a")  # already served: a no-op that keeps a's activities
    fleet.remove("zz")  # never served: a no-op
    assert fleet.robot_ids == ["a", "c", "d"]
    newcomer = TrackingController(params, ["d"])  # d starts from rest
    for _ in range(10):
        inputs = random_inputs(rng, 3)
        out = fleet.step(inputs)
        assert_outputs_equal(row_output(out, [0, 1]), pair.step(take(inputs, [0, 1])))
        assert_outputs_equal(row_output(out, [2]), newcomer.step(take(inputs, [2])))
    np.testing.assert_array_equal(fleet.indices(["d", "a"]), [2, 0])


def test_activities_matter_so_the_add_remove_test_is_meaningful() -> None:
    # A controller with history and a fresh one give different commands for the
    # same input: the comparison above really checks the kept activities.
    rng = np.random.default_rng(7)
    params = UNSATURATED
    old = TrackingController(params, ["a"])
    for _ in range(25):
        old.step(random_inputs(rng, 1))
    inputs = random_inputs(rng, 1)
    fresh = TrackingController(params, ["a"]).step(inputs)
    aged = old.step(inputs)
    assert np.all(np.abs(aged.linear_accel) < params.a_max)
    assert np.all(np.abs(aged.angular_accel) < params.beta_max)
    assert not np.array_equal(
        np.concatenate([fresh.linear_accel, fresh.angular_accel]),
        np.concatenate([aged.linear_accel, aged.angular_accel]),
    )


def test_reset_returns_to_rest() -> None:
    rng = np.random.default_rng(8)
    params = UNSATURATED
    controller = TrackingController(params, ["a", "b"])
    for _ in range(10):
        controller.step(random_inputs(rng, 2))
    controller.reset()
    inputs = random_inputs(rng, 2)
    assert_outputs_equal(controller.step(inputs), TrackingController(params, ["a", "b"]).step(inputs))


@pytest.mark.parametrize("rows", [[1, 3], [0], [4, 2, 0], [0, 1, 2, 3, 4]])
def test_step_on_rows_equals_full_step_for_those_rows(rows: list[int]) -> None:
    rng = np.random.default_rng(9)
    params = UNSATURATED
    ids = ["r0", "r1", "r2", "r3", "r4"]
    full = TrackingController(params, ids)
    partial = TrackingController(params, ids)
    for _ in range(15):  # identical histories
        inputs = random_inputs(rng, 5)
        full.step(inputs)
        partial.step(inputs)
    inputs = random_inputs(rng, 5)
    index = np.array(rows, dtype=np.intp)
    sub = partial.step(take(inputs, index), rows=index)
    assert_outputs_equal(sub, row_output(full.step(inputs), index))
    # The rows that were stepped now agree with the full controller; the others
    # kept their activities: check both by one more step on each side.
    others = np.array([i for i in range(5) if i not in rows], dtype=np.intp)
    witness = TrackingController(params, ids)  # the others' history without the last step
    rng_replay = np.random.default_rng(9)
    for _ in range(15):
        witness.step(random_inputs(rng_replay, 5))
    follow = random_inputs(rng, 5)
    after_partial = partial.step(follow)
    assert_outputs_equal(row_output(after_partial, index), row_output(full.step(follow), index))
    if others.size:
        assert_outputs_equal(row_output(after_partial, others), row_output(witness.step(follow), others))
