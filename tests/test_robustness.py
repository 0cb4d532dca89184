"""Issue 25, items 2-3: the laws on bases that lag, are late and noisy; the Xu–Yang law's state predictor.

The targets (docs/robustness.md), with lag = 0.2 s, latency = 0.04 s,
position_noise = 0.01 m, heading_noise = 0.01 rad, on the paper's line and
circle and on 200 random initial errors: every robot converges, the rms
position error after settling is ≤ 3 cm, the heading error's peak-to-peak over
the last 10 s is ≤ 0.03 rad, and no command leaves the box. Every error is of
the robot's *true* pose (the odometry the law is given carries the noise).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import msgspec
import numpy as np
import pytest
from fleet_helpers import robot_table, run_cli, write_fleet
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.config import ControllerParams, Predictor, RobotLimits, RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import decode_fleet, load_fleet
from zentrack.schemas.robot_model import RobotModel
from zentrack.services.core.baselines.comparison import predicted_law
from zentrack.services.core.baselines.results import RobotResults, run_law
from zentrack.services.core.baselines.scenarios import paper_sets, random_set
from zentrack.services.core.baselines.summary import converged
from zentrack.services.core.laws.law import AccelBox, LawInputs, LawOutput, Memory, TrackingLaw
from zentrack.services.core.laws.named import tracking_law
from zentrack.services.core.laws.predictor import Predicted
from zentrack.services.core.laws.xu_yang import XuYang
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.robot_effects import RobotEffects
from zentrack.services.core.simulation import ClosedLoop, initial_state, simulate_trace, step_count

PARAMS = ControllerParams()
BOX = AccelBox(PARAMS.a_max, PARAMS.beta_max)
BASE = RobotModel(lag=0.2, latency=0.04, position_noise=0.01, heading_noise=0.01)
PAPER = tuple(spec for scenario in paper_sets() for spec in scenario.specs)
TARGET_RMS_M, TARGET_PEAK_TO_PEAK_RAD = 0.03, 0.03


def run(law: TrackingLaw, specs: tuple[RobotSpec, ...], model: RobotModel, seconds: float) -> RobotResults:
    effects = RobotEffects.of([model] * len(specs), [s.id for s in specs], PARAMS.dt)
    steps = step_count(seconds, PARAMS.dt)
    paths, start = RobotPaths(specs, PARAMS), initial_state(specs)
    return run_law(law, paths, start, BOX, dt=PARAMS.dt, steps=steps, effects=effects).results


def assert_targets(results: RobotResults, *, hold_s: float) -> None:
    assert converged(results, hold_s).all()
    assert results.rms_position_error_m.max() <= TARGET_RMS_M
    assert results.heading_peak_to_peak_rad.max() <= TARGET_PEAK_TO_PEAK_RAD
    assert results.box_exceeded_steps.sum() == 0


def test_the_predictor_is_off_by_default_and_the_law_is_the_papers() -> None:
    assert PARAMS.predictor == Predictor() and not PARAMS.predictor.enabled
    assert tracking_law(PARAMS) == XuYang(PARAMS)
    on = msgspec.structs.replace(PARAMS, predictor=Predictor(enabled=True, lag=0.2, latency=0.04))
    law = tracking_law(on)
    assert isinstance(law, Predicted)
    assert (law.settings.lag, law.settings.command_periods, law.settings.odometry_periods) == (0.2, 2, 0)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("lagg = 0.2", "lagg"),
        ("lag = -0.1", "controller.predictor.lag must be >= 0"),
        ("latency = inf", "controller.predictor.latency must be finite"),
        ("gain = 0.0", r"controller.predictor.gain must be in \(0, 1\]"),
        ("gain = 1.5", r"controller.predictor.gain must be in \(0, 1\]"),
        ('lag = 0.1\nenabled = "yes"', "enabled"),
    ],
)
def test_the_predictor_table_is_decoded_strictly_with_its_line(table: str, message: str) -> None:
    text = f'name = "f"\n[controller.predictor]\n{table}\n[[robots]]\nid = "r1"\n'
    with pytest.raises(ConfigError, match=message) as error:
        decode_fleet(text, source="f.toml")
    assert "f.toml:" in str(error.value)


class Spy(NamedTuple):
    """The Xu–Yang law, keeping the pose it is given at each step."""

    given: list[np.ndarray]
    name: str = "spy"

    def start(self, n: int) -> Memory:
        return XuYang(PARAMS).start(n)

    def step(self, memory: Memory, inputs: LawInputs, box: AccelBox, dt: float) -> tuple[Memory, LawOutput]:
        self.given.append(np.stack(inputs.state[:3])[:, 0])
        return XuYang(PARAMS).step(memory, inputs, box, dt)


def test_without_noise_the_prediction_is_the_robots_state_when_its_command_takes_effect() -> None:
    """Smith's prediction with an exact model: the pose the law is given at step k is the true pose at
    k + d_c (d_c = 2 periods of latency), through the lag, to rounding."""
    specs, model = PAPER[:1], RobotModel(lag=0.2, latency=0.04)
    law = predicted_law(PARAMS, model)
    assert isinstance(law, Predicted)
    spy = Spy([])
    effects = RobotEffects.of([model], [s.id for s in specs], PARAMS.dt)
    limits = RobotLimits(a_max=BOX.a_max, beta_max=BOX.beta_max)
    loop = ClosedLoop(RobotPaths(specs, PARAMS), initial_state(specs), law._replace(law=spy), BOX, limits, PARAMS.dt,
                      effects=effects)  # fmt: skip
    truth = [np.stack(loop.step(k, 200).true_state[:3])[:, 0] for k in range(200)]
    np.testing.assert_allclose(np.array(spy.given[:-2]), np.array(truth[2:]), atol=1e-9)


@pytest.mark.system  # 20 s of the two paper cases, twice: a few seconds
def test_reduced_targets_on_the_paper_cases() -> None:
    """The paper's law limit-cycles under the base; behind its predictor it meets the targets."""
    paper = run(XuYang(PARAMS), PAPER, BASE, 20.0)
    assert paper.heading_peak_to_peak_rad.min() > 0.2
    assert_targets(run(predicted_law(PARAMS, BASE), PAPER, BASE, 20.0), hold_s=5.0)


