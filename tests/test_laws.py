"""The tracking laws behind one interface: ``[controller] law`` picks one, the controller and the
closed loop step any of them the same way.

* The fleet file decodes ``law`` strictly (file:line, the values listed), for the fleet and per robot.
* ``FleetLaw`` gives every law what the controller needs: robots added and removed keep the others'
  state, a step of some rows equals those rows of a full step, a fork is independent, reset is rest.
* Every law's commands stay in the box, whatever the inputs (``laws.law.in_box``).
* The controller in lockstep equals ``zentrack simulate`` bit for bit with every law: the same loop,
  the same look-ahead (each robot's newest reference carried along its arc).
* ``compare``'s run of a law is ``simulate``'s run of it where the look-ahead does not matter.
* ``zentrack simulate`` runs the law of ``--law`` or of the fleet file.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np
import pytest
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.config import LAW_NAMES, ControllerOverrides, ControllerParams, RobotSpec, RouteSegment
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import FleetConfig, decode_fleet
from zentrack.schemas.messages import Odometry, ReferencePosture
from zentrack.services.controller.logic import ControllerLogic
from zentrack.services.core.baselines.results import run_law
from zentrack.services.core.laws.fleet_law import FleetLaw
from zentrack.services.core.laws.named import box_of, tracking_law
from zentrack.services.core.laws.xu_yang import XuYang
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.reference_path import ReferenceArrays
from zentrack.services.core.robot_model import RobotState, robot_step
from zentrack.services.core.simulation import initial_state, simulate_trace, step_count
from zentrack.services.runtime.columnar import ODOMETRY_COLUMNS, REFERENCE_COLUMNS
from zentrack.services.runtime.fleet_step import of_messages

FLEET = 'name = "t"\n[controller]\nlaw = "kanayama"\n[[robots]]\nid = "a"\n[[robots]]\nid = "b"\ny0 = 30.0\n'
SPECS = [
    RobotSpec(id="line", path="line", ey0=1.0, etheta0=0.523, v0=1.0),
    RobotSpec(id="circle", path="circle", y0=30.0, omega_ref=0.1, ex0=0.4, ey0=-0.7, etheta0=0.3, v0=0.6),
    RobotSpec(id="turn", path="circle", y0=60.0, theta0=0.5, omega_ref=-0.2, ex0=-2.0, ey0=2.5, etheta0=-2.0),
    RobotSpec(
        id="route", path="route", y0=90.0,
        route=(RouteSegment(line=1.0), RouteSegment(arc=90.0, radius=3.0), RouteSegment(line=4.0)),
    ),
]  # fmt: skip


# --------------------------------------------------------------------------- the fleet file


def test_the_fleet_file_names_the_law_of_the_fleet_and_of_a_robot() -> None:
    fleet = decode_fleet(FLEET + '[robots.controller]\nlaw = "pure-pursuit"\n')
    assert ControllerParams().law == "xu-yang"
    assert fleet.controller_for("a").law == "kanayama" and fleet.controller_for("b").law == "pure-pursuit"
    assert [tracking_law(fleet.controller_for(r)).name for r in ("a", "b")] == ["kanayama", "pure-pursuit"]
    assert {tracking_law(ControllerParams(law=name)).name for name in LAW_NAMES} == set(LAW_NAMES)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (
            FLEET.replace('"kanayama"', '"kanayma"'),
            r"^fleet\.toml:3: Invalid enum value 'kanayma' - at `\$\.controller\.law`",
        ),
        (FLEET.replace('"kanayama"', "1"), r"^fleet\.toml:3: Expected `str`, got `int` - at `\$\.controller\.law`"),
        (FLEET + '[robots.controller]\nlaw = "x"\n', r"^fleet\.toml:10: Invalid enum value 'x' - at `\$\.robots\[1\]"),
    ],
    ids=["misspelt", "not a string", "a robot's"],
)
def test_a_bad_law_names_the_file_the_line_and_the_laws(text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern) as raised:
        decode_fleet(text, source="fleet.toml")
    if "enum" in pattern:
        assert all(f"'{name}'" in str(raised.value) for name in LAW_NAMES), raised.value


def test_a_bad_law_is_refused_in_python_too() -> None:
    with pytest.raises(
        ConfigError, match=r"controller\.law must be one of xu-yang, kanayama, pure-pursuit, backstepping"
    ):
        ControllerParams(law="pid")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- FleetLaw


def random_step(rng: np.random.Generator, n: int, *, wild: bool = False) -> tuple[ReferenceArrays, RobotState]:
    """References and robots near them (or anywhere, ``wild``); any values will do for the laws."""
    spread = 20.0 if wild else 0.3
    x, y, theta = rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-np.pi, np.pi, n)
    reference = ReferenceArrays(x, y, theta, rng.uniform(0.0, 1.5, n), rng.uniform(-0.3, 0.3, n))
    state = RobotState(
        x + rng.uniform(-spread, spread, n), y + rng.uniform(-spread, spread, n),
        theta + rng.uniform(-np.pi, np.pi, n) * (1.0 if wild else 0.1),
        rng.uniform(-3.0, 3.0, n) if wild else reference.v + rng.uniform(-0.1, 0.1, n),
        rng.uniform(-3.0, 3.0, n) if wild else reference.omega + rng.uniform(-0.1, 0.1, n),
    )  # fmt: skip
    return reference, state


def sub(step: tuple[ReferenceArrays, RobotState], rows: list[int]) -> tuple[ReferenceArrays, RobotState]:
    reference, state = step
    return ReferenceArrays(*(c[rows] for c in reference)), RobotState(*(c[rows] for c in state))


def commands(law: FleetLaw, step: tuple[ReferenceArrays, RobotState], rows: list[int] | None = None) -> np.ndarray:
    """(a, β) of ``law`` on ``step`` (on its ``rows`` alone, stepping only those)."""
    reference, state = step if rows is None else sub(step, rows)
    output = law.command(reference, state, rows=None if rows is None else np.array(rows, dtype=np.intp))
    return np.stack([output.linear_accel, output.angular_accel])


def fleet_law(name: str, ids: list[str]) -> FleetLaw:
    params = ControllerParams(law=name, dt=1.0 if name == "xu-yang" else 0.02)  # Xu–Yang unsaturated: see its state
    return FleetLaw(tracking_law(params), box_of(params), params.dt, ids)


@pytest.mark.parametrize("name", LAW_NAMES)
def test_rows_joins_leaves_forks_and_reset_of_every_law(name: str) -> None:
    rng = np.random.default_rng(11)
    full, partial, pair = (
        fleet_law(name, ["r0", "r1", "r2", "r3"]),
        fleet_law(name, ["r0", "r1", "r2", "r3"]),
        fleet_law(name, ["r0", "r2"]),
    )
    for _ in range(20):  # pair has the history of r0 and r2
        step = random_step(rng, 4)
        np.testing.assert_array_equal(commands(full, step)[:, [0, 2]], commands(pair, sub(step, [0, 2])))
        commands(partial, step)
    step, rows = random_step(rng, 4), [3, 1]
    np.testing.assert_array_equal(commands(partial, step, rows), commands(full, step)[:, rows])
    commands(pair, sub(step, [0, 2]))
    # A fork has the same state, and its own: full's step of rows 3 and 1 (written in place) leaves it be.
    fork, step = full.fork(), random_step(rng, 4)
    np.testing.assert_array_equal(commands(fork, step, rows), commands(full, step, rows))
    full.remove("r1")
    full.add("r4")
    full.add("r0")  # served already: keeps its state
    full.remove("zz")  # never served: nothing to do
    assert full.robot_ids == ["r0", "r2", "r3", "r4"]
    np.testing.assert_array_equal(full.indices(["r4", "r0"]), [3, 0])
    step = random_step(rng, 4)
    got = commands(full, step)
    np.testing.assert_array_equal(got[:, [0, 1]], commands(pair, sub(step, [0, 1])))  # r0 and r2 kept their state
    np.testing.assert_array_equal(got[:, [3]], commands(fleet_law(name, ["r4"]), sub(step, [3])))  # r4 from rest
    full.reset()
    step = random_step(rng, 4)
    np.testing.assert_array_equal(commands(full, step), commands(fleet_law(name, full.robot_ids), step))


@pytest.mark.parametrize("name", LAW_NAMES)
def test_many_joining_or_leaving_at_once_is_each_one_in_turn(name: str) -> None:
    """A fleet's robots join and leave in one call (``add_many``, ``remove_many``: the controller's mass
    join and expiry): the same robots, positions and state as one call per robot."""
    rng = np.random.default_rng(14)
    one, many = fleet_law(name, ["r0", "r1"]), fleet_law(name, ["r0", "r1"])
    for _ in range(5):
        step = random_step(rng, 2)
        commands(one, step), commands(many, step)
    for rid in ("r2", "r3", "r1", "r4"):  # r1 is served already
        one.add(rid)
    many.add_many(["r2", "r3", "r1", "r4", "r2"])
    assert many.robot_ids == one.robot_ids == ["r0", "r1", "r2", "r3", "r4"]
    for rid in ("r3", "r0", "zz"):
        one.remove(rid)
    many.remove_many(["r3", "r0", "zz"])
    assert many.robot_ids == one.robot_ids == ["r1", "r2", "r4"]
    np.testing.assert_array_equal(many.indices(["r4", "r1"]), one.indices(["r4", "r1"]))
    step = random_step(rng, 3)
    np.testing.assert_array_equal(commands(many, step), commands(one, step))


def test_the_xu_yang_state_is_what_the_rows_test_checks() -> None:
    """Xu–Yang keeps the shunting activities (eq. 14): with history its commands differ from a fresh law's."""
    rng = np.random.default_rng(12)
    old = fleet_law("xu-yang", ["a"])
    for _ in range(20):
        commands(old, random_step(rng, 1))
    step = random_step(rng, 1)
    assert not np.array_equal(commands(old, step), commands(fleet_law("xu-yang", ["a"]), step))


