"""Throughput of the offline simulator, in robot-steps per second, against a per-robot loop.

    python bench/bench_simulator.py [--quick]

For N = 1, 100 and 10,000 robots it times ``simulate(..., record=False)`` (the
vectorised simulator, whole calls, best and median of several) and a
straightforward scalar loop over the same maths, written below with the
``math`` module, one robot at a time (eqs. 2, 3, 17 as corrected, the exact
shunting step of eq. 14, the switching laws 15/18 with saturation 16/19 and
the forward-only bound, the robot's box and eqs. 9-11). The loop's cost does
not depend on N, so it is timed on a few robots and expressed per robot-step.

Two fleets: ``standard`` is the project's own ``generated_fleet(path="mixed")``
(what ``zentrack fleet launch --robot-count N`` runs: lines and circles, the paper's
initial errors); ``diverse`` has random headings, speeds, turn rates and initial
errors (seeded), so neighbouring robots share nothing, which is harder on the
branchy libm sin/cos that dominate a step. The targets are read on ``standard``
and on CPU time (the process's one thread): on a busy machine wall-clock time
also counts the waits for a core; both are printed. Figures and a profile:
docs/performance.md, section "Offline simulator".

Before timing, two checks keep the comparison honest (the exit status is 1 if
either fails): the loop must give the vectorised simulator's trace to 1e-9 on a
few robots, and ``simulate`` must be bit for bit the plain loop over the public
functions (``posture_at``, ``control_step``, ``robot_step``) that it optimises.

Prints a table, then one line of JSON (a single object, with ``targets_met``).
"""

from __future__ import annotations

import os

# One thread for numpy and any BLAS under it, set before numpy is imported:
# the targets are for one core.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from zentrack.schemas.config import ControllerParams, RobotLimits, RobotSpec  # noqa: E402
from zentrack.schemas.fleet import generated_fleet  # noqa: E402
from zentrack.services.core.control import ControlInputs  # noqa: E402
from zentrack.services.core.landing_curve import SINGULAR_FLOOR  # noqa: E402
from zentrack.services.core.laws.xu_yang import TrackingController  # noqa: E402
from zentrack.services.core.reference_path import ReferencePaths, posture_at  # noqa: E402
from zentrack.services.core.robot_model import robot_step  # noqa: E402
from zentrack.services.core.simulation import (  # noqa: E402
    Trace,
    initial_state,
    simulate,
    simulate_trace,
    step_count,
)

SIZES = (1, 100, 10_000)
TARGET_RATE = 10e6  # robot-steps/s at N = 10,000, simulate(record=False), one core
TARGET_SPEEDUP = 30.0  # over the per-robot loop at N = 10,000
LOOP_TOLERANCE = 1e-9
TARGET_FLEET = "standard"


# --------------------------------------------------------------------------
# Fleets


def standard_fleet(n: int) -> list[RobotSpec]:
    """The project's generated fleet: even robots on lines, odd on circles."""
    return list(generated_fleet(robots=n, path="mixed").robots)


def diverse_fleet(n: int, seed: int = 7) -> list[RobotSpec]:
    """Lines and circles with random start headings, speeds, turn rates and errors."""
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(n):
        line = i % 2 == 0
        turn = float(rng.uniform(0.05, 0.5) * rng.choice((-1.0, 1.0)))
        specs.append(
            RobotSpec(
                id=f"r{i}",
                path="line" if line else "circle",
                x0=float(rng.uniform(-50.0, 50.0)),
                y0=float(rng.uniform(-50.0, 50.0)),
                theta0=float(rng.uniform(-math.pi, math.pi)),
                v_ref=float(rng.uniform(0.5, 1.5)),
                omega_ref=None if line else turn,
                ex0=float(rng.uniform(-2.0, 2.0)),
                ey0=float(rng.uniform(-2.0, 2.0)),
                etheta0=float(rng.uniform(-1.0, 1.0)),
                v0=float(rng.uniform(0.0, 1.5)),
                omega0=0.0,
            )
        )
    return specs


