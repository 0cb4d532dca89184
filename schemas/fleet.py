"""The fleet file (TOML): a fleet's name, controller parameters, robot limits, robots.

    name = "demo"
    [controller]          # ControllerParams; every field optional
    A = 1.0
    [limits]              # RobotLimits the simulated robots enforce (default: the controller's bounds)
    [services]            # ServiceSettings: the services' timeouts and intervals; every field optional
    [ros2]                # Ros2Network: the ROS 2 robots' router(s) and domain (schemas/ros2.py)
    [model]               # RobotModel: the simulated robots' lag, delays, noise, slip, wheel limit
    [traffic]             # TrafficConfig: shared space (schemas/traffic.py, docs/traffic.md)
    [[robots]]            # one table per robot: RobotSpec
    id = "r1"
    path = "circle"
    omega_ref = 0.1
    [robots.controller]   # ControllerOverrides: this robot's own values of [controller] fields (not dt)
    a_max = 0.5
    [robots.model]        # RobotModel: this robot's own values of [model] fields (schemas/robot_model.py)
    lag = 0.2
    [[missions]]          # ScriptedMission: at `at` s, robot `robot` is given a mission (schemas/missions.py)
    at = 5.0
    robot = "r1"
    goto = { x = 10.0, y = 5.0, theta = 1.5708 }

Decoding is strict: an unknown field, a wrong type or an invalid value is an
error that names the field and the line of the file it is on.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Collection
from pathlib import Path
from typing import TypeVar

import msgspec

from .choices import with_choices
from .config import ControllerOverrides, ControllerParams, RobotLimits, RobotSpec
from .errors import ConfigError
from .messages import is_valid_name
from .missions import ScriptedMission, speed_problem
from .robot_model import RobotModel
from .ros2 import Ros2Network
from .settings import ServiceSettings
from .traffic import TrafficConfig
from .trajectory import read_trajectory


class FleetConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A fleet: every service of it reads the same file."""

    name: str = "fleet"
    controller: ControllerParams = msgspec.field(default_factory=ControllerParams)
    limits: RobotLimits | None = None
    services: ServiceSettings = msgspec.field(default_factory=ServiceSettings)
    ros2: Ros2Network = msgspec.field(default_factory=Ros2Network)
    model: RobotModel | None = None
    traffic: TrafficConfig = msgspec.field(default_factory=TrafficConfig)
    robots: list[RobotSpec] = msgspec.field(default_factory=list)
    missions: list[ScriptedMission] = msgspec.field(default_factory=list)

    def __post_init__(self) -> None:
        if not is_valid_name(self.name):  # a key chunk, as a robot id is
            raise ConfigError(f"fleet name {self.name!r} must be 1-64 letters, digits, '-' or '_'")
        if not self.robots:
            raise ConfigError("a fleet needs at least one [[robots]] table")
        seen: set[str] = set()
        for robot in self.robots:
            if robot.id in seen:
                raise ConfigError(f"robot id {robot.id!r} appears twice")
            seen.add(robot.id)
            if robot.controller is not None:
                try:  # each override is valid alone; the merged parameters are checked as one ControllerParams
                    _merged(self.controller, robot.controller)
                except ConfigError as exc:
                    raise ConfigError(f"robots[{robot.id}].controller: {exc}") from None
        self._check_models()
        speeds = {robot.id: robot.max_speed for robot in self.robots}
        for scripted in self.missions:
            if scripted.robot not in seen:
                raise ConfigError(f"missions: robot {scripted.robot!r} (at {scripted.at:g} s) is not in [[robots]]")
            too_fast = speed_problem(scripted.mission, speeds[scripted.robot])
            if too_fast is not None:
                raise ConfigError(f"missions (robot {scripted.robot!r}, at {scripted.at:g} s): {too_fast} m/s")

    def _check_models(self) -> None:
        """Each simulated robot's whole model (``[model]`` under its ``[robots.model]``): the wheel geometry
        given whole, the delays below the services' timeouts. The error names the table the field is in."""
        settings = self.services
        for robot in self.robots:
            if robot.model is not None and not robot.simulated:
                kind = "external" if robot.external else "a ROS 2 robot"
                raise ConfigError(f"robots[{robot.id}].model: only a simulated robot has a model; this one is {kind}")
        for robot in self.simulated:
            model = self.model_for(robot.id)
            if model is None:
                continue
            problem = model.wheel_problem() or model.delay_problem(
                command_timeout=settings.command_timeout, odometry_timeout=settings.odometry_timeout
            )
            if problem is None:
                continue
            field = problem.partition(" ")[0].removeprefix("model.").rstrip(":")
            own = robot.model is not None and getattr(robot.model, field) is not None
            raise ConfigError(f"robots[{robot.id}].{problem}" if own else problem)

    def model_for(self, robot_id: str) -> RobotModel | None:
        """The model of simulated robot ``robot_id``: ``[model]`` with its ``[robots.model]``, None if neither."""
        own = self.robot(robot_id).model
        return self.model if own is None else own.over(self.model)

    def robot_models(self) -> dict[str, RobotModel | None]:
        """``model_for`` of every robot, by id, in one pass over the robots."""
        return {r.id: self.model if r.model is None else r.model.over(self.model) for r in self.robots}

    @property
    def robot_limits(self) -> RobotLimits:
        """The box a simulated robot without ``[robots.controller]`` enforces: ``limits``, or the
        controller's own bounds (``limits_for`` gives each robot's)."""
        return _limits(self.limits, self.controller.a_max, self.controller.beta_max)

    def controller_for(self, robot_id: str) -> ControllerParams:
        """The controller parameters of robot ``robot_id``: ``[controller]`` with its overrides."""
        return _merged(self.controller, self.robot(robot_id).controller)

    def limits_for(self, robot_id: str) -> RobotLimits:
        """The box robot ``robot_id`` enforces (eq. 6): ``limits`` when the file has them, else its own
        controller's a_max and beta_max, so a robot given a larger a_max may also execute it."""
        params = self.controller_for(robot_id)
        return _limits(self.limits, params.a_max, params.beta_max)

    def robot_controllers(self, only: Collection[str] | None = None) -> dict[str, ControllerParams]:
        """``controller_for`` of every robot (or of those in ``only``), by id, in one pass over the robots."""
        return {
            robot.id: _merged(self.controller, robot.controller)
            for robot in self.robots
            if only is None or robot.id in only
        }

    def robot_limits_by_id(self) -> dict[str, RobotLimits]:
        """``limits_for`` of every robot, by id, in one pass over the robots."""
        return {
            robot_id: _limits(self.limits, params.a_max, params.beta_max)
            for robot_id, params in self.robot_controllers().items()
        }

    def robot(self, robot_id: str) -> RobotSpec:
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise KeyError(robot_id)

    @property
    def simulated(self) -> list[RobotSpec]:
        return [r for r in self.robots if r.simulated]

    @property
    def ros2_robots(self) -> list[RobotSpec]:
        """The robots the ros2-adapter drives (those with a ``[robots.ros2]`` table)."""
        return [r for r in self.robots if r.ros2 is not None]


