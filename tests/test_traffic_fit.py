"""A fleet whose robots cannot all fit (docs/traffic.md, *Bad input*): two resting places within radius +
radius + margin, or a robot parked for the whole run on another's path, is refused with both ids and the
lines of their tables, by ``fleet launch``, ``simulate --fleet`` and the planner, before anything starts."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import load_fleet
from zentrack.services.core.fit import refuse_unfit
from zentrack.services.core.traffic_simulation import simulate_shared
from zentrack.services.planner.logic import PlannerLogic

pytestmark = pytest.mark.timeout(60)

LINE = '[[robots]]\nid = "mover"\npath = "line"\nx0 = -10.0\nex0 = 0.0\ney0 = 0.0\netheta0 = 0.0\n'
"""A robot along the x axis from (−10, 0), on its path."""


def parked(rid: str, x: float, y: float) -> str:
    return f'[[robots]]\nid = "{rid}"\npath = "idle"\nx0 = {x}\ny0 = {y}\nex0 = 0.0\ney0 = 0.0\netheta0 = 0.0\n'


def route_to(rid: str, y0: float, length: float) -> str:
    """A route along x from (0, y0) that comes to rest after ``length`` m."""
    return (f'[[robots]]\nid = "{rid}"\npath = "route"\ny0 = {y0}\nex0 = 0.0\ney0 = 0.0\netheta0 = 0.0\n'
            f"route = [{{ line = {length} }}]\n")  # fmt: skip


def fleet_file(tmp_path: Path, *tables: str, traffic: str = "") -> Path:
    file = tmp_path / "fleet.toml"
    file.write_text('name = "fit"\n' + (f"[traffic]\n{traffic}\n" if traffic else "") + "\n".join(tables))
    return file


def table_line(file: Path, rid: str) -> int:
    """The line of robot ``rid``'s ``[[robots]]`` header."""
    lines = file.read_text().splitlines()
    return lines.index(f'id = "{rid}"')  # the id's 0-based index: the 1-based line of the header above it


def refusal(file: Path) -> str:
    with pytest.raises(ConfigError) as caught:
        refuse_unfit(load_fleet(file), source=file)
    return str(caught.value)


def test_a_robot_parked_on_another_robots_line_is_refused_with_both_tables(tmp_path: Path) -> None:
    file = fleet_file(tmp_path, LINE, parked("parked", 25.0, 0.4))
    message = refusal(file)
    assert f"robot 'mover' ({file}:{table_line(file, 'mover')})" in message
    assert f"robot 'parked' ({file}:{table_line(file, 'parked')})" in message
    assert "can never pass" in message and "0.4 m from it" in message and "radii 0.3 + 0.3 m" in message


@pytest.mark.parametrize(
    ("x", "y"), [(25.0, 1.0), (-12.0, 0.0)], ids=["beside the line", "behind its start"]
)  # fmt: skip
def test_a_robot_parked_clear_of_every_path_is_taken(tmp_path: Path, x: float, y: float) -> None:
    refuse_unfit(load_fleet(fleet_file(tmp_path, LINE, parked("parked", x, y))))


def test_a_robot_parked_on_a_circle_is_refused(tmp_path: Path) -> None:
    circle = '[[robots]]\nid = "round"\npath = "circle"\nradius = 5.0\nex0 = 0.0\ney0 = 0.0\netheta0 = 0.0\n'
    file = fleet_file(tmp_path, circle, parked("parked", 0.0, 10.0))  # the circle's top: it comes round for ever
    assert "robot 'round'" in refusal(file) and "can never pass robot 'parked'" in refusal(file)


def test_two_routes_that_end_on_one_spot_are_refused(tmp_path: Path) -> None:
    file = fleet_file(tmp_path, route_to("one", 0.0, 10.0), route_to("two", 0.5, 10.0))
    message = refusal(file)
    assert "robots 'one'" in message and "'two'" in message and "cannot both rest where the fleet puts them" in message
    assert "0.5 m apart" in message and "margin 0.1 m" in message


def test_the_margin_counts_and_traffic_off_refuses_nothing(tmp_path: Path) -> None:
    ends = (route_to("one", 0.0, 10.0), route_to("two", 0.75, 10.0))  # 0.75 m: clear of 0.3 + 0.3 + 0.1
    refuse_unfit(load_fleet(fleet_file(tmp_path, *ends)))
    assert "cannot both rest" in refusal(fleet_file(tmp_path, *ends, traffic="margin = 0.2"))
    refuse_unfit(load_fleet(fleet_file(tmp_path, LINE, parked("parked", 25.0, 0.0), traffic='mode = "off"')))


def test_a_scripted_mission_that_ends_on_a_parked_robot_is_refused(tmp_path: Path) -> None:
    """The goal of b's [[missions]] is a's spot: b's path (its line, then the mission) reaches it."""
    mission = '[[missions]]\nat = 1.0\nrobot = "b"\ngoto = { x = 3.0, y = 3.0, theta = 0.0, speed = 0.5 }\n'
    file = fleet_file(tmp_path, parked("a", 3.0, 3.2), parked("b", 0.0, 0.0), mission)
    assert "robots 'a'" in refusal(file) and "'b'" in refusal(file) and "cannot both rest" in refusal(file)


def test_a_parked_robot_given_a_mission_is_not_parked(tmp_path: Path) -> None:
    mission = '[[missions]]\nat = 1.0\nrobot = "parked"\ngoto = { x = 25.0, y = 5.0, theta = 0.0, speed = 0.5 }\n'
    refuse_unfit(load_fleet(fleet_file(tmp_path, LINE, parked("parked", 25.0, 0.0), mission)))


def test_simulate_fleet_launch_and_the_planner_refuse_it_before_anything_starts(tmp_path: Path) -> None:
    file = fleet_file(tmp_path, LINE, parked("parked", 25.0, 0.0))
    where = f"({file}:{table_line(file, 'parked')})"
    runner = CliRunner()
    for args in (["simulate", "--fleet", str(file), "--duration", "1"],
                 ["simulate", "--fleet", str(file), "--robot", "mover", "--duration", "1"],
                 ["fleet", "launch", str(file), "--duration", "1", "--log-dir", str(tmp_path / "logs")],
                 ["planner", "--fleet", str(file), "--clock", "lockstep"]):  # fmt: skip
        result = runner.invoke(app, args)
        assert result.exit_code != 0, args
        assert "can never pass" in result.output and where in result.output, (args, result.output)
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())
    # Without the file's lines, the planner's own check and the simulator's refuse it too.
    fleet = load_fleet(file)
    for start in (lambda: PlannerLogic(fleet, epoch=0.0), lambda: simulate_shared(fleet, duration=1.0)):
        with pytest.raises(ConfigError, match="can never pass robot 'parked'"):
            start()
