"""Routes and trajectories: the fleet file's tables, the ramped reference, tracking it, and the trajectory file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.config import ControllerParams, RobotLimits, RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import FleetConfig, decode_fleet, encode_fleet, load_fleet
from zentrack.services.core.control import ControlInputs
from zentrack.services.core.laws.xu_yang import TrackingController
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.robot_model import robot_step
from zentrack.services.core.route import RAMP_FRACTION, Segments, route_segments
from zentrack.services.core.simulation import initial_state, simulate_trace, step_count
from zentrack.services.logs.scene import scene_update
from zentrack.services.planner.logic import PlannerLogic

ROUTE = (
    "[{ line = 10.0 }, { arc = 90.0, radius = 3.0 }, { line = 5.0 }, { arc = -180.0, radius = 2.0 }, { line = 10.0 }]"
)
SQUARE = ", ".join(["{ line = 4.0 }, { arc = 90.0, radius = 2.0 }"] * 4)
DT = 0.02


def route_fleet(extra: str = "") -> FleetConfig:
    return decode_fleet(
        f'name = "r"\n[[robots]]\nid = "r1"\npath = "route"\nroute = {ROUTE}\n'
        f'[[robots]]\nid = "loop"\npath = "route"\ny0 = 30.0\nloop = true\nroute = [{SQUARE}]\n{extra}'
    )


def sampled(paths: RobotPaths, duration: float) -> tuple[np.ndarray, object]:
    t = np.arange(0.0, duration, DT)
    return t, paths.at(t[:, None])


def test_a_route_keeps_its_geometry_and_ramps_every_join_within_half_beta_max() -> None:
    fleet = route_fleet()
    paths = RobotPaths(fleet.robots)
    end = paths.piecewise[0]
    # Without ramps the route ends at (17, -2) heading -pi/2: the ramps keep every turn and the length, and
    # move the end by the corners they round off (3.4 cm here).
    assert math.hypot(end.x0[-1] - 17.0, end.y0[-1] + 2.0) < 0.05
    assert math.isclose(end.theta0[-1], -math.pi / 2, abs_tol=1e-9)
    _, reference = sampled(paths, 60.0)
    omega, v = reference.omega[:, 0], reference.v[:, 0]  # type: ignore[attr-defined]
    beta_step, a_step = RAMP_FRACTION * 1.2 * DT, RAMP_FRACTION * 0.3 * DT
    assert np.abs(np.diff(omega)).max() <= beta_step + 1e-12
    assert np.abs(np.diff(v)).max() <= a_step + 1e-12
    # The pieces' own rates in between, and at rest once it has stopped, where it ends.
    assert np.isclose(omega, 1.0 / 3.0).any() and np.isclose(omega, -0.5).any()
    assert v[-1] == 0.0 and omega[-1] == 0.0
    steps = np.hypot(np.diff(reference.x[:, 0]), np.diff(reference.y[:, 0]))  # type: ignore[attr-defined]
    assert steps.max() <= 1.0 * DT + 1e-9  # continuous: never a jump


def test_a_loop_repeats_without_a_jump() -> None:
    paths = RobotPaths(route_fleet().robots)
    loop = paths.piecewise[1]
    assert math.isfinite(loop.period)
    _, reference = sampled(paths, 3 * loop.period)
    x, y, omega = (getattr(reference, n)[:, 1] for n in ("x", "y", "omega"))
    assert np.hypot(np.diff(x), np.diff(y)).max() <= 1.0 * DT + 1e-9
    assert np.abs(np.diff(omega)).max() <= RAMP_FRACTION * 1.2 * DT + 1e-12
    lap = paths.at(np.array([0.3, 0.3 + loop.period, 0.3 + 2 * loop.period])[:, None], np.array([1]))
    assert np.allclose(lap.x[:, 0], lap.x[0, 0]) and np.allclose(lap.y[:, 0], lap.y[0, 0])


@pytest.mark.parametrize(
    ("route", "loop", "words"),
    [
        ("[{ line = 4.0 }, { arc = 90.0, radius = 2.0 }]", "true", "does not close"),
        ("[{ line = 4.0 }, { arc = 90.0, radius = 0.5 }, { line = 4.0 }]", "false", "piece 2 .* less than the turns"),
    ],
)
def test_routes_that_cannot_be_driven_are_refused(route: str, loop: str, words: str) -> None:
    fleet = decode_fleet(f'[[robots]]\nid = "r"\npath = "route"\nloop = {loop}\nroute = {route}\n')
    with pytest.raises(ConfigError, match=words):
        RobotPaths(fleet.robots)


@pytest.mark.parametrize(
    ("table", "words"),
    [
        ('path = "route"\n', "needs its pieces"),
        ('path = "route"\nroute = [{ arc = 90.0 }]\n', "needs a radius"),
        ('path = "route"\nroute = [{ line = -1.0 }]\n', "line must be > 0"),
        ('path = "route"\nroute = [{ line = 1.0, arc = 5.0, radius = 1.0 }]\n', "either line"),
        ('path = "route"\nroute = [{ lines = 1.0 }]\n', "unknown field"),
        ('path = "line"\nroute = [{ line = 1.0 }]\n', "route and loop go with"),
        ('path = "route"\nomega_ref = 0.1\nroute = [{ line = 1.0 }]\n', "no omega_ref"),
        ('path = "trajectory"\n', "needs trajectory"),
    ],
)
def test_bad_route_tables_are_refused_with_file_and_line(table: str, words: str) -> None:
    text = f'name = "f"\n[[robots]]\nid = "r"\n{table}'
    with pytest.raises(ConfigError, match=words) as error:
        decode_fleet(text, source="fleet.toml")
    assert str(error.value).startswith("fleet.toml:"), error.value


def settled_error(fleet: FleetConfig, duration: float, after: float) -> np.ndarray:
    """Each robot's largest position error after ``after`` seconds, simulated offline."""
    trace = simulate_trace(fleet.robots, fleet.controller, duration=duration)
    late = trace.t >= after
    return np.hypot(trace.e_x[late], trace.e_y[late]).max(axis=0)


