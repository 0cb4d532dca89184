"""``zentrack compare --model/--sweep``: the four laws on robots that lag, are late, noisy or slip.

``--model lag=0.2,latency=0.04`` (the quick form of ``fleet launch --model``)
gives every robot those effects; ``--sweep lag=0:0.4:0.1`` runs the
comparison once per value of one numeric model field, the other fields the
model's. docs/robustness.md shows the tables and the figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import msgspec
from rich.table import Table

from ..schemas.config import ControllerParams
from ..schemas.errors import ConfigError
from ..schemas.robot_model import RobotModel, parse_model
from ..schemas.settings import ServiceSettings
from ..services.core.baselines.comparison import SetRun, compare
from ..services.core.baselines.scenarios import ScenarioSet
from ..services.core.baselines.summary import RobustnessRow, robustness_row
from .errors import fail

SWEPT = tuple(name for name in RobotModel.__struct_fields__ if name != "seed")
"""The fields a sweep can vary: every numeric one (``slip`` as a constant)."""
MAX_SWEEP_VALUES = 100

ROBUSTNESS_COLUMNS: tuple[tuple[str, str], ...] = (
    ("robots", "N"),
    ("converged", "conv"),
    ("settle_time_median_s", "settle med s"),
    ("final_position_error_worst_m", "pos err max"),
    ("rms_position_error_m", "rms pos m"),
    ("rms_heading_error_rad", "rms θ rad"),
    ("heading_peak_to_peak_rad", "θ p-p 10 s"),
    ("box_exceeded_steps", "over box"),
)
ROBUSTNESS_CAPTION = (
    "errors of the true pose; rms pos, rms θ: after each robot's settle time, the worst robot; "
    "θ p-p 10 s: the heading error's peak-to-peak over the last 10 s, the worst robot; "
    "over box: commands outside the box before any limiter"
)


class Sweep(NamedTuple):
    field: str
    values: tuple[float, ...]


def parse_sweep(text: str) -> Sweep:
    """``FIELD=START:STOP:STEP`` (STOP included) as the field and its values; a usage error otherwise."""
    name, equals, spec = text.partition("=")
    name = name.strip()
    if not equals or spec.count(":") != 2:
        raise fail(f"--sweep {text!r}: not FIELD=START:STOP:STEP (e.g. lag=0:0.4:0.1)")
    if name not in SWEPT:
        raise fail(f"--sweep {text!r}: {name!r} is not a numeric model field ({', '.join(SWEPT)})")
    try:
        start, stop, step = (float(part) for part in spec.split(":"))
    except ValueError:
        raise fail(f"--sweep {text!r}: START, STOP and STEP must be numbers") from None
    if not all(map(lambda v: abs(v) < float("inf"), (start, stop, step))) or step <= 0 or stop < start:
        raise fail(f"--sweep {text!r}: needs finite START <= STOP and STEP > 0")
    count = int((stop - start) / step + 1e-9) + 1
    if count > MAX_SWEEP_VALUES:
        raise fail(f"--sweep {text!r}: {count} values, at most {MAX_SWEEP_VALUES}")
    return Sweep(name, tuple(round(start + i * step, 12) for i in range(count)))


def base_model(text: str | None, fleet_model: RobotModel | None) -> RobotModel | None:
    """``--model``'s fields over the fleet file's ``[model]`` (or alone); a usage error naming the flag."""
    if text is None:
        return fleet_model
    try:
        return parse_model(text).over(fleet_model)
    except (ConfigError, msgspec.ValidationError) as exc:
        raise fail(f"--model {text!r}: {exc}") from None


def checked(model: RobotModel, what: str, settings: ServiceSettings) -> RobotModel:
    """``model`` if a robot-sim could run it (the wheel geometry whole, the delays below the services'
    timeouts, as ``fleet launch`` requires); a usage error naming ``what`` otherwise."""
    problem = model.wheel_problem() or model.delay_problem(
        command_timeout=settings.command_timeout, odometry_timeout=settings.odometry_timeout
    )
    if problem is not None:
        raise fail(f"{what}: {problem}")
    return model


def swept_models(model: RobotModel | None, sweep: Sweep, settings: ServiceSettings) -> list[RobotModel]:
    """``model`` (or none) with ``sweep.field`` at each of its values."""
    models = []
    for value in sweep.values:
        try:
            swept = msgspec.structs.replace(model or RobotModel(), **{sweep.field: value})
        except (ConfigError, msgspec.ValidationError) as exc:
            raise fail(f"--sweep {sweep.field}={value:g}: {exc}") from None
        models.append(checked(swept, f"--sweep {sweep.field}={value:g}", settings))
    return models


def robustness(
    sets: Sequence[ScenarioSet],
    params: ControllerParams,
    runs: Sequence[tuple[Sweep | None, float | None, RobotModel]],
    *,
    duration: float,
    hold_s: float,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[RobustnessRow], list[SetRun]]:
    """The rows of every (sweep value, controller, set): the comparison under each model of ``runs``."""
    rows: list[RobustnessRow] = []
    set_runs: list[SetRun] = []
    for sweep, value, model in runs:
        compared, results = compare(sets, params, duration=duration, hold_s=hold_s, progress=progress, model=model)
        fields = model.fields()
        for row, set_run in zip(compared, results, strict=True):
            field = None if sweep is None else sweep.field
            rows.append(robustness_row(row, set_run.run.results, model=fields, sweep=field, value=value))
        set_runs.extend(results)
    return rows, set_runs


def _cell(value: object) -> str:
    if value is None:
        return "-"
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def robustness_table(rows: list[RobustnessRow], *, title: str) -> Table:
    table = Table(title=title, caption=ROBUSTNESS_CAPTION)
    swept = any(row["sweep"] is not None for row in rows)
    if swept:
        table.add_column("effect", no_wrap=True)
    table.add_column("scenario", no_wrap=True)
    table.add_column("controller", no_wrap=True)
    for _, label in ROBUSTNESS_COLUMNS:
        table.add_column(label, justify="right", no_wrap=True)
    previous = None
    for row in rows:
        group = (row["sweep"], row["value"], row["scenario"])
        if previous is not None and group != previous:
            table.add_section()
        previous = group
        effect = [f"{row['sweep']}={row['value']:g}"] if swept else []
        cells = (_cell(row[key]) for key, _ in ROBUSTNESS_COLUMNS)  # type: ignore[literal-required]
        table.add_row(*effect, row["scenario"], row["controller"], *cells)
    return table
