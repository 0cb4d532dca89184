"""A real-time fleet at scale, recorder on, seen from outside: commands per robot per second, missed
periods against the machine's own floor, and the CPU of every zentrack process (issue 14, target 1).

    python bench/bench_realtime.py [--robots 1000] [--seconds 20] [--warmup 8] [--wires columns,robot]
                                   [--schedulings idle,normal] [--viewer] [--no-record] [--derived-rate 10]
                                   [--floor-seconds 10] [--missions 0,100] [--rate 50] [--path mixed]

For each wire and each ``--scheduling`` of the observers (``idle``, the
default in real time, against ``normal``, every thread in the normal class),
in the same run: ``zentrack fleet launch FLEET --record`` of the fleet
``--robot-count N --path mixed`` generates (dt = 0.02 s, 50 Hz; with
``--rate R``, dt = 1/R), written to a file, listening on a loopback port
that this benchmark joins as a Zenoh client, the outside subscriber. With ``--viewer`` the fleet also
serves the live Foxglove view at its default rate (``--foxglove``), and a
Foxglove client (a process of its own, not counted) subscribes to every
channel and reads every frame. After ``--warmup``
seconds of commands it measures for ``--seconds``:

* **commands per robot per second**: every command it receives, on the batch
  keys and the per-robot keys, per robot (the least and the mean);
* **missed periods**: the robot-sim's own count (a period whose command is not
  in when the next one starts), from its health answer at the start and the
  end of the window;
* **first command**: seconds from the command line to the first command heard
  (polled every 0.2 s);
* **cores**: CPU seconds of the launcher and every service (``/proc/<pid>/stat``,
  the pids in the run's ``pids.json``) over the window's wall seconds;
* **recorded**: whether the recording kept every odometry and command the
  services sent (their final health, in the run's logs), whole run;
* with ``--missions R``: R gotos a second round the fleet (``MissionLoad``),
  and each reply's latency (p50, p99, max) over the window; each rate of the
  list is a run of its own, so ``--missions 0,100`` compares the fleet
  without and with them in the same sitting.

The baseline, measured first in the same run and as long as the window: a
bare zenoh-python echo between two processes
at the fleet's rate (``bench_fleet.pingpong_floor``); no fleet can miss fewer periods than its
answers come late. Prints a table, then one line
of JSON.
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
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fleet import pingpong_floor
from bench_soak import service_pids
from bench_transport import free_port
from bench_viewer import client_main

from zentrack.schemas.columnar import COMMAND_COLUMNS
from zentrack.schemas.fleet import FleetConfig, encode_fleet, generated_fleet
from zentrack.schemas.health import PlannerHealth, RecorderHealth, RobotSimHealth, decode_health, role_of
from zentrack.schemas.messages import AccelerationCommand
from zentrack.schemas.missions import Goto, MissionReply
from zentrack.schemas.topics import COMMAND, COMMAND_BATCH, health_key, mission_key
from zentrack.services.fleet.launcher import final_health
from zentrack.services.runtime import columnar
from zentrack.services.runtime.fleet_step import RowsOf

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
RUN_MARGIN_S = 60.0
"""The fleet's --duration beyond warm-up and window: a large fleet's robot-sim starts its run tens of
seconds after the epoch the duration counts from (10,000 robots: 20 s), and the benchmark stops the run
itself (SIGINT) once its window is over."""


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime: fields 14 and 15 of stat


class CommandCounter:
    """Commands per robot, as an outside subscriber receives them (validated as any receiver does)."""

    def __init__(self, ids: list[str]) -> None:
        self.row = {rid: i for i, rid in enumerate(ids)}
        self.rows_of = RowsOf(self.row)
        self.counts = np.zeros(len(ids), dtype=np.int64)
        self.lock = threading.Lock()
        self._one = msgspec.json.Decoder(AccelerationCommand)

    def on_batch(self, sample: zenoh.Sample) -> None:
        rows = self.rows_of(columnar.decode(COMMAND_COLUMNS, sample.payload.to_bytes()))
        with self.lock:
            np.add.at(self.counts, rows, 1)

    def on_command(self, sample: zenoh.Sample) -> None:
        command = self._one.decode(sample.payload.to_bytes())
        with self.lock:
            self.counts[self.row[command.robot_id]] += 1

    def snapshot(self) -> np.ndarray:
        with self.lock:
            return self.counts.copy()


class MissionLoad:
    """Sends ``rate`` gotos a second round the fleet's robots (each robot one every N / rate s), as an
    operator would, and times each reply: the planner holds a mission to its next step, so a reply's
    latency is the wait for that step plus the planning. Goals lie within 3 m of each robot's start."""

    def __init__(self, session: zenoh.Session, fleet: FleetConfig, rate: float, seed: int = 7) -> None:
        self.session, self.fleet, self.rate = session, fleet, rate
        self.rng = np.random.default_rng(seed)
        self.latencies_ms: list[float] = []
        self.accepted = self.refused = self.sent = 0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="missions", daemon=True)

    def __enter__(self) -> MissionLoad:
        if self.rate > 0:
            self.thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=10)

    def window(self) -> tuple[int, int]:
        """(replies so far, accepted so far): a window's latencies are those after its start's count."""
        with self.lock:
            return len(self.latencies_ms), self.accepted

    def _run(self) -> None:
        robots, period = self.fleet.robots, 1.0 / self.rate
        next_at, i = time.monotonic(), 0
        while not self.stop.is_set():
            spec = robots[i % len(robots)]
            i += 1
            x, y = spec.x0 + self.rng.uniform(-3, 3), spec.y0 + self.rng.uniform(-3, 3)
            goto = Goto(x=float(x), y=float(y), theta=float(self.rng.uniform(-3, 3)))
            sent_at = time.monotonic()
            self.session.get(mission_key(self.fleet.name, spec.id), self._replied(sent_at),
                             payload=msgspec.json.encode(goto), timeout=5.0)  # fmt: skip
            self.sent += 1
            next_at += period
            self.stop.wait(max(0.0, next_at - time.monotonic()))

    def _replied(self, sent_at: float) -> Any:
        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is None:
                return
            answer = msgspec.json.decode(reply.ok.payload.to_bytes(), type=MissionReply)
            with self.lock:
                self.latencies_ms.append(1e3 * (time.monotonic() - sent_at))
                if answer.accepted:
                    self.accepted += 1
                else:
                    self.refused += 1

        return on_reply


