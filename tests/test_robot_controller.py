"""Per-robot controller parameters: a robot's ``[robots.controller]`` overrides the fleet's ``[controller]``.

The fleet file decodes them strictly (errors with file:line); the controller
computes each robot's commands with its own parameters and brakes it within
its own box; the robot simulator enforces each robot's own box; one lockstep
``fleet launch`` (system tier) shows a robot using an a_max above the fleet's.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fleet_helpers import read_json, robot_table, run_cli, write_fleet
from support import approx_metrics
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.config import ControllerOverrides, ControllerParams, Predictor, RobotLimits, RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import (
    FleetConfig,
    decode_fleet,
    encode_fleet,
    generated_fleet,
    load_fleet,
    load_fleet_refusing_invalid_robots,
)
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.topics import ODOMETRY, REFERENCE
from zentrack.services.controller.logic import ControllerLogic
from zentrack.services.core.braking import braking_command
from zentrack.services.core.control import ControlInputs, ShuntingActivities, control_step
from zentrack.services.core.robot_model import LimitArrays, RobotState, robot_step
from zentrack.services.core.simulation import TRACE_COLUMNS, initial_state, simulate_trace
from zentrack.services.robot_sim.logic import RobotSimLogic
from zentrack.services.runtime.counters import Counters
from zentrack.services.runtime.inbox import steps_of

FLEET = """name = "t"
[controller]
a_max = 0.3

[[robots]]
id = "plain"

[[robots]]
id = "tb3"
y0 = 30.0
[robots.controller]
a_max = 0.8
beta_max = 2.0
"""
"""The fleet of these tests: ``plain`` has the fleet's parameters, ``tb3`` its own a_max and beta_max."""

LAST_LINE = FLEET.count("\n")  # beta_max = 2.0, the last line of tb3's [robots.controller]


# -- the fleet file -------------------------------------------------------------


def test_overrides_merge_onto_the_fleet_controller_per_robot() -> None:
    fleet = decode_fleet(FLEET)
    assert fleet.robot("tb3").controller == ControllerOverrides(a_max=0.8, beta_max=2.0)
    assert fleet.robot("plain").controller is None
    assert fleet.controller_for("plain") == fleet.controller
    assert fleet.controller_for("tb3") == msgspec.structs.replace(fleet.controller, a_max=0.8, beta_max=2.0)
    assert fleet.robot_controllers() == {"plain": fleet.controller_for("plain"), "tb3": fleet.controller_for("tb3")}
    # Without [limits] a robot enforces its own controller's box; with [limits], that box for every robot.
    assert fleet.limits_for("plain") == fleet.robot_limits == RobotLimits(a_max=0.3, beta_max=1.2)
    assert fleet.limits_for("tb3") == RobotLimits(a_max=0.8, beta_max=2.0)
    boxed = decode_fleet(FLEET.replace("a_max = 0.3\n", "a_max = 0.3\n[limits]\na_max = 0.5\n", 1))
    assert boxed.limits_for("tb3") == boxed.limits_for("plain") == RobotLimits(a_max=0.5)
    with pytest.raises(KeyError):
        fleet.controller_for("nobody")


def test_overrides_round_trip_through_the_encoded_fleet() -> None:
    fleet = decode_fleet(FLEET)
    text = encode_fleet(fleet)
    assert "[robots.controller]" in text and "dt" not in text.split("[robots.controller]")[1]
    assert decode_fleet(text) == fleet


def test_overrides_every_field_of_controller_params_but_dt() -> None:
    fields = set(ControllerParams.__struct_fields__)
    assert set(ControllerOverrides.__struct_fields__) == fields
    values: dict[str, object] = {"A": 2.0, "B": 0.5, "D": 0.7, "c_e": 0.3, "a_max": 0.6, "beta_max": 1.5}
    values |= {"omega_p_max": 0.4, "allow_reverse": True, "law": "kanayama"}
    values |= {"predictor": Predictor(enabled=True, lag=0.3, latency=0.04)}
    assert set(values) == fields - {"dt"}
    merged = ControllerOverrides(**values).apply(ControllerParams())  # type: ignore[arg-type]
    assert msgspec.structs.asdict(merged) == {**values, "dt": ControllerParams().dt}


