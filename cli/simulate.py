"""``zentrack simulate``: the offline closed loop of one robot, of a whole fleet file, or the paper's four
cases."""

from __future__ import annotations

import csv
import json
from enum import Enum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from ..schemas.config import ControllerParams, PathKind, RobotSpec
from ..schemas.fleet import FleetConfig
from ..services.core.metrics import TrackingMetrics
from ..services.core.simulation import TRACE_COLUMNS, Trace, simulate_trace
from .errors import clear_errors, fail
from .tables import NOT_SETTLED, print_metrics


class PathChoice(str, Enum):
    line = "line"
    circle = "circle"
    route = "route"
    trajectory = "trajectory"
    idle = "idle"


class LawChoice(str, Enum):
    """The tracking laws of ``[controller] law`` (``schemas.config.LAW_NAMES``)."""

    xu_yang = "xu-yang"
    kanayama = "kanayama"
    pure_pursuit = "pure-pursuit"
    backstepping = "backstepping"


class Scenario(str, Enum):
    paper = "paper"
    sensitivity = "sensitivity"


SENSITIVITY_CE = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
SENSITIVITY_DT = (0.005, 0.01, 0.02, 0.05, 0.1)
SENSITIVITY_A = (0.5, 1.0, 2.0, 5.0)


PAPER_CASES: tuple[tuple[PathKind, float], ...] = (("line", 1.0), ("circle", 1.0), ("line", 5.0), ("circle", 5.0))
"""Section 4 (A = 1) and section 5 (A = 5) of the paper, on both paths."""


def write_columns_csv(columns: dict[str, np.ndarray], out: Path) -> None:
    """One row per control step, the columns of ``TRACE_COLUMNS``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(TRACE_COLUMNS)
        writer.writerows(zip(*(columns[name].tolist() for name in TRACE_COLUMNS), strict=True))


def write_trace_csv(trace: Trace, out: Path, robot: int = 0) -> None:
    write_columns_csv(trace_columns(trace, robot), out)


def trace_columns(trace: Trace, robot: int = 0) -> dict[str, np.ndarray]:
    return {name: (trace.t if name == "t" else getattr(trace, name)[:, robot]) for name in TRACE_COLUMNS}


FLEET_ROBOT_OPTIONS = ("dt", "A", "ce", "a_max", "beta_max", "v_ref", "omega_ref", "ex0", "ey0", "etheta0",
                       "v0", "omega0", "scenario", "law")  # fmt: skip
"""What a fleet file's robot table and controller settings say, so not given with --fleet (``--path`` may be,
if it names the robot's own path kind)."""


