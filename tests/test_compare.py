"""``zentrack compare``: the baselines' laws by hand, their limiters, the Xu–Yang claim, the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.config import ControllerParams, RobotSpec
from zentrack.schemas.fleet import default_fleet, encode_fleet
from zentrack.services.core.baselines.comparison import CONTROLLERS, compare
from zentrack.services.core.baselines.results import run_law
from zentrack.services.core.baselines.scenarios import evaluation_sets, paper_sets, random_set, training_set
from zentrack.services.core.baselines.summary import EXTRA_KEYS, JSON_KEYS, summarise
from zentrack.services.core.baselines.tuning import tune
from zentrack.services.core.laws.backstepping import BacksteppingGains, backstepping_accel
from zentrack.services.core.laws.kanayama import KanayamaGains, kanayama_velocity
from zentrack.services.core.laws.law import AccelBox, rate_limit, robot_frame_error
from zentrack.services.core.laws.pure_pursuit import (
    PurePursuitGains,
    closest_time,
    pure_pursuit_velocity,
    velocity_smoother,
)
from zentrack.services.core.laws.xu_yang import XuYang
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.reference_path import ReferenceArrays, ReferencePaths, posture_at
from zentrack.services.core.robot_model import RobotState
from zentrack.services.core.simulation import initial_state, simulate_trace, step_count

BOX = AccelBox(0.3, 1.2)
DT = 0.02


def one(*values: float) -> list[np.ndarray]:
    return [np.array([v], dtype=np.float64) for v in values]


def reference(x: float, y: float, theta: float, v: float, omega: float) -> ReferenceArrays:
    return ReferenceArrays(*one(x, y, theta, v, omega))


def robot(x: float, y: float, theta: float, v: float, omega: float) -> RobotState:
    return RobotState(*one(x, y, theta, v, omega))


def test_kanayama_by_hand() -> None:
    gains = KanayamaGains(k_x=2.0, k_y=3.0, k_theta=4.0)
    ref = reference(1.0, 0.0, 0.0, 1.0, 0.1)
    # Behind the reference by 1 m, aligned: x_e = 1, y_e = θ_e = 0 → v = v_r + K_x, ω = ω_r.
    v, omega = kanayama_velocity(robot_frame_error(ref, robot(0.0, 0.0, 0.0, 1.0, 0.0)), ref, gains)
    assert (v[0], omega[0]) == pytest.approx((3.0, 0.1))
    # Facing +y: in the robot's frame the reference is at (0, −1) and θ_e = −π/2:
    # v = v_r cos(−π/2) + 0 = 0, ω = ω_r + v_r (K_y (−1) + K_θ sin(−π/2)) = 0.1 − 3 − 4.
    errors = robot_frame_error(ref, robot(0.0, 0.0, np.pi / 2, 1.0, 0.0))
    np.testing.assert_allclose([errors.e_x[0], errors.e_y[0], errors.e_theta[0]], [0.0, -1.0, -np.pi / 2], atol=1e-15)
    v, omega = kanayama_velocity(errors, ref, gains)
    assert (v[0], omega[0]) == pytest.approx((0.0, -6.9), abs=1e-12)


def test_backstepping_by_hand() -> None:
    gains = BacksteppingGains(k_1=2.0, k_2=3.0, k_3=4.0, k_4=5.0)
    ref = reference(0.0, 0.0, 0.0, 1.0, 0.1)
    on_path = robot(0.0, 0.0, 0.0, 1.0, 0.1)
    a, beta = backstepping_accel(robot_frame_error(ref, on_path), ref, on_path, gains)
    assert (a[0], beta[0]) == (0.0, 0.0)
    # On the reference, 0.5 m/s slow: ė_1 = v_r − v = 0.5, v̇_c = k_1 ė_1, u = v̇_c + k_4 (v_c − v).
    slow = robot(0.0, 0.0, 0.0, 0.5, 0.1)
    a, beta = backstepping_accel(robot_frame_error(ref, slow), ref, slow, gains)
    assert (a[0], beta[0]) == pytest.approx((2.0 * 0.5 + 5.0 * 0.5, 0.0))


def test_pure_pursuit_by_hand() -> None:
    gains = PurePursuitGains(lookahead_time=2.0, min_lookahead=2.0, max_lookahead=2.0, k_lag=0.5, rotate_min_angle=1.0)
    paths = ReferencePaths(*one(0.0, 0.0, 0.0, 1.0, 0.0))

    def trajectory(tau: np.ndarray) -> ReferenceArrays:
        return posture_at(paths, tau)

    # On the path at the reference, aligned: no lag, carrot dead ahead → (v_r, 0).
    v, omega = pure_pursuit_velocity(trajectory, 3.0, robot(3.0, 0.0, 0.0, 1.0, 0.0), gains, BOX.beta_max)
    assert (v[0], omega[0]) == pytest.approx((1.0, 0.0), abs=1e-12)
    # 0.5 m right of the path, level with the reference: the carrot is L = 2 m away at y_L = 0.5,
    # κ = 2 y_L / L² = 0.25 (radius 4 m, above the regulated 0.9 m), ω = v κ.
    v, omega = pure_pursuit_velocity(trajectory, 3.0, robot(3.0, -0.5, 0.0, 1.0, 0.0), gains, BOX.beta_max)
    assert (v[0], omega[0]) == pytest.approx((1.0, 0.25))
    # 1 m behind: lag 1 m, v = v_r + k_lag · 1.
    v, _ = pure_pursuit_velocity(trajectory, 3.0, robot(2.0, 0.0, 0.0, 1.0, 0.0), gains, BOX.beta_max)
    assert v[0] == pytest.approx(1.5)
    # The carrot behind the robot (facing away): stop and turn, no faster than sqrt(2 β_max |angle|) allows.
    v, omega = pure_pursuit_velocity(trajectory, 3.0, robot(3.0, 0.0, np.pi, 1.0, 0.0), gains, BOX.beta_max)
    assert v[0] == 0.0 and abs(omega[0]) == pytest.approx(1.8)


def test_closest_point_on_a_circle() -> None:
    paths = ReferencePaths(*one(0.0, 0.0, 0.0, 1.0, 0.1))  # centre (0, 10), radius 10

    def trajectory(tau: np.ndarray) -> ReferenceArrays:
        return posture_at(paths, tau)

    # A robot 2 m outside the circle at 30° of turn: the closest point is at τ = (π/6)/ω.
    angle = np.pi / 6
    state = robot(12.0 * np.sin(angle), 10.0 - 12.0 * np.cos(angle), 0.0, 1.0, 0.0)
    assert closest_time(trajectory, 0.0, state)[0] == pytest.approx(angle / 0.1, rel=1e-9)


def test_limiters_keep_the_box() -> None:
    rng = np.random.default_rng(0)
    n = 10_000
    state = RobotState(*np.zeros((3, n)), *rng.normal(0.0, 2.0, (2, n)))
    v_des, omega_des = rng.normal(0.0, 3.0, (2, n))
    for out in (
        rate_limit(v_des, omega_des, state, BOX, DT),
        velocity_smoother(v_des, omega_des, state, BOX, DT, scale_velocities=True),
        velocity_smoother(v_des, omega_des, state, BOX, DT, scale_velocities=False),
    ):
        np.testing.assert_allclose(out.commanded_linear_accel, (v_des - state.v) / DT)
        assert np.all(np.abs(out.linear_accel) <= BOX.a_max) and np.all(np.abs(out.angular_accel) <= BOX.beta_max)
    # Unlimited where the change fits in one period; the smoother's scaling keeps the change's direction.
    small = rate_limit(state.v + 0.001, state.omega - 0.01, state, BOX, DT)
    np.testing.assert_allclose(small.linear_accel, 0.05)
    scaled = velocity_smoother(v_des, omega_des, state, BOX, DT, scale_velocities=True)
    cross = scaled.linear_accel * scaled.commanded_angular_accel - scaled.angular_accel * scaled.commanded_linear_accel
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)


@pytest.fixture(scope="module")
def small_comparison() -> tuple[list[dict[str, object]], object]:
    sets = [*paper_sets(), random_set("random", 8, 2026, tight=False), random_set("tight", 8, 2026, tight=True)]
    rows, runs = compare(sets, ControllerParams(), duration=5.0, hold_s=1.0)
    return [dict(row) for row in rows], runs


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
def test_xu_yang_never_commands_outside_the_box(small_comparison: tuple[list[dict[str, object]], object]) -> None:
    rows, _ = small_comparison
    xu_yang = [row for row in rows if str(row["controller"]).startswith("xu-yang")]
    assert len(xu_yang) == 2 * 2 + 2  # two paper cases at A = 1 and 5, two random sets
    assert all(row["box_exceeded_steps"] == 0 for row in xu_yang)
    assert all(float(row["max_abs_linear_accel"]) <= 0.3 for row in xu_yang)  # type: ignore[arg-type]
    # The baselines' laws do ask for more than the box (their limiters make it up).
    assert all(int(row["box_exceeded_steps"]) > 0 for row in rows if row["controller"] == "kanayama")  # type: ignore[call-overload]


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
def test_rows_have_the_documented_keys(small_comparison: tuple[list[dict[str, object]], object]) -> None:
    rows, _ = small_comparison
    assert {row["controller"] for row in rows} == {*CONTROLLERS, "xu-yang-A5"}
    for row in rows:
        assert tuple(row) == JSON_KEYS + EXTRA_KEYS


def test_the_xu_yang_run_is_the_simulator() -> None:
    specs = list(random_set("random", 6, 3, tight=False).specs)
    params = ControllerParams()
    steps = 300
    run = run_law(XuYang(params), RobotPaths(specs), initial_state(specs), BOX, dt=DT, steps=steps, record=True)
    trace = simulate_trace(specs, params, duration=steps * DT)
    assert run.recorded is not None
    for ours, theirs in (("x", trace.x), ("e_y", trace.e_y), ("a", trace.a), ("beta", trace.beta)):
        np.testing.assert_allclose(run.recorded[ours], theirs, rtol=0, atol=1e-9)


def test_gain_search_ranks_its_candidates() -> None:
    ranked = tune("kanayama", training_set(2), BOX, dt=DT, duration=2.0, hold_s=0.5, candidates=3)
    assert len(ranked) == 3
    keys = [(c.not_converged, c.settle_median_s, c.settle_mean_s) for c in ranked]
    assert keys == sorted(keys)
    assert set(ranked[0].gains) == {"k_x", "k_y", "k_theta"}


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
def test_compare_command_writes_json_and_figures(tmp_path: Path) -> None:
    out, plots = tmp_path / "rows.json", tmp_path / "plots"
    result = CliRunner().invoke(
        app,
        ["compare", "--sets", "paper,random", "--robot-count", "3", "--duration", "5", "--hold", "1",
         "--json-out", str(out), "--plot-dir", str(plots)],
        env={"COLUMNS": "200", "NO_COLOR": "1"},
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "kanayama" in result.output and "pure-pursuit" in result.output
    rows = json.loads(out.read_text())
    assert len(rows) == 5 + 5 + 4  # paper line and circle (with xu-yang-A5), then the random set
    assert all(set(JSON_KEYS) <= set(row) for row in rows)
    assert {row["scenario"] for row in rows} == {"paper-line", "paper-circle", "random"}
    names = sorted(p.name for p in plots.iterdir())
    assert names == ["compare-paper-circle.png", "compare-paper-line.png", "compare-settle-scatter.png"]
    assert all((plots / name).stat().st_size > 10_000 for name in names)


def test_compare_runs_a_fleet_file(tmp_path: Path) -> None:
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(encode_fleet(default_fleet()))
    out = tmp_path / "rows.json"
    result = CliRunner().invoke(
        app, ["compare", "--fleet", str(fleet), "--duration", "4", "--hold", "1", "--json-out", str(out)]
    )
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())
    assert [row["controller"] for row in rows] == list(CONTROLLERS)
    assert {row["scenario"] for row in rows} == {"demo"} and rows[0]["robots"] == 4


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robot-count", "0"], "--robot-count must be >= 1"),
        (["--sets", "paper,corridors"], "--sets takes"),
        (["--duration", "4", "--hold", "5"], "must be longer than --hold"),
        (["--hold", "-1"], "--hold must be >= 0"),
        (["--seed", "1"], "training seed"),
        (["--fleet", "x.toml", "--sets", "paper"], "not both"),
        (["--fleet", "/nonexistent/fleet.toml"], "cannot read fleet file"),
        (["--dt", "0"], "dt must be > 0"),
        (["--tune", "--candidates", "0"], "--candidates must be >= 1"),
    ],
)
def test_bad_options_exit_2_with_a_message(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["compare", *args])
    assert result.exit_code == 2, result.output
    assert message in result.output


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
def test_the_routes_set_runs_every_controller_on_ramped_routes() -> None:
    """The routes set (core.route): the Xu-Yang law keeps the box and lands on every route; all four run."""
    (routes,) = evaluation_sets(["routes"], robots=1, seed=2026)
    assert [s.path for s in routes.specs] == ["route"] * 3
    rows, _ = compare([routes], ControllerParams(), duration=12.0, hold_s=5.0)  # landed by 5 s: 7 s to hold
    by_controller = {row["controller"]: row for row in rows}
    assert set(by_controller) == set(CONTROLLERS)
    xu_yang = by_controller["xu-yang"]
    assert xu_yang["box_exceeded_steps"] == 0 and xu_yang["converged"] == 3


def test_a_robot_that_did_not_settle_has_no_settle_time_in_the_row() -> None:
    """The paper's line (settled at 3.58 s) and a robot still landing at 6 s: the settle median is the
    settled robot's alone, the worst is None ("not settled"), and ``settled`` counts one robot."""
    specs = [RobotSpec(id="line", path="line"), RobotSpec(id="far", path="line", y0=20.0, ey0=6.0, etheta0=2.5, v0=0.0)]
    paths, start = RobotPaths(specs), initial_state(specs)
    for seconds, want in ((6.0, (1, 1, 3.58, None)), (2.0, (0, 0, None, None))):
        run = run_law(XuYang(ControllerParams()), paths, start, BOX, dt=DT, steps=step_count(seconds, DT))
        row = summarise("xu-yang", "two", run.results, hold_s=1.0)
        got = (row["settled"], row["converged"], row["settle_time_median_s"], row["settle_time_worst_s"])
        assert got == want, seconds


def test_compare_shows_not_settled(tmp_path: Path) -> None:
    """2 s runs of the paper's cases: no controller has landed, so no settle time is a number."""
    out = tmp_path / "rows.json"
    result = CliRunner().invoke(
        app, ["compare", "--sets", "paper", "--duration", "2", "--hold", "1", "--json-out", str(out)],
        env={"COLUMNS": "200", "NO_COLOR": "1"},
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())
    assert all(r["settled"] == 0 and r["settle_time_median_s"] is None is r["settle_time_worst_s"] for r in rows)
    assert result.output.count("not settled") >= 2 * len(rows)  # median and max of every row