FLEETS: dict[str, Callable[[int], list[RobotSpec]]] = {"standard": standard_fleet, "diverse": diverse_fleet}


# --------------------------------------------------------------------------
# The per-robot loop: plain Python floats and the math module, one robot at a time.


def wrap(angle: float) -> float:
    """(−π, π], as angles.wrap_angle."""
    if -math.pi < angle <= math.pi:
        return angle
    wrapped = math.pi - (math.pi - angle) % (2.0 * math.pi)
    return math.pi if wrapped <= -math.pi else wrapped


def sinc_half(half_turn: float) -> float:
    """sinc(φ/2) = sin(φ/2)/(φ/2) as the core computes it (np.sinc(φ/2π), 1 at 0)."""
    u = math.pi * (half_turn / math.pi)
    return 1.0 if u == 0.0 else math.sin(u) / u


def clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def shunting(activity: float, excitation: float, p: ControllerParams) -> float:
    """Eq. 14 advanced exactly over dt with the input held (shunting.shunting_step)."""
    s_plus, s_minus = max(excitation, 0.0), max(-excitation, 0.0)
    rate = p.A + s_plus + s_minus
    equilibrium = (p.B * s_plus - p.D * s_minus) / rate
    relaxed = equilibrium + (activity - equilibrium) * math.exp(-rate * p.dt)
    return clip(relaxed, -p.D, p.B)


@dataclass
class LoopRobot:
    """One robot's path, state and controller activities, as Python floats."""

    x0: float
    y0: float
    theta0: float
    v_t: float
    omega_t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float
    v_s1: float = 0.0
    omega_s1: float = 0.0


def loop_robot(spec: RobotSpec) -> LoopRobot:
    """The robot placed at its initial errors to its path at t = 0 (inverse of eq. 2)."""
    theta_t = wrap(spec.theta0)  # p_t(0) = (x0, y0, wrap θ0)
    c, s = math.cos(theta_t), math.sin(theta_t)
    return LoopRobot(
        x0=spec.x0,
        y0=spec.y0,
        theta0=spec.theta0,
        v_t=spec.v_ref,
        omega_t=spec.angular_rate,
        x=spec.x0 - (spec.ex0 * c - spec.ey0 * s),
        y=spec.y0 - (spec.ex0 * s + spec.ey0 * c),
        theta=wrap(theta_t - spec.etheta0),
        v=spec.v0,
        omega=spec.omega0,
    )


