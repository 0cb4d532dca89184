"""Cost of the robot models per step at 1,000 robots, against the models off, measured in the same run.

    python bench/bench_robot_models.py [--robots 1000] [--steps 200] [--repeats 5]

Three cases, each with the model off (the plain ``robot_step``), with every field of the model set
(lag, latency, odometry latency, jitter, position and heading noise, drift, a random slip, the wheel
limit; ``core.robot_effects``) and with issue 25's base (lag 0.2 s, latency 0.04 s, 1 cm and 0.01 rad
of noise), on the project's generated mixed fleet:

* ``robot step``: the robot model alone, what the robot-sim computes per period (``command``, ``move``,
  ``observe``, or ``robot_step``) under a fixed command;
* ``robot-sim period``: ``RobotSimLogic.advance`` and the period's columnar odometry, lockstep;
* ``closed loop``: one ``ClosedLoop.step`` of ``zentrack simulate`` (the law and the robots).

CPU time (``time.process_time``) per step, the best of ``--repeats`` runs of ``--steps`` steps each (the
least disturbed run on a shared machine). Prints a table, then one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable

import msgspec
import numpy as np

from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.robot_model import RobotModel
from zentrack.services.core.laws.named import box_of, tracking_law
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.robot_effects import RobotEffects
from zentrack.services.core.robot_model import robot_step
from zentrack.services.core.simulation import ClosedLoop, initial_state
from zentrack.services.robot_sim.logic import RobotSimLogic
from zentrack.services.runtime.counters import Counters

EVERY_FIELD = RobotModel(
    lag=0.2, latency=0.04, odometry_latency=0.02, jitter=0.03, position_noise=0.01, heading_noise=0.01,
    drift=0.002, slip=(0.0, 0.05), wheel_base=0.5, wheel_radius=0.1, max_wheel_speed=12.0, seed=7,
)  # fmt: skip
"""The model of the lockstep test (tests/test_fleet_lockstep.py): every effect on."""
MODELS = {
    "every field": EVERY_FIELD,
    "lag+latency+noise": RobotModel(lag=0.2, latency=0.04, position_noise=0.01, heading_noise=0.01),
}
"""The models timed against the model off: every field, and the base of issue 25's targets (no jitter)."""


def best_per_step(make_step: Callable[[], Callable[[int], object]], steps: int, repeats: int) -> float:
    """The least CPU time of one step over ``repeats`` runs of ``steps`` steps, each run from a fresh start."""
    best = float("inf")
    for _ in range(repeats):
        step = make_step()
        step(0)  # the first step allocates what the others reuse
        start = time.process_time()
        for k in range(1, steps + 1):
            step(k)
        best = min(best, (time.process_time() - start) / steps)
    return best


def robot_step_case(robots: int, model: RobotModel | None) -> Callable[[], Callable[[int], object]]:
    fleet = generated_fleet(robots=robots, path="mixed")
    ids = [r.id for r in fleet.robots]
    limits, dt = fleet.robot_limits, fleet.controller.dt
    a, beta = np.full(robots, 0.1), np.full(robots, -0.2)

    def make() -> Callable[[int], object]:
        state = initial_state(fleet.robots)
        effects = None if model is None else RobotEffects.of([model] * robots, ids, dt)
        if effects is None:

            def plain(k: int) -> object:
                nonlocal state
                state = robot_step(state, a, beta, limits, dt)
                return state

            return plain
        memory = effects.start(state)
        sent = np.zeros(robots, dtype=np.int64)

        def modelled(k: int) -> object:
            nonlocal state
            sent[:] = k
            executed_a, executed_beta = effects.command(memory, k, a, beta, sent)
            state = effects.move(memory, k, state, executed_a, executed_beta, limits)
            return effects.observe(memory, k + 1, state)

        return modelled

    return make


def robot_sim_case(robots: int, model: RobotModel | None) -> Callable[[], Callable[[int], object]]:
    fleet = generated_fleet(robots=robots, path="mixed")
    if model is not None:
        fleet = msgspec.structs.replace(fleet, model=model)

    def make() -> Callable[[int], object]:
        logic = RobotSimLogic(fleet, clock="lockstep", counters=Counters(), epoch=0.0)

        def period(k: int) -> object:
            # The commands of step k straight into the command columns (the inbox's part is not the model's).
            logic.command_seq[:] = logic.k
            logic.command_a[:], logic.command_beta[:] = 0.1, -0.2
            logic.advance(0.0)
            return logic.odometry_columns(0.0, "robot-sim")

        return period

    return make


def closed_loop_case(robots: int, model: RobotModel | None) -> Callable[[], Callable[[int], object]]:
    fleet = generated_fleet(robots=robots, path="mixed")
    params = fleet.controller

    def make() -> Callable[[int], object]:
        effects = None if model is None else RobotEffects.of([model] * robots, [r.id for r in fleet.robots], params.dt)
        loop = ClosedLoop(
            RobotPaths(fleet.robots, params), initial_state(fleet.robots), tracking_law(params), box_of(params),
            fleet.robot_limits, params.dt, effects=effects,
        )  # fmt: skip
        return lambda k: loop.step(k, 10**6)

    return make


CASES = {"robot step": robot_step_case, "robot-sim period": robot_sim_case, "closed loop": closed_loop_case}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--robots", type=int, default=1000, help="robots of the generated mixed fleet")
    parser.add_argument("--steps", type=int, default=200, help="steps of one timed run")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per case (the best is reported)")
    args = parser.parse_args(argv)
    results: dict[str, dict[str, float]] = {}
    print(f"{args.robots} robots, CPU time per step (best of {args.repeats} runs of {args.steps} steps)")
    print(f"{'case':<18} {'off (us)':>9}" + "".join(f" {name + ' (us, +ns/robot)':>32}" for name in MODELS))
    for case, build in CASES.items():
        off = best_per_step(build(args.robots, None), args.steps, args.repeats)
        row = {"off_us": off * 1e6}
        line = f"{case:<18} {off * 1e6:>9.1f}"
        for name, model in MODELS.items():
            on = best_per_step(build(args.robots, model), args.steps, args.repeats)
            added_ns = (on - off) * 1e9 / args.robots
            row[f"{name}_us"], row[f"{name}_added_ns_per_robot"] = on * 1e6, added_ns
            line += f" {on * 1e6:>21.1f} ({added_ns:+7.1f})"
        results[case] = row
        print(line)
    print(
        json.dumps(
            {
                "bench": "robot_models",
                "robots": args.robots,
                "steps": args.steps,
                "repeats": args.repeats,
                "python": platform.python_version(),
                "numpy": np.__version__,
                "results": results,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