@functools.lru_cache(maxsize=256)
def _merged(params: ControllerParams, overrides: ControllerOverrides | None) -> ControllerParams:
    """``params`` with ``overrides`` applied; cached, as most robots share one pair (both are frozen)."""
    return params if overrides is None else overrides.apply(params)


@functools.lru_cache(maxsize=256)
def _limits(limits: RobotLimits | None, a_max: float, beta_max: float) -> RobotLimits:
    """The box of eq. 6 a robot enforces: the file's ``[limits]``, else its controller's bounds (cached:
    robots sharing a box share one object, not one validated copy each)."""
    return limits or RobotLimits(a_max=a_max, beta_max=beta_max)


T = TypeVar("T")

Segment = tuple[str, int | None]
"""One step of a path into the document: a key, and its index when it is an array of tables."""


def _segments(dotted: str) -> list[str]:
    return [part.strip().strip("\"'") for part in dotted.split(".")]


def _toml_places(text: str) -> list[tuple[int, tuple[Segment, ...]]]:
    """Each table header and each key of ``text``: (its line, 1-based; the path it defines).

    ``[[robots]]`` opens the next element of ``robots``, and a header below it
    such as ``[robots.controller]`` belongs to that element, as TOML reads it;
    a dotted key (``controller.a_max = 0.5``) is the path of its parts.
    """
    places: list[tuple[int, tuple[Segment, ...]]] = []
    count: dict[tuple[str, ...], int] = {}  # elements seen of each array of tables
    table: tuple[Segment, ...] = ()
    for number, line in enumerate(text.splitlines(), start=1):
        array = re.match(r"^\s*\[\[\s*([^\[\]]+?)\s*\]\]", line)
        header = array or re.match(r"^\s*\[\s*([^\[\]]+?)\s*\]", line)
        if header is not None:
            names = _segments(header.group(1))
            if array is not None:
                count[tuple(names)] = count.get(tuple(names), -1) + 1
            table = tuple((name, count.get(tuple(names[: i + 1]))) for i, name in enumerate(names))
            places.append((number, table))
            continue
        key = re.match(r"^\s*([\w\-\"']+(?:\s*\.\s*[\w\-\"']+)*)\s*=", line)
        if key is not None:
            places.append((number, table + tuple((name, None) for name in _segments(key.group(1)))))
    return places