def robot_sim_periods(session: zenoh.Session, fleet: str, shards: int = 1) -> tuple[int, int]:
    """(periods, missed periods) the robot-sims have counted so far, summed, from their health answers."""
    names = ["robot-sim"] if shards == 1 else [f"robot-sim-{i}" for i in range(shards)]
    periods = missed = 0
    for name in names:
        for reply in session.get(health_key(fleet, "robot-sim", name), timeout=5.0):
            if reply.ok is not None:
                health = decode_health(reply.ok.payload.to_bytes())
                if not isinstance(health, RobotSimHealth):
                    raise RuntimeError(f"a {role_of(health)} answered {name}'s health query")
                periods, missed = periods + health.performance.periods, missed + health.performance.missed_periods
                break
        else:
            raise RuntimeError(f"{name} did not answer its health query")
    return periods, missed


@contextmanager
def _joined(config: zenoh.Config, launcher: subprocess.Popen[str]) -> Iterator[zenoh.Session]:
    """A session on the launcher's hub, once it listens (a large fleet takes a few seconds to generate)."""
    deadline = time.monotonic() + 60
    while True:
        try:
            session = zenoh.open(config)
            break
        except zenoh.ZError:
            if time.monotonic() > deadline or launcher.poll() is not None:
                raise
            time.sleep(0.5)
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def zentrack_cpu(launcher: int, log_dir: Path) -> dict[str, float | None]:
    return {"launcher": cpu_seconds(launcher), **{n: cpu_seconds(p) for n, p in service_pids(log_dir).items()}}


def recorded_all(log_dir: Path) -> dict[str, Any] | None:
    """Odometry and commands the services sent (every shard's), against what the recording kept (None: a
    service's final health is missing)."""
    recorder = final_health(log_dir / "recorder.log")
    sims = [final_health(p) for p in sorted(log_dir.glob("robot-sim*.log"))]
    controllers = [final_health(p) for p in sorted(log_dir.glob("controller*.log"))]
    if not isinstance(recorder, RecorderHealth) or not sims or not controllers or None in sims + controllers:
        return None
    kept = recorder.recording.recorded
    sent = {"odom": sum(h.sent for h in sims if h), "cmd": sum(h.sent for h in controllers if h)}
    got = {kind: int(kept.get(kind, 0)) for kind in sent}
    return {"sent": sent, "recorded": got, "every_message": got == sent}


