"""The metrics as a user reads them: ``log report``'s table and files, the launcher's and ``simulate``'s tables.

A robot still outside 5 cm / 0.05 rad at the end of its run reads "not settled" (null and ``"settled":
false`` in JSON), never a number; a settle time from Unix-time stamps reads 3.58, not 3.5799999237060547;
metrics.md is a GFM table; ``--robots`` limits the table and the files too; titles count the rows they head
and say "1 robot". The recording is written in-process by the recorder's own write path, the commands
run through typer's CliRunner: nothing here starts a process.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from log_helpers import Item, wire_items
from markdown_it import MarkdownIt  # rich's Markdown parser, installed with it
from typer.testing import CliRunner, Result

from zentrack.cli.fleet import _summary, print_run_metrics
from zentrack.cli.main import app
from zentrack.cli.tables import fleet_title, plural
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.services.core.metrics import TrackingMetrics
from zentrack.services.fleet.launcher import RunResult
from zentrack.services.fleet.verdict import Thresholds, Verdict
from zentrack.services.recorder.logic import FleetRecording

DT = 0.02
STEPS = 250  # 5 s
EPOCH = 1_754_000_000.123
LANDED = 179  # r0's last step outside the band: 3.58 s
ENV = {"COLUMNS": "200", "NO_COLOR": "1"}


def _error(rid: str, k: int) -> float:
    """r0 lands at step LANDED + 1, r1 stays 30 cm off; r2 sends nothing."""
    return (1.0 if k <= LANDED else 0.0) if rid == "r0" else 0.3


def _step(fleet: FleetConfig, k: int) -> dict[str, list[object]]:
    stamp, t = EPOCH + k * DT, k * DT
    talking = [r for r in fleet.robots if r.id != "r2"]
    return {
        "reference": [ReferencePosture(robot_id=r.id, seq=k, stamp=stamp, x=t, y=r.y0, theta=0.0, v=1.0, omega=0.0)
                      for r in talking],
        "odom": [Odometry(robot_id=r.id, seq=k, stamp=stamp, x=t, y=r.y0 + _error(r.id, k), theta=0.0, v=1.0,
                          omega=0.0) for r in talking],
        "cmd": [AccelerationCommand(robot_id=r.id, seq=k, stamp=stamp, linear_accel=0.0, angular_accel=0.0)
                for r in talking],
    }  # fmt: skip


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real-time run of a fleet called "fleet" (r0 settles at 3.58 s, r1 never, r2 silent), as recorded."""
    fleet = generated_fleet(robots=3, path="line", name="fleet")
    items: list[Item] = []
    for k in range(STEPS):
        at = int((EPOCH + k * DT) * 1e9)
        for j, (kind, messages) in enumerate(_step(fleet, k).items()):
            items += wire_items(fleet.name, kind, messages, at + 1_000_000 * (j + 1), batched=False)  # type: ignore[arg-type]
    path = tmp_path_factory.mktemp("recording") / "run.mcap"
    with path.open("wb") as handle:
        writer = FleetRecording(handle, fleet, clock="real-time", epoch=EPOCH)
        writer.write(items)
        writer.finish()
    return path


def _report(recording: Path, out: Path, *args: str) -> Result:
    result = CliRunner().invoke(app, ["log", "report", str(recording), "--out", str(out), *args], env=ENV)
    assert result.exit_code == 0, result.output
    return result


def _row(output: str, robot: str) -> str:
    return next(line for line in output.splitlines() if line.startswith(f"│ {robot} "))


def _gfm_tables(markdown: str) -> list[list[int]]:
    """Each GFM table of ``markdown`` as its rows' cell counts, the header's first."""
    tables: list[list[int]] = []
    for token in MarkdownIt("commonmark").enable("table").parse(markdown):
        if token.type == "table_open":
            tables.append([])
        elif token.type == "tr_open":
            tables[-1].append(0)
        elif token.type in ("th_open", "td_open"):
            tables[-1][-1] += 1
    return tables


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
def test_log_report_says_not_settled_and_rounds_the_settle_time(recording: Path, tmp_path: Path) -> None:
    result = _report(recording, tmp_path)
    assert "3.58" in _row(result.stdout, "r0") and "not settled" not in _row(result.stdout, "r0")
    assert "not settled" in _row(result.stdout, "r1")
    robots = json.loads((tmp_path / "metrics.json").read_text())["robots"]
    assert (robots["r0"]["settle_time_s"], robots["r0"]["settled"]) == (3.58, True)
    assert (robots["r1"]["settle_time_s"], robots["r1"]["settled"]) == (None, False)
    assert robots["r2"]["steps"] == 0
    assert '"settle_time_s": 3.58,' in (tmp_path / "metrics.json").read_text()  # not 3.5799999237060547
    assert "| r1 | not settled |" in (tmp_path / "metrics.md").read_text()


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
def test_log_report_metrics_md_is_a_gfm_table(recording: Path, tmp_path: Path) -> None:
    """The headings max|a|, max|β|, max|ω| have their pipes escaped: one cell each, every row as wide."""
    _report(recording, tmp_path)
    markdown = (tmp_path / "metrics.md").read_text()
    (table,) = _gfm_tables(markdown)
    assert table == [9] * 4  # the header, then r0, r1, r2: robot and the eight metrics
    assert r"max\|a\|" in markdown


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
def test_log_report_titles_count_what_they_show(recording: Path, tmp_path: Path) -> None:
    result = _report(recording, tmp_path)
    assert "fleet 'fleet': 2 of 3 robots, from run.mcap" in result.stdout  # r2 has no row
    assert "No complete control step from: r2" in result.stderr
    assert "wrote 2 robot figures, fleet.png, metrics.md and metrics.json" in result.stdout
    assert (tmp_path / "metrics.md").read_text().startswith("# fleet 'fleet': 3 robots (real-time)\n")


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
def test_log_report_robots_limits_the_table_and_the_files(recording: Path, tmp_path: Path) -> None:
    result = _report(recording, tmp_path, "--robots", "r0, r2")
    assert "│ r0 " in result.stdout and "│ r1 " not in result.stdout
    assert "fleet 'fleet': 1 of 3 robots" in result.stdout
    assert "wrote 1 robot figure, fleet.png" in result.stdout
    assert set(json.loads((tmp_path / "metrics.json").read_text())["robots"]) == {"r0", "r2"}
    markdown = (tmp_path / "metrics.md").read_text()
    assert "| r0 |" in markdown and "| r2 |" in markdown and "| r1 |" not in markdown
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["fleet.png", "r0.png"]