def robot_table_lines(text: str) -> list[int]:
    """The line of each ``[[robots]]`` table of a fleet file's ``text``, in the order of the robots (empty
    when its robots are written otherwise, as an inline array)."""
    return [number for number, place in _toml_places(text) if len(place) == 1 and place[0][0] == "robots"
            and place[0][1] is not None]  # fmt: skip


def _line_of(text: str, path: str) -> int | None:
    """The line of ``text`` a msgspec error path such as ``$.robots[2].ex0`` or
    ``$.robots[1].controller.a_max`` points at: the line of that key, else of the
    nearest enclosing table or key (an inline table, a table whose key is not written)."""
    if not re.fullmatch(r"\$(?:\.\w+(?:\[\d+\])?)*", path):
        return None
    target = tuple(
        (name, None if index == "" else int(index)) for name, index in re.findall(r"\.(\w+)(?:\[(\d+)\])?", path)
    )
    best: tuple[int, int] | None = None  # (matched length, line)
    for number, place in _toml_places(text):
        length = 0
        for (name, index), (want, want_index) in zip(place, target, strict=False):
            # ``robots = [...]`` holds every element on its line: an index not written matches any.
            if name != want or (index is not None and index != want_index):
                break
            length += 1
        if length < len(place) or length == 0:
            continue  # a place inside another branch, or deeper than the path
        if best is None or length > best[0]:
            best = (length, number)
    return None if best is None else best[1]


def decode_toml(
    text: str, kind: type[T], *, source: str, line_of_message: Callable[[str], int | None] | None = None
) -> T:
    """Decode a strict TOML file's ``text`` as ``kind``; errors name the field and ``source:line``.

    ``line_of_message`` finds the line of an error that carries no path (a ``__post_init__`` check of
    the whole file); the fleet file and the deployment plan share the rest.
    """
    try:
        return msgspec.toml.decode(text.encode(), type=kind)
    except msgspec.ValidationError as exc:
        message = str(exc)
        found = re.search(r"at `(\$[^`]*)`", message)
        where_path = found.group(1) if found else None
        unknown = re.search(r"unknown field `([\w-]+)`", message)
        if where_path is not None and unknown is not None:
            where_path = f"{where_path}.{unknown.group(1)}"
        # A __post_init__ error has the path of its table only, and names the field
        # first ("controller.dt must be > 0", "robots.controller.a_max must be > 0"):
        # point at that field's line.
        owner_field = re.match(r"^[\w-]+(?:\[[^\]]*\])?(?:\.\w+)*\.(\w+) ", message)
        if where_path is not None and owner_field and re.fullmatch(r"\$(?:\.\w+(?:\[\d+\])?)+", where_path):
            where_path = f"{where_path}.{owner_field.group(1)}"
        line = _line_of(text, where_path) if where_path else None
        if line is None and line_of_message is not None:
            line = line_of_message(message)
        where = f"{source}:{line}" if line else source
        raise ConfigError(f"{where}: {with_choices(exc, kind)}") from None
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None


