"""A simulated robot's departures from the ideal unicycle: the ``[model]`` and ``[robots.model]`` tables.

    [model]                 # the fleet's default; every field optional, every effect off when absent
    lag = 0.2               # s: v and ω follow the commanded velocity with this time constant
    latency = 0.04          # s: a command takes effect this much later
    [[robots]]
    id = "r1"
    [robots.model]          # this robot's own values of [model] fields
    slip = [0.0, 0.1]       # a fraction of the speed lost, drawn each period in [low, high]

docs/controller.md, "Robot models", gives each effect's equation; ``core.robot_effects`` computes
them. Every field is checked here (finite, not negative, slip below 1, the wheel geometry given
whole); ``FleetConfig`` checks the delays against the services' timeouts (``delay_problem``).
"""

from __future__ import annotations

import math

import msgspec

from .errors import ConfigError

Slip = float | tuple[float, float]
"""A fraction of the commanded speed lost: a constant, or a range [low, high] drawn from each period."""

DELAYS = ("latency", "odometry_latency", "jitter")
SECONDS = ("lag", *DELAYS)
NOISE = ("position_noise", "heading_noise")
WHEELS = ("wheel_base", "wheel_radius", "max_wheel_speed")


class RobotModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The effects a simulated robot adds to the ideal robot of eqs. 9-11 (docs/controller.md, "Robot models").

    ``lag`` (s): first-order response of v and ω to the commanded velocity;
    ``latency`` (s): commands take effect that much later; ``odometry_latency``
    (s): odometry reports the state measured that much earlier; ``jitter``
    (s): a random extra delay in [0, jitter] on both; ``position_noise`` (m)
    and ``heading_noise`` (rad): standard deviations of the reported pose's
    noise; ``drift`` (rad/s, signed: a direction of turn, not a size): the
    odometry's heading drift; ``slip``: the fraction of the speed lost, or a
    range it is drawn from each period; ``wheel_base``, ``wheel_radius`` (m)
    and ``max_wheel_speed`` (rad/s), given together: each wheel saturates at
    that speed, and v and ω with it; ``seed`` the random parts' seed.

    A field left out (None) is the fleet's ``[model]`` value, and with neither,
    the effect is off.
    """

    lag: float | None = None
    latency: float | None = None
    odometry_latency: float | None = None
    jitter: float | None = None
    position_noise: float | None = None
    heading_noise: float | None = None
    drift: float | None = None
    slip: Slip | None = None
    wheel_base: float | None = None
    wheel_radius: float | None = None
    max_wheel_speed: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in (*SECONDS, *NOISE, "drift", *WHEELS):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"model.{name} must be a finite number, got {value!r}")
            if name in WHEELS and value <= 0:
                raise ConfigError(f"model.{name} must be > 0, got {value!r}")
            if name != "drift" and value < 0:
                raise ConfigError(f"model.{name} must be >= 0, got {value!r}")
        if self.slip is not None:
            _check_slip(self.slip)
        if self.seed is not None and (isinstance(self.seed, bool) or not 0 <= self.seed < 2**63):
            raise ConfigError(f"model.seed must be an integer in [0, 2^63), got {self.seed!r}")

    def fields(self) -> dict[str, object]:
        """The fields set (not None)."""
        return {name: value for name, value in msgspec.structs.asdict(self).items() if value is not None}

    def over(self, default: RobotModel | None) -> RobotModel:
        """This robot's model: ``default`` (the fleet's ``[model]``) with these fields in their place."""
        if default is None:
            return self
        return msgspec.structs.replace(default, **self.fields())

    def wheel_problem(self) -> str | None:
        """What is wrong with the wheel geometry of a whole model (a robot's, after the fleet's default)."""
        given = [name for name in WHEELS if getattr(self, name) is not None]
        if given and len(given) < len(WHEELS):
            missing = ", ".join(name for name in WHEELS if name not in given)
            return f"model.{given[0]}: the wheel limit needs {', '.join(WHEELS)} together (missing {missing})"
        return None

    def delay_problem(self, *, command_timeout: float, odometry_timeout: float) -> str | None:
        """A delay the services' timeouts do not allow, or None.

        A command applied ``latency + jitter`` after it was sent is one the
        robot-sim's watchdog (``[services] command_timeout``) would refuse as
        stale on a real base; odometry measured ``odometry_latency + jitter``
        before it is reported is what the controller (``[services]
        odometry_timeout``) would drop as stale. Both delays must stay below
        their timeout, or the model would run a loop the services cannot.
        """
        jitter = self.jitter or 0.0
        for name, timeout, flag, stale in (
            ("latency", command_timeout, "command_timeout", "the robot's watchdog would take its commands as stale"),
            ("odometry_latency", odometry_timeout, "odometry_timeout", "the controller would drop its odometry"),
        ):
            delay = (getattr(self, name) or 0.0) + jitter
            if delay >= timeout:
                with_jitter = f" + jitter = {delay:g} s" if jitter else ""
                return (
                    f"model.{name} = {getattr(self, name) or 0.0:g} s{with_jitter} must be below "
                    f"[services] {flag} ({timeout:g} s): {stale}"
                )
        return None


def _check_slip(slip: Slip) -> None:
    values = slip if isinstance(slip, tuple) else (slip,)
    for value in values:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"model.slip must be finite numbers, got {slip!r}")
        if not 0.0 <= value < 1.0:
            raise ConfigError(f"model.slip must be in [0, 1) (a fraction of the speed lost), got {slip!r}")
    if isinstance(slip, tuple) and slip[0] > slip[1]:
        raise ConfigError(f"model.slip = [low, high] needs low <= high, got {list(slip)!r}")


def parse_model(text: str) -> RobotModel:
    """``lag=0.2,latency=0.04`` (``fleet launch --model``) as a ``RobotModel``; ``slip=0.05:0.1`` is a range.

    Raises ``ConfigError`` naming the field, as the fleet file's table does.
    """
    fields: dict[str, object] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, equals, value = item.partition("=")
        name = name.strip()
        if not equals or not value.strip():
            raise ConfigError(f"model: {item!r} is not FIELD=VALUE")
        if name not in RobotModel.__struct_fields__:
            raise ConfigError(f"model: unknown field {name!r} (fields: {', '.join(RobotModel.__struct_fields__)})")
        try:
            if name == "seed":
                fields[name] = int(value)
            elif name == "slip" and ":" in value:
                low, _, high = value.partition(":")
                fields[name] = (float(low), float(high))
            else:
                fields[name] = float(value)
        except ValueError:
            raise ConfigError(f"model.{name} must be a number, got {value.strip()!r}") from None
    try:
        return msgspec.convert(fields, RobotModel)
    except msgspec.ValidationError as exc:
        raise ConfigError(str(exc).partition(" - at")[0]) from None
