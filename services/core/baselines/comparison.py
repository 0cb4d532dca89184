"""The comparison: every controller on every scenario set, at one box and one dt.

The Xu–Yang law runs with the given ``ControllerParams`` (its a_max, β_max and
dt are the box and the period of every controller); on the paper's sets it
runs once more with A = 5 (section 5), named ``xu-yang-A5``. Given robot
models, every law drives robots with them (the same seeded draws for each
law), and the Xu–Yang law runs once more behind its state predictor set to
the robots' model (``xu-yang-predicted``, ``laws.predictor``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import msgspec

from ....schemas.config import ControllerParams, Predictor
from ....schemas.robot_model import RobotModel
from ..laws import gains
from ..laws.backstepping import backstepping_law
from ..laws.kanayama import kanayama_law
from ..laws.law import AccelBox, TrackingLaw
from ..laws.predictor import Predicted, PredictorSettings
from ..laws.pure_pursuit import pure_pursuit_law
from ..laws.xu_yang import XuYang
from ..paths import RobotPaths
from ..robot_effects import RobotEffects
from ..simulation import initial_state, step_count
from .results import Run, run_law
from .scenarios import ScenarioSet
from .summary import ComparisonRow, summarise

CONTROLLERS = ("xu-yang", "kanayama", "pure-pursuit", "backstepping")


def controllers(params: ControllerParams) -> list[TrackingLaw]:
    """The four controllers, the baselines with their tuned gains (``gains.py``)."""
    return [
        XuYang(params),
        kanayama_law(gains.KANAYAMA),
        pure_pursuit_law(gains.PURE_PURSUIT),
        backstepping_law(gains.BACKSTEPPING),
    ]


class SetRun(NamedTuple):
    scenario: ScenarioSet
    controller: str
    run: Run


def compare(
    sets: Sequence[ScenarioSet],
    params: ControllerParams,
    *,
    duration: float,
    hold_s: float,
    record: Callable[[ScenarioSet], bool] = lambda s: False,
    progress: Callable[[int], None] | None = None,
    model: RobotModel | None = None,
) -> tuple[list[ComparisonRow], list[SetRun]]:
    """The rows of every (controller, set), and the runs behind them; ``model`` is every robot's, over
    a fleet set's own ``[model]`` and ``[robots.model]`` (``ScenarioSet.models``)."""
    box = AccelBox(params.a_max, params.beta_max)
    steps = step_count(duration, params.dt)
    rows: list[ComparisonRow] = []
    runs: list[SetRun] = []
    for scenario in sets:
        models = [model if own is None else own.over(model) for own in scenario.robot_models()]
        effects = RobotEffects.of(models, [s.id for s in scenario.specs], params.dt)
        laws = controllers(params)
        if scenario.name.startswith("paper-"):
            laws.insert(1, XuYang(msgspec.structs.replace(params, A=5.0), name="xu-yang-A5"))
        if effects is not None and model is not None:
            laws.insert(1, predicted_law(params, model))
        paths = RobotPaths(scenario.specs, params)  # lines, circles and routes alike
        start = initial_state(scenario.specs)
        for law in laws:
            run = run_law(
                law, paths, start, box, dt=params.dt, steps=steps, record=record(scenario), progress=progress,
                effects=effects,
            )  # fmt: skip
            rows.append(summarise(law.name, scenario.name, run.results, hold_s=hold_s))
            runs.append(SetRun(scenario, law.name, run))
    return rows, runs


def predicted_law(params: ControllerParams, model: RobotModel) -> TrackingLaw:
    """The Xu–Yang law behind its predictor, told the base's lag and mean delays (``model``'s: a jitter
    adds half of itself on average to each latency)."""
    half_jitter = 0.5 * (model.jitter or 0.0)
    predictor = Predictor(
        enabled=True,
        lag=model.lag or 0.0,
        latency=(model.latency or 0.0) + half_jitter,
        odometry_latency=(model.odometry_latency or 0.0) + half_jitter,
    )
    return Predicted(XuYang(params), PredictorSettings.of(predictor, params.dt))


def total_steps(
    sets: Sequence[ScenarioSet], params: ControllerParams, duration: float, *, modelled: bool = False
) -> int:
    """Control steps ``compare`` runs (for a progress bar); ``modelled``: with robot models."""
    steps = step_count(duration, params.dt)
    return sum(steps * (len(CONTROLLERS) + s.name.startswith("paper-") + modelled) for s in sets)
