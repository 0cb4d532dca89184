"""``zentrack compare``: the Xu–Yang law against Kanayama, Regulated Pure Pursuit and backstepping.

Every controller drives the same robot model (``core.robot_model``) with the
same acceleration box and period; docs/comparison.md describes the laws, the
scenario sets, the metrics and the gain search (``--tune``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import msgspec
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..schemas.config import ControllerParams
from ..schemas.fleet import load_fleet
from ..schemas.robot_model import RobotModel
from ..schemas.settings import ServiceSettings
from ..services.core.baselines.comparison import SetRun, compare, total_steps
from ..services.core.baselines.scenarios import (
    EVALUATION_SEED,
    SET_NAMES,
    TRAINING_SEED,
    ScenarioSet,
    evaluation_sets,
    fleet_set,
    training_set,
)
from ..services.core.baselines.summary import ComparisonRow
from ..services.core.baselines.tuning import SEARCH_SPACES, tune
from ..services.core.laws.law import AccelBox
from ..services.core.simulation import step_count
from .errors import clear_errors, fail
from .robustness import Sweep, base_model, checked, parse_sweep, robustness, robustness_table, swept_models
from .tables import NOT_SETTLED, plural

COLUMNS: tuple[tuple[str, str], ...] = (
    ("robots", "N"),
    ("converged", "conv"),
    ("settled", "settled"),
    ("settle_time_median_s", "settle med s"),
    ("settle_time_worst_s", "settle max s"),
    ("final_position_error_worst_m", "pos err max"),
    ("final_heading_error_worst_rad", "θ err max"),
    ("max_abs_linear_accel", "|a| cmd"),
    ("max_abs_angular_accel", "|β| cmd"),
    ("box_exceeded_steps", "over box"),
    ("rms_jerk_linear", "jerk v"),
    ("rms_jerk_angular", "jerk ω"),
    ("path_length_ratio_median", "path/ref"),
)


SETTLE_CAPTION = (
    f"settled: inside 5 cm / 0.05 rad at the end; settle med s: the median over the settled robots; "
    f"settle max s: {NOT_SETTLED!r} when any robot did not settle"
)


def _cell(value: object) -> str:
    """A number to 3 digits; a settle time that is None (no robot, or not every robot, settled) as NOT_SETTLED."""
    if value is None:
        return NOT_SETTLED
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def comparison_table(rows: list[ComparisonRow], *, title: str) -> Table:
    table = Table(title=title, caption=SETTLE_CAPTION)
    table.add_column("scenario", no_wrap=True)
    table.add_column("controller", no_wrap=True)
    for _, label in COLUMNS:
        table.add_column(label, justify="right", no_wrap=True)
    previous = None
    for row in rows:
        if previous is not None and row["scenario"] != previous:
            table.add_section()
        previous = row["scenario"]
        table.add_row(row["scenario"], row["controller"], *(_cell(row[key]) for key, _ in COLUMNS))  # type: ignore[literal-required]
    return table


@contextmanager
def _progress_bar(total: int, what: str) -> Iterator[Callable[[int], None]]:
    """A rich progress bar on stderr, advanced once per control step of any run."""
    with Progress(
        TextColumn(what), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=Console(stderr=True), transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task(what, total=total)
        yield lambda _k: progress.advance(task)


def _sets(names: str | None, fleet: ScenarioSet | None, robots: int, seed: int) -> list[ScenarioSet]:
    if fleet is not None:
        return [fleet]
    chosen = [n.strip() for n in (names or ",".join(SET_NAMES)).split(",") if n.strip()]
    unknown = [n for n in chosen if n not in SET_NAMES]
    if unknown or not chosen:
        raise fail(f"--sets takes a comma-separated list of {', '.join(SET_NAMES)}, got {names!r}")
    return evaluation_sets(chosen, robots, seed)


def compare_command(
    sets: Annotated[
        str | None,
        typer.Option(metavar="SETS", help=f"Scenario sets, comma-separated: {', '.join(SET_NAMES)} (default: all)."),
    ] = None,
    fleet: Annotated[
        Path | None,
        typer.Option("--fleet", metavar="FILE", help="Compare on this fleet file's robots instead of --sets."),
    ] = None,
    robots: Annotated[
        int, typer.Option("--robot-count", metavar="N", help="Robots per random set (random, tight).")
    ] = 200,
    seed: Annotated[
        int,
        typer.Option(
            metavar="N", help=f"Seed of the random sets (not the gain search's training seed {TRAINING_SEED})."
        ),
    ] = EVALUATION_SEED,
    duration: Annotated[float, typer.Option(metavar="SECONDS", help="Simulated time per run, s.")] = 60.0,
    hold: Annotated[
        float,
        typer.Option(metavar="SECONDS", help="Converged: inside 5 cm / 0.05 rad for at least this long at the end, s."),
    ] = 5.0,
    dt: Annotated[
        float | None, typer.Option(metavar="SECONDS", help="Control period, s (default: the fleet's, or 0.02).")
    ] = None,
    a_max: Annotated[
        float | None,
        typer.Option(metavar="M/S²", help="Linear acceleration bound, m/s² (default: the fleet's, or 0.3)."),
    ] = None,
    beta_max: Annotated[
        float | None,
        typer.Option(metavar="RAD/S²", help="Angular acceleration bound, rad/s² (default: the fleet's, or 1.2)."),
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json-out", metavar="FILE", help="Write the rows as a JSON list to this file.")
    ] = None,
    plot_dir: Annotated[
        Path | None,
        typer.Option(metavar="DIR", help="Write the figures (paper cases side by side, settle-time scatter) here."),
    ] = None,
    tune_gains: Annotated[
        bool,
        typer.Option("--tune", help="Run the baselines' gain search on the training scenarios; print the winners."),
    ] = False,
    candidates: Annotated[int, typer.Option(metavar="N", help="With --tune: candidate gain sets per baseline.")] = 128,
    training_robots: Annotated[int, typer.Option(metavar="N", help="With --tune: training robots (seed 1).")] = 128,
    model: Annotated[
        str | None,
        typer.Option(
            metavar="FIELD=VALUE,...",
            help="Robot model of every robot, over the fleet file's \\[model] (e.g. lag=0.2,latency=0.04; "
            "docs/robustness.md).",
        ),
    ] = None,
    sweep: Annotated[
        list[str] | None,
        typer.Option(
            metavar="FIELD=START:STOP:STEP",
            help="Compare once per value of this model field (e.g. lag=0:0.4:0.1); repeatable.",
        ),
    ] = None,
) -> None:
    """Compare the Xu–Yang law with Kanayama (1990), Regulated Pure Pursuit and Fierro–Lewis backstepping.

    All four drive the same robot model with the same acceleration box and dt.
    """
    with clear_errors():
        if robots < 1:
            raise fail(f"--robot-count must be >= 1, got {robots}")
        if hold < 0:
            raise fail(f"--hold must be >= 0 s, got {hold:g}")
        if not duration > hold:
            raise fail(f"--duration ({duration:g} s) must be longer than --hold ({hold:g} s)")
        if seed == TRAINING_SEED and not tune_gains:
            raise fail(f"--seed {seed} is the gain search's training seed: evaluate on another seed")
        if fleet is not None and sets is not None:
            raise fail("give --fleet or --sets, not both")
        if tune_gains and candidates < 1:
            raise fail(f"--candidates must be >= 1, got {candidates}")
        if tune_gains and training_robots < 1:
            raise fail(f"--training-robots must be >= 1, got {training_robots}")
        loaded = load_fleet(fleet) if fleet is not None else None
        base = loaded.controller if loaded is not None else ControllerParams()
        given = {"dt": dt, "a_max": a_max, "beta_max": beta_max}
        params = msgspec.structs.replace(base, **{k: v for k, v in given.items() if v is not None})
        if tune_gains and (model is not None or sweep):
            raise fail("--tune runs the ideal robot: give it without --model/--sweep")
        if tune_gains:
            _tune(params, duration=duration, hold=hold, candidates=candidates, robots=training_robots)
            return
        scenario_sets = _sets(sets, fleet_set(loaded) if loaded is not None else None, robots, seed)
        settings = loaded.services if loaded is not None else ServiceSettings()
        sweeps = [parse_sweep(text) for text in sweep or ()]
        modelled = base_model(model, loaded.model if loaded is not None else None)
        if sweeps or modelled is not None or (loaded is not None and any(scenario_sets[0].models)):
            _compare_modelled(scenario_sets, params, modelled, sweeps, settings, duration, hold, json_out, plot_dir)
            return
        started = time.perf_counter()
        with _progress_bar(total_steps(scenario_sets, params, duration), "compare") as progress:
            rows, runs = compare(
                scenario_sets, params, duration=duration, hold_s=hold,
                record=lambda s: s.name.startswith("paper-"), progress=progress,
            )  # fmt: skip
        elapsed = time.perf_counter() - started
        console = Console(width=max(Console().width, 180))  # every column unwrapped, even piped (170 at 200 robots)
        console.print(
            comparison_table(
                rows,
                title=f"zentrack compare: a_max = {params.a_max:g} m/s², β_max = {params.beta_max:g} rad/s², "
                f"dt = {params.dt:g} s, {duration:g} s runs ({elapsed:.1f} s)",
            )
        )
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(rows, indent=1) + "\n")
        if plot_dir is not None:
            for path in _plot(runs, params, hold=hold, plot_dir=plot_dir):
                typer.echo(f"wrote {path}")


def _compare_modelled(
    scenario_sets: list[ScenarioSet],
    params: ControllerParams,
    model: RobotModel | None,
    sweeps: list[Sweep],
    settings: ServiceSettings,
    duration: float,
    hold: float,
    json_out: Path | None,
    plot_dir: Path | None,
) -> None:
    """``compare --model``/``--sweep``: the robustness rows, their table, JSON and figures."""
    runs: list[tuple[Sweep | None, float | None, RobotModel]] = []
    for swept in sweeps:
        models = swept_models(model, swept, settings)
        runs.extend((swept, value, m) for value, m in zip(swept.values, models, strict=True))
    if not sweeps:
        runs.append((None, None, checked(model or RobotModel(), "--model", settings)))
    steps = sum(total_steps(scenario_sets, params, duration, modelled=True) for _ in runs)
    started = time.perf_counter()
    with _progress_bar(steps, "compare") as progress:
        rows, _ = robustness(scenario_sets, params, runs, duration=duration, hold_s=hold, progress=progress)
    elapsed = time.perf_counter() - started
    console = Console(width=max(Console().width, 180))
    shown = "" if model is None else f", model {', '.join(f'{k}={v}' for k, v in model.fields().items())}"
    console.print(
        robustness_table(
            rows,
            title=f"zentrack compare{shown}: a_max = {params.a_max:g} m/s², β_max = {params.beta_max:g} rad/s², "
            f"dt = {params.dt:g} s, {duration:g} s runs ({elapsed:.1f} s)",
        )
    )
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(rows, indent=1) + "\n")
    if plot_dir is not None and sweeps:
        from .compare_figures import plot_robustness  # matplotlib only when drawing

        for swept in sweeps:
            out = plot_dir / f"robustness-{swept.field}.png"
            typer.echo(f"wrote {plot_robustness([r for r in rows if r['sweep'] == swept.field], out=out)}")


def _plot(runs: list[SetRun], params: ControllerParams, *, hold: float, plot_dir: Path) -> list[Path]:
    from .compare_figures import plot_paper_case, plot_settle_scatter  # matplotlib only when drawing

    written: list[Path] = []
    by_set: dict[str, list[SetRun]] = {}
    for set_run in runs:
        by_set.setdefault(set_run.scenario.name, []).append(set_run)
    for name, set_runs in by_set.items():
        if name.startswith("paper-"):
            title = f"{name}: e(0) = (0, 1 m, 0.523 rad), a_max = {params.a_max:g}, β_max = {params.beta_max:g}"
            written.append(
                plot_paper_case(
                    set_runs,
                    a_max=params.a_max,
                    beta_max=params.beta_max,
                    title=title,
                    out=plot_dir / f"compare-{name}.png",
                )
            )
    scattered = [set_runs for name, set_runs in by_set.items() if not name.startswith("paper-")]
    if scattered:
        written.append(plot_settle_scatter(scattered, hold_s=hold, out=plot_dir / "compare-settle-scatter.png"))
    return written


def _tune(params: ControllerParams, *, duration: float, hold: float, candidates: int, robots: int) -> None:
    training = training_set(robots)
    box = AccelBox(params.a_max, params.beta_max)
    total = len(SEARCH_SPACES) * step_count(duration, params.dt)
    console = Console(width=max(Console().width, 160))
    with _progress_bar(total, "gain search") as progress:
        results = {
            baseline: tune(
                baseline,
                training,
                box,
                dt=params.dt,
                duration=duration,
                hold_s=hold,
                candidates=candidates,
                progress=progress,
            )
            for baseline in SEARCH_SPACES
        }
    for baseline, ranked in results.items():
        table = Table(
            title=f"{baseline}: the best 5 of {plural(candidates, 'candidate')} "
            f"on {plural(len(training.specs), 'training robot')}",
            caption="settle median and mean: a robot that did not settle counted at the run's end",
        )
        for heading in ("gains", "not converged", "settle median s", "settle mean s"):
            table.add_column(heading)
        for candidate in ranked[:5]:
            table.add_row(
                _gains_text(candidate.gains),
                str(candidate.not_converged),
                f"{candidate.settle_median_s:.2f}",
                f"{candidate.settle_mean_s:.2f}",
            )
        console.print(table)
    typer.echo("# the winners, for services/core/laws/gains.py")
    for baseline, ranked in results.items():
        typer.echo(f"{baseline}: {_gains_text(ranked[0].gains)}")


def _gains_text(gains: dict[str, float | bool]) -> str:
    return ", ".join(f"{k}={v}" if isinstance(v, bool) else f"{k}={v:.4g}" for k, v in gains.items())
