"""The traffic pass per step (docs/traffic.md) at N robots on a grid of crossing lanes, against traffic off.

The fleet: √(N/2) lanes along x and as many along y, 8 m apart, with robots 12 m apart on each lane at
1 m/s (each lane's robots staggered, so that crossings come one after another). Timed in the same run,
after the robots reach the crossings:

* ``planner_off``: ``PlannerLogic.step`` with ``[traffic] mode = "off"`` (every reference from its path);
* ``planner_reserve``: the same with shared space (references at each robot's path time);
* ``traffic_pass``: the traffic clock's step alone (its search for shared sections every
  ``check_every`` steps included: ``search`` is the cost of such a step);
* ``measured_discs``: of a search step, the check of the measured discs (T4, T5) alone, and ``observe``:
  handing the clock every robot's odometry once a search (the robots are fed their references as odometry,
  so the discs meet where the references do).

    python bench/bench_traffic.py [--robots 1000] [--steps 500] [--no-odometry]

``--no-odometry`` feeds no odometry: no measured disc, the fleet's state as the shared sections alone make it.

Prints a table (mean, median and p99 per part, ms) and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from zentrack.schemas.config import RobotSpec
from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.traffic import TrafficConfig
from zentrack.services.core.traffic import TrafficClock
from zentrack.services.planner.logic import PlannerLogic

LANE_SPACING_M = 8.0
ROBOT_SPACING_M = 12.0


def crossing_lanes(robots: int, mode: str) -> FleetConfig:
    """``robots`` robots on a grid of crossing lanes (half along x, half along y), on their paths."""
    lanes = max(1, math.ceil(math.sqrt(robots / 2)))
    per_lane = math.ceil(robots / (2 * lanes))
    specs = []
    for n in range(robots):
        axis, rest = n % 2, n // 2
        lane, place = rest % lanes, rest // lanes % per_lane
        across = (lane - (lanes - 1) / 2) * LANE_SPACING_M
        along = -place * ROBOT_SPACING_M - 0.37 * lane * LANE_SPACING_M - 1.7 * axis - 5.0
        x, y, heading = (along, across, 0.0) if axis == 0 else (across, along, math.pi / 2)
        specs.append(RobotSpec(id=f"r{n}", x0=x, y0=y, theta0=heading, ex0=0.0, ey0=0.0, etheta0=0.0))
    return FleetConfig(name="lanes", robots=specs, traffic=TrafficConfig(mode=mode))  # type: ignore[arg-type]


FEED = True


def _feed(clock: TrafficClock, k: int) -> float:
    """Every robot's reference of step k as its odometry, in the period before a search; the time it took."""
    if not FEED or (k + 1) % clock.config.check_every:
        return math.nan
    kept = clock._kept[:, k % clock.history]  # x, y, θ, v of step k
    n = kept.shape[1]
    started = time.perf_counter()
    clock.observe(np.arange(n), np.full(n, k), kept[0], kept[1], kept[2], kept[3], np.full(n, k * clock.dt))
    return time.perf_counter() - started


def _timed_steps(planner: PlannerLogic, first: int, steps: int, observed: list[float] | None = None) -> np.ndarray:
    times = np.empty(steps)
    for j in range(steps):
        started = time.perf_counter()
        planner.step(first + j, wire="columns")
        if planner.traffic is not None:
            took = _feed(planner.traffic, first + j)
            if observed is not None and not math.isnan(took):
                observed.append(took)
        times[j] = time.perf_counter() - started
    return times


def _row(times: np.ndarray) -> dict[str, float]:
    ms = times * 1e3
    return {"mean_ms": float(ms.mean()), "median_ms": float(np.median(ms)), "p99_ms": float(np.quantile(ms, 0.99))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=250, help="steps first run untimed (robots near crossings)")
    parser.add_argument("--no-odometry", action="store_true", help="no measured discs (the fleet as before them)")
    args = parser.parse_args()
    global FEED
    FEED = not args.no_odometry
    off = PlannerLogic(crossing_lanes(args.robots, "off"), epoch=0.0)
    on = PlannerLogic(crossing_lanes(args.robots, "reserve"), epoch=0.0)
    clock = on.traffic
    assert clock is not None
    for k in range(args.warmup):
        off.step(k, wire="columns")
        on.step(k, wire="columns")
        _feed(clock, k)
    rows = {"planner_off": _row(_timed_steps(off, args.warmup, args.steps))}
    observed: list[float] = []
    rows["planner_reserve"] = _row(_timed_steps(on, args.warmup, args.steps, observed))
    # The clock alone, on further steps (planner_reserve above advanced it to its last step).
    passes: list[float] = []
    searches: list[float] = []
    discs: list[float] = []
    held = 0
    for _ in range(args.steps):
        started = time.perf_counter()
        clock.advance()
        elapsed = time.perf_counter() - started
        k = clock.k
        if k % clock.config.check_every == 0:
            searches.append(elapsed)
            ref = clock.paths.at(clock.path_time(k))
            started = time.perf_counter()
            waiter, _ = clock._conflicts(k + clock.config.check_every, clock.yields, ref)  # the next search's
            discs.append(time.perf_counter() - started)
            held = max(held, len(np.unique(waiter)))
        else:
            passes.append(elapsed)
        _feed(clock, k)
    rows["traffic_pass"] = _row(np.array(passes + searches))
    rows["search"] = _row(np.array(searches))
    if FEED:
        rows["measured_discs"] = _row(np.array(discs))
        rows["observe"] = _row(np.array(observed))
    waiting = int(np.count_nonzero(clock.yields.waits_for >= 0))
    print(f"traffic at {args.robots} robots on crossing lanes, {args.steps} steps ({waiting} robots waiting, "
          f"at most {held} held for a measured disc)")  # fmt: skip
    print(f"{'part':<16} {'mean ms':>9} {'median ms':>10} {'p99 ms':>8}")
    for name, row in rows.items():
        print(f"{name:<16} {row['mean_ms']:>9.3f} {row['median_ms']:>10.3f} {row['p99_ms']:>8.3f}")
    print(json.dumps({"benchmark": "traffic", "robots": args.robots, "steps": args.steps, "waiting": waiting,
                      "measured_held": held, "parts": rows}))  # fmt: skip


if __name__ == "__main__":
    main()