def test_route_robots_land_and_stay_within_5_cm() -> None:
    """From the paper's initial errors (0, 1 m, 0.523 rad): landed by 8 s, then within 5 cm through every join."""
    fleet = route_fleet()
    worst = settled_error(fleet, 60.0, after=8.0)
    assert (worst < 0.05).all(), worst


def track(segments: Segments, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """The closed loop (eqs. 2-19, 9-11) of one robot on ``segments`` from the paper's initial errors: t, |e|."""
    params, limits = ControllerParams(), RobotLimits()
    law = TrackingController(params, ["r"])
    state = initial_state([RobotSpec(id="r")])
    t = np.arange(step_count(duration, params.dt)) * params.dt
    errors = np.empty(t.size)
    for k, time in enumerate(t.tolist()):
        r = segments.at(np.array([time]))
        output = law.step(ControlInputs(r.x, r.y, r.theta, r.v, r.omega, *state))
        errors[k] = math.hypot(float(output.errors.e_x[0]), float(output.errors.e_y[0]))
        state = robot_step(state, output.linear_accel, output.angular_accel, limits, params.dt)
    return t, errors


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
def test_ramped_joins_are_what_keeps_a_route_tracked() -> None:
    """The figures of core.route and docs/controller.md: the same route with its steps and with its ramps."""
    spec = route_fleet().robots[0]
    joins = (10.0, 34.0)  # landed, and before the final stop
    for ramp, bound in ((math.inf, None), (RAMP_FRACTION, 0.005)):
        t, errors = track(route_segments(spec, ControllerParams(), ramp_fraction=ramp), 40.0)
        worst = errors[(t >= joins[0]) & (t < joins[1])].max()
        if bound is None:
            assert worst > 0.05, worst  # with the steps of ω_t at the joins it leaves 5 cm
        else:
            assert worst < bound, worst


def write_trajectory(path: Path, rows: list[tuple[float, ...]]) -> Path:
    path.write_text("t,x,y,theta,v,omega\n" + "".join(",".join(repr(v) for v in row) + "\n" for row in rows))
    return path


def route_samples(every: float = 0.1, duration: float = 40.0) -> list[tuple[float, ...]]:
    """A planner's trajectory: the route above sampled every ``every`` seconds."""
    paths = RobotPaths(route_fleet().robots[:1])
    t = np.arange(0.0, duration, every)
    r = paths.at(t[:, None])
    columns = (t, r.x[:, 0], r.y[:, 0], r.theta[:, 0], r.v[:, 0], r.omega[:, 0])
    return [tuple(float(c) for c in row) for row in zip(*columns, strict=True)]


def test_a_trajectory_file_is_tracked_within_5_cm(tmp_path: Path) -> None:
    csv_file = write_trajectory(tmp_path / "plan.csv", route_samples())
    (tmp_path / "fleet.toml").write_text('[[robots]]\nid = "t"\npath = "trajectory"\ntrajectory = "plan.csv"\n')
    fleet = load_fleet(tmp_path / "fleet.toml")
    assert fleet.robots[0].trajectory == str(csv_file.resolve())  # relative to the fleet file, made absolute
    paths = RobotPaths(fleet.robots)
    at_samples = paths.at(np.array([0.0, 1.0, 12.3])[:, None])
    samples = route_samples()
    for i, t in enumerate((0.0, 1.0, 12.3)):
        want = samples[round(t / 0.1)]
        assert math.isclose(at_samples.x[i, 0], want[1], abs_tol=1e-9), (t, at_samples.x[i, 0], want)
    assert (settled_error(fleet, 45.0, after=8.0) < 0.05).all()


@pytest.mark.parametrize(
    ("rows", "line", "words"),
    [
        ([(0, 0, 0, 0, 1, 0), (0, 0.1, 0, 0, 1, 0)], 3, "not after"),
        ([(0, 0, 0, 0, 1, 0), (0.1, 0.5, 0, 0, 1, 0)], 3, "kinematically inconsistent"),
        ([(0, 0, 0, 0, 1, 0), (0.1, 0.1, 0, 0.5, 1, 0)], 3, "kinematically inconsistent"),
        ([(0, 0, 0, 0, 1, 0), (0.1, math.nan, 0, 0, 1, 0)], 3, "NaN or infinite"),
        ([(0, 0, 0, 0, 1, 0)], None, "at least two samples"),
    ],
)
def test_bad_trajectory_rows_are_refused_with_file_and_line(
    tmp_path: Path, rows: list[tuple[float, ...]], line: int | None, words: str
) -> None:
    write_trajectory(tmp_path / "plan.csv", rows)
    (tmp_path / "fleet.toml").write_text('[[robots]]\nid = "t"\npath = "trajectory"\ntrajectory = "plan.csv"\n')
    with pytest.raises(ConfigError, match=words) as error:
        load_fleet(tmp_path / "fleet.toml")
    if line is not None:
        assert f"plan.csv:{line}:" in str(error.value), error.value


def test_bad_trajectory_headers_and_cells(tmp_path: Path) -> None:
    for text, words in (("t,x,y\n0,0,0\n", "the header"), ("t,x,y,theta,v,omega\n0,0,0,0,1,zero\n", "not numbers")):
        (tmp_path / "plan.csv").write_text(text)
        (tmp_path / "fleet.toml").write_text('[[robots]]\nid = "t"\npath = "trajectory"\ntrajectory = "plan.csv"\n')
        with pytest.raises(ConfigError, match=words):
            load_fleet(tmp_path / "fleet.toml")
    (tmp_path / "fleet.toml").write_text('[[robots]]\nid = "t"\npath = "trajectory"\ntrajectory = "none.csv"\n')
    with pytest.raises(ConfigError, match="cannot read trajectory"):
        load_fleet(tmp_path / "fleet.toml")


def test_the_planner_publishes_the_route_the_simulator_tracks() -> None:
    fleet = route_fleet()
    planner = PlannerLogic(fleet, epoch=1000.0)
    paths = RobotPaths(fleet.robots, [fleet.controller_for(r.id) for r in fleet.robots])
    for k in (0, 500, 1234, 2500):
        references = planner.step(k, wire="columns")
        want = paths.at(np.full(2, k * DT))
        assert [m.x for m in references.messages] == want.x.tolist()
        assert [m.omega for m in references.messages] == want.omega.tolist()


def test_a_robots_own_beta_max_sets_its_ramps() -> None:
    fleet = route_fleet("[robots.controller]\nbeta_max = 2.4\n")
    slow, fast = (RobotPaths([r], fleet.controller_for(r.id)) for r in fleet.robots)
    assert len(fast.piecewise[0].t0) < len(RobotPaths([fleet.robots[1]], ControllerParams()).piecewise[0].t0)
    assert slow.piecewise[0].t0.size > 0


def test_the_scene_draws_every_path_kind() -> None:
    fleet = route_fleet()
    update = scene_update(fleet, {r.id: 120.0 for r in fleet.robots}, 0)
    drawn = {e.id: e for e in update.entities if e.id.endswith("/path")}
    for robot in fleet.robots:
        entity = drawn[f"{robot.id}/path"]
        assert ("path", "route") in [(kv.key, kv.value) for kv in entity.metadata]
        assert len(entity.lines[0].points) > 100


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
def test_simulate_a_route_robot_of_a_fleet_file(tmp_path: Path) -> None:
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(f'[[robots]]\nid = "r1"\npath = "route"\nroute = {ROUTE}\n')
    result = CliRunner().invoke(
        app, ["simulate", "--fleet", str(fleet_file), "--robot", "r1", "--duration", "40", "--json"],
        env={"COLUMNS": "200", "NO_COLOR": "1"},
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["final_position_error_m"] < 0.05
    env = {"COLUMNS": "200", "NO_COLOR": "1"}
    same = CliRunner().invoke(
        app, ["simulate", "--path", "route", "--fleet", str(fleet_file), "--robot", "r1", "--duration", "40", "--json"],
        env=env,
    )  # fmt: skip
    assert same.exit_code == 0 and json.loads(same.output) == json.loads(result.output), same.output
    wrong_kind = ["--path", "circle", "--fleet", str(fleet_file), "--robot", "r1"]
    for argv, words in ((["--path", "route"], "from a fleet file"), (wrong_kind, "is on a route")):
        bad = CliRunner().invoke(app, ["simulate", *argv], env=env)
        assert bad.exit_code == 2 and words in bad.output, bad.output


def test_a_fleet_of_routes_survives_the_launchers_copy() -> None:
    """The launcher hands its services ``encode_fleet``'s copy: a route must read back the same."""
    fleet = route_fleet()
    assert decode_fleet(encode_fleet(fleet)) == fleet


def test_an_open_path_is_drawn_further_once_its_reference_nears_the_end() -> None:
    """The recorder's and the viewer's one rule (``scene.grow_if_near_end``); closed paths never grow."""
    from dataclasses import dataclass

    from zentrack.services.logs.scene import grow_if_near_end, path_duration, path_end

    @dataclass
    class Drawn:
        horizon: float
        closed: bool
        path_end: tuple[float, float]

    fleet = decode_fleet('[[robots]]\nid = "l"\n[[robots]]\nid = "r"\npath = "route"\nroute = [{ line = 5.0 }]\n')
    line, route = fleet.robots
    duration, closed = path_duration(line, 120.0)
    drawn = Drawn(120.0, closed, path_end(line, duration))
    assert not grow_if_near_end(line, drawn, 50.0, 0.0) and drawn.horizon == 120.0  # 50 m of 120 m: not yet
    assert grow_if_near_end(line, drawn, 100.0, 0.0) and drawn.horizon == 240.0
    assert drawn.path_end == pytest.approx((240.0, 0.0))
    whole = Drawn(120.0, *path_duration(route, 120.0)[1:], path_end=(5.0, 0.0))
    assert whole.closed and not grow_if_near_end(route, whole, 5.0, 0.0)  # a route is drawn whole at once