def decode_fleet(text: str, *, source: str = "<fleet>") -> FleetConfig:
    """Decode and validate a fleet file's text; errors name the field and line."""

    def robot_line(message: str) -> int | None:
        # FleetConfig's own errors carry no path; find the model field they name, else the robot they
        # name (for a duplicate id, its second table).
        model_field = re.match(r"^(?:robots\[([^\]]+)\]\.)?model\.(\w+)", message)
        if model_field is not None:
            return _model_line(text, model_field.group(1), model_field.group(2))
        robot = re.search(r"robots\[([^\]]+)\]", message)
        duplicate = re.search(r"robot id '([^']+)' appears twice", message)
        robot_id = duplicate.group(1) if duplicate else robot.group(1) if robot else None
        if robot_id is None:
            return None
        rows = [
            i + 1
            for i, row in enumerate(text.splitlines())
            if re.match(rf"^\s*id\s*=\s*[\"']{re.escape(robot_id)}[\"']", row)
        ]
        if not rows:
            return None
        return rows[1] if duplicate and len(rows) > 1 else rows[0]

    return decode_toml(text, FleetConfig, source=source, line_of_message=robot_line)


def _model_line(text: str, robot_id: str | None, field: str) -> int | None:
    """The line of model field ``field`` in robot ``robot_id``'s ``[robots.model]`` (the fleet's ``[model]``
    when None), else of the robot's table."""
    if robot_id is None:
        return _line_of(text, f"$.model.{field}")
    try:
        raw = msgspec.toml.decode(text.encode())
        index = next(i for i, table in enumerate(raw["robots"]) if table.get("id") == robot_id)
    except (msgspec.DecodeError, KeyError, StopIteration, AttributeError, TypeError):
        return None
    return _line_of(text, f"$.robots[{index}].model.{field}")


def load_fleet(path: Path) -> FleetConfig:
    """Read and validate a fleet file (and the trajectory files it names, relative to its folder)."""
    return with_files(decode_fleet(_read(path), source=str(path)), path.parent)


def with_files(fleet: FleetConfig, folder: Path) -> FleetConfig:
    """``fleet`` with the files it names made absolute (from ``folder``) and checked: each ``trajectory``
    row by row, and ``[ros2] zenoh_config`` to exist.

    Absolute, because the launcher hands its services a copy of the fleet file in another folder.
    """
    config = fleet.ros2.zenoh_config
    if config is not None:
        file = Path(config)
        file = (file if file.is_absolute() else folder / file).resolve()
        if not file.is_file():
            raise ConfigError(f"[ros2] zenoh_config {config!r}: no such file ({file})")
        fleet = msgspec.structs.replace(fleet, ros2=msgspec.structs.replace(fleet.ros2, zenoh_config=str(file)))
    robots = []
    for robot in fleet.robots:
        if robot.trajectory is not None:
            file = Path(robot.trajectory)
            file = (file if file.is_absolute() else folder / file).resolve()
            read_trajectory(file)  # refused with file:line before any service starts
            robot = msgspec.structs.replace(robot, trajectory=str(file))
        robots.append(robot)
    return msgspec.structs.replace(fleet, robots=robots) if robots != list(fleet.robots) else fleet


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read fleet file {path}: {exc.strerror}") from None


