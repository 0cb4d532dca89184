"""Real-time fleets over Zenoh: convergence, an outside robot, robots joining and leaving.

* A generated fleet of four robots (lines and circles) converges in 10 s.
* One real-time fleet (one simulated robot, three ``external`` ones) runs
  for 12 s with ``--listen`` on a free loopback port; the example program of
  docs/protocol.md plays the outside robots:

  - ``outside`` starts as soon as the fleet's controller is alive and must
    converge (the example joins a running fleet);
  - ``quitter`` starts at once too and is killed mid-run (a robot leaving);
  - ``late`` starts once commands flow (a robot joining mid-run) and must
    converge.
"""

from __future__ import annotations

import ast
import json
import re
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fleet_helpers import (
    EXAMPLE,
    PROTOCOL_DOC,
    Started,
    fleet_session,
    free_port,
    read_json,
    robot_table,
    run_cli,
    start_cli,
    start_example,
    write_fleet,
)
from support import wait_for

from zentrack.schemas.fleet import load_fleet

CONVERGED_M = 0.05


@pytest.mark.system
@pytest.mark.timeout(60)
def test_realtime_fleet_of_four_converges(tmp_path: Path) -> None:
    out = tmp_path / "out.json"
    result = run_cli(
        "fleet", "launch", "--robot-count", "4", "--path", "mixed", "--duration", "10", "--json-out", str(out),
        "--log-dir", str(tmp_path / "logs"),
        timeout=50,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = read_json(out)
    assert summary["clock"] == "real-time"
    assert summary["failures"] == [] and summary["events"] == [], summary
    assert set(summary["exit_codes"].values()) == {0}, summary["exit_codes"]
    # The robot simulator ending the run at its duration is not "lost".
    assert "lost" not in result.stderr, result.stderr
    # Nor, in the services' final health, is a peer the launcher stopped at the end: the controller sees the
    # planner leave (or is stopping itself by then), the robot-sim ends before either.
    for service in ("controller", "robot-sim"):
        peers = summary["services"][service]["peers"]
        assert peers["lost"] == [], (service, peers)
    assert set(summary["services"]["controller"]["peers"]["left"]) <= {"planner/planner"}
    assert len(summary["robots"]) == 4
    for robot_id, metrics in summary["robots"].items():
        # 10 s at 50 Hz: allow for a few periods lost in start-up and shutdown.
        assert metrics["steps"] >= 450, (robot_id, metrics)
        assert metrics["final_position_error_m"] < CONVERGED_M, (robot_id, metrics)


# -- the outside robots ----------------------------------------------------------

FLEET = "outside"
DURATION = 12.0
DT = 0.02


class FleetTraffic:
    """Counts the messages seen per robot and kind, on both wires, and when the first came.

    Per-robot keys zentrack/<fleet>/*/* and batches zentrack/<fleet>/@batch/*/* (each item counts
    for its robot): the outside robots use the first, zentrack's own services the second.
    """

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self._lock = threading.Lock()
        self.counts: Counter[tuple[str, str]] = Counter()
        self.own_key: Counter[tuple[str, str]] = Counter()  # of those, the ones on the robot's own key
        self.first: dict[tuple[str, str], float] = {}
        self.epoch: float | None = None  # the paths' start, Unix time: a reference's stamp - seq dt
        self.subscriber = session.declare_subscriber(f"zentrack/{fleet}/*/*", self._on_sample)
        self.batch_subscriber = session.declare_subscriber(f"zentrack/{fleet}/@batch/*/*", self._on_batch)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        _, _, robot_id, kind = str(sample.key_expr).split("/")
        with self._lock:
            self.own_key[robot_id, kind] += 1
        self._count(robot_id, kind, sample.payload.to_bytes())

    def _on_batch(self, sample: zenoh.Sample) -> None:
        kind = str(sample.key_expr).split("/")[3]
        for item in json.loads(sample.payload.to_bytes())["items"]:
            self._count(item["robot_id"], kind, item)

    def _count(self, robot_id: str, kind: str, message: bytes | dict[str, Any]) -> None:
        with self._lock:
            self.counts[robot_id, kind] += 1
            self.first.setdefault((robot_id, kind), time.time())
            if kind == "reference" and self.epoch is None:
                found = json.loads(message) if isinstance(message, bytes) else message
                self.epoch = found["stamp"] - found["seq"] * DT

    def close(self) -> None:
        self.subscriber.undeclare()
        self.batch_subscriber.undeclare()

    def count(self, robot_id: str, kind: str) -> int:
        with self._lock:
            return self.counts[robot_id, kind]

    def count_own_key(self, robot_id: str, kind: str) -> int:
        with self._lock:
            return self.own_key[robot_id, kind]

    def startup_latency(self, robot_id: str, started: float) -> float:
        """Seconds from starting a robot's process to its first odometry on the wire."""
        with self._lock:
            return self.first[robot_id, "odom"] - started


@dataclass
class OutsideRun:
    returncode: int
    summary: dict[str, Any]
    controller_log: str
    launcher: Started
    robots: dict[str, Started]
    own_key_references: dict[str, int]  # references each robot's own key carried (the default, batch, wire)


@pytest.fixture(scope="module")
def outside_run(tmp_path_factory: pytest.TempPathFactory) -> OutsideRun:
    tmp = tmp_path_factory.mktemp("outside")
    fleet_file = write_fleet(
        tmp / "fleet.toml",
        FLEET,
        [
            robot_table("sim", path="line"),
            robot_table("outside", path="line", y0=30.0, external=True, ex0=0.0, ey0=1.0, etheta0=0.523),
            robot_table("late", path="circle", y0=60.0, omega_ref=0.1, external=True, ey0=-0.5, etheta0=-0.2),
            robot_table("quitter", path="line", y0=90.0, external=True),
        ],
    )
    fleet = load_fleet(fleet_file)
    assert fleet.controller.dt == DT
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out, logs = tmp / "out.json", tmp / "logs"
    launcher = start_cli(
        "fleet", "launch", str(fleet_file), "--duration", str(DURATION), "--listen", endpoint,
        "--json-out", str(out), "--log-dir", str(logs), "--trace-dir", str(tmp / "traces"),
        out_dir=tmp, name="launcher",
    )  # fmt: skip
    robots: dict[str, Started] = {}
    started: dict[str, float] = {}

    def example(robot_id: str, errors: tuple[float, ...] = ()) -> None:
        started[robot_id] = time.time()
        robots[robot_id] = start_example(endpoint, FLEET, robot_id, errors, out_dir=tmp)

    own_key: dict[str, int] = {}
    try:
        with fleet_session(launcher, port, FLEET) as session:
            traffic = FleetTraffic(session, FLEET)
            # The fleet is up: each outside robot places itself at its fleet entry's initial errors to the
            # first reference on its own key (the default wire is batch: this key is the planner's copy).
            spec = fleet.robot("outside")
            example("outside", (spec.ex0, spec.ey0, spec.etheta0))
            example("quitter")
            # A robot joining a running fleet, 1 s into the paths: it starts next to its reference then.
            wait_for(lambda: traffic.count("late", "reference") >= 50, timeout=30, what="1 s of references")
            late = fleet.robot("late")
            example("late", (late.ex0, late.ey0, late.etheta0))
            wait_for(lambda: traffic.count("late", "cmd") >= 50, timeout=30, what="commands for late")
            # A robot leaving mid-run: gone without a goodbye.
            robots["quitter"].kill()
            own_key = {rid: traffic.count_own_key(rid, "reference") for rid in ("sim", "outside", "late")}
            traffic.close()
        returncode = launcher.wait(timeout=DURATION + 30)
    finally:
        for process in robots.values():
            process.stop()
        launcher.stop()
    assert out.is_file(), launcher.report()
    return OutsideRun(returncode, read_json(out), (logs / "controller.log").read_text(), launcher, robots, own_key)


@pytest.mark.system
@pytest.mark.timeout(90)
def test_outside_robot_example_joins_and_converges(outside_run: OutsideRun) -> None:
    assert outside_run.returncode == 0, outside_run.launcher.report()
    metrics = outside_run.summary["robots"]["outside"]
    assert metrics.get("steps", 0) > 0.7 * DURATION / 0.02, metrics
    assert metrics["final_position_error_m"] < CONVERGED_M, metrics
    # The simulated robot of the same fleet converges too: the outside robots did not disturb it.
    assert outside_run.summary["robots"]["sim"]["final_position_error_m"] < CONVERGED_M
    # On the default (batch) wire, the outside robots' references came on their own keys; the simulated one's
    # only in the batch.
    own = outside_run.own_key_references
    assert own["outside"] >= 50 and own["late"] >= 50 and own["sim"] == 0, own  # counted until quitter left


@pytest.mark.system
@pytest.mark.timeout(90)
def test_robot_joining_and_leaving_mid_run(outside_run: OutsideRun) -> None:
    run = outside_run
    assert run.returncode == 0, run.launcher.report()
    assert run.summary["failures"] == [], run.summary
    # The robot that joined late converges.
    assert run.summary["robots"]["late"]["final_position_error_m"] < CONVERGED_M, run.summary["robots"]["late"]
    # The robot that left has the metrics of the steps it ran.
    quitter = run.summary["robots"]["quitter"]
    assert 50 <= quitter.get("steps", 0) < 0.7 * DURATION / 0.02, quitter
    # The controller saw both.
    for robot_id in ("outside", "late", "quitter"):
        assert f"robot {robot_id} joined" in run.controller_log, run.controller_log
    assert re.search(r"robot quitter left", run.controller_log), run.controller_log
    assert not re.search(r"robot (outside|late) left", run.controller_log), run.controller_log
    assert "lost robot/quitter" in run.summary["events"], run.summary["events"]
    launcher_says = run.launcher.stderr() + run.launcher.stdout()
    assert "lost robot/quitter" in launcher_says, launcher_says  # told as it happened
    assert not re.search(r"lost robot(-sim)?/(sim|outside|late|robot-sim)\b", launcher_says), launcher_says
    assert run.robots["quitter"].popen.returncode == -signal.SIGKILL


# -- the example is the one in the docs --------------------------------------------


def protocol_doc_example() -> str:
    """The Python block of the "## An outside robot" section of docs/protocol.md."""
    section = PROTOCOL_DOC.read_text().split("\n## An outside robot\n", 1)
    assert len(section) == 2, "docs/protocol.md has no '## An outside robot' section"
    blocks = re.findall(r"^```python\n(.*?)^```$", section[1].split("\n## ", 1)[0], flags=re.DOTALL | re.MULTILINE)
    assert len(blocks) == 1, "the outside robot section must hold exactly one Python block"
    return blocks[0]


@pytest.mark.timeout(10)
def test_protocol_doc_example_is_the_example_file() -> None:
    source = EXAMPLE.read_text()
    assert protocol_doc_example() == source, "docs/protocol.md and docs/examples/outside_robot.py differ"
    assert len(source.splitlines()) < 45  # short enough to read in one screen
    imported = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            imported.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    assert imported <= {"zenoh", "json", "math", "time", "sys"}, imported
