"""``zentrack log``: look into, replay, check, report on and recover MCAP recordings."""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..schemas.config import ControllerParams, RobotSpec
from ..schemas.errors import ConfigError
from ..schemas.fleet import FleetConfig, decode_fleet
from ..services.core.metrics import METRIC_KEYS, METRIC_LABELS, TrackingMetrics
from ..services.core.run_record import RunColumns, run_metrics
from ..services.core.separation import closest_approaches
from ..services.logs.columns import read_columns, run_of, time_origin_of
from ..services.logs.layout import METADATA_RECORDING
from ..services.logs.process_replay import DEFAULT_TOLERANCE, process_replay
from ..services.logs.reader import McapLog
from ..services.logs.recover import recover
from ..services.logs.replay import replay, select_topics
from ..services.logs.streams import read_streams
from ..services.logs.traffic_log import Deadlock, RecordedTraffic, recorded_traffic
from ..services.runtime.transport import ZenohOptions, open_session
from .errors import clear_errors, fail
from .options import TableChoice, TableOption
from .tables import NOT_SETTLED, fleet_title, metric_cell, plural, print_fleet_metrics, shared_space_table
from .zenoh_options import zenoh_connection

app = typer.Typer(help="MCAP recordings: info, replay onto Zenoh, process replay, reports, recovery.",
                  no_args_is_help=True)  # fmt: skip

FileArgument = Annotated[Path, typer.Argument(metavar="FILE", help="An MCAP file written by `zentrack recorder`.")]


def _wide() -> Console:
    return Console(width=max(Console().width, 120))


@app.command()
def info(
    file: FileArgument,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of tables.")] = False,
) -> None:
    """Duration, robots, and every channel with its schema and message count (and a batch channel's items)."""
    with clear_errors(), McapLog(file) as log:
        run = log.run
        recording = log.metadata.get(METADATA_RECORDING, {})
        batch_topics = {c.topic for c in log.batch_channels()}
        batch_items = log.batch_items() or {}  # a recovered file does not say: items then unknown (None)
        channels: list[dict[str, Any]] = [
            {
                "topic": c.topic,
                "schema": (s.name if (s := log.schema_of(c)) is not None else ""),
                "message_encoding": c.message_encoding,
                "source": c.metadata.get("source", ""),
                "messages": log.count(c),
                **({"items": batch_items.get(c.topic)} if c.topic in batch_topics else {}),
            }
            for c in sorted(log.channels.values(), key=lambda c: c.topic)
        ]
        summary: dict[str, Any] = {
            "file": str(file),
            "bytes": file.stat().st_size,
            "duration_s": log.duration_s,
            "messages": log.statistics.message_count,
            "chunks": log.statistics.chunk_count,
            "fleet": run.get("fleet_name"),
            "clock": run.get("clock"),
            "software_version": run.get("software_version"),
            "started_at": run.get("started_at"),
            "robots": log.robots(),
            "rejected": json.loads(recording["rejected"]) if "rejected" in recording else None,
            "finished": bool(recording),
            "channels": channels,
        }
        if json_out:
            typer.echo(json.dumps(summary))
            return
        console = _wide()
        console.print(
            f"[bold]{file}[/]: fleet {summary['fleet']!r} ({summary['clock']}), "
            f"{plural(len(summary['robots']), 'robot')}, {summary['duration_s']:.2f} s, "
            f"{plural(summary['messages'], 'message')} in {plural(summary['chunks'], 'chunk')}, "
            f"{summary['bytes'] / 1e6:.2f} MB; zentrack {summary['software_version']}"
        )
        console.print(f"robots: {', '.join(summary['robots'])}")
        if summary["rejected"]:
            console.print(f"rejected while recording: {summary['rejected']}")
        table = Table()
        columns = [("topic", "left"), ("schema", "left"), ("encoding", "left"), ("messages", "right")]
        if batch_topics:
            columns.append(("items", "right"))  # robot messages inside a batch channel's messages
        for column, justify in columns:
            table.add_column(column, justify=justify, no_wrap=True)  # type: ignore[arg-type]
        for c in channels:
            row = [c["topic"], c["schema"], c["message_encoding"], str(c["messages"])]
            if batch_topics:
                row.append("" if "items" not in c else "?" if c["items"] is None else str(c["items"]))
            table.add_row(*row)
        console.print(table)


