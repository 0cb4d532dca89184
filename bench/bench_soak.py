"""Memory soak: each process's resident memory over a long real-time fleet run, recorder on.

    python bench/bench_soak.py [--robots 1000] [--seconds 600] [--interval 30] [--warmup 60] [--quick]
                               [--scheduling idle|normal]

Runs ``zentrack fleet launch --clock real-time --record`` of ``--robots``
robots (mixed paths, the batched wire) for ``--seconds`` of paths, and every
``--interval`` seconds reads the resident set size (``VmRSS`` of
``/proc/<pid>/status``) of each service (the process ids the launcher's
process manager keeps in ``<log dir>/pids.json``) and of the launcher itself.
The first sample is taken once every service is listed; the last one 3 s
before the paths end, while they all still run.

The figure is each process's growth from the first sample at or after
``--warmup`` seconds (allocators, caches and Zenoh's buffers settle in the
first minute) to the last: (last − warm) / warm. The target (issue 14,
target 4) is < 5 % for every service, and for the launcher too: its fleet
monitor computes each robot's metrics as the run goes (services/fleet/run_tally.py)
and keeps no message, so its memory is bounded by the fleet, not the run.

A service restarted during the run (a new pid) is reported, and its growth
is not measured. Prints a table (MB per sample and process), then one line
of JSON. ``tests/test_soak.py`` runs a short form of this as a leak check.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

LAUNCHER = "launcher"
SERVICES = ("recorder", "planner", "controller", "robot-sim")
"""The services of a default ``fleet launch --record`` (one controller, one robot-sim)."""


def rss_bytes(pid: int) -> int | None:
    """``VmRSS`` of process ``pid`` in bytes; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024  # kB
    return None


def service_pids(log_dir: Path) -> dict[str, int]:
    """The services' current process ids, as the launcher's process manager writes them (atomically)."""
    try:
        return {name: int(pid) for name, pid in json.loads((log_dir / "pids.json").read_text()).items()}
    except (OSError, ValueError):
        return {}


@dataclass
class Soak:
    robots: int
    seconds: float
    interval: float
    warmup: float
    times: list[float] = field(default_factory=list)  # s since the first sample
    rss: dict[str, list[int | None]] = field(default_factory=dict)  # process -> bytes at each sample
    pids: dict[str, set[int]] = field(default_factory=dict)  # process -> every pid it had
    exit_code: int | None = None
    recording_bytes: int = 0
    messages: dict[str, int] = field(default_factory=dict)  # robot messages by kind, as the launcher counted them
    cpu_s: dict[str, float] = field(default_factory=dict)  # CPU seconds per process, from the run's summary
    output: str = ""

    def warm_index(self) -> int:
        """The first sample at or after ``warmup`` seconds (the last one if the run was shorter)."""
        return next((i for i, t in enumerate(self.times) if t >= self.warmup), len(self.times) - 1)

    def growth(self) -> dict[str, float | None]:
        """Each process's RSS growth from the warm sample to the last; None if restarted or not sampled."""
        warm = self.warm_index()
        result: dict[str, float | None] = {}
        for name, values in self.rss.items():
            first, last = values[warm] if values else None, values[-1] if values else None
            restarted = len(self.pids.get(name, ())) > 1
            result[name] = None if restarted or not first or last is None else (last - first) / first
        return result

    def robot_steps(self) -> int:
        """Robot-steps of the run: the odometry messages the launcher's monitor counted."""
        return self.messages.get("odom", 0)

    def bytes_per_robot_step(self) -> float | None:
        steps = self.robot_steps()
        return self.recording_bytes / steps if steps else None


