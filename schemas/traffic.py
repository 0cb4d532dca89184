"""The fleet's ``[traffic]`` table: how the planner keeps its robots' discs apart (docs/traffic.md).

[traffic]
mode = "reserve"     # "off": every robot follows its path as if alone
margin = 0.1         # m kept between two robots' discs (each robot's robot_radius)
horizon = 8.0        # s of each robot's path looked ahead for shared sections
check_every = 10     # control periods between two searches for shared sections
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec

from .errors import ConfigError

TrafficMode = Literal["reserve", "off"]

MARGIN_MAX_M = 10.0
HORIZON_MAX_S = 60.0
CHECK_EVERY_MAX = 50


class TrafficConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Shared space: ``reserve`` slows robots along their paths so that no two discs (radius + margin)
    meet; ``off`` leaves every reference as it was, bit for bit.

    ``horizon`` must cover a robot's braking (v²/a_max of path at half the box, 3.3 s at 1 m/s and
    a_max = 0.3 m/s²) plus the shared section ahead; ``check_every`` periods pass between two searches
    (the stop points found hold in between, so a robot resumes at most that late)."""

    mode: TrafficMode = "reserve"
    margin: float = 0.1
    horizon: float = 8.0
    check_every: int = 10

    def __post_init__(self) -> None:
        if self.mode not in ("reserve", "off"):
            raise ConfigError(f'traffic.mode must be "reserve" or "off", got {self.mode!r}')
        for name, value, high in (("margin", self.margin, MARGIN_MAX_M), ("horizon", self.horizon, HORIZON_MAX_S)):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ConfigError(f"traffic.{name} must be a finite number, got {value!r}")
            low_ok = value >= 0 if name == "margin" else value > 0
            if not low_ok or value > high:
                low = "0" if name == "margin" else "> 0"
                raise ConfigError(f"traffic.{name} must be {low} … {high:g}, got {value!r}")
        if isinstance(self.check_every, bool) or not 1 <= self.check_every <= CHECK_EVERY_MAX:
            raise ConfigError(f"traffic.check_every must be 1 … {CHECK_EVERY_MAX}, got {self.check_every!r}")

    @property
    def on(self) -> bool:
        return self.mode == "reserve"