@pytest.mark.parametrize("name", LAW_NAMES)
def test_every_laws_commands_stay_in_the_box(name: str) -> None:
    """Large errors and velocities outside anything the box allows: the commands sent are in the box of
    eq. 6, and a velocity law does ask for more (its limiter, and ``in_box``, make it up)."""
    rng = np.random.default_rng(13)
    params = ControllerParams(law=name, a_max=0.25, beta_max=0.9, allow_reverse=True)
    law = FleetLaw(tracking_law(params), box_of(params), params.dt, [f"r{i}" for i in range(500)])
    asked = 0.0
    for _ in range(20):
        reference, state = random_step(rng, 500, wild=True)
        output = law.command(reference, state)
        assert np.all(np.abs(output.linear_accel) <= params.a_max), name
        assert np.all(np.abs(output.angular_accel) <= params.beta_max), name
        asked = max(asked, float(np.max(np.abs(output.commanded_linear_accel))))
    assert (asked > params.a_max) == (name != "xu-yang"), asked  # Xu–Yang's by construction (eqs. 16, 19)


# --------------------------------------------------------------------------- lockstep equals simulate


def lockstep(fleet: FleetConfig, duration: float) -> dict[str, np.ndarray]:
    """The controller's logic in lockstep with the robot model (eq. 9, eqs. 10-11) and the planner's
    references (``RobotPaths``): each robot's (x, y, θ, v, ω, a, β) per step."""
    params = fleet.controller
    logic = ControllerLogic(fleet, clock="lockstep")
    paths = RobotPaths(fleet.robots, params)
    state = initial_state(fleet.robots)
    limits = fleet.robot_limits
    rows = []
    for k in range(step_count(duration, params.dt)):
        stamp = k * params.dt
        reference = paths.at(stamp)
        references, odometry = [], []
        for i, robot in enumerate(fleet.robots):
            ref = {name: float(getattr(reference, name)[i]) for name in ReferenceArrays._fields}
            odom = {name: float(getattr(state, name)[i]) for name in RobotState._fields}
            references.append(ReferencePosture(robot_id=robot.id, seq=k, stamp=stamp, **ref))
            odometry.append(Odometry(robot_id=robot.id, seq=k, stamp=stamp, **odom))
        steps = [of_messages(REFERENCE_COLUMNS, references), of_messages(ODOMETRY_COLUMNS, odometry)]
        logic.receive(steps, wall=0.0, now=stamp)
        answered = {c.robot_id: c for c in logic.compute(now=stamp).commands}
        a = np.array([answered[r.id].linear_accel for r in fleet.robots])
        beta = np.array([answered[r.id].angular_accel for r in fleet.robots])
        rows.append(np.stack([*state, a, beta]))
        state = robot_step(state, a, beta, limits, params.dt)
    return dict(zip(("x", "y", "theta", "v", "omega", "a", "beta"), np.stack(rows, axis=1), strict=True))


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", LAW_NAMES)
def test_the_controller_in_lockstep_equals_simulate_with_every_law(name: str) -> None:
    fleet = FleetConfig(name="laws", controller=ControllerParams(law=name), robots=SPECS)
    got = lockstep(fleet, 3.0)
    want = simulate_trace(fleet.robots, fleet.controller, duration=3.0, limits=fleet.robot_limits)
    for column, values in got.items():
        np.testing.assert_array_equal(values, getattr(want, column), err_msg=f"{name} {column}")