def simulate(
    ctx: typer.Context,
    path: Annotated[
        PathChoice,
        typer.Option(
            help="Reference path: a straight line or a circle; a route or a trajectory comes from a fleet file "
            "(--fleet FILE --robot ID, the robot's table says which)."
        ),
    ] = PathChoice.line,
    duration: Annotated[float, typer.Option(metavar="SECONDS", help="Simulated time, s.")] = 30.0,
    law: Annotated[
        LawChoice,
        typer.Option(help="Tracking law: Xu-Yang's, or a baseline of `zentrack compare` (docs/controller.md)."),
    ] = LawChoice.xu_yang,
    dt: Annotated[
        float, typer.Option(metavar="SECONDS", help="Control period, s (eqs. 9, 16, 19).")
    ] = ControllerParams().dt,
    A: Annotated[
        float, typer.Option("--A", metavar="VALUE", help="Shunting decay rate A (eq. 14); the paper uses 1 and 5.")
    ] = 1.0,
    ce: Annotated[
        float, typer.Option("--ce", metavar="VALUE", help="Landing-curve constant c_e (eq. 13).")
    ] = ControllerParams().c_e,
    a_max: Annotated[float, typer.Option(metavar="M/S²", help="Linear acceleration bound, m/s².")] = 0.3,
    beta_max: Annotated[float, typer.Option(metavar="RAD/S²", help="Angular acceleration bound, rad/s².")] = 1.2,
    v_ref: Annotated[float, typer.Option(metavar="M/S", help="Reference speed v_t, m/s.")] = 1.0,
    omega_ref: Annotated[
        float | None,
        typer.Option(metavar="RAD/S", help="Reference angular rate ω_t, rad/s (default: 0 for line, 0.1 for circle)."),
    ] = None,
    ex0: Annotated[float, typer.Option(metavar="M", help="Initial tangential error e_x, m.")] = 0.0,
    ey0: Annotated[float, typer.Option(metavar="M", help="Initial lateral error e_y, m.")] = 1.0,
    etheta0: Annotated[float, typer.Option(metavar="RAD", help="Initial heading error e_θ, rad.")] = 0.523,
    v0: Annotated[float, typer.Option(metavar="M/S", help="Initial linear velocity, m/s.")] = 1.0,
    omega0: Annotated[float, typer.Option(metavar="RAD/S", help="Initial angular velocity, rad/s.")] = 0.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the metrics as one JSON object.")] = False,
    trace: Annotated[
        Path | None, typer.Option(metavar="FILE", help="Write every control step to this CSV file.")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option(metavar="FILE", help="Draw the paper's Figure 3 (four panels) to this PNG.")
    ] = None,
    scenario: Annotated[
        Scenario | None,
        typer.Option(
            help="'paper': the paper's four cases (line, circle; A = 1, 5) as a table; "
            "'sensitivity': a Markdown table over c_e, dt and A."
        ),
    ] = None,
    plot_dir: Annotated[
        Path | None, typer.Option(metavar="DIR", help="With --scenario: write each case's figure here.")
    ] = None,
    fleet: Annotated[
        Path | None,
        typer.Option(
            "--fleet",
            metavar="FILE",
            help="Simulate this fleet file: every robot, or the one --robot names, with its path, initial "
            "errors, the fleet's \\[controller] with the robot's \\[robots.controller], its box and its "
            "\\[\\[missions]], instead of the options above.",
        ),
    ] = None,
    robot: Annotated[
        str | None, typer.Option(metavar="ID", help="With --fleet: simulate this robot alone (default: all).")
    ] = None,
) -> None:
    """Simulate the tracking controller and robot model offline, in one process.

    The robot starts at the given errors (eq. 2) to its path and is driven by
    the Xu-Yang controller (eqs. 14-19), or the law --law names, through the
    robot model (eqs. 9-11).
    With --fleet it is every robot of a fleet file (or the one --robot names),
    missions included, as a lockstep fleet runs them: the same numbers, bit for
    bit. --trace is then a folder, one CSV per robot.
    """
    with clear_errors():
        if fleet is not None or robot is not None:
            _run_fleet_robot(ctx, fleet, robot, path=path, duration=duration, json_out=json_out, trace=trace, plot=plot)
            return
        if path in (PathChoice.route, PathChoice.trajectory, PathChoice.idle):
            raise fail(f"--path {path.value}: its pieces, samples or missions come from a fleet file: --fleet FILE")
        if scenario is not None and law is not LawChoice.xu_yang:
            raise fail(f"--law {law.value}: --scenario runs the paper's cases, with the Xu-Yang law")
        if scenario is Scenario.sensitivity:
            typer.echo(sensitivity_markdown(duration=duration, ce=ce, dt=dt, A=A, a_max=a_max, beta_max=beta_max))
            return
        if scenario is not None:
            _run_paper(
                duration=duration, dt=dt, ce=ce, a_max=a_max, beta_max=beta_max,
                json_out=json_out, plot_dir=plot_dir,
            )  # fmt: skip
            return
        if plot_dir is not None:
            raise fail("--plot-dir goes with --scenario paper; use --plot FILE.png for one run")
        if path is PathChoice.line and omega_ref not in (None, 0.0):
            raise fail("--omega-ref must be 0 on a line; use --path circle to turn")
        params = ControllerParams(A=A, c_e=ce, a_max=a_max, beta_max=beta_max, dt=dt, law=law.value)
        spec = RobotSpec(
            id="robot",
            path=path.value,
            v_ref=v_ref,
            omega_ref=None if path is PathChoice.line else (0.1 if omega_ref is None else omega_ref),
            ex0=ex0, ey0=ey0, etheta0=etheta0, v0=v0, omega0=omega0,
        )  # fmt: skip
        result = simulate_trace([spec], params, duration=duration)
        metrics = result.metrics()
        if trace is not None:
            write_trace_csv(result, trace)
        if plot is not None:
            from .figures import plot_tracking  # matplotlib only when drawing: services start faster

            radius = "" if spec.angular_rate == 0 else f", radius {spec.v_ref / spec.angular_rate:.3g} m"
            plot_tracking(
                trace_columns(result), a_max=a_max, beta_max=beta_max, out=plot,
                title=f"{path.value}{radius}: {_law_text(params)}, dt = {dt:g} s",
            )  # fmt: skip
        if json_out:
            typer.echo(json.dumps(metrics))
        else:
            print_metrics([(path.value, metrics)], title="Tracking metrics", first="path")


