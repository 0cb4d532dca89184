"""This checkout against another one, measured in the same run: lockstep fleet throughput and service passes.

The other checkout (``--baseline``: a folder holding its own ``.venv`` with it
installed, e.g. a ``git worktree`` of the previous commit) and this one are
run alternately, ``--rounds`` times each, so that both see the same machine
load; the table gives each side's median and the ratio.

* lockstep: ``zentrack fleet launch --clock lockstep --robot-count N`` (as
  ``bench_fleet.py`` runs it), robot-steps per second from its ``--json-out`` file;
* service pass: each side's own ``bench/bench_service_pass.py`` (its
  medians per part, ms).

    git worktree add /tmp/before HEAD~1 && python3 -m venv /tmp/before/.venv \\
        && /tmp/before/.venv/bin/pip install /tmp/before
    python bench/bench_against.py --baseline /tmp/before [--robots 1000] [--rounds 3]

Prints a table and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from statistics import median
from typing import Any

HERE = Path(__file__).resolve().parents[1]


def launch_flags(python: Path) -> tuple[str, str]:
    """The count and JSON-file flags of ``python``'s ``fleet launch``: a baseline from before they were named
    ``--robot-count`` and ``--json-out`` takes ``--robots N`` and ``--json FILE``."""
    done = subprocess.run(
        [str(python), "-m", "zentrack.cli", "fleet", "launch", "--help"],
        capture_output=True, text=True, timeout=60, check=False, env={**os.environ, "COLUMNS": "200"},
    )  # fmt: skip
    return ("--robot-count", "--json-out") if "--robot-count" in done.stdout else ("--robots", "--json")


def lockstep_rate(python: Path, robots: int, duration: float, wire: str) -> float:
    """robot-steps/s of one lockstep fleet run by ``python``'s zentrack."""
    count, json_out = launch_flags(python)
    with tempfile.TemporaryDirectory(prefix="bench-against-") as tmp:
        out = Path(tmp) / "run.json"
        args = [
            str(python), "-m", "zentrack.cli", "fleet", "launch", count, str(robots), "--path", "mixed",
            "--clock", "lockstep", "--duration", str(duration), json_out, str(out),
            "--log-dir", str(Path(tmp) / "logs"), "--wire", wire, "--start-delay", "0",
        ]  # fmt: skip
        done = subprocess.run(args, capture_output=True, text=True, timeout=900, check=False)
        if not out.exists():
            raise SystemExit(f"{python}: fleet launch failed:\n{done.stderr[-2000:]}")
        summary: dict[str, Any] = json.loads(out.read_text())
    return float(summary["throughput"]["robot_steps_per_s"])


def service_pass(python: Path, repo: Path, robots: int, passes: int) -> dict[str, float]:
    """Median ms per part of ``repo``'s own service-pass benchmark."""
    script = repo / "bench" / "bench_service_pass.py"
    done = subprocess.run(
        [str(python), str(script), "--robots", str(robots), "--passes", str(passes)],
        capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"{script}: failed:\n{done.stderr[-2000:]}")
    parts = json.loads(done.stdout.strip().splitlines()[-1])["parts"]
    return {name: float(row["median_ms"]) for name, row in parts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True, help="checkout with its own .venv")
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=1.0, help="lockstep simulated time, s")
    parser.add_argument("--wire", default="columns")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--passes", type=int, default=200)
    args = parser.parse_args()
    sides = {
        "baseline": (args.baseline / ".venv" / "bin" / "python", args.baseline),
        "this": (Path(sys.executable), HERE),
    }
    rates: dict[str, list[float]] = {side: [] for side in sides}
    passes: dict[str, dict[str, list[float]]] = {side: {} for side in sides}
    for _ in range(args.rounds):
        for side, (python, repo) in sides.items():
            rates[side].append(lockstep_rate(python, args.robots, args.duration, args.wire))
            for name, ms in service_pass(python, repo, args.robots, args.passes).items():
                passes[side].setdefault(name, []).append(ms)
    result: dict[str, Any] = {"benchmark": "against", "robots": args.robots, "rounds": args.rounds, "rows": []}
    print(f"{args.robots} robots, {args.rounds} alternating rounds; medians")
    print(f"{'figure':<58} {'baseline':>10} {'this':>10} {'this/base':>9}")
    rows = [("lockstep robot-steps/s", median(rates["baseline"]), median(rates["this"]))]
    for name in passes["this"]:
        if name in passes["baseline"]:
            rows.append((f"{name} (ms)", median(passes["baseline"][name]), median(passes["this"][name])))
    for name, before, after in rows:
        print(f"{name:<58} {before:>10.3f} {after:>10.3f} {after / before:>9.2f}")
        result["rows"].append({"figure": name, "baseline": before, "this": after})
    print(json.dumps(result))


if __name__ == "__main__":
    main()