def loop_step(r: LoopRobot, k: int, p: ControllerParams, limits: RobotLimits) -> tuple[float, ...]:
    """Step k → k + 1 of one robot; returns (x, y, θ, v, ω, a, β, e_x, e_y, e_θ) at k."""
    dt = p.dt
    # Reference p_t(k dt) on its arc (posture_at).
    t = k * dt
    turn = r.omega_t * t
    half = 0.5 * turn
    chord = r.v_t * t * sinc_half(half)
    x_t = r.x0 + chord * math.cos(r.theta0 + half)
    y_t = r.y0 + chord * math.sin(r.theta0 + half)
    theta_t = wrap(r.theta0 + turn)
    # Eq. 2: the error posture in the reference frame.
    dx, dy = x_t - r.x, y_t - r.y
    cos_t, sin_t = math.cos(theta_t), math.sin(theta_t)
    e_x = dx * cos_t + dy * sin_t
    e_y = -dx * sin_t + dy * cos_t
    e_theta = wrap(theta_t - r.theta)
    # Eq. 3: its rates.
    e_x_rate = r.v_t - r.v * math.cos(e_theta) + r.omega_t * e_y
    e_y_rate = -r.omega_t * e_x + r.v * math.sin(e_theta)
    # Eq. 17 as corrected (ERRATA notes 1-3): landing angle and rate.
    ratio = abs(e_y) / p.c_e
    root = math.cbrt(ratio)
    slope = 3.0 * p.c_e * root * root
    sign = 1.0 if e_y > 0.0 else -1.0 if e_y < 0.0 else 0.0
    landing_angle = sign * math.atan(slope)
    feed_forward = 2.0 * e_y_rate / (math.cbrt(max(ratio, SINGULAR_FLOOR)) * (1.0 + slope * slope))
    omega_p = r.omega_t + clip(feed_forward, -p.omega_p_max, p.omega_p_max)
    heading_error = wrap(e_theta + landing_angle)
    # Eq. 14: the shunting activities, then eqs. 15/18 and the saturations 16/19.
    r.v_s1 = shunting(r.v_s1, e_x, p)
    r.omega_s1 = shunting(r.omega_s1, heading_error, p)
    v_s = e_x_rate + math.sqrt(2.0 * p.a_max * abs(e_x)) * r.v_s1
    omega_s = (omega_p - r.omega) + math.sqrt(2.0 * p.beta_max * abs(heading_error)) * r.omega_s1
    a = clip(v_s / dt, -p.a_max, p.a_max)
    if not p.allow_reverse:  # forward only (ERRATA 8): a ≥ min(a_max, −v/dt)
        a = max(a, min(p.a_max, -r.v / dt))
    beta = clip(omega_s / dt, -p.beta_max, p.beta_max)
    row = (r.x, r.y, r.theta, r.v, r.omega, a, beta, e_x, e_y, e_theta)
    # The robot: its box (eq. 6), eq. 9, then the arc of eqs. 10-11.
    r.v += clip(a, -limits.a_max, limits.a_max) * dt
    r.omega += clip(beta, -limits.beta_max, limits.beta_max) * dt
    half_turn = 0.5 * r.omega * dt
    chord = r.v * dt * sinc_half(half_turn)
    r.x += chord * math.cos(r.theta + half_turn)
    r.y += chord * math.sin(r.theta + half_turn)
    r.theta = wrap(r.theta + r.omega * dt)
    return row


def loop_simulate(specs: Sequence[RobotSpec], params: ControllerParams, steps: int) -> list[list[tuple[float, ...]]]:
    """Every robot's rows, robot after robot (nothing shared between robots)."""
    limits = RobotLimits(a_max=params.a_max, beta_max=params.beta_max)
    runs = []
    for spec in specs:
        robot = loop_robot(spec)
        runs.append([loop_step(robot, k, params, limits) for k in range(steps)])
    return runs


def loop_run(specs: Sequence[RobotSpec], params: ControllerParams, steps: int) -> None:
    """The timed loop: the same steps, rows not kept."""
    limits = RobotLimits(a_max=params.a_max, beta_max=params.beta_max)
    for spec in specs:
        robot = loop_robot(spec)
        for k in range(steps):
            loop_step(robot, k, params, limits)


# --------------------------------------------------------------------------
# Checks


def loop_max_difference(specs: Sequence[RobotSpec], params: ControllerParams, steps: int) -> float:
    """Largest |loop − simulate| over the trace columns both produce."""
    trace = simulate_trace(specs, params, duration=steps * params.dt)
    columns = ("x", "y", "theta", "v", "omega", "a", "beta", "e_x", "e_y", "e_theta")
    loop = np.array(loop_simulate(specs, params, trace.t.size))  # (robot, step, column)
    worst = 0.0
    for j, name in enumerate(columns):
        vectorised: np.ndarray = getattr(trace, name)
        difference = np.abs(loop[:, :, j].T - vectorised)
        if name == "theta" or name == "e_theta":  # ±π are the same heading
            difference = np.minimum(difference, 2.0 * math.pi - difference)
        worst = max(worst, float(np.max(difference)))
    return worst