@pytest.mark.system  # 40 s of the paper's cases and 60 s of 200 random robots: about 10 s
def test_the_targets_on_the_paper_cases_and_200_random_initial_errors() -> None:
    law = predicted_law(PARAMS, BASE)
    assert_targets(run(law, PAPER, BASE, 40.0), hold_s=5.0)
    assert_targets(run(law, random_set("random", 200, 2026, tight=False).specs, BASE, 60.0), hold_s=5.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--model", "lagg=0.2"], "unknown field 'lagg'"),
        (["--model", "lag=-1"], "model.lag must be >= 0"),
        (["--model", "lag"], "is not FIELD=VALUE"),
        (["--model", "latency=0.6"], "command_timeout"),
        (["--sweep", "lag=0:0.4"], "not FIELD=START:STOP:STEP"),
        (["--sweep", "seed=0:4:1"], "not a numeric model field"),
        (["--sweep", "lag=0.4:0:0.1"], "START <= STOP and STEP > 0"),
        (["--sweep", "lag=0:0.4:0"], "START <= STOP and STEP > 0"),
        (["--sweep", "lag=a:b:c"], "must be numbers"),
        (["--sweep", "lag=0:1000:1"], "at most 100"),
        (["--sweep", "latency=0:1:0.5"], "--sweep latency=0.5"),
        (["--sweep", "slip=0:1:0.5"], "model.slip must be in [0, 1)"),
        (["--model", "lag=0.2", "--tune"], "--tune runs the ideal robot"),
    ],
)
def test_bad_model_and_sweep_exit_2_with_a_message(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["compare", "--sets", "paper", *args], env={"COLUMNS": "200"})
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split()), result.output


