"""The log tools on real files and real processes: replay, process replay, kill -9 and recovery, garbage.

* ``log replay`` into a subscriber of our own: the recorded payloads, per
  robot and batches alike, byte for byte, in the recorded order, with the
  recorded timing scaled;
* ``read_streams`` and process replay give the same per robot whether the
  robots talked batched or on their own keys;
* ``log check`` fails on a run recorded with other controller parameters
  (batched wire), and a real-time run checks and reports like the launcher
  on both wires;
* a ``zentrack recorder`` process killed with SIGKILL mid-run: ``log recover``
  makes a valid, indexed file of everything up to at most a second before;
* garbage published on the fleet's keys: counted, kept apart, never in a
  typed channel; the recorder lives on and its file stays valid;
* the writer and ``recover`` on every cut of a file.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
import zenoh
from fleet_helpers import (
    Started,
    free_port,
    robot_table,
    run_cli,
    start_cli,
    wait_for_alive,
    write_fleet,
    zenoh_session,
)
from log_helpers import ENCODE, Item, assert_valid_mcap, step_messages, wire_items
from mcap.reader import make_reader
from support import approx_metrics, batch_payload, loopback_options, wait_for
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.schemas.health import RecorderHealth, decode_health
from zentrack.schemas.messages import Odometry, ReferencePosture
from zentrack.schemas.settings import ServiceSettings
from zentrack.schemas.topics import ODOMETRY, REFERENCE, parse_batch_key, parse_key
from zentrack.services.controller.logic import ControllerLogic
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.logs.errors import LogError
from zentrack.services.logs.layout import METADATA_RECORDING
from zentrack.services.logs.process_replay import DEFAULT_TOLERANCE, process_replay
from zentrack.services.logs.reader import McapLog
from zentrack.services.logs.recover import recover
from zentrack.services.logs.streams import read_streams, run_columns
from zentrack.services.recorder.logic import FleetRecording
from zentrack.services.runtime.inbox import steps_of
from zentrack.services.runtime.transport import zenoh_config


def _fleet_toml(path: Path, name: str, robots: int) -> tuple[Path, FleetConfig]:
    fleet = generated_fleet(robots=robots, path="mixed", name=name)
    rows = [
        robot_table(r.id, path=r.path, y0=r.y0, **({"omega_ref": r.omega_ref} if r.omega_ref is not None else {}))
        for r in fleet.robots
    ]
    return write_fleet(path, name, rows), fleet


def _synthetic_items(fleet: FleetConfig, *, steps: int, span_s: float, wire: str) -> list[Item]:
    """``steps`` lockstep steps spread over ``span_s``: per robot (``wire`` robot), or every robot but the last
    batched and the last on its own keys, as an outside robot among zentrack's (``wire`` mixed)."""
    start = time.time_ns()
    last = fleet.robots[-1].id
    items: list[Item] = []
    for k in range(steps):
        at = start + int(k * span_s / steps * 1e9)
        for j, (kind, messages) in enumerate(step_messages(fleet, k, stamp=k * 0.02).items()):
            batched = [m for m in messages if wire == "mixed" and m.robot_id != last]  # type: ignore[attr-defined]
            single = [m for m in messages if m not in batched]
            if batched:
                items += wire_items(fleet.name, kind, batched, at + 100 * j, batched=True)
            items += wire_items(fleet.name, kind, single, at + 100 * j + 10, batched=False)
        if k == steps // 2:
            items.append((at + 5, f"zentrack/{fleet.name}/{fleet.robots[0].id}/odom", b"not json"))
    return items


def _synthetic_recording(
    path: Path, fleet: FleetConfig, *, steps: int, span_s: float, chunk_size: int, wire: str = "robot"
) -> None:
    """A recording made by the recorder's write path from messages of our own, spread over ``span_s``."""
    items = _synthetic_items(fleet, steps=steps, span_s=span_s, wire=wire)
    with path.open("wb") as handle:
        recording = FleetRecording(handle, fleet, clock="lockstep", chunk_size=chunk_size)
        for j in range(0, len(items), 50):
            recording.write(items[j : j + 50])
            if j % 300 == 0:
                recording.flush()
        recording.finish()


def _raw_messages(path: Path, wanted: Any = None) -> list[tuple[str, bytes]]:
    """The raw channels' messages in file order; ``wanted(topic)`` picks channels."""
    with McapLog(path) as log:
        topics = [c.topic for c in log.raw_channels() if wanted is None or wanted(c.topic)]
        return [(m.channel.topic, m.message.data) for m in log.messages(topics)]