@pytest.mark.parametrize(("robots", "message"), [("", "--robots takes"), (" , ", "--robots takes"), ("r9", "r9")])
def test_log_report_bad_robots_is_a_clear_error(recording: Path, tmp_path: Path, robots: str, message: str) -> None:
    result = CliRunner().invoke(app, ["log", "report", str(recording), "-o", str(tmp_path), "--robots", robots])
    assert result.exit_code == 2 and message in result.output, result.output


def test_log_info_counts_in_words(recording: Path) -> None:
    result = CliRunner().invoke(app, ["log", "info", str(recording)], env=ENV)
    assert result.exit_code == 0, result.output
    assert "fleet 'fleet' (real-time), 2 robots, 4.98 s, 1807 messages in 1 chunk," in result.stdout  # r2 silent


def test_plural_and_fleet_title() -> None:
    assert (plural(0, "robot"), plural(1, "robot"), plural(2, "robot")) == ("0 robots", "1 robot", "2 robots")
    assert plural(1, "candidate") == "1 candidate" and plural(3, "index", "indices") == "3 indices"
    assert fleet_title("fleet", shown=10, robots=10) == "fleet 'fleet': 10 robots"
    assert fleet_title("demo", shown=1, robots=1) == "fleet 'demo': 1 robot"
    assert fleet_title("demo", shown=3, robots=4) == "fleet 'demo': 3 of 4 robots"


def _metrics(settle: float | None) -> TrackingMetrics:
    return TrackingMetrics(
        settle_time_s=settle, settled=settle is not None, final_position_error_m=0.01 if settle else 13.6,
        final_heading_error_rad=0.0, max_abs_linear_accel=0.3, max_abs_angular_accel=1.2,
        max_abs_angular_velocity=1.0, rms_position_error_m=0.5, steps=500,
    )  # fmt: skip


def test_the_launchers_table_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``fleet launch``'s end, on a run's result: an unsettled robot, and one with no complete step."""
    fleet = generated_fleet(robots=4, path="mixed", name="fleet")
    result = RunResult(
        metrics={"r0": _metrics(3.58), "r1": _metrics(None), "r2": _metrics(0.0), "r3": None},
        exit_codes={}, failures=[], interrupted=False, events=[], warnings=[], message_counts={}, rejected={},
        log_dir=tmp_path, simulated_time=10.0, stepping_wall_s=10.0,
    )  # fmt: skip
    rows = print_run_metrics(fleet, result, "lockstep")
    printed = capsys.readouterr()
    assert [rid for rid, _ in rows] == ["r0", "r1", "r2"]
    assert "fleet 'fleet': 3 of 4 robots, lockstep" in printed.out
    assert "not settled" in _row(printed.out, "r1") and "3.58" in _row(printed.out, "r0")
    assert "No complete control step from: r3" in printed.err
    robots = json.loads(json.dumps(_summary(fleet, result, "lockstep", Verdict([], {}, Thresholds()))))["robots"]
    assert (robots["r1"]["settle_time_s"], robots["r1"]["settled"]) == (None, False)
    assert (robots["r2"]["settle_time_s"], robots["r2"]["settled"]) == (0.0, True)


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
def test_simulate_says_not_settled_in_its_table_and_json() -> None:
    """The paper's line lands at 3.58 s: after 2 s it has not."""
    runner = CliRunner()
    short = runner.invoke(app, ["simulate", "--duration", "2"], env=ENV)
    assert short.exit_code == 0 and "not settled" in _row(short.stdout, "line"), short.output
    metrics = json.loads(runner.invoke(app, ["simulate", "--duration", "2", "--json"], env=ENV).stdout)
    assert (metrics["settle_time_s"], metrics["settled"]) == (None, False)
    metrics = json.loads(runner.invoke(app, ["simulate", "--duration", "6", "--json"], env=ENV).stdout)
    assert (metrics["settle_time_s"], metrics["settled"]) == (3.58, True)
    sweep = runner.invoke(app, ["simulate", "--scenario", "sensitivity", "--duration", "3"], env=ENV)
    assert sweep.exit_code == 0 and "| not settled |" in sweep.stdout, sweep.output
