"""A trajectory file: a planner's time-stamped reference, one row per sample.

    t,x,y,theta,v,omega
    0.0,0.0,0.0,0.0,1.0,0.0
    0.5,0.5,0.0,0.0,1.0,0.1

SI units (s, m, rad, m/s, rad/s), ``t`` strictly increasing from the path's
start. Between two samples the reference moves along the arc of the first
one's (v, ω) (``core.route``), so the rows must agree with that: the arc from
row i over its time step must land on row i + 1 to within ``POSITION_TOLERANCE_M``
plus ``RELATIVE_TOLERANCE`` of the step's length, and turn to its heading to
within ``HEADING_TOLERANCE_RAD``; otherwise the row is refused as
kinematically inconsistent. Every error names the file and the line. A ``trajectory``
mission (``schemas.missions``) carries the same rows and is checked the same way.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from .errors import ConfigError

COLUMNS = ("t", "x", "y", "theta", "v", "omega")
POSITION_TOLERANCE_M = 0.01
RELATIVE_TOLERANCE = 0.01
HEADING_TOLERANCE_RAD = 0.01
MAX_ROWS = 1_000_000

Sample = tuple[float, float, float, float, float, float]


def _arc(x: float, y: float, theta: float, v: float, omega: float, dt: float) -> tuple[float, float, float]:
    """Eqs. 10-11: the posture after ``dt`` on the arc of (v, ω) (the robot model's exact step)."""
    half = 0.5 * omega * dt
    chord = v * dt * (math.sin(half) / half if half else 1.0)
    return x + chord * math.cos(theta + half), y + chord * math.sin(theta + half), theta + omega * dt


def read_trajectory(path: Path) -> list[Sample]:
    """The samples of a trajectory file, checked; ``ConfigError`` naming ``path:line`` for the first bad row."""
    try:
        handle = path.open(newline="")
    except OSError as exc:
        raise ConfigError(f"cannot read trajectory {path}: {exc.strerror}") from None
    samples: list[Sample] = []
    with handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != COLUMNS:
            raise ConfigError(f"{path}:1: the header must be {','.join(COLUMNS)}, got {','.join(header or [])!r}")
        for row in reader:
            line = reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(COLUMNS):
                raise ConfigError(f"{path}:{line}: {len(row)} columns, expected {len(COLUMNS)} ({','.join(COLUMNS)})")
            try:
                values = tuple(float(cell) for cell in row)
            except ValueError:
                raise ConfigError(f"{path}:{line}: not numbers: {','.join(row)!r}") from None
            if not all(math.isfinite(v) for v in values):
                raise ConfigError(f"{path}:{line}: NaN or infinite value in {','.join(row)!r}")
            sample: Sample = values  # type: ignore[assignment]
            if samples:
                _check_step(path, line, samples[-1], sample)
            samples.append(sample)
            if len(samples) > MAX_ROWS:
                raise ConfigError(f"{path}:{line}: more than {MAX_ROWS} samples")
    if len(samples) < 2:
        raise ConfigError(f"{path}: a trajectory needs at least two samples, found {len(samples)}")
    return samples


def _check_step(path: Path, line: int, previous: Sample, sample: Sample) -> None:
    problem = step_problem(previous, sample)
    if problem is not None:
        raise ConfigError(f"{path}:{line}: {problem}")


def step_problem(previous: Sample, sample: Sample) -> str | None:
    """What is wrong with ``sample`` after ``previous`` (t not increasing, or a posture the previous row's
    arc does not reach, see the module); None if nothing. Shared by the file and the trajectory mission."""
    t0, x0, y0, theta0, v0, omega0 = previous
    t, x, y, theta = sample[:4]
    if not t > t0:
        return f"t = {t:g} is not after the previous row's {t0:g} (t must increase)"
    ax, ay, atheta = _arc(x0, y0, theta0, v0, omega0, t - t0)
    miss = math.hypot(x - ax, y - ay)
    allowed = POSITION_TOLERANCE_M + RELATIVE_TOLERANCE * abs(v0) * (t - t0)
    turn = math.remainder(theta - atheta, math.tau)
    if miss > allowed or abs(turn) > HEADING_TOLERANCE_RAD:
        return (
            f"kinematically inconsistent with the row before: its (v, omega) = ({v0:g}, {omega0:g}) "
            f"for {t - t0:g} s reaches ({ax:.4f}, {ay:.4f}, {atheta:.4f}), {miss:.4f} m and {abs(turn):.4f} rad "
            f"from this row (allowed {allowed:.4f} m, {HEADING_TOLERANCE_RAD} rad)"
        )
    return None