@app.command("replay")
@zenoh_connection()
def replay_command(
    file: FileArgument,
    speed: Annotated[
        float, typer.Option(metavar="FACTOR", help="Play back this many times faster than recorded.")
    ] = 1.0,
    fast: Annotated[bool, typer.Option("--fast", help="As fast as possible, ignoring the recorded timing.")] = False,
    topics: Annotated[
        list[str] | None,
        typer.Option(
            metavar="KEYEXPR",
            help="Only keys matching this Zenoh key expression, e.g. 'zentrack/demo/*/odom' (repeatable); a batch "
            "key's @batch chunk must be spelt out, e.g. 'zentrack/demo/@batch/odom/*'.",
        ),
    ] = None,
    wait_for_subscribers: Annotated[
        float,
        typer.Option(metavar="SECONDS", help="Wait up to this long for subscribers on the keys before publishing, s."),
    ] = 2.0,
    *,
    connection: ZenohOptions,
) -> None:
    """Republish the recorded messages on their original keys, in order, byte for byte.

    The recorded timing (receive times) is kept, scaled by --speed; --fast
    publishes back to back. Only messages received from Zenoh are replayed
    (per-robot messages and batches, each as it was received), not the
    derived Foxglove channels.
    """
    with clear_errors(), McapLog(file) as log:
        if not speed > 0:
            raise fail(f"--speed must be > 0, got {speed}")
        chosen = select_topics(log, topics)
        if not chosen:
            raise fail("no recorded key matches --topics" if topics else f"{file} holds no messages to replay")
        total = sum(log.count(c) for c in log.raw_channels() if c.topic in set(chosen))
        stop = threading.Event()
        previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with open_session(connection) as session, Progress(
                TextColumn("[bold]replay[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                console=Console(stderr=True), transient=True,
            ) as bar:  # fmt: skip
                task = bar.add_task("replay", total=total)
                result = replay(
                    log, session, chosen, speed=None if fast else speed, wait_for_subscribers=wait_for_subscribers,
                    progress=lambda n: bar.update(task, completed=n), stop=stop,
                )  # fmt: skip
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        typer.echo(
            f"replayed {result.messages} of {plural(total, 'message')} on {plural(result.channels, 'key')} in "
            f"{result.seconds:.2f} s ({result.matched} of {plural(result.channels, 'key')} had a subscriber at the "
            "start)"
        )
        if stop.is_set():
            typer.echo("Interrupted.", err=True)
            raise typer.Exit(130)


def _params_file(path: Path) -> ControllerParams:
    """Controller parameters from a fleet file (its [controller] table, or the defaults), or a TOML of those keys."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None
    try:
        raw = msgspec.toml.decode(text.encode())
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    if isinstance(raw, dict) and ({"robots", "controller", "name"} & set(raw)):
        return decode_fleet(text, source=str(path)).controller
    try:
        return msgspec.convert(raw, ControllerParams)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{path}: {exc}") from None


@app.command()
def check(
    file: FileArgument,
    params: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Controller parameters to check: a fleet file (\\[controller]) or a TOML of those keys.",
        ),
    ] = None,
    A: Annotated[float | None, typer.Option("--A", metavar="VALUE", help="Override the shunting decay rate A.")] = None,
    ce: Annotated[
        float | None, typer.Option("--ce", metavar="VALUE", help="Override the landing-curve constant c_e.")
    ] = None,
    tolerance: Annotated[
        float | None,
        typer.Option(
            metavar="VALUE",
            help="Largest acceptable |command difference|, m/s² and rad/s² (1e-9 lockstep, 1e-4 real time).",
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as one JSON object.")] = False,
) -> None:
    """Process replay: feed the recorded references and odometry through the controller of this checkout.

    That is the controller service's own logic, with the recorded fleet's
    timeouts (\\[services]), fed in the recorded receive order at the recorded
    receive times. Its commands are compared with the recorded ones, step by
    step; the exit code is 1 when any differs by more than --tolerance (or
    nothing could be checked). The controller parameters are the recorded
    fleet's unless --params, --A or --ce change them: that is how a change to
    the controller is checked against recorded runs.
    """
    with clear_errors(), McapLog(file) as log:
        fleet = log.fleet()
        chosen = _params_file(params) if params is not None else fleet.controller
        overrides = {k: v for k, v in (("A", A), ("c_e", ce)) if v is not None}
        if overrides:
            chosen = msgspec.structs.replace(chosen, **overrides)
        if tolerance is None:
            tolerance = DEFAULT_TOLERANCE.get(log.clock, DEFAULT_TOLERANCE["lockstep"])
        elif not tolerance >= 0:
            raise fail(f"--tolerance must be >= 0, got {tolerance}")
        result = process_replay(read_streams(log), fleet, params=chosen, clock=log.clock, tolerance=tolerance)
        if json_out:
            typer.echo(
                json.dumps(
                    {
                        "file": str(file),
                        "passed": result.passed,
                        "max_difference": result.max_diff,
                        "tolerance": tolerance,
                        "steps": result.steps,
                        "ambiguous": result.ambiguous,
                        "params": msgspec.to_builtins(chosen),
                        "robots": {
                            rid: {
                                "steps": r.steps, "max_linear_diff": r.max_linear_diff,
                                "max_angular_diff": r.max_angular_diff, "first_seq_over": r.first_seq_over,
                                "unanswered": r.unanswered, "no_reference": r.no_reference, "braked": r.braked,
                                "raced": r.raced, "ambiguous": r.ambiguous, "resets": r.resets,
                            }
                            for rid, r in result.robots.items()
                        },
                    }
                )
            )  # fmt: skip
        else:
            table = Table(title=f"Process replay of {file} ({log.clock}, tolerance {tolerance:g})")
            columns = ("robot", "steps", "max |Δa|", "max |Δβ|", "first seq over", "braked", "ambiguous", "unanswered")
            for column in columns:
                table.add_column(column, justify="left" if column == "robot" else "right", no_wrap=True)
            for rid, r in result.robots.items():
                table.add_row(
                    rid, str(r.steps), f"{r.max_linear_diff:.3g}", f"{r.max_angular_diff:.3g}",
                    "-" if r.first_seq_over is None else str(r.first_seq_over), str(r.braked), str(r.ambiguous),
                    str(r.unanswered),
                )  # fmt: skip
            _wide().print(table)
            verdict = "PASS" if result.passed else "FAIL"
            typer.echo(
                f"{verdict}: largest command difference {result.max_diff:.3g} over {plural(result.steps, 'step')} "
                f"(tolerance {tolerance:g})"
            )
            if result.ambiguous:
                typer.echo(
                    f"{result.ambiguous} of {result.steps} steps ambiguous: a reference raced the odometry to the "
                    "controller, and the orders it could have come in give commands within and over the tolerance "
                    "(the recording cannot say which the controller took); each was judged by one within it, "
                    "the recorded order if it was"
                )
        if not result.passed:
            if result.steps == 0:
                typer.echo("Error: no control step could be checked (no command with its odometry and reference)",
                           err=True)  # fmt: skip
            raise typer.Exit(1)


def _md_cell(text: str) -> str:
    """``text`` as one cell of a GFM table: a pipe in it (the headings max|a|, ...) would end the cell."""
    return text.replace("|", "\\|")


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(_md_cell(c) for c in cells) + " |"


def _markdown(rows: list[tuple[str, TrackingMetrics | None]]) -> str:
    """The metrics as a GFM table, a row per robot; a robot with no complete control step has 0 steps."""
    lines = [
        _md_row(["robot", *(METRIC_LABELS[k] for k in METRIC_KEYS)]),
        "|" + "|".join(["---"] + ["---:"] * len(METRIC_KEYS)) + "|",
    ]
    for rid, metrics in rows:
        if metrics is None:
            lines.append(_md_row([rid, *(["-"] * (len(METRIC_KEYS) - 1)), "0"]))
            continue
        lines.append(_md_row([rid, *(metric_cell(k, metrics[k], digits=4) for k in METRIC_KEYS)]))  # type: ignore[literal-required]
    return "\n".join(lines) + "\n"


def _chosen_robots(fleet: FleetConfig, robots: str | None) -> list[RobotSpec]:
    """The robots ``--robots`` names (every one without it), in the fleet's order."""
    if robots is None:
        return list(fleet.robots)
    wanted = {r.strip() for r in robots.split(",") if r.strip()}
    if not wanted:
        raise fail(f"--robots takes comma-separated robot ids of fleet {fleet.name!r}, got {robots!r}")
    unknown = sorted(wanted - {r.id for r in fleet.robots})
    if unknown:
        raise fail(f"not in fleet {fleet.name!r}: {', '.join(unknown)}")
    return [r for r in fleet.robots if r.id in wanted]


def _report_runs(log: McapLog, fleet: FleetConfig, chosen: list[RobotSpec]) -> list[tuple[str, RunColumns | None]]:
    """Each chosen robot's run rebuilt from the recording (None: it has no message)."""
    streams = read_columns(log)  # columns, not a message object per item: a report reads every message
    origin = time_origin_of(streams, log.clock, epoch=log.epoch, dt=fleet.controller.dt)
    timeout = fleet.services.reference_timeout
    clock = log.recorded_clock  # the run's, from its metadata (None: a recording without it, told by its stamps)
    runs: list[tuple[str, RunColumns | None]] = []
    for spec in chosen:
        robot = streams.get(spec.id)
        run = None if robot is None else run_of(robot, origin=origin, reference_timeout=timeout, clock=clock)
        runs.append((spec.id, run))
    return runs


@app.command()
def report(
    file: FileArgument,
    out: Annotated[Path, typer.Option("--out", "-o", metavar="DIR", help="Folder to write the figures and tables to.")],
    robots: Annotated[
        str | None,
        typer.Option(
            metavar="IDS",
            help="Only these robots (comma-separated ids): their figures, paths, table and metrics files.",
        ),
    ] = None,
    table: TableOption = TableChoice.auto,
) -> None:
    """Per robot a PNG of the paper's four panels; the fleet's paths; the metrics as Markdown and JSON.

    The metrics are those of `zentrack simulate --json`, computed from the
    recorded messages exactly as `zentrack fleet launch --json-out` computes them.
    """
    from .figures import plot_fleet_paths, plot_tracking  # matplotlib only when drawing

    with clear_errors(), McapLog(file) as log:
        fleet = log.fleet()
        chosen = _chosen_robots(fleet, robots)
        out.mkdir(parents=True, exist_ok=True)
        by_robot = fleet.robot_controllers()  # each robot's bounds and parameters, its overrides included
        paths = {spec.id: spec.path for spec in chosen}
        rows: list[tuple[str, TrackingMetrics | None]] = []
        drawn: list[tuple[str, RunColumns]] = []
        for rid, columns in _report_runs(log, fleet, chosen):
            metrics = run_metrics(columns) if columns is not None else None
            rows.append((rid, metrics))
            if columns is None or metrics is None:
                continue
            drawn.append((rid, columns))
            params = by_robot[rid]
            plot_tracking(
                columns, a_max=params.a_max, beta_max=params.beta_max, out=out / f"{rid}.png",
                title=f"{fleet.name}/{rid} ({paths[rid]}), A = {params.A:g}, c_e = {params.c_e:g}, "
                f"dt = {params.dt:g} s ({log.clock})",
            )  # fmt: skip
        written = [plural(len(drawn), "robot figure")]
        if drawn:
            title = fleet_title(fleet.name, shown=len(drawn), robots=len(fleet.robots))
            plot_fleet_paths(drawn, title=f"{title} ({log.clock})", out=out / "fleet.png")
            written.append("fleet.png")
        separations = _separations(drawn, fleet.controller.dt)
        traffic = _chosen_traffic(recorded_traffic(log, dt=fleet.controller.dt), {rid for rid, _ in rows})
        _write_metrics(out, file, fleet, log.clock, rows, separations, traffic)
        shown = [(rid, m) for rid, m in rows if m is not None]
        print_fleet_metrics(shown, title=f"{fleet_title(fleet.name, shown=len(shown), robots=len(fleet.robots))}, "
                            f"from {file.name}", table=table.value)  # fmt: skip
        shared_space_table(separations, traffic.waits)
        for line in _deadlock_lines(traffic.deadlocks):
            typer.echo(line)
        missing = [rid for rid, m in rows if m is None]
        if missing:
            typer.echo(f"No complete control step from: {', '.join(missing)}", err=True)
        typer.echo(f"wrote {', '.join(written)}, metrics.md and metrics.json to {out}")


def _chosen_traffic(traffic: RecordedTraffic, chosen: set[str]) -> RecordedTraffic:
    """The waits of the reported robots, and the deadlocks any of them is in."""
    waits = {rid: wait for rid, wait in traffic.waits.items() if rid in chosen}
    return RecordedTraffic(waits, [d for d in traffic.deadlocks if chosen.intersection(d.robots)])


def _deadlock_lines(deadlocks: list[Deadlock]) -> list[str]:
    """Each deadlock as a line: its robots, from when to when (s from the run's origin)."""
    return [
        f"deadlock: {', '.join(d.robots)} from {d.from_s:.2f} s to {d.to_s:.2f} s"
        + ("" if d.resolved else " (still held at the planner's last status)")
        for d in deadlocks
    ]


def _separations(runs: list[tuple[str, RunColumns]], dt: float) -> dict[str, float]:
    """Each reported robot's closest approach to another reported robot, compared step by step (a run's
    time is its steps' times from the run's origin), where within 10 m (``core.separation``)."""
    steps = [np.rint(columns["t"] / dt).astype(np.int64) for _, columns in runs]
    closest = closest_approaches(steps, [columns["x"] for _, columns in runs], [columns["y"] for _, columns in runs])
    return {rid: float(gap) for (rid, _), gap in zip(runs, closest.tolist(), strict=True) if np.isfinite(gap)}


def _write_metrics(
    out: Path, file: Path, fleet: FleetConfig, clock: str, rows: list[tuple[str, TrackingMetrics | None]],
    separations: dict[str, float] | None = None, traffic: RecordedTraffic | None = None,
) -> None:  # fmt: skip
    """metrics.json and metrics.md of the reported robots (with each one's ``min_separation_m`` when it
    came within 10 m of another, its ``traffic_wait_s`` when shared space slowed it), and the deadlocks."""
    closest = separations or {}
    traffic = traffic or RecordedTraffic({}, [])
    waits = traffic.waits
    summary = {
        "file": str(file),
        "fleet": fleet.name,
        "clock": clock,
        "robots": {
            rid: {
                **(m if m is not None else {"steps": 0, "status": "no complete control step received"}),
                **({"min_separation_m": closest[rid]} if rid in closest else {}),
                **({"traffic_wait_s": waits[rid]} if rid in waits else {}),
            }
            for rid, m in rows
        },
        "deadlocks": [d.as_json() for d in traffic.deadlocks],
    }
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    title = fleet_title(fleet.name, shown=len(rows), robots=len(fleet.robots))
    (out / "metrics.md").write_text(
        f"# {title} ({clock})\n\nFrom `{file.name}`; metric definitions as `zentrack simulate --json`; "
        f"{NOT_SETTLED!r}: outside 5 cm / 0.05 rad at the last step.\n\n"
        + _markdown(rows)
        + "".join(f"\n{line}\n" for line in _deadlock_lines(traffic.deadlocks))
    )


@app.command("recover")
def recover_command(
    broken: Annotated[
        Path, typer.Argument(metavar="FILE", help="A recording cut short (e.g. its recorder was killed).")
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", metavar="FILE", help="Where to write the complete, indexed file.")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as one JSON object.")] = False,
) -> None:
    """Turn a truncated recording into a valid, indexed MCAP file; says how many messages it recovered."""
    with clear_errors():
        if out.resolve() == broken.resolve():
            raise fail("--out must be a new file, not the one being recovered")
        result = recover(broken, out)
        if json_out:
            typer.echo(json.dumps(msgspec.to_builtins(result)))
            return
        if result.complete:
            tail = "the file was complete"
        elif result.dropped_bytes == 0:
            tail = "it ended after its last complete record, without a summary"
        else:
            tail = f"dropped the last {plural(result.dropped_bytes, 'byte')} ({result.stopped_by})"
        typer.echo(
            f"recovered {plural(result.messages, 'message')} on {plural(result.channels, 'channel')} from "
            f"{plural(result.chunks, 'chunk')} "
            f"into {out}; {tail}"
        )