def plain_simulate(specs: Sequence[RobotSpec], params: ControllerParams, steps: int) -> Trace:
    """The straightforward vectorised loop over the public functions."""
    limits = RobotLimits(a_max=params.a_max, beta_max=params.beta_max)
    paths = ReferencePaths.from_specs(specs)
    state = initial_state(specs)
    controller = TrackingController(params, [s.id for s in specs])
    rows = []
    for k in range(steps):
        reference = posture_at(paths, k * params.dt)
        output = controller.step(ControlInputs(*reference, *state))
        rows.append((*state, output.linear_accel, output.angular_accel, *output.errors, *reference[:3]))
        state = robot_step(state, output.linear_accel, output.angular_accel, limits, params.dt)
    t = np.arange(steps, dtype=np.float64) * params.dt
    return Trace(t, *(np.stack(column) for column in zip(*rows, strict=True)))


def bit_identical_to_plain_loop(specs: Sequence[RobotSpec], params: ControllerParams, steps: int) -> bool:
    fast = simulate_trace(specs, params, duration=steps * params.dt)
    plain = plain_simulate(specs, params, fast.t.size)
    return all(np.array_equal(a, b) for a, b in zip(fast, plain, strict=True))


# --------------------------------------------------------------------------
# Timing


Row = dict[str, float | int | str]