@pytest.mark.parametrize(
    ("line", "pattern"),
    [
        ("dt = 0.01", r"robots\.controller\.dt cannot be overridden: the control period is the fleet's"),
        ("gain = 1.0", r"unknown field `gain` - at `\$\.robots\[1\]\.controller`"),
        ("B = -1.0", r"robots\.controller\.B must be > 0, got -1\.0"),
        ("omega_p_max = nan", r"robots\.controller\.omega_p_max must be finite"),
        ('c_e = "x"', r"Expected `float \| null`, got `str` - at `\$\.robots\[1\]\.controller\.c_e`"),
        ("allow_reverse = 1", r"Expected `bool \| null`, got `int`"),
    ],
    ids=["dt", "unknown field", "negative", "non-finite", "wrong type", "not a bool"],
)
def test_override_errors_name_the_file_and_the_line_of_the_field(line: str, pattern: str) -> None:
    text = FLEET.replace("beta_max = 2.0\n", f"beta_max = 2.0\n{line}\n")
    with pytest.raises(ConfigError, match=rf"^fleet\.toml:{LAST_LINE + 1}: .*{pattern}"):
        decode_fleet(text, source="fleet.toml")


def test_override_errors_point_into_the_right_robot_and_table() -> None:
    with pytest.raises(ConfigError, match=r"^<fleet>:12: robots\.controller\.a_max must be > 0, got -1\.0"):
        decode_fleet(FLEET.replace("a_max = 0.8", "a_max = -1.0"))
    # The same field in the first robot's [robots.controller]: its line, not tb3's.
    text = FLEET.replace('id = "plain"\n', 'id = "plain"\n[robots.controller]\nbeta_max = 0.0\n')
    with pytest.raises(ConfigError, match=r"^<fleet>:8: robots\.controller\.beta_max must be > 0"):
        decode_fleet(text)
    # An inline table and dotted keys: the line they are on.
    for written in ("controller = { a_max = -2.0 }", "controller.a_max = -2.0"):
        text = f'name = "t"\n[[robots]]\nid = "r"\npath = "line"\n{written}\n'
        with pytest.raises(ConfigError, match=r"^<fleet>:5: robots\.controller\.a_max must be > 0"):
            decode_fleet(text)
    # The fleet's own [controller] and a robot's field after its sub-table keep their lines.
    with pytest.raises(ConfigError, match=r"^<fleet>:3: controller\.a_max must be > 0"):
        decode_fleet(FLEET.replace("a_max = 0.3", "a_max = 0.0"))
    with pytest.raises(ConfigError, match=r"^<fleet>:10: Expected `float`, got `str` - at `\$\.robots\[1\]\.y0`"):
        decode_fleet(FLEET.replace("y0 = 30.0", 'y0 = "far"'))


def test_overrides_refused_in_python_too_and_the_merge_is_checked_as_controller_params() -> None:
    with pytest.raises(ConfigError, match=r"robots\.controller\.dt cannot be overridden"):
        ControllerOverrides(dt=0.02)
    with pytest.raises(ConfigError, match=r"robots\.controller\.a_max must be > 0"):
        ControllerOverrides(a_max=-1.0)
    with pytest.raises(ConfigError, match=r"robots\.controller\.allow_reverse must be true or false"):
        ControllerOverrides(allow_reverse=1)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        ControllerOverrides(0.5)  # type: ignore[misc]  # keyword only
    overrides = ControllerOverrides(a_max=0.5)
    with pytest.raises(AttributeError):
        overrides.a_max = 1.0  # type: ignore[misc]  # frozen
    # The merge is a ControllerParams built by replace, which runs its checks.
    assert overrides.apply(ControllerParams()) == ControllerParams(a_max=0.5)
    spec = RobotSpec(id="r", controller=overrides)
    fleet = FleetConfig(robots=[spec])
    assert fleet.controller_for("r").a_max == 0.5


