"""The paper's simulations (section 4, figures 3-5; ERRATA "What the paper's simulations show").

Defaults everywhere: a_max = 0.3 m/s², β_max = 1.2 rad/s², v_t = 1 m/s, initial
errors (e_x, e_y, e_θ) = (0, 1 m, 0.523 rad), v_c(0) = 1 m/s, ω_c(0) = 0; the
circle turns at ω_t = 0.1 rad/s (radius 10 m, ERRATA note 6).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from zentrack.schemas.config import ControllerParams, RobotSpec
from zentrack.services.core.reference_path import ReferencePaths
from zentrack.services.core.simulation import Trace, simulate_trace

A_MAX, BETA_MAX = 0.3, 1.2
DURATION = 40.0


def paper_spec(path: str) -> RobotSpec:
    return RobotSpec(id=f"paper-{path}", path=path, omega_ref=0.1 if path == "circle" else None)


@functools.cache
def paper_run(path: str, A: float) -> Trace:
    """One run per (path, A), shared by the tests below (each takes ~0.2 s)."""
    return simulate_trace([paper_spec(path)], ControllerParams(A=A), duration=DURATION)


PATHS = ["line", "circle"]


def test_paper_defaults() -> None:
    params = ControllerParams()
    assert (params.A, params.B, params.D) == (1.0, 1.0, 1.0)
    assert (params.a_max, params.beta_max) == (A_MAX, BETA_MAX)
    spec = paper_spec("line")
    assert (spec.v_ref, spec.ex0, spec.ey0, spec.etheta0, spec.v0, spec.omega0) == (1.0, 0.0, 1.0, 0.523, 1.0, 0.0)
    assert paper_spec("circle").angular_rate == 0.1
    # Note 6: v_t/ω_t = 1/0.1 = 10 m, not the 5 m printed in section 4.2.
    radius = ReferencePaths.from_specs([paper_spec("circle")]).radius()
    assert radius[0] == pytest.approx(10.0, rel=1e-15)


@pytest.mark.parametrize("path", PATHS)
def test_starts_at_the_paper_initial_errors(path: str) -> None:
    trace = paper_run(path, 1.0)
    np.testing.assert_allclose([trace.e_x[0, 0], trace.e_y[0, 0], trace.e_theta[0, 0]], [0.0, 1.0, 0.523], atol=1e-12)
    assert (trace.v[0, 0], trace.omega[0, 0]) == (1.0, 0.0)
    assert trace.t[0] == 0.0 and trace.t[1] == pytest.approx(0.02)


@pytest.mark.parametrize("path", PATHS)
def test_lands_within_10_s_and_stays(path: str) -> None:
    trace = paper_run(path, 1.0)
    position_error = np.hypot(trace.e_x[:, 0], trace.e_y[:, 0])
    heading_error = np.abs(trace.e_theta[:, 0])
    after = trace.t >= 10.0
    assert after.sum() > 1000
    assert np.all(position_error[after] < 0.05), position_error[after].max()
    assert np.all(heading_error[after] < 0.05), heading_error[after].max()
    metrics = trace.metrics()
    assert metrics["settled"] and metrics["settle_time_s"] is not None
    assert metrics["settle_time_s"] < 10.0
    assert metrics["final_position_error_m"] < 0.01
    # It starts outside the tolerance (1 m lateral error), so it really lands.
    assert position_error[0] == pytest.approx(1.0)
    assert metrics["settle_time_s"] > 0.0


@pytest.mark.parametrize("A", [1.0, 5.0])
@pytest.mark.parametrize("path", PATHS)
def test_acceleration_box_holds_exactly(path: str, A: float) -> None:
    trace = paper_run(path, A)
    # No tolerance: the commands are clipped to the box (eqs. 16, 19).
    assert np.all(np.abs(trace.a) <= A_MAX)
    assert np.all(np.abs(trace.beta) <= BETA_MAX)
    # What the robot executed (eq. 9) obeys the box too (to the rounding of v/dt).
    dt = ControllerParams().dt
    assert np.all(np.abs(np.diff(trace.v[:, 0])) / dt <= A_MAX * (1 + 1e-9))
    assert np.all(np.abs(np.diff(trace.omega[:, 0])) / dt <= BETA_MAX * (1 + 1e-9))


@pytest.mark.parametrize("path", PATHS)
def test_accelerations_reach_their_bounds_in_the_initial_phase(path: str) -> None:
    # Figure 3D: "at the starting phase the robot has large accelerations which
    # reach its dynamics constraints".
    trace = paper_run(path, 1.0)
    early = trace.t < 5.0
    assert np.max(np.abs(trace.beta[early])) == BETA_MAX
    assert np.max(np.abs(trace.a[early])) == A_MAX


@pytest.mark.parametrize("path", PATHS)
def test_larger_decay_rate_settles_later(path: str) -> None:
    # Section 5: with A = 5 the robot still tracks, but the errors take longer.
    fast = paper_run(path, 1.0).metrics()
    slow = paper_run(path, 5.0).metrics()
    assert slow["settle_time_s"] is not None and fast["settle_time_s"] is not None  # both settled
    assert slow["settle_time_s"] > fast["settle_time_s"]
    assert slow["settle_time_s"] < DURATION - 5.0  # it does settle within the run
    assert slow["final_position_error_m"] < 0.05
    assert slow["final_heading_error_rad"] < 0.05


def test_line_and_circle_together_equal_separate_runs() -> None:
    both = simulate_trace([paper_spec("line"), paper_spec("circle")], ControllerParams(), duration=DURATION)
    for i, path in enumerate(PATHS):
        alone = paper_run(path, 1.0)
        for name in Trace._fields[1:]:
            np.testing.assert_array_equal(getattr(both, name)[:, i], getattr(alone, name)[:, 0], err_msg=name)