def soak(
    robots: int,
    seconds: float,
    *,
    interval: float,
    warmup: float,
    folder: Path,
    start_delay: float = 3.0,
    scheduling: str | None = None,
) -> Soak:
    """Run the fleet and sample every process's RSS; the fleet's own exit code and output are kept."""
    log_dir, mcap = folder / "logs", folder / "run.mcap"
    command = [
        sys.executable, "-m", "zentrack.cli", "fleet", "launch", "--robot-count", str(robots), "--path", "mixed",
        "--clock", "real-time", "--duration", str(seconds), "--start-delay", str(start_delay),
        "--record", str(mcap), "--log-dir", str(log_dir), "--json-out", str(folder / "run.json"),
        *(["--scheduling", scheduling] if scheduling else []),
    ]  # fmt: skip
    result = Soak(robots, seconds, interval, warmup)
    output = folder / "launch.out"
    with output.open("wb") as out:
        launcher = subprocess.Popen(
            command, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 120.0
        while not set(SERVICES) <= set(service_pids(log_dir)):  # every service started
            if launcher.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the fleet did not start: {output.read_text(errors='replace')[-2000:]}")
            time.sleep(0.2)
        started = time.monotonic()
        # The last sample 3 s before the paths end: the run's steady state, not the services' way out.
        end = started + start_delay + seconds - 3.0
        next_at = started
        while launcher.poll() is None:
            now = time.monotonic()
            if now >= next_at:
                pids = {LAUNCHER: launcher.pid, **service_pids(log_dir)}
                result.times.append(round(now - started, 1))
                for name, pid in pids.items():
                    result.pids.setdefault(name, set()).add(pid)
                    result.rss.setdefault(name, [None] * (len(result.times) - 1)).append(rss_bytes(pid))
                if now >= end:
                    break
                next_at = min(next_at + interval, end)
            time.sleep(max(0.0, min(0.5, next_at - time.monotonic())))
        result.exit_code = launcher.wait(timeout=start_delay + seconds + 120.0)
    finally:
        if launcher.poll() is None:  # interrupted or timed out: the launcher stops its services in order
            os.killpg(launcher.pid, signal.SIGINT)
            try:
                launcher.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, signal.SIGKILL)
                for pid in service_pids(log_dir).values():  # each service is in a process group of its own
                    try:
                        os.killpg(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                launcher.wait()
    result.output = output.read_text(errors="replace")
    result.recording_bytes = sum(p.stat().st_size for p in folder.glob("run*.mcap"))
    try:
        summary = json.loads((folder / "run.json").read_text())
        result.messages, result.cpu_s = summary["messages"], summary.get("cpu_s", {})
    except (OSError, ValueError, KeyError):
        pass  # a run that failed wrote no summary: its exit code says so
    return result


def print_table(result: Soak) -> None:
    names = [n for n in (*SERVICES, LAUNCHER) if n in result.rss]
    print(f"{'t (s)':>7s} " + " ".join(f"{n:>11s}" for n in names) + "   (RSS, MB)")
    for i, t in enumerate(result.times):
        cells = [result.rss[n][i] for n in names]
        print(f"{t:7.1f} " + " ".join(f"{'-' if c is None else f'{c / 1e6:.1f}':>11s}" for c in cells))
    growth = result.growth()
    warm = result.warm_index()
    print(f"growth from t = {result.times[warm]:.0f} s to t = {result.times[-1]:.0f} s:")
    print("        " + " ".join(f"{n:>11s}" for n in names))
    print(
        "        " + " ".join(f"{'restarted' if (g := growth[n]) is None else f'{100 * g:+.2f} %':>11s}" for n in names)
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--seconds", type=float, default=600.0, help="seconds of paths (real time)")
    parser.add_argument("--interval", type=float, default=30.0, help="seconds between samples")
    parser.add_argument("--warmup", type=float, default=60.0, help="growth is measured from this sample on")
    parser.add_argument("--quick", action="store_true", help="100 robots, 60 s, a sample every 10 s from 20 s")
    parser.add_argument("--scheduling", choices=("idle", "normal"), help="fleet launch --scheduling (default: its own)")
    args = parser.parse_args(argv)
    if args.quick:
        args.robots, args.seconds, args.interval, args.warmup = 100, 60.0, 10.0, 20.0
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        result = soak(args.robots, args.seconds, interval=args.interval, warmup=args.warmup, folder=Path(tmp),
                      scheduling=args.scheduling)  # fmt: skip
    per_step = result.bytes_per_robot_step()
    print(f"{args.robots} robots, real time at 50 Hz, recorder on, {args.seconds:g} s of paths; fleet exit code "
          f"{result.exit_code}; messages {result.messages}; recording {result.recording_bytes / 1e6:.1f} MB "
          f"({'-' if per_step is None else f'{per_step:.1f}'} bytes per robot-step); CPU-s {result.cpu_s}")  # fmt: skip
    print_table(result)
    growth = result.growth()
    print(json.dumps({
        "bench": "soak",
        "robots": args.robots,
        "seconds": args.seconds,
        "interval_s": args.interval,
        "warmup_s": args.warmup,
        "times_s": result.times,
        "rss_mb": {n: [None if v is None else round(v / 1e6, 2) for v in vs] for n, vs in result.rss.items()},
        "growth": {n: None if g is None else round(g, 4) for n, g in growth.items()},
        "exit_code": result.exit_code,
        "recording_bytes": result.recording_bytes,
        "messages": result.messages,
        "cpu_s": result.cpu_s,
        "recording_bytes_per_robot_step": None if per_step is None else round(per_step, 1),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "targets_met": result.exit_code == 0 and all(g is not None and g < 0.05 for g in growth.values()),
    }))  # fmt: skip
    return 0 if result.exit_code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