def timed(function: Callable[[], object], repeats: int) -> tuple[list[float], list[float]]:
    """Wall-clock and CPU seconds of ``repeats`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return wall, cpu


def rates(work: int, wall: list[float], cpu: list[float]) -> Row:
    """Best (fastest) and median of the repeats, as seconds and robot-steps/s."""
    best, median = min(wall), statistics.median(wall)
    return {
        "best_s": best,
        "median_s": median,
        "best_robot_steps_per_s": work / best,
        "median_robot_steps_per_s": work / median,
        "best_cpu_robot_steps_per_s": work / max(min(cpu), 1e-9),
    }


def vectorised_row(fleet: str, n: int, steps: int, repeats: int, params: ControllerParams) -> Row:
    """Whole ``simulate(record=False)`` calls, set-up included, on a fleet of n robots."""
    specs = FLEETS[fleet](n)
    duration = steps * params.dt
    assert step_count(duration, params.dt) == steps
    simulate(specs, params, duration=10 * params.dt, record=False)  # warm up
    wall, cpu = timed(lambda: simulate(specs, params, duration=duration, record=False), repeats)
    return {"fleet": fleet, "n": n, "steps": steps, "repeats": repeats, **rates(n * steps, wall, cpu)}


def loop_row(fleet: str, robots: int, steps: int, repeats: int, params: ControllerParams) -> Row:
    specs = FLEETS[fleet](robots)
    wall, cpu = timed(lambda: loop_run(specs, params, steps), repeats)
    return {"fleet": fleet, "robots": robots, "steps": steps, "repeats": repeats, **rates(robots * steps, wall, cpu)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats (a smoke run)")
    args = parser.parse_args(argv)
    quick: bool = args.quick

    params = ControllerParams()
    steps_for = {1: 600, 100: 300, 10_000: 100} if quick else {1: 3000, 100: 1500, 10_000: 500}
    repeats = 3 if quick else 7
    loop_robots, loop_steps = (4, 150) if quick else (10, 500)

    # Honesty checks: the loop is the same maths; simulate is the plain loop, bit for bit.
    checks: dict[str, float | bool] = {}
    for fleet, make in FLEETS.items():
        specs = make(8)
        checks[f"loop_max_abs_diff_{fleet}"] = loop_max_difference(specs, params, 500)
        checks[f"bit_identical_to_plain_loop_{fleet}"] = bit_identical_to_plain_loop(make(64), params, 300)
    loop_ok = all(v <= LOOP_TOLERANCE for k, v in checks.items() if k.startswith("loop_max_abs_diff"))
    plain_ok = all(v is True for k, v in checks.items() if k.startswith("bit_identical"))
    checks["loop_matches"] = loop_ok
    checks["bit_identical"] = plain_ok

    rows: list[Row] = []
    loops: dict[str, Row] = {}
    for fleet in FLEETS:
        loops[fleet] = loop_row(fleet, loop_robots, loop_steps, repeats, params)
        for n in SIZES:
            row = vectorised_row(fleet, n, steps_for[n], repeats, params)
            for key in ("best_robot_steps_per_s", "median_robot_steps_per_s", "best_cpu_robot_steps_per_s"):
                row[key.replace("robot_steps_per_s", "speedup_vs_loop")] = float(row[key]) / float(loops[fleet][key])
            rows.append(row)

    header = (
        f"{'fleet':9} {'N':>7} {'steps':>6} {'best s':>8} {'median s':>8} "
        f"{'robot-steps/s':>14} {'(median)':>12} {'(CPU time)':>12} {'vs loop':>8}"
    )
    print(header)
    print("-" * len(header))
    for fleet in FLEETS:
        for row in (loops[fleet], *(r for r in rows if r["fleet"] == fleet)):
            loop = "robots" in row
            print(
                f"{fleet:9} {'loop' if loop else format(row['n'], ','):>7} {row['steps']:>6} "
                f"{row['best_s']:>8.3f} {row['median_s']:>8.3f} {row['best_robot_steps_per_s']:>14,.0f} "
                f"{row['median_robot_steps_per_s']:>12,.0f} {row['best_cpu_robot_steps_per_s']:>12,.0f} "
                + ("    1.0x" if loop else f"{row['best_cpu_speedup_vs_loop']:>7.1f}x")
                + (f"   ({row['robots']} robots, one at a time)" if loop else "")
            )
    # Targets are read on CPU time, the time the run had a core: on a machine
    # busy with other work, wall-clock time also counts the waits for one.
    target = next(r for r in rows if r["fleet"] == TARGET_FLEET and r["n"] == 10_000)
    rate_met = float(target["best_cpu_robot_steps_per_s"]) >= TARGET_RATE
    speedup_met = float(target["best_cpu_speedup_vs_loop"]) >= TARGET_SPEEDUP
    diverse = next(r for r in rows if r["fleet"] == "diverse" and r["n"] == 10_000)
    busy = max(float(r["best_cpu_robot_steps_per_s"]) / float(r["best_robot_steps_per_s"]) for r in rows)
    print(
        "robot-steps/s: best and median wall-clock of the repeats, and best CPU time; "
        "vs loop: CPU-time rate over the loop's"
        + (f" (wall-clock up to {busy:.2f}x the CPU time: the machine was busy)" if busy > 1.1 else "")
    )
    print(
        "checks: loop vs simulate max |diff| "
        + ", ".join(f"{f} {checks[f'loop_max_abs_diff_{f}']:.1e}" for f in FLEETS)
        + f" (tolerance {LOOP_TOLERANCE:g}); simulate bit for bit the plain loop: {plain_ok}"
    )
    print(
        f"targets (fleet {TARGET_FLEET}, N = 10,000, CPU time): >= {TARGET_RATE:,.0f} robot-steps/s: {rate_met}; "
        f">= {TARGET_SPEEDUP:g}x the loop: {speedup_met}"
    )
    result = {
        "benchmark": "offline_simulator",
        "command": "python bench/bench_simulator.py" + (" --quick" if quick else ""),
        "quick": quick,
        "machine": {
            "nproc": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "platform": platform.platform(),
            "wall_over_cpu_time": busy,
        },
        "rows": rows,
        "loop": loops,
        "checks": checks,
        "targets": {
            "fleet": TARGET_FLEET,
            "n": 10_000,
            "robot_steps_per_s": TARGET_RATE,
            "speedup_vs_loop": TARGET_SPEEDUP,
            "measured_on": "best_cpu_robot_steps_per_s",
            "robot_steps_per_s_met": rate_met,
            "speedup_met": speedup_met,
            "diverse_fleet_robot_steps_per_s_met": float(diverse["best_cpu_robot_steps_per_s"]) >= TARGET_RATE,
            "diverse_fleet_speedup_met": float(diverse["best_cpu_speedup_vs_loop"]) >= TARGET_SPEEDUP,
        },
        "targets_met": rate_met and speedup_met and loop_ok and plain_ok,
    }
    print(json.dumps(result))
    return 0 if loop_ok and plain_ok else 1


if __name__ == "__main__":
    sys.exit(main())
