"""Faults of a real-time fleet: services killed with SIGKILL, garbage on every key, a bad robot table.

The kill tests start the planner, controller and robot-sim themselves, each
as its own process connected to a hub session of the test (router mode,
loopback, multicast scouting off: ``fault_helpers.FaultFleet``), so that one
of them can be killed by its pid while the hub watches the robots'
odometry, commands and status, the liveliness tokens and the services'
health answers. Each test restarts the killed service and checks that the
fleet recovers. The fleet is two robots (a line and a circle) that start on
their paths at 0.3 m/s, dt = 0.02 s.
"""

from __future__ import annotations

import ast
import json
import re
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh
from fault_helpers import (
    CALLBACK_LABELS,
    COMMAND_TIMEOUT,
    DT,
    GHOST,
    HARMLESS_LABELS,
    REFERENCE_TIMEOUT,
    SUBSCRIBER,
    FaultFleet,
    Garbage,
    assert_acceleration_box,
    in_order,
)
from fleet_helpers import run_cli
from mcap.reader import make_reader
from support import wait_for

from zentrack.schemas.columnar import COLUMNAR_KINDS, join_ids
from zentrack.schemas.health import ControllerHealth, Health
from zentrack.schemas.topics import parse_key
from zentrack.services.runtime import columnar
from zentrack.services.runtime.fleet_step import FleetStep

MARGIN = 0.2 + 3 * DT
"""Slack on a stopping time: the periods that detect and apply the brake, and the machine's pauses. On
this VM a bare 50 Hz loop wakes up to 57 ms late (bench_fleet.py's timer floor) and a brake crosses three
processes (robot-sim → controller → robot-sim); 0.1 s was once exceeded by one period (1.28 s against
1.26 s, planner killed)."""