def test_a_robot_runs_its_own_law_in_the_controller_as_simulate_runs_it_alone() -> None:
    """``law`` in ``[robots.controller]``: the controller groups robots by their law, and each robot's run
    in lockstep is ``simulate --fleet F --robot ID``'s, bit for bit."""
    robots = [SPECS[0], msgspec.structs.replace(SPECS[1], controller=ControllerOverrides(law="pure-pursuit"))]
    fleet = FleetConfig(name="mixed", controller=ControllerParams(law="backstepping"), robots=robots)
    assert [law.law.name for law in ControllerLogic(fleet, clock="lockstep").laws] == ["backstepping", "pure-pursuit"]
    got = lockstep(fleet, 3.0)
    for i, robot in enumerate(robots):
        want = simulate_trace([robot], fleet.controller_for(robot.id), duration=3.0, limits=fleet.limits_for(robot.id))
        for column, values in got.items():
            np.testing.assert_array_equal(values[:, i], getattr(want, column)[:, 0], err_msg=f"{robot.id} {column}")


def test_compare_runs_a_law_as_simulate_does_where_it_does_not_look_ahead() -> None:
    """``compare`` (``run_law``, the planned path to look ahead on) and ``simulate`` (the newest
    reference) step the same loop: for a law that reads no further than the reference at k, the same
    run."""
    params = ControllerParams(law="kanayama")
    steps = step_count(5.0, params.dt)
    run = run_law(tracking_law(params), RobotPaths(SPECS, params), initial_state(SPECS), box_of(params),
                  dt=params.dt, steps=steps, record=True)  # fmt: skip
    trace = simulate_trace(SPECS, params, duration=5.0)
    assert run.recorded is not None
    for mine, theirs in (("x", "x"), ("y", "y"), ("e_x", "e_x"), ("e_y", "e_y"), ("a", "a"), ("beta", "beta")):
        np.testing.assert_array_equal(run.recorded[mine], getattr(trace, theirs), err_msg=mine)
    xu_yang = run_law(XuYang(ControllerParams()), RobotPaths(SPECS), initial_state(SPECS), box_of(ControllerParams()),
                      dt=0.02, steps=steps, record=True)  # fmt: skip
    assert xu_yang.recorded is not None
    np.testing.assert_array_equal(xu_yang.recorded["a"], simulate_trace(SPECS, ControllerParams(), duration=5.0).a)


