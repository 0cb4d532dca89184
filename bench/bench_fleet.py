"""Closed-loop fleet throughput over Zenoh: every service a separate process, as `fleet launch` runs them.

* lockstep: robot-steps per second for N = 1, 10, 100, 1,000, 10,000
  (``--sizes``), recorder off and on, on each wire (``columns``: one binary
  message of arrays per step and kind, the default; ``robot``: one JSON
  message per robot, up to N = 1,000; a ``--replot`` of an older run also
  draws its ``batch`` rows, JSON batches), and the transport efficiency: robot-steps/s × 3
  per-robot messages per robot-step ÷ the raw zenoh-python rate of per-robot
  messages (bench_transport, measured in the same run). On the columnar wire the
  three per-robot messages of a robot-step travel inside three batches, so
  that figure can exceed 1; the wire efficiency, batches/s ÷ the raw rate of
  1,000-robot batches, says how much of the link the batches use;
* ``--realtime``: the largest fleet sustained at 50 Hz with fewer than 0.1 %
  missed control periods (doubling N), with command latency p50/p99 and CPU
  seconds per service;
* ``--sharded``: the same with ``fleet launch --shards 2`` (a planner, a controller and a robot-sim per
  shard, each hearing only its shard's batches), in the same run as the unsharded figures.

    python bench/bench_fleet.py [--quick] [--realtime] [--sharded] [--no-lockstep]

Each mode prints a table; one line of JSON at the end holds every figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_transport import print_table, raw_batch_rate, raw_rate, transport_baseline

MESSAGES_PER_ROBOT_STEP = 3  # odometry, reference, command
BATCHED = ("columns",)  # the wires of one message per step and kind
ROBOT_WIRE_MAX = 1000  # the per-robot wire is not run beyond this: 30,000 puts a step at N = 10,000


def launch(
    robots: int,
    *,
    clock: str,
    duration: float,
    record: bool,
    shards: int = 1,
    wire: str = "columns",
) -> dict[str, Any]:
    """One `fleet launch` run; its --json-out summary plus the wall time of the whole command."""
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        out = Path(tmp) / "run.json"
        args = [
            sys.executable, "-m", "zentrack.cli", "fleet", "launch", "--robot-count", str(robots), "--path", "mixed",
            "--clock", clock, "--duration", str(duration), "--json-out", str(out), "--log-dir", str(Path(tmp) / "logs"),
            *(["--shards", str(shards)] if shards > 1 else []), "--wire", wire,
            "--start-delay", "0" if clock == "lockstep" else "3",
        ]  # fmt: skip
        if record:
            args += ["--record", str(Path(tmp) / "run.mcap")]
        started = time.monotonic()
        done = subprocess.run(args, capture_output=True, text=True, timeout=900)
        wall = time.monotonic() - started
        if not out.exists():
            return {"error": done.stderr[-2000:], "command_wall_s": wall}
        summary: dict[str, Any] = json.loads(out.read_text())
    summary.pop("robots", None)  # per-robot metrics: not needed here
    summary["command_wall_s"] = wall
    return summary


def _sims(summary: dict[str, Any]) -> list[dict[str, Any]]:
    return [h for h in summary.get("services", {}).values() if h.get("service") == "robot-sim"]


def realtime_figures(summary: dict[str, Any]) -> dict[str, Any]:
    """Missed periods and latency over every robot-sim (latency: the worst shard's p50/p99)."""
    perf = [s.get("performance", {}) for s in _sims(summary)]
    periods = sum(p.get("periods", 0) for p in perf)
    missed = sum(p.get("missed_periods", 0) for p in perf)
    lat = [p.get("latency_ms", {}) for p in perf]
    return {
        "periods": periods,
        "missed_periods": missed,
        "missed_fraction": missed / periods if periods else 1.0,
        "tick_overruns": sum(p.get("tick_overruns", 0) for p in perf),
        "latency_p50_ms": max((x.get("p50", float("nan")) for x in lat), default=float("nan")),
        "latency_p99_ms": max((x.get("p99", float("nan")) for x in lat), default=float("nan")),
        "latency_max_ms": max((x.get("max", float("nan")) for x in lat), default=float("nan")),
        "rejected": summary.get("rejected", {}),
        "messages": summary.get("messages", {}),
    }


def lockstep_rows(
    sizes: list[int], duration: dict[int, float], raw: float, raw_batch: float, wires: list[str]
) -> list[dict[str, Any]]:
    rows = []
    for wire in wires:
        for n in sizes:
            if wire == "robot" and n > ROBOT_WIRE_MAX:
                continue
            for record in (False, True):
                s = launch(n, clock="lockstep", duration=duration[n], record=record, wire=wire)
                tp = s.get("throughput", {})
                rate = float(tp.get("robot_steps_per_s", 0.0))
                steps_per_s = rate / n
                wire_rate = steps_per_s * MESSAGES_PER_ROBOT_STEP * (1 if wire in BATCHED else n)
                rows.append({
                    "wire": wire, "robots": n, "record": record, "robot_steps": tp.get("robot_steps"),
                    "stepping_wall_s": tp.get("stepping_wall_s"), "robot_steps_per_s": rate,
                    "efficiency": rate * MESSAGES_PER_ROBOT_STEP / raw,
                    "wire_msg_per_s": wire_rate,
                    "wire_efficiency": wire_rate / (raw_batch if wire in BATCHED else raw) if raw_batch else None,
                    "cpu_s": s.get("cpu_s", {}),
                    "failures": len(s.get("failures", [])) if "error" not in s else s["error"],
                })  # fmt: skip
                r = rows[-1]
                print(f"lockstep wire={wire:<5} N={n:>5} record={record!s:<5} {rate:>10,.0f} robot-steps/s  "
                      f"efficiency {r['efficiency']:.3f}  wire {wire_rate:,.0f} msg/s  cpu {r['cpu_s']}",
                      flush=True)  # fmt: skip
    return rows


def realtime_search(sizes: list[int], duration: float, *, shards: int, wire: str = "columns") -> list[dict[str, Any]]:
    rows = []
    for n in sizes:
        s = launch(
            n, clock="real-time", duration=duration, record=True, shards=shards, wire=wire,
        )  # fmt: skip
        f = realtime_figures(s)
        row = {"wire": wire, "robots": n, "shards": shards, **f,
               "cpu_s": s.get("cpu_s", {}),
               "failures": len(s.get("failures", [])) if "error" not in s else s["error"]}  # fmt: skip
        rows.append(row)
        print(f"real time wire={wire} N={n:>5} shards={shards} "
              f"missed {f['missed_fraction'] * 100:.3f} % "
              f"({f['missed_periods']}/{f['periods']}) p50 {f['latency_p50_ms']} ms p99 {f['latency_p99_ms']} ms "
              f"overruns {f['tick_overruns']} cpu {row['cpu_s']}", flush=True)  # fmt: skip
    return rows


def largest_sustained(rows: list[dict[str, Any]]) -> int:
    ok = [r["robots"] for r in rows if r["missed_fraction"] < 0.001 and not r["failures"]]
    return max(ok, default=0)


def timer_jitter(*, period: float = 0.02, seconds: float = 8.0) -> dict[str, float]:
    """The machine's own baseline for real time: how late a bare 50 Hz sleep loop wakes.

    No fleet can miss fewer periods than this loop overruns, whatever the code.
    """
    start = time.perf_counter()
    lateness = []
    for k in range(1, int(seconds / period) + 1):
        target = start + k * period
        remaining = target - time.perf_counter()
        if remaining > 0:
            time.sleep(remaining)
        lateness.append(time.perf_counter() - target)
    lateness.sort()
    n = len(lateness)
    return {
        "ticks": float(n),
        "p50_ms": 1e3 * lateness[n // 2],
        "p99_ms": 1e3 * lateness[min(n - 1, int(n * 0.99))],
        "max_ms": 1e3 * lateness[-1],
        "late_by_a_period_fraction": sum(1 for x in lateness if x > period) / n,
    }


PONG = """
import sys, zenoh
sys.path.insert(0, {bench!r})
from bench_transport import _config
with zenoh.open(_config(listen={endpoint!r})) as session:
    pong = session.declare_publisher("bench/pong")
    sub = session.declare_subscriber("bench/ping", lambda s: pong.put(s.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()
    sub.undeclare()
"""


def pingpong_floor(*, period: float = 0.02, seconds: float = 8.0) -> dict[str, float]:
    """The machine's floor for the control loop itself: a bare zenoh-python echo between two processes.

    Every period this process puts a ping (an odometry-sized payload); a child answers each at once
    from its callback. A reply that comes after the next period starts is what the fleet counts as
    a missed period: no fleet, whatever its code, can miss fewer than this loop of two processes.
    """
    from bench_transport import _config, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    code = PONG.format(bench=str(Path(__file__).resolve().parent), endpoint=endpoint)
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    sent: dict[int, float] = {}
    latency: dict[int, float] = {}
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"

        def on_pong(sample: Any) -> None:
            k = int(sample.payload.to_bytes()[:8])
            latency.setdefault(k, time.perf_counter() - sent[k])

        with zenoh.open(_config(connect=endpoint)) as session:
            sub = session.declare_subscriber("bench/pong", on_pong)
            ping = session.declare_publisher("bench/ping")
            time.sleep(0.5)
            start = time.perf_counter()
            ticks = int(seconds / period)
            for k in range(ticks):
                target = start + k * period
                remaining = target - time.perf_counter()
                if remaining > 0:
                    time.sleep(remaining)
                sent[k] = time.perf_counter()
                ping.put(b"%08d" % k + b" " * 140)
            time.sleep(0.5)
            sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        if child.stdin is not None:
            child.stdin.close()
        child.wait(timeout=10)
    values = sorted(latency.get(k, float("inf")) for k in range(ticks))
    n = len(values)
    return {
        "ticks": float(n),
        "p50_ms": 1e3 * values[n // 2],
        "p99_ms": 1e3 * values[min(n - 1, int(n * 0.99))],
        "missed_fraction": sum(1 for k in range(ticks) if sent[k] + latency.get(k, 1e9) > start + (k + 1) * period) / n,
    }


def plot(result: dict[str, Any], path: Path) -> None:
    """Two panels: lockstep robot-steps/s against N for each wire (recorder off and on), and the real-time
    missed periods against N with the machine's two floors measured in the same run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8))
    for wire, colour in (("columns", "tab:green"), ("batch", "tab:blue"), ("robot", "tab:orange")):
        for record, style in ((False, "-"), (True, "--")):
            rows = [r for r in result.get("lockstep", []) if r["wire"] == wire and r["record"] == record]
            if rows:
                left.plot(
                    [r["robots"] for r in rows], [r["robot_steps_per_s"] for r in rows], style, color=colour,
                    marker="o", label=f"{wire} wire, recorder {'on' if record else 'off'}",
                )  # fmt: skip
    left.plot([1000, 10_000], [100_000, 200_000], "x", color="red", markersize=9,
              label="targets (N = 1,000 and 10,000)")  # fmt: skip
    left.set(xscale="log", yscale="log", xlabel="robots", ylabel="robot-steps/s", title="Lockstep closed loop")
    left.legend(fontsize=8)
    colours = {"columns": "tab:green", "batch": "tab:blue", "robot": "tab:orange"}
    for key, label, style in (("realtime", "", "-"), ("realtime_sharded", ", --shards 2", ":")):
        every = result.get(key, {}).get("rows", [])
        for wire in dict.fromkeys(r.get("wire", "batch") for r in every):
            rows = [r for r in every if r.get("wire", "batch") == wire]
            right.plot(
                [r["robots"] for r in rows], [max(100 * r["missed_fraction"], 1e-3) for r in rows], style,
                marker="o", color=colours.get(wire, "black"), label=f"{wire} wire{label}",
            )  # fmt: skip
    floors = (
        ("pingpong_floor", "missed_fraction", "bare Zenoh echo, 2 processes", "--"),
        ("timer_jitter", "late_by_a_period_fraction", "bare 50 Hz sleep loop", "-."),
    )
    for key, field, label, style in floors:
        if key in result:
            right.axhline(100 * result[key][field], linestyle=style, color="grey", label=f"floor: {label}")
    right.axhline(0.1, color="red", linestyle=":", label="target: 0.1 %")
    right.set(xscale="log", yscale="log", xlabel="robots", ylabel="missed periods (%)",
              title="Real time at 50 Hz, recorder on")  # fmt: skip
    right.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs, fewer sizes: a smoke run")
    parser.add_argument("--realtime", action="store_true", help="also search the largest fleet at 50 Hz")
    parser.add_argument(
        "--sharded", action="store_true", help="also run with --shards 2 (a planner, controller, robot-sim per shard)"
    )
    parser.add_argument("--no-lockstep", action="store_true", help="skip the lockstep table")
    parser.add_argument("--rt-sizes", default="50,100,200,400,800,1000")
    parser.add_argument("--rt-duration", type=float, default=10.0)
    parser.add_argument("--wires", default="columns,robot", help="lockstep: the wires to measure (columns, robot)")
    parser.add_argument("--sizes", default="1,10,100,1000,10000", help="lockstep: the fleet sizes")
    parser.add_argument(
        "--rt-wire", default="columns", help="real time: the wire, or wires in the same run (e.g. columns,robot)"
    )
    parser.add_argument("--plot", type=Path, help="also draw the figures of the run to this PNG file")
    parser.add_argument(
        "--replot", type=Path, help="only draw --plot from a JSON line this benchmark printed before (a file)"
    )
    args = parser.parse_args()
    if args.replot is not None:
        plot(json.loads(args.replot.read_text().strip().splitlines()[-1]), args.plot or Path("fleet.png"))
        return

    rows = transport_baseline(messages=60_000 if args.quick else 300_000)
    raw, raw_batch = raw_rate(rows), raw_batch_rate(rows)
    print_table(rows)
    result: dict[str, Any] = {
        "benchmark": "fleet", "raw_msg_per_s": raw, "raw_batch_per_s": raw_batch, "transport": rows,
    }  # fmt: skip
    if not args.no_lockstep:
        sizes = [1, 10, 100] if args.quick else [int(n) for n in args.sizes.split(",")]
        duration = {n: (4.0 if args.quick else 10.0) if n <= 10 else 4.0 if n <= 100 else 1.0 for n in sizes}
        result["lockstep"] = lockstep_rows(sizes, duration, raw, raw_batch, args.wires.split(","))
        if args.sharded:
            s = launch(1000 if not args.quick else 100, clock="lockstep", duration=duration[sizes[-1]], record=False,
                       shards=2)  # fmt: skip
            rate = float(s.get("throughput", {}).get("robot_steps_per_s", 0.0))
            result["lockstep_sharded"] = {"robots": sizes[-1], "robot_steps_per_s": rate, "cpu_s": s.get("cpu_s")}
            print(f"lockstep --shards 2 N={sizes[-1]}: {rate:,.0f} robot-steps/s cpu {s.get('cpu_s')}", flush=True)
    rt_sizes = [int(x) for x in args.rt_sizes.split(",")]
    rt_duration = 4.0 if args.quick else args.rt_duration
    if args.realtime or args.sharded:
        jitter = timer_jitter(seconds=4.0 if args.quick else 8.0)
        result["timer_jitter"] = jitter
        echo = pingpong_floor(seconds=4.0 if args.quick else 8.0)
        result["pingpong_floor"] = echo
        print(
            f"loop floor: a bare zenoh-python echo between two processes at 50 Hz answers in p50 "
            f"{echo['p50_ms']:.2f} ms, p99 {echo['p99_ms']:.2f} ms; {100 * echo['missed_fraction']:.2f} % of "
            "its answers come after the next period (a missed period, counted as the fleet counts them)",
            flush=True,
        )
        print(
            f"timer baseline: a bare 50 Hz sleep loop wakes late by p50 {jitter['p50_ms']:.2f} ms, "
            f"p99 {jitter['p99_ms']:.2f} ms, max {jitter['max_ms']:.2f} ms; "
            f"{100 * jitter['late_by_a_period_fraction']:.2f} % of ticks more than a period late",
            flush=True,
        )
    if args.realtime:
        rt = [row for wire in args.rt_wire.split(",") for row in
              realtime_search(rt_sizes, rt_duration, shards=1, wire=wire)]  # fmt: skip
        largest = {wire: largest_sustained([r for r in rt if r["wire"] == wire]) for wire in args.rt_wire.split(",")}
        result["realtime"] = {"rows": rt, "largest_sustained": largest}
        print(f"real time: largest fleet sustained at 50 Hz with the recorder, by wire: {largest}")
    if args.sharded:
        rt = realtime_search(rt_sizes, rt_duration, shards=2, wire=args.rt_wire.split(",")[0])
        result["realtime_sharded"] = {"rows": rt, "largest_sustained": largest_sustained(rt)}
        print(f"real time, --shards 2: largest sustained {largest_sustained(rt)}")
    if args.plot is not None:
        plot(result, args.plot)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