@pytest.fixture
def fault_fleet(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[FaultFleet]:
    name = request.node.name.removeprefix("test_").replace("_", "-")[:40]
    fleet = FaultFleet(tmp_path, name)
    try:
        yield fleet
    finally:
        fleet.close()


def _stopping_bound(fleet: FaultFleet, robot_id: str, since: float, until: float, *, timeout: float) -> float:
    """timeout + max(|v|/a_max, |ω|/β_max) + margin, with the largest |v|, |ω| seen in [since, until]."""
    limits = fleet.fleet.robot_limits
    odometry = [a.message for a in fleet.observer.arrivals("odom", robot_id, since) if a.at <= until]
    v = max(abs(m.v) for m in odometry)
    omega = max(abs(m.omega) for m in odometry)
    return timeout + max(v / limits.a_max, omega / limits.beta_max) + MARGIN


@pytest.mark.system
@pytest.mark.timeout(60)
def test_controller_killed_robots_brake_within_bounds_then_recover(fault_fleet: FaultFleet) -> None:
    """kill -9 of the controller: every robot's watchdog brakes it to rest inside its acceleration box.

    From the odometry: |Δv/dt| ≤ a_max and |Δω/dt| ≤ β_max at every step of
    the run, and v = ω = 0 exactly within command_timeout + max(|v|/a_max,
    |ω|/β_max) + margin of the last command (stamps); each robot's status goes
    'braking' then 'stopped' and the robot-sim logs both (and the lost controller). A new controller
    process then brings every robot back to 'tracking' and to its reference
    (position error rebuilt from the messages with ``robot_run`` < 5 cm).
    """
    f = fault_fleet
    services = f.start_fleet()
    f.wait_tracking(steps=50)
    killed_at = f.kill9(services["controller"])

    for rid in f.ids:
        rest = f.wait_at_rest(rid, since=killed_at, timeout=COMMAND_TIMEOUT + 5.0)
        last_command = f.observer.messages("cmd", rid)[-1]
        bound = _stopping_bound(f, rid, killed_at - 0.2, time.monotonic(), timeout=COMMAND_TIMEOUT)
        took = rest.stamp - last_command.stamp
        assert took <= bound, f"{rid}: at rest {took:.3f} s after its last command, bound {bound:.3f} s"
        wait_for(
            lambda rid=rid: in_order(f.statuses(rid, killed_at), "braking", "stopped"),
            timeout=2.0,
            what=f"{rid}: status braking then stopped",
        )
    f.assert_running(services["planner"], services["robot-sim"])
    log = services["robot-sim"].stderr()
    for rid in f.ids:
        assert f"robot {rid}: tracking -> braking" in log and f"robot {rid}: braking -> stopped" in log, log
    assert "lost controller/controller" in log, log

    restarted_at = time.monotonic()
    controller = f.start("controller")
    f.wait_alive("controller", "controller", process=controller)
    f.wait_tracking(since=restarted_at)
    f.wait_converged(since=restarted_at, timeout=15.0)

    limits = f.fleet.robot_limits
    for rid in f.ids:
        checked = assert_acceleration_box(
            f.observer.messages("odom", rid), a_max=limits.a_max, beta_max=limits.beta_max, dt=DT
        )
        assert checked > 200, f"{rid}: only {checked} steps of odometry"
    f.assert_running(services["planner"], services["robot-sim"], controller)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_planner_killed_controller_brakes_then_recovers(fault_fleet: FaultFleet) -> None:
    """kill -9 of the planner: the controller and robot-sim stay up and answer health queries,
    the controller reports 'lost planner/planner' (health peers.lost and its log) and brakes
    every robot to rest on its stale reference; a new planner (same --epoch) brings every
    robot back to its reference (< 5 cm)."""
    f = fault_fleet
    services = f.start_fleet()
    f.wait_tracking(steps=50)
    killed_at = f.kill9(services["planner"])

    def controller_lost_planner() -> bool:
        health = f.health("controller")
        return health is not None and health.peers is not None and "planner/planner" in health.peers.lost

    wait_for(controller_lost_planner, timeout=5.0, what="controller health peers.lost to name planner/planner")
    for rid in f.ids:
        rest = f.wait_at_rest(rid, since=killed_at, timeout=REFERENCE_TIMEOUT + 5.0)
        last_reference = f.observer.messages("reference", rid)[-1]
        bound = _stopping_bound(f, rid, killed_at - 0.2, time.monotonic(), timeout=REFERENCE_TIMEOUT)
        took = rest.stamp - last_reference.stamp
        assert took <= bound, f"{rid}: at rest {took:.3f} s after its last reference, bound {bound:.3f} s"
    controller_health = f.require_health("controller")
    assert {r.state for r in (controller_health.robots or {}).values()} == {"braking"}, controller_health
    sim_health = f.require_health("robot-sim")
    assert sim_health.peers is not None and "planner/planner" in sim_health.peers.lost, sim_health
    f.assert_running(services["controller"], services["robot-sim"])
    log = services["controller"].stderr()
    assert "lost planner/planner" in log, log
    for rid in f.ids:
        assert f"robot {rid}: reference stale or missing, braking" in log, log

    restarted_at = time.monotonic()
    planner = f.start("planner")
    f.wait_alive("planner", "planner", process=planner)
    wait_for(
        lambda: (
            f.health("controller") is not None
            and {r.state for r in (f.require_health("controller").robots or {}).values()} == {"tracking"}
        ),
        timeout=10.0,
        what="the controller tracking every robot again",
    )
    f.wait_converged(since=restarted_at, timeout=15.0)
    assert "planner/planner is back" in services["controller"].stderr()
    limits = f.fleet.robot_limits
    for rid in f.ids:
        assert_acceleration_box(f.observer.messages("odom", rid), a_max=limits.a_max, beta_max=limits.beta_max, dt=DT)
    f.assert_running(services["controller"], services["robot-sim"], planner)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_robot_sim_killed_robots_leave_then_are_served_again(fault_fleet: FaultFleet) -> None:
    """kill -9 of the robot-sim: the planner and controller stay up and answer health queries,
    the controller logs each robot 'left' (health: inactive), and a new robot-sim (same --epoch)
    gets its robots commanded again: fresh commands flow and every robot reports 'tracking'."""
    f = fault_fleet
    services = f.start_fleet()
    f.wait_tracking(steps=50)
    f.kill9(services["robot-sim"])

    for rid in f.ids:
        wait_for(
            lambda rid=rid: f"robot {rid} left" in services["controller"].stderr(),
            timeout=5.0,
            what=f"the controller to log robot {rid} left",
        )
    f.assert_running(services["planner"], services["controller"])
    assert f.require_health("planner").robots, "planner health has no robots"
    robots = f.require_health("controller").robots or {}
    assert not any(r.active for r in robots.values()), robots

    restarted_at = time.monotonic()
    sim = f.start("robot-sim")
    f.wait_alive("robot-sim", "robot-sim", process=sim)
    f.wait_tracking(since=restarted_at, steps=50)
    now = time.time()
    for rid in f.ids:
        latest = f.observer.messages("cmd", rid)[-1]
        assert now - latest.stamp < 1.0, f"{rid}: newest command answers odometry {now - latest.stamp:.2f} s old"
    robots = f.require_health("controller").robots or {}
    assert all(r.active and r.state == "tracking" for r in robots.values()), robots
    f.assert_running(services["planner"], services["controller"], sim)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_frozen_controller_slow_consumer_never_stalls_the_fleet(fault_fleet: FaultFleet) -> None:
    """The slowest consumer: the controller stopped (SIGSTOP) for 1.5 s, its sockets unread. The
    robot-sim and planner are never held up (real-time publishers drop rather than block: odometry and
    references keep their 50 Hz), the robots' watchdog brakes them ('braking'), and when the controller
    runs again (SIGCONT) it drops the backlog of batches its robot-sim's newest one supersedes (counted:
    ``pacing.dropped``, ``superseded_odometry``; docs/reliability.md, *Overload*), refuses any odometry
    older than its timeout ('stale', counted), answers the newest, and every robot is back to 'tracking'
    and on its reference (< 5 cm)."""
    f = fault_fleet
    services = f.start_fleet()
    f.wait_tracking(steps=50)
    before = f.require_health("controller")
    frozen_at = f.freeze(services["controller"])
    wait_for(
        lambda: all("braking" in f.statuses(rid, frozen_at) for rid in f.ids),
        timeout=COMMAND_TIMEOUT + 2.0,
        what="every robot braking while the controller is frozen",
    )
    wait_for(lambda: time.monotonic() - frozen_at >= 1.5, timeout=2.0, what="1.5 s of freeze")
    thawed_at = f.thaw(services["controller"])
    frozen_for = thawed_at - frozen_at
    for rid in f.ids:
        for kind in ("odom", "reference"):
            during = [a for a in f.observer.arrivals(kind, rid, frozen_at) if a.at <= thawed_at]
            assert len(during) >= 0.8 * frozen_for / DT, f"{rid} {kind}: {len(during)} in {frozen_for:.2f} s"
    f.wait_tracking(since=thawed_at)
    f.wait_converged(since=thawed_at, timeout=15.0)
    health = f.require_health("controller")
    assert isinstance(health, ControllerHealth) and isinstance(before, ControllerHealth)
    assert health.pacing is not None and before.pacing is not None
    stale = health.rejected.get("stale", 0) - before.rejected.get("stale", 0)
    dropped = health.pacing.dropped - before.pacing.dropped  # steps, each superseding every robot's odometry
    assert dropped + stale > 0 and health.superseded_odometry >= before.superseded_odometry, health
    f.assert_running(*services.values())


@pytest.mark.system
@pytest.mark.timeout(60)
def test_recorder_killed_fleet_keeps_tracking(fault_fleet: FaultFleet, tmp_path: Path) -> None:
    """kill -9 of the recorder: nothing of the control loop waits on it. The planner, controller and
    robot-sim stay up and answer health queries, commands keep flowing (a second of them after the
    kill), no robot brakes and every robot stays on its reference (< 5 cm). What the cut file keeps
    is tests/test_log_tools.py's matter (``zentrack log recover``)."""
    f = fault_fleet
    recorder = f.start("recorder", "recorder", "--out", str(tmp_path / "cut.mcap"))
    f.wait_alive("recorder", "recorder", process=recorder)
    services = f.start_fleet()
    f.wait_tracking(steps=50)
    killed_at = f.kill9(recorder)
    wait_for(
        lambda: all(f.observer.count("cmd", rid, killed_at) >= 1.0 / DT for rid in f.ids),
        timeout=5.0,
        what="a second of commands after the recorder's kill",
    )
    f.assert_running(*services.values())
    for role in services:
        f.require_health(role)
    for rid in f.ids:
        assert "braking" not in f.statuses(rid, killed_at), f.statuses(rid, killed_at)
        errors = f.position_errors(rid, killed_at)
        assert errors.size >= 40 and errors.max() < 0.05, (rid, errors.size, errors.max())


GARBAGE = 10_000


def _rejected(health: Health) -> Counter[str]:
    return Counter(health.rejected)


def _mcap_counts(path: Path) -> Counter[str]:
    """Messages per channel topic of an MCAP file, read (and CRC-checked) to the end with the mcap library;
    every message of a per-robot channel must decode as its topic's message."""
    counts: Counter[str] = Counter()
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary section"
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            parsed = parse_key(channel.topic)
            if parsed is not None:
                decoded = msgspec.json.decode(message.data, type=parsed[2].schema)
                assert decoded.robot_id == parsed[1], (channel.topic, message.data)
        assert sum(summary.statistics.channel_message_counts.values()) == sum(counts.values())
    return counts


def _columnar_step(kind: str, sender: str, ids: list[str], fields: dict[str, float]) -> bytes:
    columns = COLUMNAR_KINDS[kind]
    values = tuple(np.full(len(ids), float(fields[name])) for name in columns.fields)
    return columnar.encode(columns, sender, join_ids(ids), np.full(len(ids), int(fields["seq"])), values)


def _broken_columns(columns: FleetStep, choice: int, rng: Any) -> tuple[bytes, str | None]:
    """A columnar batch spoiled as ``choice`` says: a NaN in one robot's entry, cut short, of version 2,
    or left valid (of ghost robots: each counted unknown_robot)."""
    if choice == 6:
        values = [v.copy() for v in columns.values]
        values[rng.randrange(len(values))][rng.randrange(len(columns))] = float("nan")
        return columnar.encode(columns.kind, columns.sender, columns.ids_key, columns.seq, tuple(values)), "non_finite"
    payload = columnar.encode_step(columns)
    if choice == 7:
        return payload[: rng.randrange(4, len(payload))], "malformed"
    if choice == 8:
        return payload[:4] + (2).to_bytes(4, "little") + payload[8:], "unsupported_version"
    return payload, None


def _bad_batches(fleet: str, robot_ids: list[str], seed: int) -> list[tuple[str, str, bytes, str | None]]:
    """(key, served by, payload, reason or None for a batch that is valid but of ghost robots only)."""
    import random

    rng = random.Random(seed)
    good = {
        "odom": {"seq": 5, "stamp": time.time(), "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0},
        "reference": {"seq": 5, "stamp": time.time(), "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0},
        "cmd": {"seq": 5, "stamp": 1.0, "linear_accel": 0.0, "angular_accel": 0.0},
    }
    served = {"odom": "controller", "reference": "controller", "cmd": "robot-sim"}
    made = []
    for n in range(1500):
        kind = rng.choice(sorted(good))
        sender = rng.choice(["intruder", "robot-sim", "planner", "controller"])
        real = [{**good[kind], "robot_id": rid} for rid in robot_ids]
        choice = n % 10
        if choice >= 6:  # the columnar wire: the same step of the real robots, or of ghosts, as arrays
            ids = robot_ids if choice < 9 else [f"ghost-{j}" for j in range(3)]
            columns = columnar.decode(COLUMNAR_KINDS[kind], _columnar_step(kind, sender, ids, good[kind]))
            payload, reason = _broken_columns(columns, choice, rng)
        elif choice == 0:
            junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
            payload, reason = b"\xff" + junk, "not_json"  # never a JSON value, whatever follows
        elif choice == 1:  # one NaN among the real robots' items: the batch is refused whole
            field = '"linear_accel": 0.0' if kind == "cmd" else '"x": 0.0'
            text = json.dumps({"sender": sender, "items": real}).replace(field, field.replace("0.0", "NaN"), 1)
            assert "NaN" in text
            payload, reason = text.encode(), "not_json"
        elif choice == 2:
            items = [*real, {**good[kind], "robot_id": "r0", "seq": -1}]
            payload, reason = json.dumps({"sender": sender, "items": items}).encode(), "out_of_range"
        elif choice == 3:  # the key says another sender: refused before any item is looked at
            payload, reason = json.dumps({"sender": "someone-else", "items": real}).encode(), "key_mismatch"
        elif choice == 4:
            payload, reason = json.dumps({"sender": sender, "items": {"r0": 1}}).encode(), "wrong_schema"
        else:  # valid, of robots that are not the fleet's: each item counted, nothing taken
            items = [{**good[kind], "robot_id": f"ghost-{j}"} for j in range(3)]
            payload, reason = json.dumps({"sender": sender, "items": items}).encode(), None
        if choice < 6:
            reason = "malformed"  # JSON on a batch key, however good or bad: the retired wire, refused whole
        made.append((f"zentrack/{fleet}/@batch/{kind}/{sender}", served[kind], payload, reason))
    return made


@pytest.mark.system
@pytest.mark.timeout(90)
def test_garbage_batches_are_counted_and_harmless(fault_fleet: FaultFleet) -> None:
    """1,500 bad batches on the batch keys of a running (batched) fleet, from senders that exist and
    that do not, JSON and columnar: random bytes, a NaN or a negative seq in one item among the real
    robots', a sender that is not the key's, items that are no array, a columnar batch cut short or of
    another version, and valid batches of ghost robots. No service
    crashes, no robot brakes or strays (errors < 5 cm), and each refused batch is counted once by
    the service that hears its kind (every JSON one as malformed, the JSON batch wire being retired;
    a columnar ghost batch once per item, as unknown_robot)."""
    f = fault_fleet
    services = f.start_fleet()
    f.wait_tracking(steps=25)
    before = {role: f.require_health(role) for role in ("controller", "robot-sim")}
    started = time.monotonic()
    expected: Counter[tuple[str, str]] = Counter()
    for i, (key, service, payload, reason) in enumerate(_bad_batches(f.name, f.ids, seed=20261212)):
        f.session.put(key, payload)
        if reason is None:
            expected[service, "unknown_robot"] += 3
        else:
            expected[service, reason] += 1
        if i % 100 == 99:
            time.sleep(0.05)  # about 1 s of garbage, over 50 control periods

    def grown(service: str) -> Counter[str]:
        health = f.health(service)
        return Counter() if health is None else _rejected(health) - _rejected(before[service])

    for service in ("controller", "robot-sim"):
        want = {reason: n for (s, reason), n in expected.items() if s == service}
        wait_for(
            lambda service=service, want=want: all(grown(service)[r] >= n for r, n in want.items()),
            timeout=10.0,
            what=f"{service} to count {want} (counted {dict(grown(service))})",
        )
    f.assert_running(*services.values())
    for rid in f.ids:
        assert "braking" not in f.statuses(rid, started), f.statuses(rid, started)
        errors = f.position_errors(rid, started)
        assert errors.size > 40 and errors.max() < 0.05, (rid, errors.max())


@pytest.mark.system
@pytest.mark.timeout(90)
def test_garbage_on_every_key_is_counted_and_harmless(fault_fleet: FaultFleet, tmp_path: Path) -> None:
    """10,000 random and malformed payloads on every per-robot key of a running fleet (the odometry,
    reference, command and status keys of both robots and of an unknown one): not JSON, binary junk,
    empty, truncated, NaN literals and strings, 1e400, out-of-range values, negative seq, wrong types,
    missing fields, another kind's message, bad robot ids, key/robot_id mismatches, unknown robots,
    replayed (out-of-order) messages, commands for steps not taken yet, duplicates, references with a
    huge seq. No service crashes (processes alive, health answers), the robots keep tracking (no
    'braking' status, position errors < 5 cm), and every refused message is counted: the controller's
    rejections grow by at least the garbage sent on odometry and reference keys, the robot-sim's by
    at least that on command keys, reason by reason for the ones the key decides (key_mismatch,
    unknown_robot, out_of_order). With the recorder (services/recorder/node.py), the MCAP file stays
    valid and holds exactly the valid messages the hub saw, channel by channel."""
    f = fault_fleet
    recording = tmp_path / "run.mcap"
    recorder = f.start("recorder", "recorder", "--out", str(recording))
    f.wait_alive("recorder", "recorder", process=recorder)
    services = f.start_fleet()
    f.wait_tracking(steps=75)  # replays need messages older than 1 s

    before = {role: f.require_health(role) for role in ("planner", "controller", "robot-sim")}
    garbage = Garbage(f, seed=20240611)
    publishers: dict[str, zenoh.Publisher] = {}
    sent: Counter[tuple[str, str]] = Counter()  # (service, label)
    skipped = 0
    started = time.monotonic()
    try:
        for i, (label, kind, robot_id) in enumerate(garbage.plan(GARBAGE)):
            payload = garbage.payload(label, kind, robot_id)
            if payload is None:
                skipped += 1
                continue
            valid = garbage.decodes(kind, robot_id, payload)
            assert valid == (label not in CALLBACK_LABELS or label == "unknown_robot"), (label, kind, payload)
            key = f"zentrack/{f.name}/{robot_id}/{kind}"
            if key not in publishers:
                publishers[key] = f.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            publishers[key].put(payload)
            service = SUBSCRIBER[kind]
            if service is not None and label not in HARMLESS_LABELS:
                sent[service, label] += 1
            if i % 250 == 249:
                time.sleep(0.05)  # pace: 10,000 in about 2 s, over 100 control periods
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    assert skipped < GARBAGE // 100, f"{skipped} payloads could not be made"
    expected = Counter()
    for (service, _), n in sent.items():
        expected[service] += n

    def counted(service: str) -> int:
        health = f.health(service)
        return -1 if health is None else sum(_rejected(health).values()) - sum(_rejected(before[service]).values())

    for service in ("controller", "robot-sim"):
        wait_for(
            lambda service=service: counted(service) >= expected[service],
            timeout=10.0,
            what=f"{service} to count {expected[service]} rejections (counted {counted(service)})",
        )
    f.assert_running(*services.values())
    after = {role: f.require_health(role) for role in ("planner", "controller", "robot-sim")}
    for service in ("controller", "robot-sim"):
        grown = _rejected(after[service]) - _rejected(before[service])
        received = after[service].received - before[service].received
        assert received >= expected[service], (service, received, expected[service])
        for label, reason in (("key_mismatch", "key_mismatch"), ("unknown_robot", "unknown_robot")):
            assert grown[reason] >= sent[service, label], (service, reason, grown, sent)
        assert grown["out_of_order"] >= sent[service, "replay"] + sent[service, "future_seq"], (service, grown)
    assert sum(_rejected(after["planner"]).values()) == 0, after["planner"]

    # The robots never noticed.
    for rid in f.ids:
        assert "braking" not in f.statuses(rid, started), f.statuses(rid, started)
        errors = f.position_errors(rid, started)
        assert errors.size > 50 and errors.max() < 0.05, (rid, errors.max())

    for role in ("robot-sim", "controller", "planner"):
        assert services[role].stop() == 0, services[role].report()

    def recorder_caught_up() -> bool:
        health = f.health("recorder")
        total = sum(f.observer.valid.values()) + sum(f.observer.invalid.values())
        return health is not None and health.received >= total and health.recording.queued == 0

    wait_for(recorder_caught_up, timeout=10.0, what="the recorder to receive every message the hub saw")
    assert recorder.stop() == 0, recorder.report()
    counts = _mcap_counts(recording)
    for rid in f.ids:
        for kind in ("odom", "reference", "cmd", "status"):
            key = f"zentrack/{f.name}/{rid}/{kind}"
            assert counts[key] == f.observer.valid[key], (key, counts[key], f.observer.valid[key])
    assert not any(f"/{GHOST}/" in topic for topic in counts), "a message of an unknown robot was recorded"


BAD_ROBOT_FLEET = """\
name = "refuse-one"

[[robots]]
id = "good-line"
path = "line"

[[robots]]
id = "bad-circle"
path = "circle"
omega_ref = 0.1
radius = 5.0

[[robots]]
id = "good-circle"
path = "circle"
y0 = 30.0
omega_ref = 0.1
"""


@pytest.mark.system
@pytest.mark.timeout(90)
def test_invalid_robot_refused_at_start_rest_of_fleet_runs(tmp_path: Path) -> None:
    """A robot table that does not validate (a circle with both omega_ref and radius): with
    --skip-invalid-robots, ``fleet launch`` refuses that robot alone with an error on stderr naming
    the robot and the file:line of its table, exits 0, and its --json summary holds the metrics of
    the valid robots (the refused one is not run); without the flag the whole launch is refused
    with exit code 2 and the same file:line."""
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(BAD_ROBOT_FLEET)
    line = BAD_ROBOT_FLEET.splitlines().index('id = "bad-circle"')  # the [[robots]] header is the line before
    where = f"{fleet_file}:{line}"
    out = tmp_path / "out.json"
    result = run_cli(
        "fleet", "launch", str(fleet_file), "--skip-invalid-robots", "--clock", "lockstep", "--duration", "3",
        "--json-out", str(out), "--log-dir", str(tmp_path / "logs"),
        timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    refusal = [row for row in result.stderr.splitlines() if "bad-circle" in row]
    assert refusal and where in refusal[0] and "refused" in refusal[0], result.stderr
    summary = json.loads(out.read_text())
    assert set(summary["robots"]) == {"good-line", "good-circle"}, summary["robots"]
    for robot_id, metrics in summary["robots"].items():
        assert metrics["steps"] == round(3 / DT), (robot_id, metrics)
        assert "final_position_error_m" in metrics, (robot_id, metrics)
    assert summary["failures"] == [], summary["failures"]

    strict = run_cli(
        "fleet", "launch", str(fleet_file), "--clock", "lockstep", "--duration", "3",
        "--json-out", str(tmp_path / "strict.json"), "--log-dir", str(tmp_path / "strict-logs"),
        timeout=60,
    )  # fmt: skip
    assert strict.returncode == 2, strict.stderr
    assert "Error:" in strict.stderr and "bad-circle" in strict.stderr and where in strict.stderr, strict.stderr
    assert not (tmp_path / "strict.json").exists()


@pytest.mark.timeout(10)
def test_failure_mode_table_names_tests_that_exist() -> None:
    """Every ``tests/FILE.py::test_name`` cited in docs/reliability.md's "Failure modes" section is a
    test function of that file, so the table cannot point at a test that was renamed or removed."""
    repo = Path(__file__).resolve().parents[1]
    text = (repo / "docs" / "reliability.md").read_text()
    assert text.startswith("# Reliability\n\n## Failure modes\n"), "the section opens the document"
    section = text.split("## Failure modes\n", 1)[1].split("\n## ", 1)[0]
    cited = set(re.findall(r"`(tests/\w+\.py)::(test_\w+)`", section))
    assert len(cited) >= 15, cited
    for path, name in sorted(cited):
        tree = ast.parse((repo / path).read_text())
        names = {node.name for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}
        assert name in names, f"docs/reliability.md cites {path}::{name}, which is not there"