@pytest.mark.system  # 2 values × 6 laws × 2 paper cases, 12 s each: seconds
def test_a_sweep_gives_a_row_per_value_law_and_case_and_a_figure(tmp_path: Path) -> None:
    out, plots = tmp_path / "rows.json", tmp_path / "plots"
    result = CliRunner().invoke(
        app,
        ["compare", "--sets", "paper", "--model", "latency=0.04", "--sweep", "lag=0:0.2:0.2", "--duration", "12",
         "--hold", "1", "--json-out", str(out), "--plot-dir", str(plots)],
        env={"COLUMNS": "220", "NO_COLOR": "1"},
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "lag=0.2" in result.output and "θ p-p 10 s" in result.output
    rows = json.loads(out.read_text())
    laws = ["xu-yang", "xu-yang-predicted", "xu-yang-A5", "kanayama", "pure-pursuit", "backstepping"]
    assert len(rows) == 2 * 2 * len(laws)
    assert [r["controller"] for r in rows[: len(laws)]] == laws
    assert [(r["value"], r["model"]) for r in rows[:: 2 * len(laws)]] == [
        (0.0, {"lag": 0.0, "latency": 0.04}), (0.2, {"lag": 0.2, "latency": 0.04}),
    ]  # fmt: skip
    keys = {"rms_position_error_m", "rms_heading_error_rad", "heading_peak_to_peak_rad", "box_exceeded_steps"}
    assert all(keys <= set(r) and r["sweep"] == "lag" for r in rows)
    assert (plots / "robustness-lag.png").stat().st_size > 10_000


# -- docs/robustness.md's tables are the JSON its commands write ------------------------------------------------

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _size(value: float | None, scale: float = 1.0, unit: str = "") -> str:
    return "—" if value is None else f"{value * scale:.2g}{unit}"


def base_table(rows: list[dict[str, object]]) -> str:
    """The table of the base (lag, latency and noise together): a row per scenario and law."""
    lines = [
        "| scenario | law | converged | settle median s | rms position | rms heading | heading p-p, last 10 s "
        "| over box |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['converged']}/{r['robots']} "
            f"| {_size(r['settle_time_median_s'])} | {_size(r['rms_position_error_m'], 100, ' cm')} "  # type: ignore[arg-type]
            f"| {_size(r['rms_heading_error_rad'], 1, ' rad')} | {_size(r['heading_peak_to_peak_rad'], 1, ' rad')} "  # type: ignore[arg-type]
            f"| {r['box_exceeded_steps']} |"
        )
    return "\n".join(lines)


def sweep_tables(rows: list[dict[str, object]]) -> list[str]:
    """One table per effect: a row per value, a column per law; each cell the heading p-p over the last
    10 s and the rms position error after settling, the worse of the paper's line and circle."""
    laws = list(dict.fromkeys(str(r["controller"]) for r in rows))
    tables = []
    for effect in dict.fromkeys(r["sweep"] for r in rows):
        mine = [r for r in rows if r["sweep"] == effect]
        lines = [f"| {effect} | " + " | ".join(laws) + " |", "| ---: |" + " --- |" * len(laws)]
        for value in dict.fromkeys(r["value"] for r in mine):
            cells = []
            for law in laws:
                group = [r for r in mine if r["value"] == value and r["controller"] == law]
                peak = max(float(r["heading_peak_to_peak_rad"]) for r in group)  # type: ignore[arg-type]
                rms = [r["rms_position_error_m"] for r in group]
                text = f"{peak:.2g} rad, " + ("—" if None in rms else f"{100 * max(rms):.2g} cm")  # type: ignore[type-var]
                converged, robots = sum(int(r["converged"]) for r in group), sum(int(r["robots"]) for r in group)  # type: ignore[call-overload]
                cells.append(text if converged == robots else f"{text} ({converged}/{robots})")
            lines.append(f"| {value:g} | " + " | ".join(cells) + " |")
        tables.append("\n".join(lines))
    return tables


def test_robustness_md_tables_are_its_json() -> None:
    page = (DOCS / "robustness.md").read_text(encoding="utf-8")
    assert base_table(json.loads((DOCS / "robustness-base.json").read_text())) in page
    for table in sweep_tables(json.loads((DOCS / "robustness.json").read_text())):
        assert table in page, table.splitlines()[0]


@pytest.mark.system  # launches a lockstep fleet's service processes
@pytest.mark.timeout(90)
def test_a_lockstep_fleet_with_the_predictor_equals_simulate(tmp_path: Path) -> None:
    """The fleet's controller steps the predicted law as ``simulate`` does: the same trace to 1e-9."""
    header = (
        "[controller.predictor]\nenabled = true\nlag = 0.2\nlatency = 0.04\n"
        "[model]\nlag = 0.2\nlatency = 0.04\nposition_noise = 0.01\nheading_noise = 0.01\n"
    )
    fleet_file = write_fleet(
        tmp_path / "fleet.toml", "predicted",
        [robot_table("line-a", path="line", ex0=0.0, ey0=1.0, etheta0=0.523, v0=1.0),
         robot_table("circle-b", path="circle", y0=30.0, omega_ref=0.1, ex0=0.3, ey0=0.8, etheta0=0.2, v0=0.8)],
        header=header,
    )  # fmt: skip
    fleet = load_fleet(fleet_file)
    assert isinstance(tracking_law(fleet.controller), Predicted)
    traces = tmp_path / "traces"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", "4", "--trace-dir", str(traces),
        "--log-dir", str(tmp_path / "logs"), timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    models = fleet.robot_models()
    expected = simulate_trace(
        fleet.robots, fleet.controller, duration=4.0, limits=fleet.robot_limits,
        models=[models[r.id] for r in fleet.robots],
    )  # fmt: skip
    for i, robot in enumerate(fleet.robots):
        rows = np.loadtxt(traces / f"{robot.id}.csv", delimiter=",", skiprows=1)
        np.testing.assert_allclose(rows[:, 1], expected.x[:, i], rtol=0, atol=1e-9, err_msg=robot.id)
        np.testing.assert_allclose(rows[:, 7], expected.beta[:, i], rtol=0, atol=1e-9, err_msg=robot.id)