def _run_fleet_robot(
    ctx: typer.Context, fleet_file: Path | None, robot_id: str | None, *, path: PathChoice, duration: float,
    json_out: bool, trace: Path | None, plot: Path | None,
) -> None:  # fmt: skip
    """``simulate --fleet FILE [--robot ID]``: each robot's own table, parameters, box and missions."""
    from ..schemas.fleet import load_fleet

    if fleet_file is None:
        raise fail("--robot goes with --fleet: the fleet file the robot is in")
    sources = {name: ctx.get_parameter_source(name) for name in FLEET_ROBOT_OPTIONS}
    given = [name for name, source in sources.items() if source is not None and source.name == "COMMANDLINE"]
    if given:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        raise fail(f"{flags}: with --fleet the robot's table and the fleet's [controller] say that; edit the file")
    config = load_fleet(fleet_file)
    if config.traffic.on:
        from ..services.core.fit import refuse_unfit

        refuse_unfit(config, source=fleet_file)  # before the loop, with the lines of the robots' tables
    if robot_id is None:
        if plot is not None:
            raise fail("--plot draws one robot: give --robot ID with it")
        _run_fleet(config, duration=duration, json_out=json_out, trace_dir=trace)
        return
    try:
        spec = config.robot(robot_id)
    except KeyError:
        known = ", ".join(r.id for r in config.robots)
        raise fail(f"--robot {robot_id!r}: not in {fleet_file} (robots: {known})") from None
    given_path = ctx.get_parameter_source("path")
    if given_path is not None and given_path.name == "COMMANDLINE" and path.value != spec.path:
        raise fail(f"--path {path.value}: robot {robot_id!r} of {fleet_file} is on a {spec.path}")
    params, limits = config.controller_for(robot_id), config.limits_for(robot_id)
    missions = [m for m in config.missions if m.robot == robot_id]
    if config.traffic.on and len(config.robots) > 1:
        from ..services.core.traffic_simulation import shared_robot_trace

        result = shared_robot_trace(config, robot_id, duration=duration)  # the others slow it down
    else:
        result = simulate_trace(
            [spec], params, duration=duration, limits=limits, missions=missions, models=[config.model_for(robot_id)]
        )
    metrics = result.metrics()
    if trace is not None:
        write_trace_csv(result, trace)
    if plot is not None:
        from .figures import plot_tracking

        plot_tracking(
            trace_columns(result), a_max=limits.a_max, beta_max=limits.beta_max, out=plot,
            title=f"{config.name}/{robot_id}: {spec.path}, {_law_text(params)}, dt = {params.dt:g} s",
        )  # fmt: skip
    if json_out:
        typer.echo(json.dumps(metrics))
    else:
        print_metrics([(robot_id, metrics)], title=f"Tracking metrics: {config.name}/{robot_id}", first="robot")