# --------------------------------------------------------------------------- zentrack simulate


def test_simulate_runs_the_law_of_its_option_and_of_a_fleet_file(tmp_path: Path) -> None:
    runner, env = CliRunner(), {"COLUMNS": "200", "NO_COLOR": "1"}
    result = runner.invoke(app, ["simulate", "--law", "backstepping", "--duration", "5", "--json"], env=env)
    assert result.exit_code == 0, result.output
    spec = RobotSpec(id="robot")
    want = simulate_trace([spec], ControllerParams(law="backstepping"), duration=5.0).metrics(0)
    assert json.loads(result.output) == want
    assert want != simulate_trace([spec], ControllerParams(), duration=5.0).metrics(0)
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(FLEET)
    result = runner.invoke(app, ["simulate", "--fleet", str(fleet_file), "--robot", "b", "--duration", "5", "--json"])
    assert result.exit_code == 0, result.output
    fleet = decode_fleet(FLEET)
    assert json.loads(result.output) == simulate_trace([fleet.robot("b")], fleet.controller, duration=5.0).metrics(0)
    for argv, words in (
        (["--fleet", str(fleet_file), "--robot", "b", "--law", "kanayama"], "--law: with --fleet"),
        (["--scenario", "paper", "--law", "kanayama"], "--scenario runs the paper's cases"),
    ):
        bad = runner.invoke(app, ["simulate", *argv], env=env)
        assert bad.exit_code == 2 and words in bad.output, bad.output
