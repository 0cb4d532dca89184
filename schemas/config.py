"""Strict configuration Structs: controller parameters, robot limits, robot specs.

Every Struct validates itself in ``__post_init__``, which msgspec runs both on
construction and on decoding, so an invalid value is refused wherever it comes
from (Python, TOML, JSON, CLI) with a message that names the field.
"""

from __future__ import annotations

import math
from typing import Literal, cast

import msgspec

from .errors import ConfigError
from .messages import is_valid_name
from .robot_model import RobotModel
from .ros2 import Ros2Robot


def _require_finite(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ConfigError(f"{owner}.{name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{owner}.{name} must be finite, got {value!r}")


def _require_positive(owner: str, **values: float) -> None:
    _require_finite(owner, **values)
    for name, value in values.items():
        if value <= 0:
            raise ConfigError(f"{owner}.{name} must be > 0, got {value!r}")


LawName = Literal["xu-yang", "kanayama", "pure-pursuit", "backstepping"]
"""The tracking laws the controller runs (``core.laws``, docs/controller.md): Xu & Yang's, and the three
baselines of ``zentrack compare`` with the gains of ``core.laws.gains``."""
LAW_NAMES: tuple[LawName, ...] = ("xu-yang", "kanayama", "pure-pursuit", "backstepping")


class Predictor(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[controller.predictor]``: the base the Xu-Yang law predicts its state through (``core.laws.predictor``).

    ``enabled`` (default false: the paper's law, bit for bit) turns it on;
    ``lag`` (s): the base's velocity time constant τ; ``latency`` (s): how
    late its commands take effect; ``odometry_latency`` (s): how old its
    odometry is (both rounded to whole periods, as the robot models do);
    ``gain``: the observer's correction per period, in (0, 1] (1: the
    measured state rolled forward as it is, Smith's predictor; below 1 the
    odometry's noise is also filtered). docs/controller.md, "Bases that lag".
    """

    enabled: bool = False
    lag: float = 0.0
    latency: float = 0.0
    odometry_latency: float = 0.0
    gain: float = 0.05

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"controller.predictor.enabled must be true or false, got {self.enabled!r}")
        values = {name: value for name, value in msgspec.structs.asdict(self).items() if name != "enabled"}
        _require_finite("controller.predictor", **values)
        for name, value in values.items():
            if value < 0:
                raise ConfigError(f"controller.predictor.{name} must be >= 0, got {value!r}")
        if not 0.0 < self.gain <= 1.0:
            raise ConfigError(f"controller.predictor.gain must be in (0, 1], got {self.gain!r}")

    def periods(self, seconds: float, dt: float) -> int:
        """A latency in whole control periods, rounded to the nearest (as ``robot_effects`` applies it)."""
        return math.floor(seconds / dt + 0.5)


class ControllerParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Parameters of the tracking controller: the law it runs and the Xu-Yang law's own.

    ``law`` (default ``"xu-yang"``) picks the tracking law (``core.laws``); the
    baselines take their gains from ``core.laws.gains`` and the box (a_max,
    β_max) and period dt from here; A, B, D, c_e, omega_p_max and
    allow_reverse are the Xu-Yang law's alone.

    A, B, D are the shunting model's passive decay rate, upper bound and lower
    bound (eq. 14; the paper uses A = 1, B = D = 1). D here is *not* the wheel
    base of eq. 5, which is ``WheelModel.wheel_base``.

    ``c_e`` is the cubic-spiral landing-curve constant (eq. 13) and ``dt`` the
    control period (eqs. 9, 16, 19); the paper gives neither, see
    docs/controller.md for why the defaults are what they are.

    ``omega_p_max`` bounds the landing-curve feed-forward |ω_p − ω_t| (eq. 17),
    which is singular at e_y = 0 (ERRATA note 3).

    ``allow_reverse`` (default false) lets the linear control drive v_c below
    0; by default the robot never reverses (``control.forward_only``, ERRATA 8).

    ``predictor`` (default off: the paper's law) gives the Xu-Yang law the
    state predicted at the step its command takes effect on a base that lags
    and is late (``Predictor``, ``core.laws.predictor``).
    """

    A: float = 1.0
    B: float = 1.0
    D: float = 1.0
    c_e: float = 0.5
    a_max: float = 0.3
    beta_max: float = 1.2
    dt: float = 0.02
    omega_p_max: float = 1.0
    allow_reverse: bool = False
    law: LawName = "xu-yang"
    predictor: Predictor = msgspec.field(default_factory=Predictor)

    def __post_init__(self) -> None:
        _check_controller("controller", msgspec.structs.asdict(self))


def _check_controller(owner: str, values: dict[str, object]) -> None:
    """The rules of ``ControllerParams`` for the fields in ``values`` (all of them, or a robot's overrides)."""
    if "allow_reverse" in values and not isinstance(values["allow_reverse"], bool):
        raise ConfigError(f"{owner}.allow_reverse must be true or false, got {values['allow_reverse']!r}")
    if "law" in values and values["law"] not in LAW_NAMES:  # decoding checks the Literal; Python does not
        raise ConfigError(f"{owner}.law must be one of {', '.join(LAW_NAMES)}, got {values['law']!r}")
    # _require_finite checks each value's type before any comparison: the cast only names what it checks.
    numbers = cast(
        dict[str, float],
        {name: value for name, value in values.items() if name not in ("allow_reverse", "law", "predictor")},
    )
    _require_positive(owner, **numbers)
    dt = numbers.get("dt")
    if dt is not None and dt > 1.0:
        raise ConfigError(f"{owner}.dt must be <= 1 s, got {dt!r}")


class ControllerOverrides(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot's ``[robots.controller]``: the ``ControllerParams`` fields it sets for itself.

    A field left out (None) is the fleet's ``[controller]`` value. ``dt`` is
    refused: the control period is the fleet's, since the planner, the
    controller and the robot-sims all step at it (eqs. 9, 16, 19).
    """

    A: float | None = None
    B: float | None = None
    D: float | None = None
    c_e: float | None = None
    a_max: float | None = None
    beta_max: float | None = None
    dt: float | None = None
    omega_p_max: float | None = None
    allow_reverse: bool | None = None
    law: LawName | None = None
    predictor: Predictor | None = None

    def __post_init__(self) -> None:
        if self.dt is not None:
            raise ConfigError(
                "robots.controller.dt cannot be overridden: the control period is the fleet's ([controller] dt)"
            )
        _check_controller("robots.controller", self.fields())

    def fields(self) -> dict[str, object]:
        """The fields this robot sets (those not None)."""
        return {name: value for name, value in msgspec.structs.asdict(self).items() if value is not None}

    def apply(self, params: ControllerParams) -> ControllerParams:
        """``params`` with these fields in their place, validated as a ``ControllerParams``."""
        fields = self.fields()
        return msgspec.structs.replace(params, **fields) if fields else params


class WheelModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A differential drive (eq. 5): wheel radius r, wheel base, wheel accel bound.

    ``wheel_accel_max`` bounds each wheel's angular acceleration |ω̇_r|, |ω̇_l|
    (rad/s²), checked with the corrected eq. 6 (ERRATA note 7).
    """

    radius: float = 0.1
    wheel_base: float = 0.5
    wheel_accel_max: float = 10.0

    def __post_init__(self) -> None:
        _require_positive(
            "wheels",
            radius=self.radius,
            wheel_base=self.wheel_base,
            wheel_accel_max=self.wheel_accel_max,
        )


class RobotLimits(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The acceleration box a robot enforces on the commands it is given (eq. 6)."""

    a_max: float = 0.3
    beta_max: float = 1.2
    wheels: WheelModel | None = None

    def __post_init__(self) -> None:
        _require_positive("limits", a_max=self.a_max, beta_max=self.beta_max)


PathKind = Literal["line", "circle", "route", "trajectory", "idle"]


class RouteSegment(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One piece of a route: a straight ``line`` of that length (m), or an ``arc`` turning that many degrees
    (positive counter-clockwise) on a circle of ``radius`` (m)."""

    line: float | None = None
    arc: float | None = None
    radius: float | None = None

    def __post_init__(self) -> None:
        owner = "route segment"
        if (self.line is None) == (self.arc is None):
            raise ConfigError(f"{owner}: give either line = LENGTH or arc = DEGREES (with radius), not {self}")
        if self.line is not None:
            _require_positive(owner, line=self.line)
            if self.radius is not None:
                raise ConfigError(f"{owner}: a line has no radius")
            return
        assert self.arc is not None
        _require_finite(owner, arc=self.arc)
        if self.arc == 0 or abs(self.arc) > 3600:
            raise ConfigError(f"{owner}.arc must be non-zero degrees, at most 3600 either way, got {self.arc!r}")
        if self.radius is None:
            raise ConfigError(f"{owner}: an arc needs a radius (m)")
        _require_positive(owner, radius=self.radius)


class RobotSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot of a fleet: its reference path and its initial tracking errors.

    The path starts at (x0, y0, theta0) and runs at ``v_ref`` (m/s). A circle
    turns at ``omega_ref`` (rad/s, positive counter-clockwise) or, when
    ``radius`` is given instead, at v_ref / radius. A ``route`` is its pieces
    (``route``: lines and arcs) joined end to end from there, again at v_ref
    (``loop``: a closed route starts again at its end); a ``trajectory`` is
    the time-stamped samples of a CSV file (``core.route`` builds both). An ``idle`` robot holds at
    (x0, y0, theta0) until it is given a mission (schemas/missions.py), which it drives at v_ref unless the
    mission says; a simulated idle robot starts there, at rest (its initial errors and velocities are
    not used). Any robot's path can be replaced by a mission while the fleet runs; ``max_speed`` (m/s) is
    the fastest cruise speed a mission may ask of the robot. The robot starts at the
    posture whose error (eq. 2) to the reference at t = 0 is (ex0, ey0,
    etheta0), with velocities (v0, omega0). An ``external`` robot is not
    simulated by zentrack: it joins over the protocol. A robot with a ``ros2``
    table is a ROS 2 robot, not simulated either: the ros2-adapter drives it
    over rmw_zenoh (docs/ros2.md), from wherever it is. ``controller`` (the
    robot's ``[robots.controller]`` table) overrides fields of the fleet's
    ``[controller]`` for this robot alone (``FleetConfig.controller_for``); ``model`` (its
    ``[robots.model]``) overrides fields of the fleet's ``[model]``, the simulated robot's lag, delays,
    noise, slip and wheel limit (``FleetConfig.model_for``, schemas/robot_model.py).
    """

    id: str
    path: PathKind = "line"
    x0: float = 0.0
    y0: float = 0.0
    theta0: float = 0.0
    v_ref: float = 1.0
    omega_ref: float | None = None
    radius: float | None = None
    ex0: float = 0.0
    ey0: float = 1.0
    etheta0: float = 0.523
    v0: float = 1.0
    omega0: float = 0.0
    route: tuple[RouteSegment, ...] = ()
    loop: bool = False
    trajectory: str | None = None
    max_speed: float = 2.0
    robot_radius: float = 0.3
    """m: the robot is a disc of this radius (``[traffic]`` keeps two discs its margin apart)."""
    external: bool = False
    ros2: Ros2Robot | None = None
    controller: ControllerOverrides | None = None
    model: RobotModel | None = None

    def __post_init__(self) -> None:
        owner = f"robots[{self.id}]"
        if self.external and self.ros2 is not None:
            raise ConfigError(f"{owner}: a robot is external or a ROS 2 robot ([robots.ros2]), not both")
        if not is_valid_name(self.id):
            # The protocol's robot_id rule: an id the fleet file accepts is one every message can carry.
            # Checked here, not as a Meta pattern, because a fleet is also built in Python (generated_fleet).
            raise ConfigError(f"robot id {self.id!r} must be 1-64 ASCII letters, digits, '-' or '_'")
        _require_finite(
            owner,
            x0=self.x0,
            y0=self.y0,
            theta0=self.theta0,
            v_ref=self.v_ref,
            ex0=self.ex0,
            ey0=self.ey0,
            etheta0=self.etheta0,
            v0=self.v0,
            omega0=self.omega0,
        )
        _require_positive(owner, max_speed=self.max_speed, robot_radius=self.robot_radius)
        if self.path != "route" and (self.route or self.loop):
            raise ConfigError(f'{owner}: route and loop go with path = "route"')
        if self.path != "trajectory" and self.trajectory is not None:
            raise ConfigError(f'{owner}: trajectory goes with path = "trajectory"')
        if self.path in ("route", "trajectory") and (self.omega_ref is not None or self.radius is not None):
            raise ConfigError(f"{owner}: a {self.path} has no omega_ref or radius (its pieces say how it turns)")
        if self.path == "route":
            if not self.route:
                raise ConfigError(f"{owner}: a route needs its pieces, route = [ {{ line = 10.0 }}, ... ]")
            if not isinstance(self.loop, bool):
                raise ConfigError(f"{owner}.loop must be true or false, got {self.loop!r}")
            _require_positive(owner, v_ref=self.v_ref)
        elif self.path == "trajectory":
            if not self.trajectory:
                raise ConfigError(f'{owner}: a trajectory needs trajectory = "FILE.csv"')
        elif self.path in ("line", "idle"):
            if self.omega_ref not in (None, 0.0) or self.radius is not None:
                raise ConfigError(f"{owner}: a {self.path} has no omega_ref or radius")
        else:
            if self.omega_ref is not None and self.radius is not None:
                raise ConfigError(f"{owner}: give a circle omega_ref or radius, not both")
            if self.omega_ref is not None:
                _require_finite(owner, omega_ref=self.omega_ref)
            if self.radius is not None:
                _require_finite(owner, radius=self.radius)
                if self.radius == 0:
                    raise ConfigError(f"{owner}.radius must be non-zero")

    @property
    def simulated(self) -> bool:
        """True for a robot zentrack's robot-sim drives (not external, not ROS 2)."""
        return not self.external and self.ros2 is None

    @property
    def angular_rate(self) -> float:
        """ω_t of a line (0) or a circle (omega_ref, or v_ref / radius); 0 for a route or a trajectory,
        whose ω_t changes along it (``core.route``)."""
        if self.path in ("line", "route", "trajectory", "idle"):
            return 0.0
        if self.radius is not None:
            return self.v_ref / self.radius
        return 0.1 if self.omega_ref is None else self.omega_ref