def test_a_robot_refused_for_its_overrides_keeps_the_others(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET.replace("a_max = 0.8", "a_max = 0.8\ndt = 0.05"))
    fleet, errors = load_fleet_refusing_invalid_robots(path)
    assert [r.id for r in fleet.robots] == ["plain"]
    assert len(errors) == 1 and ":8: robot 'tb3' refused" in errors[0] and "dt cannot be overridden" in errors[0]


# -- the controller -------------------------------------------------------------


def reference(robot_id: str, seq: int, x: float, y: float) -> ReferencePosture:
    return ReferencePosture(robot_id=robot_id, seq=seq, stamp=seq * 0.02, x=x, y=y, theta=0.0, v=1.0, omega=0.0)


def odometry(robot_id: str, seq: int, x: float, y: float, v: float = 0.5) -> Odometry:
    return Odometry(robot_id=robot_id, seq=seq, stamp=seq * 0.02, x=x, y=y, theta=0.2, v=v, omega=0.05)


def by_robot(commands: list[AccelerationCommand]) -> dict[str, AccelerationCommand]:
    return {c.robot_id: c for c in commands}


def test_controller_commands_each_robot_with_its_own_params() -> None:
    """Far behind its reference, each robot's a_c saturates at its own a_max (eq. 16); tb3's command is
    control_step's with tb3's parameters, to the bit."""
    fleet = decode_fleet(FLEET)
    logic = ControllerLogic(fleet, clock="lockstep")
    assert logic.params == fleet.controller and len(logic.laws) == 2
    assert logic.params_of("tb3") == fleet.controller_for("tb3")
    # 3 m behind, 0.4 m to the side.
    postures = {"plain": (0.0, 0.0), "tb3": (0.0, 30.0)}
    items = [(REFERENCE, reference(rid, 0, x + 3.0, y + 0.4)) for rid, (x, y) in postures.items()]
    items += [(ODOMETRY, odometry(rid, 0, x, y)) for rid, (x, y) in postures.items()]
    logic.receive(steps_of(items), wall=0.0, now=0.0)
    commands = by_robot(logic.compute(now=0.0).commands)
    assert commands["plain"].linear_accel == pytest.approx(0.3)
    assert commands["tb3"].linear_accel == pytest.approx(0.8)
    assert abs(commands["tb3"].angular_accel) <= 2.0

    x, y = postures["tb3"]
    inputs = ControlInputs(*(np.array([value]) for value in (x + 3.0, y + 0.4, 0.0, 1.0, 0.0, x, y, 0.2, 0.5, 0.05)))
    _, expected = control_step(ShuntingActivities.zeros(1), inputs, fleet.controller_for("tb3"))
    assert commands["tb3"].linear_accel == expected.linear_accel[0]
    assert commands["tb3"].angular_accel == expected.angular_accel[0]


def lone_fleet(fleet: FleetConfig, robot_id: str) -> FleetConfig:
    """The fleet of ``robot_id`` alone, its effective parameters as the fleet's [controller]."""
    spec = msgspec.structs.replace(fleet.robot(robot_id), controller=None)
    return msgspec.structs.replace(fleet, controller=fleet.controller_for(robot_id), robots=[spec])


