"""The planner's loop under a mission load, without the network: what a goto costs a planner of 1,000 robots.

The planner's logic (``planner/logic.py``, ``planner/missions.py``) is driven
as its real-time node drives it, step after step with no session: each step
takes the missions that came since the last one (``check`` as the query
callback does, ``take`` as the loop does, the journal line and the statuses
encoded as the replier does), computes every robot's reference, and finds the
missions that came to rest. Two runs in one sitting, on the same fleet from
the same step: no missions, and an operator's ``rate`` gotos a second round
the fleet (goals within 3 m of each robot's start, as ``bench_realtime.py
--missions`` sends them). Timed by parts:

* ``take``: checking and giving the missions (the planning of each goto);
* ``step``: every robot's reference of the step;
* ``finished``: the missions that came to rest;
* ``encode``: the journal lines and mission states (JSON), as the replier writes and puts them.

    python bench/bench_mission_load.py [--robots 1000] [--steps 1500] [--rate 100] [--start-step 1500]
                                       [--clock wall|cpu]

``--clock cpu`` times the parts by the CPU time of the loop's thread instead of
the wall clock: on a shared machine, what the planner spends, not what it
waits for a core.

Prints a table (mean, p99 and max of a step's parts, ms; the planner's share
of a core at the fleet's rate) and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.missions import Goto
from zentrack.services.planner.logic import PlannerLogic

PARTS = ("take", "step", "finished", "encode")


def run(robots: int, steps: int, rate: float, start_step: int, seed: int = 7,
        clock: Callable[[], float] = time.perf_counter) -> dict[str, Any]:  # fmt: skip
    """One run: ``steps`` planner steps from ``start_step``, with ``rate`` gotos a second (0: none), timed by
    ``clock``."""
    fleet = generated_fleet(robots=robots, path="mixed")
    logic = PlannerLogic(fleet, epoch=0.0)
    missions, dt = logic.missions, logic.dt
    rng = np.random.default_rng(seed)
    encode = msgspec.json.encode
    per_step = rate * dt
    owed, sent, refused = 0.0, 0, 0
    times = {part: np.zeros(steps) for part in PARTS}
    for k in range(start_step):  # the steps before, as the real-time planner computes them (its traffic clock)
        logic.step(k, wire="columns")
    for i in range(steps):
        k = start_step + i
        t0 = clock()
        owed += per_step
        replies, entries, statuses = [], [], []
        while owed >= 1.0:
            owed -= 1.0
            spec = fleet.robots[sent % robots]
            sent += 1
            goal = Goto(x=spec.x0 + float(rng.uniform(-3, 3)), y=spec.y0 + float(rng.uniform(-3, 3)),
                        theta=float(rng.uniform(-3, 3)))  # fmt: skip
            pending, _ = missions.check(spec.id, encode(goal))
            if pending is None:
                refused += 1
                continue
            reply, changed = missions.take(pending, k)
            replies.append(reply)
            statuses += changed
            if reply.accepted:
                entries.append(missions.entry_of(reply))
            else:
                refused += 1
        t1 = clock()
        logic.step(k, wire="columns")
        t2 = clock()
        statuses += missions.finished(k)
        t3 = clock()
        for item in (*entries, *replies, *statuses):
            encode(item)
        t4 = clock()
        for part, (a, b) in zip(PARTS, ((t0, t1), (t1, t2), (t2, t3), (t3, t4)), strict=True):
            times[part][i] = 1e3 * (b - a)
    total = np.sum(np.stack([times[part] for part in PARTS]), axis=0)
    return {
        "gotos_per_s": rate, "gotos": sent, "refused": refused,
        "parts_ms": {part: _stats(times[part]) for part in PARTS},
        "step_ms": _stats(total),
        "cores_at_rate": float(np.mean(total)) / 1e3 / dt,
        "ms_per_goto": float(np.sum(times["take"])) / sent if sent else None,
    }  # fmt: skip


def _stats(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "p99": float(np.percentile(values, 99)), "max": float(np.max(values))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=1500, help="planner steps in each run (50 Hz: 30 s)")
    parser.add_argument("--rate", type=float, default=100.0, help="gotos a second round the fleet")
    parser.add_argument("--start-step", type=int, default=1500, help="the first step (the robots have moved)")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="time by the wall clock or by the loop thread's CPU time")  # fmt: skip
    args = parser.parse_args()
    clock = time.perf_counter if args.clock == "wall" else time.thread_time
    rows = [run(args.robots, args.steps, rate, args.start_step, clock=clock) for rate in (0.0, args.rate)]
    print(f"{args.robots} robots, {args.steps} steps from step {args.start_step}, {args.clock} clock")
    heads = " ".join(f"{name:>16}" for name in (*PARTS, "all"))
    print(f"{'gotos/s':>8} {heads} {'cores':>6} {'ms/goto':>8}")
    for row in rows:
        parts = [*(row["parts_ms"][p] for p in PARTS), row["step_ms"]]
        cells = " ".join(f"{s['mean']:6.3f}/{s['p99']:8.3f}" for s in parts)
        per_goto = f"{row['ms_per_goto']:8.3f}" if row["ms_per_goto"] is not None else f"{'–':>8}"
        print(f"{row['gotos_per_s']:8.0f} {cells} {row['cores_at_rate']:6.3f} {per_goto}")
    print("(each part: mean / p99 of a step, ms; cores: the planner's share of a core at the fleet's rate)")
    print(json.dumps({"benchmark": "mission_load", "robots": args.robots, "steps": args.steps, "clock": args.clock,
                      "runs": rows}))  # fmt: skip


if __name__ == "__main__":
    main()