def measure(
    robots: int,
    wire: str,
    *,
    seconds: float,
    warmup: float,
    record: bool,
    derived_rate: float | None,
    scheduling: str,
    viewer: bool,
    missions: float = 0.0,
    rate: float = 50.0,
    path: str = "mixed",
    shards: int = 1,
) -> dict[str, Any]:
    """One fleet run of ``robots`` on ``wire`` at ``rate`` Hz (``--shards`` when ``shards`` > 1): its figures
    over the measurement window."""
    fleet = generated_fleet(robots=robots, path=path)
    if rate != 1.0 / fleet.controller.dt:
        fleet = msgspec.structs.replace(fleet, controller=msgspec.structs.replace(fleet.controller, dt=1.0 / rate))
    port, viewer_port = free_port(), free_port()
    with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
        log_dir = Path(tmp) / "logs"
        fleet_file = Path(tmp) / "fleet.toml"
        fleet_file.write_text(encode_fleet(fleet))
        args = [
            sys.executable, "-m", "zentrack.cli", "fleet", "launch", str(fleet_file),
            "--duration", str(warmup + seconds + RUN_MARGIN_S), "--wire", wire, "--start-delay", "3",
            "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(log_dir), "--json-out", str(Path(tmp) / "run.json"),
            "--scheduling", scheduling,
        ]  # fmt: skip
        if viewer:
            args += ["--foxglove", f"127.0.0.1:{viewer_port}"]
        if shards > 1:
            args += ["--shards", str(shards)]
        if record:
            args += ["--record", str(Path(tmp) / "run.mcap")]
            if derived_rate is not None:
                args += ["--derived-rate", str(derived_rate)]
        started = time.monotonic()
        launcher = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                    start_new_session=True)  # fmt: skip
        first_command_s: float | None = None
        counter = CommandCounter([r.id for r in fleet.robots])
        client: subprocess.Popen[str] | None = None
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        config.insert_json5("scouting/multicast/enabled", "false")
        try:
            with _joined(config, launcher) as session:
                subscribers = [
                    session.declare_subscriber(COMMAND_BATCH.all_senders(fleet.name), counter.on_batch),
                    session.declare_subscriber(COMMAND.all_robots(fleet.name), counter.on_command),
                ]
                deadline = time.monotonic() + 120
                while (heard := counter.snapshot().sum()) < robots * 10:  # commands flow
                    if heard and first_command_s is None:
                        first_command_s = time.monotonic() - started
                    if time.monotonic() > deadline or launcher.poll() is not None:
                        why = launcher.stderr.read() if launcher.poll() is not None and launcher.stderr else ""
                        raise RuntimeError(f"the fleet never commanded its robots (heard {heard}): {why}")
                    time.sleep(0.2)
                if first_command_s is None:
                    first_command_s = time.monotonic() - started
                if viewer:
                    client = subprocess.Popen([sys.executable, __file__, "--client", f"ws://127.0.0.1:{viewer_port}"],
                                              stdout=subprocess.PIPE, text=True)  # fmt: skip
                    assert client.stdout is not None and client.stdout.readline().strip() == "subscribed"
                with MissionLoad(session, fleet, missions) as load:
                    time.sleep(warmup)
                    cpu0, periods0, counts0, t0 = (zentrack_cpu(launcher.pid, log_dir),
                                                   robot_sim_periods(session, fleet.name, shards), counter.snapshot(),
                                                   time.monotonic())  # fmt: skip
                    replies0, accepted0 = load.window()
                    time.sleep(seconds)
                    cpu1, periods1, counts1, t1 = (zentrack_cpu(launcher.pid, log_dir),
                                                   robot_sim_periods(session, fleet.name, shards), counter.snapshot(),
                                                   time.monotonic())  # fmt: skip
                    replies1, accepted1 = load.window()
                    latencies = np.array(load.latencies_ms[replies0:replies1])
                for subscriber in subscribers:
                    subscriber.undeclare()  # type: ignore[no-untyped-call]
        finally:
            if client is not None:
                client.terminate()
                client.wait(timeout=10)
            if launcher.poll() is None:
                os.killpg(launcher.pid, signal.SIGINT)  # the launcher stops its services and closes the file
            try:
                launcher.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, signal.SIGKILL)
                launcher.wait()
        recording = recorded_all(log_dir) if record else None
        planner = final_health(log_dir / ("planner.log" if shards == 1 else "planner-0.log"))
        planner_missions = msgspec.to_builtins(planner.missions) if isinstance(planner, PlannerHealth) else None
    wall = t1 - t0
    per_robot = (counts1 - counts0) / wall
    cpu = {name: (cpu1[name] or 0.0) - (cpu0.get(name) or 0.0) for name in cpu1 if cpu1[name] is not None}
    periods, missed = periods1[0] - periods0[0], periods1[1] - periods0[1]
    return {
        "wire": wire, "robots": robots, "rate_hz": rate, "shards": shards, "first_command_s": first_command_s,
        "record": record,
        "scheduling": scheduling, "viewer": viewer,
        "window_s": wall, "recording": recording,
        "commands_per_robot_per_s": {"min": float(per_robot.min()), "mean": float(per_robot.mean())},
        "periods": periods, "missed_periods": missed, "missed_fraction": missed / periods if periods else 1.0,
        "cores": {name: c / wall for name, c in cpu.items()}, "cores_total": sum(cpu.values()) / wall,
        "missions_per_s": missions,
        "missions": None if not missions else {
            "planner": planner_missions,
            "replies_per_s": len(latencies) / wall, "accepted_per_s": (accepted1 - accepted0) / wall,
            "reply_p50_ms": float(np.percentile(latencies, 50)) if len(latencies) else None,
            "reply_p99_ms": float(np.percentile(latencies, 99)) if len(latencies) else None,
            "reply_max_ms": float(latencies.max()) if len(latencies) else None,
        },
    }  # fmt: skip