def test_grouped_controller_equals_one_controller_per_robot_over_steps_joins_and_forks() -> None:
    """Robots in three groups, joining at different steps, and a fork: each robot's commands are those
    of a controller of that robot alone with its parameters, bit for bit."""
    specs = [
        RobotSpec(id="a", y0=0.0),
        RobotSpec(id="b", y0=30.0, controller=ControllerOverrides(a_max=0.6)),
        RobotSpec(id="c", y0=60.0, controller=ControllerOverrides(A=3.0, c_e=0.8)),
        RobotSpec(id="d", y0=90.0, controller=ControllerOverrides(a_max=0.6)),
        RobotSpec(id="e", y0=120.0, controller=ControllerOverrides(a_max=0.3)),  # the fleet's a_max: group 0
    ]
    fleet = FleetConfig(name="g", robots=specs)
    logic = ControllerLogic(fleet, clock="lockstep")
    assert len(logic.laws) == 3 and logic._group.tolist() == [0, 1, 2, 1, 0]
    alone = {s.id: ControllerLogic(lone_fleet(fleet, s.id), clock="lockstep") for s in specs}
    joins = {"a": 0, "b": 0, "c": 2, "d": 1, "e": 3}
    rng = np.random.default_rng(7)
    fork = None
    for k in range(8):
        here = [s for s in specs if joins[s.id] <= k]
        items: list[tuple[object, msgspec.Struct]] = []
        for s in here:
            x, y, v = rng.uniform(-2.0, 2.0), s.y0 + rng.uniform(-1.0, 1.0), rng.uniform(0.0, 1.5)
            items += [(REFERENCE, reference(s.id, k, k * 0.02 + 1.0, s.y0)), (ODOMETRY, odometry(s.id, k, x, y, v))]
        if k == 5:
            fork = logic.fork()
            forked = by_robot(
                fork.receive(steps_of(items), wall=0.0, now=0.0).commands + fork.compute(now=0.0).commands
            )
        logic.receive(steps_of(items), wall=0.0, now=0.0)
        got = by_robot(logic.compute(now=0.0).commands)
        assert set(got) == {s.id for s in here}
        for s in here:
            one = alone[s.id]
            one.receive(steps_of([item for item in items if item[1].robot_id == s.id]), wall=0.0, now=0.0)  # type: ignore[attr-defined]
            (want,) = one.compute(now=0.0).commands
            assert got[s.id] == want, (k, s.id)
            if k == 5:
                assert forked[s.id] == want, s.id  # the fork had the same state
    assert fork is not None and fork.laws[1] is not logic.laws[1]
    assert fork.laws[1].law is logic.laws[1].law  # the law (frozen parameters) is shared, its state is not
    assert not any(np.shares_memory(a, b) for a, b in zip(fork.laws[1].memory, logic.laws[1].memory, strict=True))


def test_process_replay_params_replace_the_fleet_controller_under_the_overrides() -> None:
    """As ``zentrack log check --A`` builds it: the checked A reaches both robots, tb3 keeps its a_max."""
    fleet = decode_fleet(FLEET)
    checked = msgspec.structs.replace(fleet, controller=msgspec.structs.replace(fleet.controller, A=2.0))
    logic = ControllerLogic(checked, clock="lockstep")
    assert logic.params.A == 2.0 and logic.params.a_max == 0.3
    assert logic.params_of("plain") == logic.params
    assert logic.params_of("tb3") == msgspec.structs.replace(logic.params, a_max=0.8, beta_max=2.0)


def test_controller_brakes_each_robot_within_its_own_box() -> None:
    """A stale reference: each robot decelerates at its own a_max and β_max (eq. 6)."""
    fleet = decode_fleet(FLEET)
    logic = ControllerLogic(fleet, clock="real-time")
    wall = 1.7e9
    stale = wall - fleet.services.reference_timeout - 0.01
    items: list[tuple[object, msgspec.Struct]] = []
    for rid in ("plain", "tb3"):
        items.append((REFERENCE, msgspec.structs.replace(reference(rid, 1, 0.0, 0.0), stamp=stale)))
        items.append((ODOMETRY, Odometry(robot_id=rid, seq=1, stamp=wall, x=0.0, y=0.0, theta=0.0, v=0.9, omega=-1.0)))
    logic.receive(steps_of(items), wall=wall, now=0.0)
    answers = logic.compute(now=0.0)
    assert answers.braking.tolist() == [True, True]
    commands = by_robot(answers.commands)
    for rid, a_max, beta_max in (("plain", 0.3, 1.2), ("tb3", 0.8, 2.0)):
        a, beta = braking_command(np.array([0.9]), np.array([-1.0]), a_max=a_max, beta_max=beta_max, dt=0.02)
        assert (commands[rid].linear_accel, commands[rid].angular_accel) == (a[0], beta[0]) == (-a_max, beta_max)


