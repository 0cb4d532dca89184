"""The gain search of the baselines: seeded random search on training scenarios.

Each baseline's gains are drawn log-uniformly (``SEARCH_SPACES``) from
``numpy.random.default_rng(TUNING_SEED)``; all candidates run at once, as one
batch of M × N robots with per-robot gains (the laws broadcast their gains),
on ``scenarios.training_set`` (seed ``TRAINING_SEED``, never an evaluation
seed). The cost, smaller is better, is lexicographic:

1. the number of training robots that do *not* converge (``summary.converged``);
2. the median settle time over the training robots, a robot that has not
   settled counted at the run's end (``summary.settle_or_end``: the cost
   still orders candidates that all leave a robot unsettled);
3. the mean settle time, counted the same way (a tie-break).

The winners are stored in ``gains.py``; ``zentrack compare --tune`` reruns the
search and prints them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..laws.backstepping import BacksteppingGains, backstepping_law
from ..laws.kanayama import KanayamaGains, kanayama_law
from ..laws.law import AccelBox, TrackingLaw
from ..laws.pure_pursuit import PurePursuitGains, pure_pursuit_law
from ..paths import RobotPaths
from ..robot_model import RobotState
from ..simulation import ClosedLoop, initial_state, step_count
from .results import run_law
from .scenarios import ScenarioSet
from .summary import converged, settle_or_end

TUNING_SEED = 7

SEARCH_SPACES: dict[str, dict[str, tuple[float, float]]] = {
    "kanayama": {"k_x": (0.1, 10.0), "k_y": (0.05, 20.0), "k_theta": (0.1, 10.0)},
    "backstepping": {"k_1": (0.1, 10.0), "k_2": (0.05, 20.0), "k_3": (0.1, 10.0), "k_4": (0.5, 20.0)},
    "pure-pursuit": {
        "lookahead_time": (0.3, 5.0),
        "min_lookahead": (0.2, 3.0),
        "max_lookahead": (0.5, 6.0),
        "k_lag": (0.05, 2.0),
        "rotate_min_angle": (0.4, 3.2),
    },
}
"""(low, high) of each gain, drawn log-uniformly; a rotate_min_angle above π never rotates in place."""

SEARCH_CHOICES: dict[str, dict[str, tuple[bool, ...]]] = {"pure-pursuit": {"scale_velocities": (False, True)}}
"""Options drawn uniformly from their values."""

_LAWS: dict[str, Callable[[dict[str, np.ndarray]], TrackingLaw]] = {
    "kanayama": lambda g: kanayama_law(KanayamaGains(**g)),
    "backstepping": lambda g: backstepping_law(BacksteppingGains(**g)),
    "pure-pursuit": lambda g: pure_pursuit_law(PurePursuitGains(**g)),  # type: ignore[arg-type]  # arrays broadcast as floats
}


class Candidate(NamedTuple):
    gains: dict[str, float | bool]
    not_converged: int
    settle_median_s: float
    settle_mean_s: float


def tune(
    baseline: str,
    training: ScenarioSet,
    box: AccelBox,
    *,
    dt: float,
    duration: float,
    hold_s: float,
    candidates: int,
    progress: Callable[[int], None] | None = None,
) -> list[Candidate]:
    """Every candidate's cost on ``training``, best first."""
    if candidates < 1:
        raise ValueError(f"the gain search needs at least 1 candidate, got {candidates}")
    space = SEARCH_SPACES[baseline]
    rng = np.random.default_rng(TUNING_SEED)
    drawn = {name: np.exp(rng.uniform(np.log(low), np.log(high), candidates)) for name, (low, high) in space.items()}
    choices = {
        name: rng.choice(np.array(values), candidates) for name, values in SEARCH_CHOICES.get(baseline, {}).items()
    }
    if "max_lookahead" in drawn:  # Nav2 needs min ≤ max
        drawn["max_lookahead"] = np.maximum(drawn["max_lookahead"], drawn["min_lookahead"])
    n = len(training.specs)
    paths = RobotPaths(training.specs * candidates)  # lines and circles: no ramps to parameterise
    start = RobotState(*(np.tile(c, candidates) for c in initial_state(training.specs)))
    order = ClosedLoop.order_of(paths)  # the law's gains in the loop's order of the robots
    law = _LAWS[baseline]({name: np.repeat(values, n)[order] for name, values in (drawn | choices).items()})
    run = run_law(law, paths, start, box, dt=dt, steps=step_count(duration, dt), progress=progress)
    settle = settle_or_end(run.results).reshape(candidates, n)
    missed = (~converged(run.results, hold_s)).reshape(candidates, n).sum(axis=1)
    ranked = [
        Candidate(
            {name: float(values[j]) for name, values in drawn.items()}
            | {name: bool(values[j]) for name, values in choices.items()},
            int(missed[j]),
            float(np.median(settle[j])),
            float(np.mean(settle[j])),
        )
        for j in range(candidates)
    ]
    ranked.sort(key=lambda c: (c.not_converged, c.settle_median_s, c.settle_mean_s))
    return ranked
