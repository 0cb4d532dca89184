"""``zentrack log info`` and ``log report`` on a long columnar recording of a large fleet.

    python bench/bench_log_tools.py [--robots 1000] [--seconds 600] [--rate 50] [--out DIR]

Writes, through ``FleetRecording`` (the recorder's own write path, derived
channels at its default 10 Hz), the columnar traffic of ``--robots`` robots
for ``--seconds`` of a 50 Hz fleet: per step a reference batch (the planner's
paths, ``posture_at``), an odometry batch (the reference plus noise) and a
command batch, with real-time stamps, 1 ms apart. Then times the CLI, each as
its own process: ``log info`` and ``log report --robots <its first robot>`` (the
metrics of every robot, the fleet's figure and one robot's). Prints the
figures and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from zentrack.schemas.columnar import COMMAND_COLUMNS, ODOMETRY_COLUMNS, REFERENCE_COLUMNS, join_ids
from zentrack.schemas.fleet import encode_fleet, generated_fleet
from zentrack.schemas.topics import COMMAND_BATCH, ODOMETRY_BATCH, REFERENCE_BATCH
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.recorder.logic import FleetRecording
from zentrack.services.runtime.columnar import encode


def record(path: Path, robots: int, seconds: float, rate: float) -> tuple[float, int, str]:
    """The recording; returns the seconds it took, its number of steps and its first robot."""
    fleet = generated_fleet(robots=robots, path="mixed", name="long")
    paths = ReferencePaths.from_specs(fleet.robots)
    ids = join_ids([r.id for r in fleet.robots])
    rng = np.random.default_rng(5)
    steps, dt = round(seconds * rate), 1.0 / rate
    epoch = time.time()
    keys = (REFERENCE_BATCH.key("long", "planner"), ODOMETRY_BATCH.key("long", "robot-sim"),
            COMMAND_BATCH.key("long", "controller"))  # fmt: skip
    started = time.perf_counter()
    with path.open("wb") as handle:
        recording = FleetRecording(handle, fleet, clock="real-time")
        flush_every = max(1, round(0.5 * rate))
        for k in range(steps):
            ref = posture_at(paths, k * dt)
            seq = np.full(robots, k, dtype=np.int64)
            stamp = np.full(robots, epoch + k * dt)
            noise = rng.normal(0.0, 0.05, size=(3, robots))
            reference = encode(
                REFERENCE_COLUMNS, "planner", ids, seq, (stamp, ref.x, ref.y, ref.theta, ref.v, ref.omega)
            )
            odometry = encode(ODOMETRY_COLUMNS, "robot-sim", ids, seq, (stamp, ref.x + noise[0], ref.y + noise[1],
                              ref.theta + noise[2], ref.v, ref.omega))  # fmt: skip
            command = encode(COMMAND_COLUMNS, "controller", ids, seq,
                             (stamp, 0.3 * np.tanh(noise[0]), -1.2 * np.tanh(noise[1])))  # fmt: skip
            at = int((epoch + k * dt) * 1e9)
            recording.write([(at, keys[0], reference), (at + 1_000_000, keys[1], odometry),
                             (at + 2_000_000, keys[2], command)])  # fmt: skip
            if k % flush_every == 0:
                recording.flush()
        recording.finish()
    path.with_suffix(".toml").write_text(encode_fleet(fleet))
    return time.perf_counter() - started, steps, fleet.robots[0].id


def timed(command: list[str]) -> float:
    started = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--seconds", type=float, default=600.0, help="seconds of fleet traffic")
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--out", type=Path, default=None, help="folder for the recording (default: a temporary one)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="zentrack-logs-") as scratch:
        folder = args.out or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "long.mcap"
        write_s, steps, first = record(path, args.robots, args.seconds, args.rate)
        size = path.stat().st_size
        zentrack = [sys.executable, "-m", "zentrack.cli"]
        info_s = timed([*zentrack, "log", "info", str(path)])
        report_s = timed([*zentrack, "log", "report", str(path), "--out", str(folder / "report"), "--robots", first])
        metrics = json.loads((folder / "report" / "metrics.json").read_text())
    reported = sum(1 for m in metrics["robots"].values() if m.get("steps", 0))
    messages = 3 * steps * args.robots
    print(f"{args.robots} robots x {args.rate:g} Hz x {args.seconds:g} s = {steps:,} steps, {messages:,} robot "
          f"messages in {3 * steps:,} columnar batches; file {size / 1e9:.2f} GB")  # fmt: skip
    print(f"recording written in {write_s:.1f} s ({write_s / steps * 1e3:.2f} ms a step)")
    print(f"log info   {info_s:6.1f} s")
    print(f"log report {report_s:6.1f} s  (metrics of {reported} robots, fleet.png and one robot's figure)")
    result = {
        "bench": "log_tools", "robots": args.robots, "rate_hz": args.rate, "seconds": args.seconds, "steps": steps,
        "file_gb": round(size / 1e9, 3), "write_s": round(write_s, 1),
        "write_ms_per_step": round(write_s / steps * 1e3, 3),
        "info_s": round(info_s, 2), "report_s": round(report_s, 2), "reported_robots": reported,
        "target_met": info_s < 60 and report_s < 60,
    }  # fmt: skip
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