def _run_fleet(config: FleetConfig, *, duration: float, json_out: bool, trace_dir: Path | None) -> None:
    """Every robot of a fleet file: one closed loop per set of robots that share parameters and box (the
    maths is elementwise, so each robot's numbers are those of a fleet run of them all)."""
    from ..services.core.traffic_simulation import simulate_shared

    metrics: dict[str, TrackingMetrics] = {}
    # With [traffic] on, the sets share one traffic clock: a robot's reference depends on the others'.
    for specs, result in simulate_shared(config, duration=duration):
        for i, spec in enumerate(specs):
            metrics[spec.id] = result.metrics(i)
            if trace_dir is not None:
                write_trace_csv(result, trace_dir / f"{spec.id}.csv", i)
    ordered = [(spec.id, metrics[spec.id]) for spec in config.robots]
    if json_out:
        typer.echo(json.dumps({"robots": dict(ordered)}))
    else:
        print_metrics(ordered, title=f"Tracking metrics: {config.name}", first="robot")


def _law_text(params: ControllerParams) -> str:
    """A figure's words for the law: Xu-Yang's parameters, or a baseline's name."""
    return f"A = {params.A:g}, c_e = {params.c_e:g}" if params.law == "xu-yang" else params.law


def _run_paper(
    *, duration: float, dt: float, ce: float, a_max: float, beta_max: float,
    json_out: bool, plot_dir: Path | None,
) -> None:  # fmt: skip
    rows: list[tuple[str, TrackingMetrics]] = []
    for path, A in PAPER_CASES:
        params = ControllerParams(A=A, c_e=ce, a_max=a_max, beta_max=beta_max, dt=dt)
        spec = RobotSpec(id=f"{path}-A{A:g}", path=path, omega_ref=0.1 if path == "circle" else None)
        result = simulate_trace([spec], params, duration=duration)
        rows.append((spec.id, result.metrics()))
        if plot_dir is not None:
            from .figures import plot_tracking

            plot_tracking(
                trace_columns(result), a_max=a_max, beta_max=beta_max,
                out=plot_dir / f"paper-{path}-A{A:g}.png",
                title=f"Paper case: {path}, A = {A:g} (c_e = {ce:g}, dt = {dt:g} s)",
            )  # fmt: skip
    if json_out:
        typer.echo(json.dumps({"cases": dict(rows)}))
    else:
        print_metrics(rows, title="The paper's cases", first="case")


def _settle_text(metrics: TrackingMetrics) -> str:
    settle = metrics["settle_time_s"]
    return NOT_SETTLED if settle is None else f"{settle:.2f}"


def sensitivity_markdown(*, duration: float, ce: float, dt: float, A: float, a_max: float, beta_max: float) -> str:
    """Settle time and RMS position error of the paper's line and circle over c_e, dt and A.

    Each sweep varies one parameter and holds the others at the given values; a case still outside
    5 cm / 0.05 rad at the end of the run is "not settled" (``core.metrics``' rule).
    """
    sweeps: list[tuple[str, tuple[float, ...]]] = [
        ("c_e", SENSITIVITY_CE),
        ("dt", SENSITIVITY_DT),
        ("A", SENSITIVITY_A),
    ]
    lines = [
        f"Paper cases, {duration:g} s; fixed values: c_e = {ce:g}, dt = {dt:g} s, A = {A:g}, "
        f"a_max = {a_max:g}, beta_max = {beta_max:g}.",
        "",
        "| parameter | value | line settle (s) | line rms pos (m) | circle settle (s) | circle rms pos (m) |",
        "|---|---|---|---|---|---|",
    ]
    for name, values in sweeps:
        for value in values:
            chosen = {"c_e": ce, "dt": dt, "A": A, name: value}
            params = ControllerParams(A=chosen["A"], c_e=chosen["c_e"], dt=chosen["dt"], a_max=a_max, beta_max=beta_max)
            specs = [
                RobotSpec(id="line", path="line"),
                RobotSpec(id="circle", path="circle", omega_ref=0.1),
            ]
            trace = simulate_trace(specs, params, duration=duration)
            line, circle = trace.metrics(0), trace.metrics(1)
            lines.append(
                f"| {name} | {value:g} | {_settle_text(line)} | {line['rms_position_error_m']:.3f} "
                f"| {_settle_text(circle)} | {circle['rms_position_error_m']:.3f} |"
            )
    return "\n".join(lines)
