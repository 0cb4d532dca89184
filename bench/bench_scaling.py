"""Real time against fleet size: commands per robot per second and cores, at 20 and 50 Hz, one process of each
service or ``--shards 2``, in one run (issue 26, item 6).

    python bench/bench_scaling.py [--sizes 1000,3000,10000,20000] [--rates 20,50] [--shards 1,2]
                                  [--seconds 15] [--warmup 5] [--no-record] [--plot docs/img/scaling-realtime.png]

Each (size, rate, shards) is one ``bench_realtime.measure`` run: ``fleet
launch`` of the generated line fleet (robots 5 m apart), the recorder on,
commands counted from outside on the batch keys over the window, the CPU of
every zentrack process, the robot-sims' missed periods. The echo floor of
each rate is measured first, in the same run. The runs go size by size, so
that a machine whose load changes during the run changes neighbours alike.

Prints a line per run, a table, then one line of JSON; with ``--plot``,
draws commands per robot per second (against the control rate) and cores
against N, one line per rate and sharding.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fleet import pingpong_floor
from bench_realtime import measure


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def _run(size: int, rate: float, shards: int, args: argparse.Namespace) -> dict[str, Any]:
    try:
        row = measure(size, "columns", seconds=args.seconds, warmup=args.warmup, record=not args.no_record,
                      derived_rate=None, scheduling="idle", viewer=False, rate=rate, path="line",
                      shards=shards)  # fmt: skip
    except RuntimeError as exc:  # a fleet that never commanded its robots is a result, not a crash of the sweep
        row = {"robots": size, "rate_hz": rate, "shards": shards, "failed": str(exc)[:500]}
    return row


def _line(row: dict[str, Any]) -> str:
    head = f"N={row['robots']:<6} {row['rate_hz']:g} Hz shards={row['shards']}"
    if "failed" in row:
        return f"{head}: failed: {row['failed']}"
    per = row["commands_per_robot_per_s"]
    return (f"{head}: commands/robot/s min {per['min']:.2f} mean {per['mean']:.2f}; "
            f"missed {100 * row['missed_fraction']:.3f} %; cores {row['cores_total']:.2f}; "
            f"first command {row['first_command_s']:.1f} s")  # fmt: skip


def table(rows: list[dict[str, Any]], floors: dict[float, dict[str, float]]) -> str:
    """The runs as a Markdown table, one row per (size, rate, shards), with the echo floor of the rate."""
    out = ["| robots | rate | shards | commands/robot/s (mean / min) | missed periods | echo floor | cores "
           "| first command |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        floor = 100 * floors[r["rate_hz"]]["missed_fraction"]
        if "failed" in r:
            out.append(f"| {r['robots']:,} | {r['rate_hz']:g} Hz | {r['shards']} | failed | | {floor:.2f} % | | |")
            continue
        per = r["commands_per_robot_per_s"]
        out.append(f"| {r['robots']:,} | {r['rate_hz']:g} Hz | {r['shards']} | {per['mean']:.2f} / {per['min']:.2f} "
                   f"| {100 * r['missed_fraction']:.2f} % | {floor:.2f} % | {r['cores_total']:.2f} "
                   f"| {r['first_command_s']:.1f} s |")  # fmt: skip
    return "\n".join(out)


def plot(rows: list[dict[str, Any]], out: Path) -> None:
    """Two panels against N (log scale): commands per robot per second over the control rate, and cores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (share, cores) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    series = sorted({(r["rate_hz"], r["shards"]) for r in rows})
    for rate, shards in series:
        mine = sorted((r for r in rows if (r["rate_hz"], r["shards"]) == (rate, shards) and "failed" not in r),
                      key=lambda r: r["robots"])  # fmt: skip
        if not mine:
            continue
        n = [r["robots"] for r in mine]
        label = f"{rate:g} Hz, " + ("one of each service" if shards == 1 else f"--shards {shards}")
        style = "-" if shards == 1 else "--"
        share.plot(n, [r["commands_per_robot_per_s"]["mean"] / rate for r in mine], style, marker="o", label=label)
        cores.plot(n, [r["cores_total"] for r in mine], style, marker="o", label=label)
    share.set(xscale="log", xlabel="robots", ylabel="commands per robot per s / control rate", ylim=(0, 1.05),
              title="Commands each robot gets (1 = every period)")  # fmt: skip
    cores.axhline(os.cpu_count() or 2, color="grey", lw=0.8, ls=":")
    cores.set(xscale="log", xlabel="robots", ylabel="cores, all zentrack processes", title="CPU")
    for ax in (share, cores):
        ax.grid(True, which="both", alpha=0.3)
    share.legend(fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,3000,10000,20000", help="fleet sizes, comma-separated")
    parser.add_argument("--rates", default="20,50", help="control rates, Hz, comma-separated")
    parser.add_argument("--shards", default="1,2", help="values of fleet launch --shards, comma-separated")
    parser.add_argument("--seconds", type=float, default=15.0, help="each run's measurement window")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds of commands before the window")
    parser.add_argument("--floor-seconds", type=float, default=10.0, help="each rate's echo floor run")
    parser.add_argument("--no-record", action="store_true")
    parser.add_argument("--plot", type=Path, help="write the figure here (PNG)")
    args = parser.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    floors = {rate: pingpong_floor(period=1.0 / rate, seconds=args.floor_seconds) for rate in rates}
    for rate, floor in floors.items():
        print(f"floor at {rate:g} Hz: a bare echo misses {100 * floor['missed_fraction']:.2f} % of periods",
              flush=True)  # fmt: skip
    rows = []
    for size in _ints(args.sizes):
        for rate in rates:
            for shards in _ints(args.shards):
                rows.append(_run(size, rate, shards, args))
                print(_line(rows[-1]), flush=True)
    print(table(rows, floors))
    if args.plot is not None:
        plot(rows, args.plot)
        print(f"wrote {args.plot}")
    machine = {"cpus": os.cpu_count(), "python": platform.python_version(), "machine": platform.machine()}
    print(json.dumps({"benchmark": "scaling", "machine": machine, "floors": {str(k): v for k, v in floors.items()},
                      "rows": rows}))  # fmt: skip


if __name__ == "__main__":
    main()