def _all_messages(path: Path) -> list[tuple[str, bytes, int]]:
    with path.open("rb") as handle:
        return [(c.topic, m.data, m.log_time) for _, c, m in make_reader(handle).iter_messages(log_time_order=False)]


def _listening_subscriber(port: int, *keys: str) -> tuple[Any, list[tuple[str, bytes, float]], list[Any]]:
    """A session listening on ``port`` with one subscriber per key expression, all into one list."""
    session = zenoh.open(zenoh_config(loopback_options(listen=[f"tcp/127.0.0.1:{port}"])))
    received: list[tuple[str, bytes, float]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            received.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    return session, received, [session.declare_subscriber(key, on_sample) for key in keys]


def _wait_for(received: list[Any], count: int, timeout: float = 5.0) -> None:
    wait_for(lambda: len(received) >= count, timeout=timeout, what=f"{count} messages on the subscribers")
    time.sleep(0.2)  # and nothing more comes


# -- replay ------------------------------------------------------------------------


@pytest.mark.system
@pytest.mark.timeout(60)
def test_replay_delivers_the_recorded_payloads_in_order(tmp_path: Path) -> None:
    fleet = generated_fleet(robots=3, path="mixed", name="replay")
    recording = tmp_path / "run.mcap"
    _synthetic_recording(recording, fleet, steps=60, span_s=1.0, chunk_size=8192, wire="mixed")
    expected = _raw_messages(recording)
    assert len(expected) == 60 * 3 * 2  # per step and kind: a batch of two robots, and the third robot's own
    assert sum(1 for topic, _ in expected if parse_batch_key(topic) is not None) == 60 * 3
    port = free_port()
    # A wildcard never matches the verbatim @batch chunk: the batches need their own subscriber.
    session, received, subscribers = _listening_subscriber(port, "zentrack/replay/**", "zentrack/replay/@batch/**")
    try:
        flags = ["--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"]
        result = run_cli("log", "replay", str(recording), "--speed", "4", *flags, timeout=40)
        assert result.returncode == 0, result.stdout + result.stderr
        assert f"replayed {len(expected)} of {len(expected)} messages" in result.stdout
        _wait_for(received, len(expected))
        got = list(received)
        # Byte for byte, in order, not the derived or rejected. Order is kept within each subscriber:
        # zenoh-python calls each subscriber's callback from a thread of its own.
        assert sorted((k, p) for k, p, _ in got) == sorted(expected)
        for batch in (False, True):
            assert [(k, p) for k, p, _ in got if (parse_batch_key(k) is not None) == batch] == [
                (k, p) for k, p in expected if (parse_batch_key(k) is not None) == batch
            ]
        spread = got[-1][2] - got[0][2]
        assert 0.15 < spread < 2.0, spread  # 1 s recorded, played 4x faster
        for pattern, wanted in (
            ("zentrack/replay/*/odom", lambda t: parse_key(t) is not None and t.endswith("/odom")),
            ("zentrack/replay/@batch/odom/*", lambda t: parse_batch_key(t) is not None and "/odom/" in t),
        ):
            received.clear()
            result = run_cli("log", "replay", str(recording), "--fast", "--topics", pattern, *flags, timeout=40)
            assert result.returncode == 0, result.stdout + result.stderr
            only = _raw_messages(recording, wanted)
            assert len(only) == 60
            _wait_for(received, len(only))
            assert [(k, p) for k, p, _ in received] == only, pattern
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        session.close()


# -- process replay ------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_streams_and_process_replay_are_the_same_on_both_wires(tmp_path: Path) -> None:
    """A batch expands into each robot's lists at its place in the receive order: nothing downstream sees the wire."""
    fleet = generated_fleet(robots=3, path="mixed", name="wires")
    results = {}
    for wire in ("robot", "mixed"):
        path = tmp_path / f"{wire}.mcap"
        _synthetic_recording(path, fleet, steps=40, span_s=0.4, chunk_size=16384, wire=wire)
        with McapLog(path) as log:
            streams = read_streams(log)
            only_r1 = read_streams(log, robots=["r1"])
        assert set(streams) == {"r0", "r1", "r2"} and set(only_r1) == {"r1"}
        for robot in streams.values():
            times = [t for t, _ in robot.odometry + robot.references + robot.commands]
            assert len(times) == 3 * 40
            for entries in (robot.odometry, robot.references, robot.commands):
                assert [m.seq for _, m in entries] == list(range(40))
                assert [t for t, _ in entries] == sorted(t for t, _ in entries)
        check = process_replay(streams, fleet, clock="lockstep")
        results[wire] = (
            {rid: (r.odometry, r.references, r.commands) for rid, r in streams.items()},
            only_r1["r1"].odometry,
            {
                rid: run_columns(r, origin=0.0, reference_timeout=fleet.services.reference_timeout)
                for rid, r in streams.items()
            },
            check.robots,
        )
    robot, mixed = results["robot"], results["mixed"]
    strip = {rid: tuple([m for _, m in entries] for entries in lists) for rid, lists in robot[0].items()}
    assert strip == {rid: tuple([m for _, m in entries] for entries in lists) for rid, lists in mixed[0].items()}
    assert [m for _, m in robot[1]] == [m for _, m in mixed[1]]
    for rid in robot[2]:
        for name, values in robot[2][rid].items():
            np.testing.assert_array_equal(values, mixed[2][rid][name], err_msg=f"{rid} {name}")
    assert robot[3] == mixed[3] and all(r.steps == 40 for r in robot[3].values())


@pytest.mark.system
@pytest.mark.timeout(90)
def test_log_check_fails_on_a_run_recorded_with_other_controller_params(tmp_path: Path) -> None:
    robots = [
        robot_table("a", path="line", ey0=1.0, etheta0=0.523, v0=1.0),
        robot_table("b", path="circle", y0=30.0, omega_ref=0.1, ey0=-0.7, etheta0=0.3, v0=0.6),
    ]
    tuned = write_fleet(tmp_path / "tuned.toml", "tuned", robots, "[controller]\nA = 5.0\nc_e = 0.8\n")
    baseline = write_fleet(tmp_path / "baseline.toml", "tuned", robots)
    recording = tmp_path / "tuned.mcap"
    launch = run_cli("fleet", "launch", str(tuned), "--clock", "lockstep", "--duration", "3", "--record",
                     str(recording), "--log-dir", str(tmp_path / "logs"), timeout=75)  # fmt: skip
    assert launch.returncode == 0, launch.stdout + launch.stderr
    with McapLog(recording) as log:
        assert log.batch_channels(), "fleet launch talks batched by default"
    own = run_cli("log", "check", str(recording), "--json", timeout=45)
    assert own.returncode == 0, own.stdout + own.stderr
    assert json.loads(own.stdout)["params"]["A"] == 5.0
    other = run_cli("log", "check", str(recording), "--params", str(baseline), "--json", timeout=45)
    assert other.returncode == 1, other.stdout + other.stderr
    result = json.loads(other.stdout)
    assert not result["passed"] and result["max_difference"] > 1e-3
    assert result["params"]["A"] == 1.0 and result["steps"] == 2 * 150
    assert all(r["first_seq_over"] is not None for r in result["robots"].values())


@pytest.mark.system
@pytest.mark.timeout(90)
@pytest.mark.parametrize("wire", ["columns", "robot"])
def test_real_time_run_checks_and_reports_like_the_launcher(tmp_path: Path, wire: str) -> None:
    """Real time: the controller's reference races its odometry; the check still pins the controller down."""
    fleet_file, _ = _fleet_toml(tmp_path / "fleet.toml", "live", robots=3)
    recording, summary = tmp_path / "live.mcap", tmp_path / "live.json"
    launch = run_cli(
        "fleet", "launch", str(fleet_file), "--duration", "4", "--start-delay", "3", "--record", str(recording),
        "--wire", wire, "--json-out", str(summary), "--log-dir", str(tmp_path / "logs"), timeout=75,
    )  # fmt: skip
    assert launch.returncode == 0, launch.stdout + launch.stderr
    with McapLog(recording) as log:
        assert bool(log.batch_channels()) == (wire == "columns")
    check = run_cli("log", "check", str(recording), "--json", timeout=45)
    assert check.returncode == 0, check.stdout + check.stderr
    result = json.loads(check.stdout)
    assert result["tolerance"] == 1e-4 and result["max_difference"] < 1e-5
    assert result["steps"] > 3 * 100
    # The planner sends each step's reference half a period before its odometry: nearly every step is raced,
    # and checked all the same; ambiguous only where the possible orders disagree (none, or a few, in a run).
    robots = result["robots"].values()
    assert sum(r["raced"] for r in robots) > result["steps"] // 2, result["robots"]
    assert result["ambiguous"] == sum(r["ambiguous"] for r in robots) <= result["steps"] // 100, result["robots"]
    changed = run_cli("log", "check", str(recording), "--ce", "0.505", "--json", timeout=45)
    assert changed.returncode == 1, changed.stdout + changed.stderr
    assert json.loads(changed.stdout)["max_difference"] > 1e-3
    out = tmp_path / "report"
    report = run_cli("log", "report", str(recording), "--out", str(out), timeout=60)
    assert report.returncode == 0, report.stdout + report.stderr
    reported, launched = (
        json.loads((out / "metrics.json").read_text())["robots"],
        json.loads(summary.read_text())["robots"],
    )
    assert set(reported) == set(launched)
    for robot, figures in launched.items():
        # The launcher sums each robot's squared errors as the run goes, the report all at once: the
        # same figures to the last few ulps (the order of a float sum).
        assert reported[robot] == approx_metrics(figures, rel=1e-12, abs=0), robot


def _gap_recording(path: Path, fleet: FleetConfig, *, steps: int, gap: range) -> None:
    """A real-time run of ``fleet`` with no reference in the steps ``gap``, written by the recorder's
    write path. Its commands are the controller logic's, with the fleet's ``[services]``, fed as a
    controller receives: reference k, then odometry k, 1 ms after the period's tick. The recorder
    gets them in the other order (odometry k at 2 ms, reference k at 3 ms, the command at 4 ms): a
    reference racing its odometry, as in a live run."""
    dt = fleet.controller.dt
    epoch = time.time() - 60.0
    paths = ReferencePaths.from_specs(fleet.robots)
    controller = ControllerLogic(fleet, clock="real-time")
    items: list[Item] = []
    for k in range(steps):
        tick = epoch + k * dt
        at = int(tick * 1e9)
        p = posture_at(paths, np.full(len(fleet.robots), k * dt))
        references = [
            ReferencePosture(robot_id=r.id, seq=k, stamp=tick, x=float(p.x[i]), y=float(p.y[i]),
                             theta=float(p.theta[i]), v=float(p.v[i]), omega=float(p.omega[i]))
            for i, r in enumerate(fleet.robots)
        ] if k not in gap else []  # fmt: skip
        odometry = [
            Odometry(robot_id=r.id, seq=k, stamp=tick, x=float(p.x[i]) - 0.2, y=float(p.y[i]) + 0.3,
                     theta=float(p.theta[i]) + 0.1, v=0.9 * float(p.v[i]), omega=float(p.omega[i]))
            for i, r in enumerate(fleet.robots)
        ]  # fmt: skip
        received = tick + 0.001
        controller.receive(steps_of([(REFERENCE, m) for m in references]), wall=received, now=received)
        controller.receive(steps_of([(ODOMETRY, m) for m in odometry]), wall=received, now=received)
        commands = controller.compute(now=received).commands
        items += wire_items(fleet.name, "odom", odometry, at + 2_000_000, batched=False)
        items += wire_items(fleet.name, "reference", references, at + 3_000_000, batched=False)
        items += wire_items(fleet.name, "cmd", commands, at + 4_000_000, batched=False)
    with path.open("wb") as handle:
        recording = FleetRecording(handle, fleet, clock="real-time", epoch=epoch)
        recording.write(items)
        recording.finish()


@pytest.mark.system
@pytest.mark.timeout(60)
def test_log_check_judges_a_run_with_its_recorded_reference_timeout(tmp_path: Path) -> None:
    """A run made with reference_timeout = 0.2 s ([services]) and a 0.3 s gap in the references: its
    controller braked for the last periods of the gap. ``log check`` replays it with the recorded 0.2
    and passes, though the recorder got every reference after its odometry (the end of the gap only
    matches in the order the controller had); judged with the old fixed 0.5 s it would not match."""
    base = generated_fleet(robots=2, path="mixed", name="gap")
    fleet = msgspec.structs.replace(base, services=ServiceSettings(reference_timeout=0.2))
    recording = tmp_path / "gap.mcap"
    _gap_recording(recording, fleet, steps=120, gap=range(50, 65))  # 15 periods of 20 ms: 0.3 s
    with McapLog(recording) as log:
        recorded = log.fleet()
        streams = read_streams(log)
    assert recorded.services.reference_timeout == 0.2 and log.clock == "real-time"
    result = process_replay(streams, recorded, clock="real-time", tolerance=DEFAULT_TOLERANCE["real-time"])
    assert result.passed and result.steps == 2 * 120, result
    # Steps 60-64 (and 59, 0.2 s after step 49 up to the rounding of the stamps): the newest
    # reference, step 49's, more than 0.2 s older than the odometry.
    assert all(5 <= r.braked <= 6 and r.no_reference == 0 for r in result.robots.values()), result.robots
    # Step 65, the gap's end, is the one the recording cannot settle: braking (the recorded order) and
    # tracking (the controller's) are both possible, and they differ.
    assert all(r.ambiguous == 1 for r in result.robots.values()), result.robots
    old = msgspec.structs.replace(recorded, services=ServiceSettings(reference_timeout=0.5))
    judged_old = process_replay(streams, old, clock="real-time", tolerance=DEFAULT_TOLERANCE["real-time"])
    assert not judged_old.passed and judged_old.max_diff > 1e-3
    assert all(r.braked == 0 for r in judged_old.robots.values())
    check = run_cli("log", "check", str(recording), "--json", timeout=45)
    assert check.returncode == 0, check.stdout + check.stderr
    cli = json.loads(check.stdout)
    assert cli["passed"] and cli["steps"] == 2 * 120 and all(r["braked"] >= 5 for r in cli["robots"].values())


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
@pytest.mark.timeout(60)
def test_a_raced_step_is_ambiguous_only_where_its_possible_orders_disagree(tmp_path: Path) -> None:
    """The recorder gets every reference 1 ms after its odometry (the controller had it before): each step is
    raced. With no gap every order gives the recorded command (within the tolerance): no step is ambiguous.
    Only the end of a gap, braking in one order and tracking in the other, is."""
    fleet = msgspec.structs.replace(generated_fleet(robots=2, path="mixed", name="race"),
                                    services=ServiceSettings(reference_timeout=0.2))  # fmt: skip
    for gap, ambiguous in ((range(0), 0), (range(50, 65), 1)):
        recording = tmp_path / f"race-{len(gap)}.mcap"
        _gap_recording(recording, fleet, steps=120, gap=gap)
        with McapLog(recording) as log:
            streams = read_streams(log)
        result = process_replay(streams, fleet, clock="real-time", tolerance=DEFAULT_TOLERANCE["real-time"])
        assert result.passed and result.steps == 2 * 120, result.robots
        assert all(r.raced >= 120 - len(gap) for r in result.robots.values()), result.robots  # all but the gap
        assert result.ambiguous == 2 * ambiguous and all(r.ambiguous == ambiguous for r in result.robots.values())


# -- durability ----------------------------------------------------------------------


def _start_recorder(tmp_path: Path, fleet_file: Path, out: Path, port: int, *extra: str) -> Started:
    return start_cli(
        "recorder", "--out", str(out), "--fleet", str(fleet_file), "--clock", "real-time",
        "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", *extra,
        out_dir=tmp_path, name="recorder",
    )  # fmt: skip


@pytest.mark.system
@pytest.mark.timeout(90)
def test_kill_9_of_the_recorder_loses_at_most_a_second_and_recover_fixes_the_file(tmp_path: Path) -> None:
    fleet_file, fleet = _fleet_toml(tmp_path / "fleet.toml", "durable", robots=4)
    out, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    port = free_port()
    recorder = _start_recorder(tmp_path, fleet_file, out, port)
    published: list[tuple[str, int, float]] = []  # robot, seq, wall time of the put
    try:
        with zenoh_session(f"tcp/127.0.0.1:{port}") as session:
            wait_for_alive(session, "durable", "recorder", timeout=30, process=recorder)
            publishers = {
                r.id: session.declare_publisher(f"zentrack/durable/{r.id}/odom",
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                for r in fleet.robots
            }  # fmt: skip
            period, k = 0.01, 0
            started = time.time()
            killed_at = None
            while killed_at is None:
                for robot in fleet.robots:
                    message = Odometry(robot_id=robot.id, seq=k, stamp=time.time(), x=0.01 * k, y=robot.y0,
                                       theta=0.0, v=1.0, omega=0.0)  # fmt: skip
                    publishers[robot.id].put(ENCODE(message))
                    published.append((robot.id, k, time.time()))
                k += 1
                if time.time() - started > 3.0:
                    recorder.kill()  # SIGKILL to its process group, mid-run
                    killed_at = time.time()
                time.sleep(max(0.0, started + k * period - time.time()))
            for publisher in publishers.values():
                publisher.undeclare()
        assert recorder.popen.returncode == -signal.SIGKILL
    finally:
        recorder.kill()
    assert out.stat().st_size > 0
    broken = run_cli("log", "info", str(out), timeout=30)
    assert broken.returncode != 0 and "log recover" in broken.stderr
    result = run_cli("log", "recover", str(out), "-o", str(fixed), timeout=30)
    assert result.returncode == 0, result.stdout + result.stderr
    messages = _all_messages(fixed)
    recovered = [m for m in messages if m[0].endswith("/odom")]
    assert f"recovered {len(messages)} messages" in result.stdout
    assert_valid_mcap(fixed)  # summary, CRC-clean chunks, message indexes pointing at the messages
    got = {(parse_key(t)[1], msgspec.json.decode(p, type=Odometry).seq) for t, p, _ in recovered}  # type: ignore[index]
    assert len(got) == len(recovered), "no message twice"
    newest = max(at for rid, seq, at in published if (rid, seq) in got)
    assert killed_at - newest < 1.0, f"the newest message recovered was put {killed_at - newest:.2f} s before the kill"
    lost = [(rid, seq) for rid, seq, at in published if at < killed_at - 1.0 and (rid, seq) not in got]
    assert not lost, f"{len(lost)} messages published more than 1 s before the kill are missing: {lost[:5]}"
    assert len(got) >= 4 * 100  # a good part of the three seconds is there
    # And the recovered file is a recording like any other: the log tools read it.
    info = run_cli("log", "info", str(fixed), "--json", timeout=30)
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["fleet"] == "durable"


# -- garbage ----------------------------------------------------------------------------

GARBAGE: list[tuple[str, bytes]] = [
    ("r0/odom", b""),
    ("r0/odom", b"not json at all"),
    ("r0/odom", b"\xff\xfe\x00\x01 binary"),
    ("r0/odom", b"[]"),
    ("r0/odom", b'{"robot_id": "r0"}'),
    ("r0/odom", b'{"robot_id":"r0","seq":1,"stamp":1e999,"x":0,"y":0,"theta":0,"v":0,"omega":0}'),
    ("r0/odom", b'{"robot_id":"r0","seq":1,"stamp":1.0,"x":1e7,"y":0,"theta":0,"v":0,"omega":0}'),
    ("r0/odom", b'{"robot_id":"r0","seq":-4,"stamp":1.0,"x":0,"y":0,"theta":0,"v":0,"omega":0}'),
    ("r0/odom", b'{"robot_id":"r1","seq":1,"stamp":1.0,"x":0,"y":0,"theta":0,"v":0,"omega":0}'),
    ("r0/cmd", b'{"robot_id":"r0","seq":1,"stamp":1.0,"linear_accel":"fast","angular_accel":0}'),
    ("r0/reference", b"[" * 5000 + b"]" * 5000),
    ("r0/reference", b"x" * 1_000_000),
    ("ghost/odom", b'{"robot_id":"ghost","seq":1,"stamp":1.0,"x":0,"y":0,"theta":0,"v":0,"omega":0}'),
    ("r0/bogus", b"{}"),
]


def _odometry_batch(sender: str, *robots: str, x: float = 0.0) -> bytes:
    """A columnar odometry batch (values unchecked: a bad one is the receiver's to refuse)."""
    odometry = [Odometry(robot_id=r, seq=1, stamp=1.0, x=x, y=0.0, theta=0.0, v=0.0, omega=0.0) for r in robots]
    return batch_payload(odometry, sender)


BATCH_GARBAGE: list[tuple[str, bytes, str]] = [
    ("@batch/odom/robot-sim", b"not cdr", "malformed"),
    ("@batch/odom/robot-sim", b'{"sender":"robot-sim","items":[]}', "malformed"),  # a JSON batch: the retired wire
    ("@batch/odom/robot-sim", _odometry_batch("robot-sim", "r0", x=1e7), "out_of_range"),
    ("@batch/odom/robot-sim", _odometry_batch("robot-sim-2", "r0"), "key_mismatch"),
    ("@batch/odom/robot-sim", _odometry_batch("robot-sim", "r0", "ghost"), "unknown_robot"),
    ("@batch/odom/other-sim", b"[]", "malformed"),
    ("@batch/status/robot-sim", b"{}", "bad_key"),
]
"""Batches that fail: each is rejected whole, with the reason given."""


@pytest.mark.system
@pytest.mark.timeout(90)
def test_garbage_on_the_fleet_keys_is_counted_kept_apart_and_the_file_stays_valid(tmp_path: Path) -> None:
    fleet_file, _ = _fleet_toml(tmp_path / "fleet.toml", "dirty", robots=2)
    out = tmp_path / "dirty.mcap"
    port = free_port()
    recorder = _start_recorder(tmp_path, fleet_file, out, port)
    valid = 0
    try:
        with zenoh_session(f"tcp/127.0.0.1:{port}") as session:
            wait_for_alive(session, "dirty", "recorder", timeout=30, process=recorder)

            def put(key: str, payload: bytes) -> None:
                session.put(f"zentrack/dirty/{key}", payload, congestion_control=zenoh.CongestionControl.BLOCK)

            for round_ in range(3):  # valid messages before, between and after the garbage
                for k in range(20):
                    seq = round_ * 20 + k
                    put("r0/odom", ENCODE(Odometry(robot_id="r0", seq=seq, stamp=float(seq), x=0.0, y=0.0,
                                                   theta=0.0, v=1.0, omega=0.0)))  # fmt: skip
                    valid += 1
                # A valid batch of both robots each round: the batches' channel must hold exactly these.
                put("@batch/odom/robot-sim", _odometry_batch("robot-sim", "r0", "r1", x=float(round_)))
                if round_ < 2:
                    for key, payload in GARBAGE:
                        put(key, payload)
                    for key, payload, _ in BATCH_GARBAGE:
                        put(key, payload)
                    # Valid, if odd: a seq beyond 64 bits (the schema sets no upper bound).
                    put("r0/odom", ENCODE(Odometry(robot_id="r0", seq=2**70 + round_, stamp=-1.0, x=0.0, y=0.0,
                                                   theta=0.0, v=0.0, omega=0.0)))  # fmt: skip
                    valid += 1
                time.sleep(0.2)
            time.sleep(0.5)
            replies = list(session.get("zentrack/dirty/@health/recorder/recorder", timeout=5.0))
            assert replies and replies[0].ok is not None, "the recorder still answers"
            health = decode_health(replies[0].ok.payload.to_bytes())
        assert recorder.popen.poll() is None, recorder.report()
        assert isinstance(health, RecorderHealth), health
        assert sum(health.rejected.values()) == 2 * (len(GARBAGE) + len(BATCH_GARBAGE))
        for reason in ("not_json", "wrong_schema", "malformed", "out_of_range", "key_mismatch", "unknown_robot",
                       "bad_key"):  # fmt: skip
            assert health.rejected.get(reason), (reason, health.rejected)
        recorded = {kind: n for kind, n in health.recording.recorded.items() if n}
        assert recorded == {"odom": valid + 3 * 2}  # a batch counts its items
        assert recorder.stop(grace=10) == 0, recorder.report()
    finally:
        recorder.kill()
    messages = _all_messages(out)
    with out.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}
    typed = [m for m in messages if parse_key(m[0]) is not None]
    assert len(typed) == valid and {t for t, _, _ in typed} == {"zentrack/dirty/r0/odom"}
    validator = jsonschema.Draft202012Validator(json.loads(schemas["zentrack/dirty/r0/odom"].data))  # type: ignore[union-attr]
    for _, payload, _ in typed:
        validator.validate(json.loads(payload))
        assert msgspec.json.decode(payload, type=Odometry).robot_id == "r0"
    batches = [(t, p) for t, p, _ in messages if parse_batch_key(t) is not None]
    assert batches == [("zentrack/dirty/@batch/odom/robot-sim", _odometry_batch("robot-sim", "r0", "r1", x=float(i)))
                       for i in range(3)]  # fmt: skip
    assert schemas["zentrack/dirty/@batch/odom/robot-sim"].name == "zentrack_msgs/msg/OdometryColumns"  # type: ignore[union-attr]
    rejected = [json.loads(p) for t, p, _ in messages if t == "zentrack/dirty/@rejected"]
    assert len(rejected) == 2 * (len(GARBAGE) + len(BATCH_GARBAGE))
    # In order within each wire (the recorder's two subscribers are called from threads of their own).
    on_robot_keys = [(r["key"], r["size"]) for r in rejected if "/@batch/" not in r["key"]]
    assert on_robot_keys[: len(GARBAGE)] == [(f"zentrack/dirty/{k}", len(p)) for k, p in GARBAGE]
    on_batch_keys = [(r["key"], r["size"], r["reason"]) for r in rejected if "/@batch/" in r["key"]]
    assert on_batch_keys[: len(BATCH_GARBAGE)] == [(f"zentrack/dirty/{k}", len(p), why) for k, p, why in BATCH_GARBAGE]
    assert not any(c.topic.endswith("/other-sim") for c in summary.channels.values())  # garbage opens no channel
    assert all(len(r["payload"]) <= 4 * 4096 // 3 + 4 for r in rejected)  # base64 of at most 4 KiB
    assert_valid_mcap(out)


# -- the writer and recover on every cut ---------------------------------------------------


@pytest.mark.timeout(60)
def test_recover_makes_a_valid_file_from_any_cut(tmp_path: Path) -> None:
    fleet = generated_fleet(robots=3, path="mixed", name="cut")
    whole = tmp_path / "whole.mcap"
    _synthetic_recording(whole, fleet, steps=40, span_s=0.5, chunk_size=4096, wire="mixed")
    assert_valid_mcap(whole)
    original = _all_messages(whole)
    with McapLog(whole) as log:
        whole_counts = log.batch_items()
    assert whole_counts
    data = whole.read_bytes()
    previous = -1
    for cut in sorted({*range(0, len(data), max(1, len(data) // 60)), len(data) - 1, len(data)}):
        broken, fixed = tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
        broken.write_bytes(data[:cut])
        if cut < 8:
            with pytest.raises(LogError, match="is empty" if cut == 0 else "the start of MCAP's magic"):
                recover(broken, fixed)
            continue
        result = recover(broken, fixed)
        messages = _all_messages(fixed)
        assert result.messages == len(messages)
        assert messages == original[: len(messages)], f"cut at {cut}: not a prefix of the recording"
        assert len(messages) >= previous
        previous = len(messages)
        if result.complete:
            assert len(messages) == len(original) and result.dropped_bytes == 0
        elif any(parse_batch_key(m[0]) for m in messages):
            with McapLog(fixed) as log:
                assert log.robots() == ["r0", "r1", "r2"]
                if METADATA_RECORDING in log.metadata:
                    # Cut after the recorder's closing metadata (in the summary): its counts survive whole.
                    assert log.batch_items() == whole_counts
                else:
                    # Without it, the robots in batches are taken to be the fleet's, and the counts are unknown.
                    assert log.batch_items() is None
    assert previous == len(original)
    full = recover(whole, tmp_path / "again.mcap")
    assert full.complete and full.dropped_bytes == 0 and full.messages == len(original)
    with McapLog(tmp_path / "again.mcap") as log:
        assert log.fleet() == fleet and log.run["clock"] == "lockstep"


@pytest.mark.system
@pytest.mark.timeout(30)
def test_recover_refuses_what_is_not_mcap(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, this is not MCAP" * 10)
    result = run_cli("log", "recover", str(junk), "-o", str(tmp_path / "out.mcap"), timeout=30)
    assert result.returncode == 2 and "not an MCAP file" in result.stderr
    missing = run_cli("log", "info", str(tmp_path / "nothing.mcap"), timeout=30)
    assert missing.returncode == 2 and "cannot read" in missing.stderr


def _log_command(command: str, file: Path, *options: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["log", command, str(file), *options], env={"COLUMNS": "200", "NO_COLOR": "1"})
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result.exit_code, " ".join(result.stderr.split())  # joined, in case a long line is wrapped


@pytest.mark.system  # takes a second or more: the fast tier stays under a minute
@pytest.mark.timeout(60)
def test_a_file_that_is_not_a_whole_recording_is_named_for_what_it_is(tmp_path: Path) -> None:
    """Empty, not MCAP, or an MCAP file cut short: each said so, and only the last sent to ``log recover``."""
    whole = tmp_path / "whole.mcap"
    _synthetic_recording(whole, generated_fleet(robots=2, path="line", name="cut"), steps=10, span_s=0.1,
                         chunk_size=4096)  # fmt: skip
    files = {"empty": tmp_path / "empty.mcap", "toml": tmp_path / "fleet.toml", "cut": tmp_path / "cut.mcap"}
    files["empty"].write_bytes(b"")
    files["toml"].write_text('name = "demo"\n[[robots]]\nid = "r0"\n')
    files["cut"].write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    expected = {
        "empty": f"{files['empty']} is empty (0 bytes), not an MCAP recording",
        "toml": f"{files['toml']} is not an MCAP file: it starts with b'name = \"demo\"\\n[[', not MCAP's magic",
        "cut": f"{files['cut']} is an MCAP file cut short: MCAP's magic at its start, but no footer and summary",
    }
    readers = {"info": [], "check": [], "report": ["-o", str(tmp_path / "report")], "replay": []}
    for name, file in files.items():
        for command, options in readers.items():
            code, stderr = _log_command(command, file, *options)
            assert code == 2 and expected[name] in stderr, (name, command, stderr)
            assert ("zentrack log recover" in stderr) == (name == "cut"), (name, command, stderr)
            assert "()" not in stderr and "invalid magic" not in stderr
    for name in ("empty", "toml"):
        result = CliRunner().invoke(app, ["log", "recover", str(files[name]), "-o", str(tmp_path / "fixed.mcap")])
        assert result.exit_code == 2 and expected[name] in " ".join(result.stderr.split()), result.stderr
        assert not (tmp_path / "fixed.mcap").exists()
    recovered = CliRunner().invoke(app, ["log", "recover", str(files["cut"]), "-o", str(tmp_path / "fixed.mcap")])
    assert recovered.exit_code == 0, recovered.output
    assert _log_command("info", tmp_path / "fixed.mcap")[0] == 0
