"""A fleet whose robots cannot all fit (docs/traffic.md, *Bad input*): refused before anything starts.

Shared space keeps two discs ``radius + radius + margin`` apart, and only slows robots along their paths.
So a robot that rests for good holds its place for good, and two robots the fleet puts within that
distance of each other can never both be there:

* **Two resting places.** Two robots that come to rest for good (an ``idle`` robot where it starts, a
  line or circle of zero speed, a route or trajectory that ends at rest, or the end of a robot's last
  ``[[missions]]``) closer than that: the later one would wait for ever.
* **A robot parked on another's way.** A robot at rest for the whole run (``idle``, or zero speed, with
  no ``[[missions]]``) within that distance of any point of another robot's path: that robot can never
  go past it. The path is taken whole: one lap of a loop or a circle, a route or trajectory to its rest,
  every scripted mission, and a line (or any path that ends on a straight line) to infinity.

A robot that rests at its path's end on a point another robot's path crosses only once is not refused:
which comes first depends on the run (the other may pass before it arrives). The refusal names both
robots and, when the fleet came from a file, the line of each one's ``[[robots]]`` table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...schemas.errors import ConfigError
from ...schemas.fleet import FleetConfig, robot_table_lines
from .missions import scripted_book
from .paths import RobotPaths
from .traffic import SAMPLE_S, shared_sections

MAX_COURSE_S = 3600.0
"""s of a robot's path sampled at most (a route or a mission this long is checked over its first hour)."""


def _course(paths: RobotPaths, row: int, v: float, omega: float) -> tuple[float, bool, float]:
    """Robot ``row``'s path: how long it runs before it repeats or rests, whether it comes to rest for good
    then, and its turn rate from then on when it does not (nan: it repeats)."""
    own = paths.missions.get(row)
    segments = own[-1] if own else paths.piecewise.get(row)
    if segments is None:  # a line or a circle: one arc from the start
        if v == 0.0 and omega == 0.0:
            return 0.0, True, 0.0
        return (2.0 * math.pi / abs(omega) if omega != 0.0 else 0.0), False, omega
    if math.isfinite(segments.period):
        return min(segments.duration, MAX_COURSE_S), False, math.nan
    moving = float(segments.v[-1]) != 0.0 or float(segments.omega[-1]) != 0.0
    return min(segments.duration, MAX_COURSE_S), not moving, float(segments.omega[-1])


def refuse_unfit(fleet: FleetConfig, *, source: Path | None = None, paths: RobotPaths | None = None) -> None:
    """A ``ConfigError`` naming two robots that cannot both be where ``fleet`` puts them (the module's rule),
    when ``[traffic]`` is on. ``source``: the fleet file, for the lines of their tables; ``paths``: the
    robots' paths with the fleet's missions given (built here when None)."""
    if not fleet.traffic.on or len(fleet.robots) < 2:
        return
    if paths is None:
        controllers = fleet.robot_controllers()
        params = [controllers[s.id] for s in fleet.robots]
        paths = RobotPaths(list(fleet.robots), params)
        scripted_book(paths, [s.id for s in fleet.robots], params, [s.v_ref for s in fleet.robots], fleet.missions)
    n = len(fleet.robots)
    radius = np.array([s.robot_radius for s in fleet.robots])
    margin = fleet.traffic.margin
    courses = [_course(paths, row, float(paths.arcs.v[row]), float(paths.arcs.omega[row])) for row in range(n)]
    resting = np.array([rests for _, rests, _ in courses])
    scripted = {m.robot for m in fleet.missions}
    parked = np.array([rests and length == 0.0 and fleet.robots[row].id not in scripted
                       for row, (length, rests, _) in enumerate(courses)])  # fmt: skip
    rows = np.flatnonzero(resting)
    if len(rows) >= 2:
        ends = paths.at(np.array([courses[r][0] for r in rows]), rows)
        # Reaches of half the kept distance each: two resting discs within radius + radius + margin meet.
        found = shared_sections(ends.x[None, :], ends.y[None, :], radius[rows] + 0.5 * margin)
        if len(found.first):
            a, b = int(rows[found.first[0]]), int(rows[found.second[0]])
            where = {int(r): (float(x), float(y)) for r, x, y in zip(rows.tolist(), ends.x.tolist(), ends.y.tolist(),
                                                                     strict=True)}  # fmt: skip
            gap = math.dist(where[a], where[b])
            raise ConfigError(
                f"robots {_named(fleet, a, source)} and {_named(fleet, b, source)} cannot both rest where the "
                f"fleet puts them: at ({_xy(where[a])}) and ({_xy(where[b])}), {gap:.3g} m apart, closer than "
                f'{_kept(fleet, a, b)}; move the end of one, or set [traffic] mode = "off"'
            )
    parked_rows = np.flatnonzero(parked).tolist()
    if not parked_rows:
        return
    lines = {k: _polyline(paths, k, courses[k]) for k in range(n) if not parked[k]}  # two parked: above
    for i in parked_rows:
        at = paths.at(0.0, np.array([i]))
        p = (float(at.x[0]), float(at.y[0]))
        for k, line in lines.items():
            gap = line.distance(p)
            if gap < radius[i] + radius[k] + margin:
                raise ConfigError(
                    f"robot {_named(fleet, k, source)} can never pass robot {_named(fleet, i, source)}: "
                    f"{fleet.robots[i].id!r} rests at ({_xy(p)}) for the whole run and the path of "
                    f"{fleet.robots[k].id!r} comes {gap:.3g} m from it, closer than {_kept(fleet, i, k)}; move "
                    f'one, give {fleet.robots[i].id!r} a [[missions]] entry, or set [traffic] mode = "off"'
                )