def test_braking_command_takes_one_bound_per_robot() -> None:
    v, omega = np.array([1.0, 1.0, 0.001]), np.array([-2.0, 0.5, 0.0])
    a, beta = braking_command(v, omega, a_max=np.array([0.3, 0.8, 0.8]), beta_max=np.array([1.2, 0.1, 2.0]), dt=0.02)
    assert a.tolist() == [-0.3, -0.8, -0.05] and beta.tolist() == [1.2, -0.1, 0.0]
    for i in range(3):  # the same, robot by robot, as with scalar bounds
        one = braking_command(
            v[i : i + 1], omega[i : i + 1], a_max=[0.3, 0.8, 0.8][i], beta_max=[1.2, 0.1, 2.0][i], dt=0.02
        )
        assert (one[0][0], one[1][0]) == (a[i], beta[i])


# -- the robot simulator ---------------------------------------------------------


def test_robot_sim_clips_each_robot_to_its_own_box() -> None:
    fleet = decode_fleet(FLEET)
    logic = RobotSimLogic(fleet, clock="lockstep", counters=Counters(), epoch=0.0)
    assert isinstance(logic.limits, LimitArrays) and logic.limits.a_max.tolist() == [0.3, 0.8]  # type: ignore[union-attr]
    before = logic.state
    logic.odometry(0.0)
    logic.take_commands(
        [
            AccelerationCommand(robot_id=rid, seq=0, stamp=0.0, linear_accel=5.0, angular_accel=-9.0)
            for rid in ("plain", "tb3")
        ],
        0.0,
    )
    logic.advance(0.0)
    dv = (logic.state.v - before.v) / 0.02
    domega = (logic.state.omega - before.omega) / 0.02
    np.testing.assert_allclose(dv, [0.3, 0.8], rtol=1e-12)
    np.testing.assert_allclose(domega, [-1.2, -2.0], rtol=1e-12)
    # Robot by robot, robot_step with that robot's own RobotLimits: the same numbers.
    for i, rid in enumerate(("plain", "tb3")):
        one = robot_step(
            RobotState(*(np.array([column[i]]) for column in before)),
            np.array([5.0]),
            np.array([-9.0]),
            fleet.limits_for(rid),
            0.02,
        )
        assert [column[0] for column in one] == [column[i] for column in logic.state]


def test_robot_sim_brakes_each_robot_within_its_own_box() -> None:
    fleet = decode_fleet(FLEET)
    logic = RobotSimLogic(fleet, clock="real-time", counters=Counters(), epoch=0.0, started=0.0)
    logic.start_real_time(0.0, 0.0)
    before = logic.state
    logic.advance(fleet.services.command_timeout + 0.1)  # no command ever: both brake
    assert logic.states == ["braking", "braking"]
    np.testing.assert_allclose((logic.state.v - before.v) / 0.02, [-0.3, -0.8], rtol=1e-12)


def test_shared_boxes_keep_the_scalar_robot_step() -> None:
    """Robots without overrides share one RobotLimits: the robot model gets it as before (the lockstep
    fleet equals ``zentrack simulate`` bit for bit)."""
    fleet = generated_fleet(robots=3, path="mixed")
    logic = RobotSimLogic(fleet, clock="lockstep", counters=Counters(), epoch=0.0)
    assert logic.limits == fleet.robot_limits and isinstance(logic.limits, RobotLimits)
    assert LimitArrays.of([RobotLimits(), RobotLimits()]) == RobotLimits()
    state = initial_state(fleet.simulated)
    a, beta = np.array([0.1, 5.0, -5.0]), np.array([3.0, -0.2, 0.0])
    arrays = LimitArrays(np.full(3, 0.3), np.full(3, 1.2))
    same = robot_step(state, a, beta, arrays, 0.02)
    scalar = robot_step(state, a, beta, fleet.robot_limits, 0.02)
    assert all(x.tolist() == y.tolist() for x, y in zip(same, scalar, strict=True))


# -- a fleet ------------------------------------------------------------------------