def _missions_text(row: dict[str, Any]) -> str:
    m = row["missions"]
    if m is None:
        return ""
    p50, p99, top = (f"{m[k]:.1f} ms" if m[k] is not None else "–" for k in ("reply_p50_ms", "reply_p99_ms",
                                                                              "reply_max_ms"))  # fmt: skip
    return (
        f"; missions {row['missions_per_s']:g}/s: {m['replies_per_s']:.1f} replies/s, "
        f"reply p50 {p50} p99 {p99} max {top}"
        + (f", planned again {m['planner']['replanned']}" if m.get("planner") else "")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=50.0, help="the control rate, Hz (dt = 1/rate)")
    parser.add_argument("--path", default="mixed", choices=("line", "circle", "mixed"))
    parser.add_argument("--seconds", type=float, default=20.0, help="the measurement window")
    parser.add_argument("--warmup", type=float, default=8.0, help="seconds of commands before the window")
    parser.add_argument("--wires", default="columns,robot")
    parser.add_argument("--schedulings", default="idle,normal", help="fleet launch --scheduling values to compare")
    parser.add_argument("--viewer", action="store_true", help="also serve the live view, one client reading it")
    parser.add_argument("--no-record", action="store_true")
    parser.add_argument("--client", help=argparse.SUPPRESS)
    parser.add_argument("--derived-rate", type=float, default=None, help="Hz (default: the recorder's own)")
    parser.add_argument(
        "--missions", default="0",
        help="gotos a second sent round the fleet, comma-separated rates to compare (0: none), e.g. 0,100",
    )  # fmt: skip
    parser.add_argument(
        "--floor-seconds", type=float, default=None, help="the echo floor's run (default: as long as the window)"
    )
    args = parser.parse_args()
    if args.client:
        client_main(args.client)
        return
    floor = pingpong_floor(period=1.0 / args.rate, seconds=args.floor_seconds or args.seconds)
    print(f"floor: a bare zenoh-python echo between two processes at {args.rate:g} Hz misses "
          f"{100 * floor['missed_fraction']:.2f} % of periods (p50 {floor['p50_ms']:.2f} ms, "
          f"p99 {floor['p99_ms']:.2f} ms)", flush=True)  # fmt: skip
    rows = []
    runs = [(w, s, float(m)) for w in args.wires.split(",") for s in args.schedulings.split(",")
            for m in args.missions.split(",")]  # fmt: skip
    for wire, scheduling, missions in runs:
        row = measure(args.robots, wire, seconds=args.seconds, warmup=args.warmup, record=not args.no_record,
                      derived_rate=args.derived_rate, scheduling=scheduling, viewer=args.viewer,
                      missions=missions, rate=args.rate, path=args.path)  # fmt: skip
        row["missed_over_floor"] = (
            row["missed_fraction"] / floor["missed_fraction"] if floor["missed_fraction"] else None
        )
        rows.append(row)
        cores = ", ".join(f"{n} {c:.3f}" for n, c in sorted(row["cores"].items()))
        kept = row["recording"]
        print(f"wire={wire:<8} scheduling={scheduling:<6} N={args.robots} {args.rate:g} Hz "
              f"recorder={'on' if row['record'] else 'off'}"
              f"{' viewer=on' if args.viewer else ''}: commands/robot/s "
              f"min {row['commands_per_robot_per_s']['min']:.2f} mean {row['commands_per_robot_per_s']['mean']:.2f}; "
              f"missed {100 * row['missed_fraction']:.3f} % ({row['missed_periods']}/{row['periods']}); "
              f"cores {row['cores_total']:.3f} ({cores}); first command {row['first_command_s']:.1f} s"
              + ("" if kept is None else f"; recorded every odometry and command: {kept['every_message']}")
              + _missions_text(row), flush=True)  # fmt: skip
    machine = {"cpus": os.cpu_count(), "python": platform.python_version(), "machine": platform.machine()}
    print(json.dumps({"benchmark": "realtime", "machine": machine, "floor": floor, "rows": rows}))


if __name__ == "__main__":
    main()
