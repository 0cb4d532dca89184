"""The settle rule of ``core.metrics``, and its three computations agreeing with each other.

A robot has settled when its last step is inside 5 cm / 0.05 rad; its settle time is then the last time it
was outside (0 if never), rounded to the microsecond; otherwise it has none (None, NaN in arrays). The
offline metrics (``tracking_metrics``), the launcher's online tally (``RunTally``) and the comparison's
closed loop (``run_law``) must give the same answer for the same run, settled or not.
"""

from __future__ import annotations

import numpy as np
import pytest

from zentrack.schemas.config import ControllerParams, RobotSpec
from zentrack.services.core.baselines.results import run_law
from zentrack.services.core.laws.law import AccelBox
from zentrack.services.core.laws.xu_yang import XuYang
from zentrack.services.core.metrics import TrackingMetrics, settle_time, settle_times, tracking_metrics
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.simulation import Trace, initial_state, simulate_trace
from zentrack.services.fleet.run_tally import MessageColumns, RunTally

DT = 0.02
EPOCH = 1_754_000_000.123  # a Unix time: its float holds 2^-22 s, the rounding a settle time must not show


def metrics_of(position: list[float], heading: list[float] | None = None) -> TrackingMetrics:
    """``tracking_metrics`` of a run whose step k has position error position[k] (as e_y) at t = k · DT."""
    n = len(position)
    zeros = np.zeros(n)
    return tracking_metrics(
        t=np.arange(n) * DT, e_x=zeros, e_y=np.array(position), e_theta=np.array(heading or [0.0] * n),
        linear_accel=zeros, angular_accel=zeros, omega=zeros,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("position", "heading", "settle"),
    [
        ([0.01, 0.0, 0.02], None, 0.0),  # never outside: settled from the start
        ([1.0, 0.5, 0.06, 0.04, 0.0], None, 0.04),  # outside up to step 2 (t = 0.04 s), inside after
        ([0.05, 0.05], [0.05, 0.05], 0.0),  # on the band's edge is inside (> 5 cm is outside)
        ([1.0, 0.0, 0.0, 0.2], None, None),  # outside at the last step: not settled, however long it was inside
        ([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.06], None),  # inside by position, outside by heading at the end
        ([0.3], None, None),  # one step, outside
    ],
)
def test_the_rule(position: list[float], heading: list[float] | None, settle: float | None) -> None:
    metrics = metrics_of(position, heading)
    assert metrics["settle_time_s"] == settle
    assert metrics["settled"] is (settle is not None)


def test_a_settle_time_from_unix_stamps_is_rounded_to_the_microsecond() -> None:
    """3.58 s after a Unix-time epoch is 3.5799999237060547 as a float difference: reported as 3.58."""
    raw = (EPOCH + 179 * DT) - EPOCH
    assert raw != 3.58  # the subtraction's rounding is really there
    assert settle_time(raw, outside_at_end=False) == 3.58
    assert repr(settle_time(raw, outside_at_end=False)) == "3.58"
    assert settle_time(None, outside_at_end=False) == 0.0
    assert settle_time(raw, outside_at_end=True) is None
    both = settle_times(np.array([raw, np.nan, raw]), np.array([False, False, True]))
    np.testing.assert_array_equal(both, [3.58, 0.0, np.nan])


# -- three computations of one run ------------------------------------------------------------------

SPECS = [
    RobotSpec(id="line", path="line"),  # the paper's line: settles at 3.58 s
    RobotSpec(id="circle", path="circle", omega_ref=0.1),  # the paper's circle: 3.52 s
    RobotSpec(id="far", path="line", y0=20.0, ey0=6.0, etheta0=2.5, v0=0.0),  # still landing at the end
]
DURATION = 6.0


@pytest.fixture(scope="module")
def trace() -> Trace:
    return simulate_trace(SPECS, ControllerParams(), duration=DURATION)


def tally_of(trace: Trace, *, epoch: float) -> RunTally:
    """A tally fed the simulated run as its messages, step by step (real time when ``epoch`` > 0)."""
    tally = RunTally(reference_timeout=0.25)
    ids = [s.id for s in SPECS]
    reference = RobotPaths(SPECS).at
    for k, t in enumerate(trace.t.tolist()):
        stamp, seq = np.full(len(ids), epoch + t), np.full(len(ids), k)
        p = reference(t)
        state = [getattr(trace, name)[k] for name in ("x", "y", "theta", "v", "omega")]
        tally.add([
            MessageColumns("reference", ids, seq, np.column_stack([stamp, p.x, p.y, p.theta, p.v, p.omega])),
            MessageColumns("odometry", ids, seq, np.column_stack([stamp, *state])),
            MessageColumns("command", ids, seq, np.column_stack([stamp, trace.a[k], trace.beta[k]])),
        ])  # fmt: skip
    return tally


@pytest.mark.parametrize("epoch", [0.0, EPOCH], ids=["lockstep", "real time"])
def test_the_tally_settles_as_the_offline_metrics(trace: Trace, epoch: float) -> None:
    tally = tally_of(trace, epoch=epoch)
    for i, spec in enumerate(SPECS):
        got, want = tally.metrics(spec.id, time_origin=epoch), trace.metrics(i)
        assert got is not None
        assert (got["settled"], got["settle_time_s"]) == (want["settled"], want["settle_time_s"]), spec.id
    settled = {s.id: trace.metrics(i)["settle_time_s"] for i, s in enumerate(SPECS)}
    assert settled == {"line": 3.58, "circle": 3.52, "far": None}  # each case is exercised


def test_the_comparisons_closed_loop_settles_as_the_offline_metrics(trace: Trace) -> None:
    steps = trace.t.size
    run = run_law(
        XuYang(ControllerParams()), RobotPaths(SPECS), initial_state(SPECS), AccelBox(0.3, 1.2),
        dt=DT, steps=steps,
    )  # fmt: skip
    for i, spec in enumerate(SPECS):
        want = trace.metrics(i)["settle_time_s"]
        got = run.results.settle_time_s[i]
        assert (None if np.isnan(got) else float(got)) == want, spec.id