def load_fleet_refusing_invalid_robots(path: Path) -> tuple[FleetConfig, list[str]]:
    """Read a fleet file, refusing only the robots whose tables are invalid.

    Returns the fleet of the valid robots and one error per refused robot
    (naming its line and field). Anything wrong outside the robot tables, or
    no valid robot at all, is still an error for the whole file.
    """
    text = _read(path)
    try:
        raw = msgspec.toml.decode(text.encode())
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    robots = raw.get("robots") if isinstance(raw, dict) else None
    if not isinstance(robots, list):
        return decode_fleet(text, source=str(path)), []
    refused: list[str] = []
    kept = []
    for index, table in enumerate(robots):
        try:
            msgspec.convert(table, RobotSpec)
        except msgspec.ValidationError as exc:
            line = _line_of(text, f"$.robots[{index}]")
            robot_id = table.get("id", f"#{index + 1}") if isinstance(table, dict) else f"#{index + 1}"
            refused.append(f"{path}:{line}: robot {robot_id!r} refused: {with_choices(exc, RobotSpec)}")
            continue
        kept.append(table)
    if not kept:
        raise ConfigError(f"{path}: no valid robot: " + "; ".join(refused))
    fleet = decode_fleet(msgspec.toml.encode({**raw, "robots": kept}).decode(), source=str(path))
    return fleet, refused


def encode_fleet(fleet: FleetConfig) -> str:
    """The fleet as TOML, readable back by ``decode_fleet`` (None fields left out)."""
    raw = msgspec.to_builtins(fleet)

    def drop_none(value: object) -> object:
        if isinstance(value, dict):
            return {k: drop_none(v) for k, v in value.items() if v is not None}
        if isinstance(value, (list, tuple)):
            return [drop_none(v) for v in value]
        return value

    return msgspec.toml.encode(drop_none(raw)).decode()


PAPER_ERRORS = {"ex0": 0.0, "ey0": 1.0, "etheta0": 0.523, "v0": 1.0, "omega0": 0.0}
"""The initial errors and velocities of the paper's section 4."""


def generated_fleet(
    *, robots: int, path: str, name: str = "fleet", controller: ControllerParams | None = None
) -> FleetConfig:
    """N robots from the paper's initial errors, on lines, circles or both (``mixed``).

    Paths are spread 30 m apart in y so that robots never share the same space;
    circles turn at 0.1 rad/s (radius 10 m), as in the paper's section 4.2.
    """
    if robots < 1:
        raise ConfigError(f"a generated fleet needs at least one robot (--robot-count), got {robots}")
    if path not in ("line", "circle", "mixed"):
        raise ConfigError(f"--path must be line, circle or mixed, got {path!r}")
    specs = []
    for i in range(robots):
        kind = path if path != "mixed" else ("line" if i % 2 == 0 else "circle")
        specs.append(
            RobotSpec(
                id=f"r{i:0{len(str(robots - 1))}d}",
                path="line" if kind == "line" else "circle",
                y0=30.0 * i,
                omega_ref=None if kind == "line" else 0.1,
                ex0=PAPER_ERRORS["ex0"],
                ey0=PAPER_ERRORS["ey0"],
                etheta0=PAPER_ERRORS["etheta0"],
                v0=PAPER_ERRORS["v0"],
                omega0=PAPER_ERRORS["omega0"],
            )
        )
    return FleetConfig(name=name, controller=controller or ControllerParams(), robots=specs)


def default_fleet() -> FleetConfig:
    """The demo fleet ``zentrack fleet launch`` runs with no arguments: four different robots.

    The paper's line case; a counter-clockwise circle (radius 10 m) joined from inside and behind; a
    diagonal line at 0.8 m/s joined from rest, ahead and turned away; a clockwise circle (radius 8 m)
    joined from outside. All four land within 5 cm inside the default 20 s (the slowest, r2, at 14.4 s
    in ``zentrack simulate``), with the accelerations at their bounds while they land.
    """
    robots = [
        RobotSpec(id="r0", path="line", ex0=0.0, ey0=1.0, etheta0=0.523, v0=1.0),  # PAPER_ERRORS
        RobotSpec(id="r1", path="circle", y0=30.0, omega_ref=0.1, ex0=-0.5, ey0=-1.0, etheta0=-0.3, v0=0.8),
        RobotSpec(id="r2", path="line", y0=60.0, theta0=0.5, v_ref=0.8, ex0=1.0, ey0=0.5, etheta0=0.8, v0=0.0),
        RobotSpec(id="r3", path="circle", y0=90.0, radius=-8.0, ex0=0.0, ey0=1.5, etheta0=-0.6, v0=0.5),
    ]
    return FleetConfig(name="demo", robots=robots)
