"""Start-up and shut-down of a large fleet, as a user meets them: from the command line to the first step, and
from the last step to the launcher's exit.

Each size runs ``zentrack fleet launch --robot-count N --clock lockstep --duration D --json-out FILE`` as a process,
with ``--listen`` on a free loopback port; a Zenoh session of this script, connected there, hears the
robot-sims' odometry batches and notes when the first and the last arrive. So:

* start-up: the command started → the first odometry batch (step 0);
* stepping: the first → the last odometry batch (D / dt steps);
* shut-down: the last odometry batch → the launcher's exit (the services' stop, the metrics, the table).

    python bench/bench_startup.py [--sizes 1000,10000] [--duration 4]

It prints a table; one line of JSON at the end holds every figure.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def session_config(endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    for path, value in (("mode", "peer"), ("connect/endpoints", [endpoint]), ("listen/endpoints", ["tcp/127.0.0.1:0"]),
                        ("scouting/multicast/enabled", False)):  # fmt: skip
        config.insert_json5(path, json.dumps(value))
    return config


def measure(robots: int, duration: float) -> dict[str, float]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    times: list[float] = []
    lock = threading.Lock()

    def heard(_sample: zenoh.Sample) -> None:
        with lock:
            times.append(time.monotonic())

    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-m", "zentrack.cli", "fleet", "launch", "--robot-count", str(robots), "--clock",
                   "lockstep", "--duration", str(duration), "--json-out", str(Path(folder) / "run.json"), "--listen",
                   endpoint]  # fmt: skip
        started = time.monotonic()
        launcher = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        session = None
        try:
            # The launcher's hub listens once it is up: connect as soon as it does (a refused link retries).
            while session is None and launcher.poll() is None:
                try:
                    session = zenoh.open(session_config(endpoint))
                except zenoh.ZError:
                    time.sleep(0.05)
            if session is not None:
                session.declare_subscriber("zentrack/fleet/@batch/odom/*", heard)
            _, stderr = launcher.communicate(timeout=600)
            ended = time.monotonic()
        finally:
            if session is not None:
                session.close()  # type: ignore[no-untyped-call]
            if launcher.poll() is None:
                launcher.kill()
        if launcher.returncode != 0 or not times:
            raise SystemExit(f"fleet launch of {robots} robots failed ({launcher.returncode}):\n{stderr}")
    return {
        "robots": robots,
        "duration_s": duration,
        "startup_s": round(times[0] - started, 2),
        "stepping_s": round(times[-1] - times[0], 2),
        "shutdown_s": round(ended - times[-1], 2),
        "total_s": round(ended - started, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description="Start-up and shut-down of a large fleet (lockstep).")
    parser.add_argument("--sizes", default="1000,10000", help="fleet sizes, comma-separated")
    parser.add_argument("--duration", type=float, default=4.0, help="simulated seconds of each run")
    args = parser.parse_args()
    rows = [measure(int(n), args.duration) for n in args.sizes.split(",")]
    print(f"{'robots':>8} {'start-up s':>11} {'stepping s':>11} {'shut-down s':>12} {'total s':>8}")
    for row in rows:
        print(f"{row['robots']:>8,} {row['startup_s']:>11} {row['stepping_s']:>11} {row['shutdown_s']:>12} "
              f"{row['total_s']:>8}")  # fmt: skip
    print(json.dumps({"bench": "startup", "rows": rows}))


if __name__ == "__main__":
    main()