@pytest.mark.system  # launches a fleet of service processes
@pytest.mark.timeout(120)
def test_lockstep_fleet_runs_a_robot_above_the_fleet_a_max(tmp_path: Path) -> None:
    """``fleet launch`` in lockstep: the overridden robot's recorded max |a| exceeds the fleet's a_max
    and stays within its own; the other robot stays within the fleet's."""
    far = {"ex0": -2.0, "ey0": 1.0, "etheta0": 0.3, "v0": 0.5}  # 2 m ahead of its reference: it brakes at a_max
    fleet_file = write_fleet(
        tmp_path / "fleet.toml",
        "override2",
        [
            robot_table("plain", path="line", **far),
            robot_table("tb3", path="line", y0=30.0, **far) + "[robots.controller]\na_max = 0.6\n",
        ],
        header="[controller]\na_max = 0.3\n",
    )
    out, traces = tmp_path / "out.json", tmp_path / "traces"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", "3",
        "--json-out", str(out), "--log-dir", str(tmp_path / "logs"), "--trace-dir", str(traces),
        timeout=100,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["failures"] == [], summary
    plain, tb3 = (summary["robots"][rid]["max_abs_linear_accel"] for rid in ("plain", "tb3"))
    assert plain == pytest.approx(0.3, abs=1e-12)
    assert 0.3 + 1e-6 < tb3 <= 0.6 + 1e-12
    # Each robot's run is the offline simulator's with its own parameters and box, to the last digit.
    fleet = load_fleet(fleet_file)
    for robot in fleet.robots:
        expected = simulate_trace(
            [robot], fleet.controller_for(robot.id), duration=3.0, limits=fleet.limits_for(robot.id)
        )
        with (traces / f"{robot.id}.csv").open(newline="") as handle:
            rows = list(csv.reader(handle))
        got = {name: np.array([float(r[j]) for r in rows[1:]]) for j, name in enumerate(rows[0])}
        for name in TRACE_COLUMNS:
            want = expected.t if name == "t" else getattr(expected, name)[:, 0]
            np.testing.assert_allclose(got[name], want, rtol=0, atol=1e-9, err_msg=f"{robot.id}.{name}")


def test_simulate_runs_a_fleet_robot_with_its_own_parameters(tmp_path: Path) -> None:
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(
        'name = "f"\n[traffic]\nmode = "off"\n[controller]\na_max = 0.3\n[[robots]]\nid = "plain"\nex0 = -2.0\n'
        '[[robots]]\nid = "tb3"\npath = "circle"\nomega_ref = 0.1\nex0 = -2.0\n[robots.controller]\na_max = 0.6\n'
    )
    runner = CliRunner()
    env = {"COLUMNS": "200", "NO_COLOR": "1"}
    result = runner.invoke(
        app, ["simulate", "--fleet", str(fleet_file), "--robot", "tb3", "--duration", "5", "--json"], env=env
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.output)
    fleet = load_fleet(fleet_file)
    want = simulate_trace([fleet.robot("tb3")], fleet.controller_for("tb3"), duration=5.0).metrics(0)
    assert metrics == approx_metrics(want) and metrics["max_abs_linear_accel"] == pytest.approx(0.6)
    for argv, words in (
        (["--robot", "nope"], "not in"),
        (["--robot", "tb3", "--A", "3"], "--A: with --fleet"),
        (["--plot", str(fleet_file.with_suffix(".png"))], "--plot draws one robot"),
    ):
        bad = runner.invoke(app, ["simulate", "--fleet", str(fleet_file), *argv], env=env)
        assert bad.exit_code == 2 and words in bad.output, bad.output
    alone = runner.invoke(app, ["simulate", "--robot", "tb3"], env=env)
    assert alone.exit_code == 2 and "--robot goes with --fleet" in alone.output, alone.output
    # --fleet alone: every robot, each with its own parameters, the numbers of one robot's run.
    whole = runner.invoke(app, ["simulate", "--fleet", str(fleet_file), "--duration", "5", "--json"], env=env)
    assert whole.exit_code == 0, whole.output
    every = json.loads(whole.output)["robots"]
    assert list(every) == [r.id for r in fleet.robots] and every["tb3"] == metrics