@dataclass(frozen=True)
class _Polyline:
    """A robot's whole path as points, and the ray it goes on along for ever (none: ``ray`` is None)."""

    x: np.ndarray
    y: np.ndarray
    ray: tuple[float, float, float] | None  # x, y, heading

    def distance(self, p: tuple[float, float]) -> float:
        """The closest the path comes to point ``p``."""
        x, y = self.x, self.y
        ax, ay, dx, dy = x[:-1], y[:-1], np.diff(x), np.diff(y)
        length2 = dx * dx + dy * dy
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.clip(np.where(length2 > 0.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / length2, 0.0), 0.0, 1.0)
        gap = float(np.min(np.hypot(ax + u * dx - p[0], ay + u * dy - p[1])))
        if self.ray is not None:
            x0, y0, theta = self.ray
            along = (p[0] - x0) * math.cos(theta) + (p[1] - y0) * math.sin(theta)
            if along > 0.0:
                gap = min(gap, abs(-(p[0] - x0) * math.sin(theta) + (p[1] - y0) * math.cos(theta)))
        return gap


def _polyline(paths: RobotPaths, row: int, course: tuple[float, bool, float]) -> _Polyline:
    """Robot ``row``'s whole path: its course sampled every SAMPLE_S s; then, unless it rests or repeats, one
    more turn of a final arc, or a final line's ray."""
    length, rests, omega = course
    end = length
    if not rests and math.isfinite(omega) and omega != 0.0:
        end += 2.0 * math.pi / abs(omega)  # what it turns round for ever after
    times = np.linspace(0.0, end, max(2, math.ceil(end / SAMPLE_S) + 1))
    at = paths.at(times[:, None], np.array([row]))
    x, y = at.x[:, 0], at.y[:, 0]
    ray = None
    if not rests and omega == 0.0:  # a line to infinity from the end of its course
        ray = (float(x[-1]), float(y[-1]), float(at.theta[-1, 0]))
    return _Polyline(x, y, ray)


def _named(fleet: FleetConfig, row: int, source: Path | None) -> str:
    """A robot's id, with the line of its table when the fleet came from a file."""
    rid = fleet.robots[row].id
    if source is None:
        return repr(rid)
    lines = _table_lines(source)
    return f"{rid!r} ({source}:{lines[row]})" if row < len(lines) else f"{rid!r} ({source})"


def _table_lines(source: Path) -> Sequence[int]:
    try:
        return robot_table_lines(source.read_text())
    except OSError:
        return []


def _kept(fleet: FleetConfig, a: int, b: int) -> str:
    ra, rb = fleet.robots[a].robot_radius, fleet.robots[b].robot_radius
    return f"their radii {ra:g} + {rb:g} m and the margin {fleet.traffic.margin:g} m"


def _xy(p: tuple[float, float]) -> str:
    return f"{p[0]:.3g}, {p[1]:.3g}"
