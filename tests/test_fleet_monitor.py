"""The launcher's fleet monitor holds what a run needs in memory that does not grow with the run.

The monitor's intake (``_received``, what its Zenoh callback calls, then
``ingest``) is fed a fleet's batches step by step, for one run and for a run
ten times longer, on either wire: the memory it keeps afterwards (its tally's
arrays, and what tracemalloc sees allocated and not freed), its peak, and what
it holds before a collection (garbage, CPython's free lists) are the same. Its figures are
those of ``run_record`` on the same messages; its subscribers are undeclared
and its session closed.
"""

from __future__ import annotations

import gc
import os
import random
import threading
import time
import tracemalloc

import msgspec
import pytest
from support import approx_metrics, batch_payload, decode_batch, loopback_session

from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.topics import (
    BATCH_TOPIC_BY_KIND,
    COMMAND,
    COMMAND_BATCH,
    ODOMETRY_BATCH,
    REFERENCE_BATCH,
    TOPIC_BY_KIND,
)
from zentrack.services.core.run_record import robot_run, run_metrics
from zentrack.services.fleet.monitor import FleetMonitor
from zentrack.services.runtime.scheduling import thread_policy

FLEET = "mem"
ROBOTS = 20
DT = 0.02
EPOCH = 1.7e9
TIMEOUT = 0.5
WARMUP = 300  # steps: every robot known, steps closed and references evicted, every path taken once


def step_payloads(k: int, rng: random.Random, wire: str = "columns") -> list[tuple[str, bytes]]:
    """One step of a fleet on ``wire`` (columnar batches, or ``robot``: per robot): its references, odometry and
    commands, as keys and bytes."""
    stamp, t = EPOCH + k * DT, k * DT
    refs, odometry, commands = [], [], []
    for i in range(ROBOTS):
        rid, y = f"r{i}", 3.0 * i
        refs.append(ReferencePosture(robot_id=rid, seq=k, stamp=stamp, x=t, y=y, theta=0.0, v=1.0, omega=0.0))
        error = 0.5 / (1.0 + t)
        odometry.append(Odometry(
            robot_id=rid, seq=k, stamp=stamp, x=t - error * rng.random(), y=y + error * rng.uniform(-1, 1),
            theta=0.1 * error, v=1.0, omega=rng.uniform(-0.2, 0.2),
        ))  # fmt: skip
        commands.append(AccelerationCommand(
            robot_id=rid, seq=k, stamp=stamp, linear_accel=rng.uniform(-0.3, 0.3), angular_accel=rng.uniform(-1, 1)
        ))  # fmt: skip
    if wire == "robot":
        by_kind = {"reference": refs, "odom": odometry, "cmd": commands}
        return [(TOPIC_BY_KIND[kind].key(FLEET, m.robot_id), msgspec.json.encode(m)) for kind, messages in
                by_kind.items() for m in messages]  # fmt: skip
    return [
        (REFERENCE_BATCH.key(FLEET, "planner"), batch_payload(refs, "planner")),
        (ODOMETRY_BATCH.key(FLEET, "robot-sim"), batch_payload(odometry, "robot-sim")),
        (COMMAND_BATCH.key(FLEET, "controller"), batch_payload(commands, "controller")),
    ]


def feed(monitor: FleetMonitor, steps: range, *, every: int = 3, wire: str = "columns") -> None:
    """The ``steps`` into the monitor's intake, ingested every ``every`` steps as the launcher's loop does."""
    rng = random.Random(steps.start)
    for k in steps:
        for key, payload in step_payloads(k, rng, wire):
            monitor._received(key, payload)
        if k % every == every - 1:
            monitor.ingest()
    monitor.ingest()


def retained_after(steps: int, wire: str) -> tuple[int, int, int, int]:
    """(tally bytes, bytes still allocated, peak bytes, bytes allocated before a collection) of a monitor fed
    ``steps`` steps on ``wire``, as tracemalloc counts them (CPython's free lists included)."""
    with loopback_session() as session:
        monitor = FleetMonitor(session, FLEET, reference_timeout=TIMEOUT)
        try:
            feed(monitor, range(WARMUP), wire=wire)
            # A full collection empties CPython's free lists too: both runs start from the same state. The
            # collector is off while fed, so that what the intake leaves (garbage, free lists grown) is all
            # seen, not freed at a point that depends on allocation counts.
            gc.collect()
            gc.disable()
            tracemalloc.start()
            try:
                baseline = tracemalloc.get_traced_memory()[0]
                feed(monitor, range(WARMUP, WARMUP + steps), wire=wire)
                held, peak = tracemalloc.get_traced_memory()
                gc.collect()
                current = tracemalloc.get_traced_memory()[0]
            finally:
                tracemalloc.stop()
                gc.enable()
            assert monitor.message_counts()["odom"] == ROBOTS * (WARMUP + steps)
            assert monitor.robot_metrics("r0", time_origin=EPOCH) is not None
            return monitor.tally.retained_bytes(), current - baseline, peak - baseline, held - baseline
        finally:
            monitor.close()


@pytest.mark.system  # takes seconds: the fast tier stays under a minute
@pytest.mark.parametrize("wire", ["robot", "columns"])
def test_the_monitor_memory_does_not_grow_with_the_run(wire: str) -> None:
    """100 steps and 1000 steps of 20 robots: the same arrays, the same memory kept, the same peak.

    The margins are a few kB: a tuple of six fed to CPython's free list per batch (``tuple`` of a generator,
    as the columnar decoder once built its columns) grows it by 176 kB over 1000 steps."""
    short, long = retained_after(100, wire), retained_after(1000, wire)
    assert long[0] == short[0]  # the tally's arrays: sized by the fleet, not by the run
    assert long[1] < short[1] + 32 * 1024, (short, long)  # what is left allocated
    assert long[2] < short[2] + 32 * 1024, (short, long)  # the peak: one pass, not the run
    assert long[3] < short[3] + 32 * 1024, (short, long)  # before a collection: no garbage, no free list grown
    # What a run that kept every message would hold, for scale: 1000 steps x 20 robots x 3 messages.
    assert long[1] < 1000 * ROBOTS * 3 * 50


def test_the_monitor_reports_the_figures_of_run_record(tmp_path: object) -> None:
    """Batched and per-robot messages, repeats and a garbled one: run_record's metrics and message counts."""
    rng = random.Random(7)
    sent: list[tuple[str, bytes]] = []
    for k in range(400):
        sent.extend(step_payloads(k, rng))
        if k % 50 == 0:  # the same step again, per robot, for one robot: the last received counts
            command = AccelerationCommand(robot_id="r1", seq=k, stamp=EPOCH + k * DT, linear_accel=0.3, angular_accel=0)
            sent.append((COMMAND.key(FLEET, "r1"), msgspec.json.encode(command)))
    sent.append((ODOMETRY_BATCH.key(FLEET, "robot-sim"), b"{not json"))
    sent.append((ODOMETRY_BATCH.key(FLEET, "robot-sim"), b'{"sender": "robot-sim", "items": []}'))  # retired
    with loopback_session() as session:
        monitor = FleetMonitor(session, FLEET, reference_timeout=TIMEOUT)
        try:
            for i, (key, payload) in enumerate(sent):
                monitor._received(key, payload)
                if i % 7 == 0:
                    monitor.ingest()
            decoded: dict[str, list[object]] = {"odom": [], "reference": [], "cmd": []}
            for key, payload in sent:
                kind = key.split("/")[-2] if "@batch" in key else key.split("/")[-1]
                schema = {"odom": Odometry, "reference": ReferencePosture, "cmd": AccelerationCommand}[kind]
                try:
                    items = (
                        decode_batch(BATCH_TOPIC_BY_KIND[kind], payload).messages()
                        if "@batch" in key
                        else [msgspec.json.decode(payload, type=schema)]
                    )
                except msgspec.DecodeError:
                    continue
                decoded[kind].extend(items)
            fleet = monitor.fleet_metrics(time_origin=EPOCH)  # what the launcher's table takes: one pass
            assert fleet == {f"r{i}": monitor.robot_metrics(f"r{i}", time_origin=EPOCH) for i in range(ROBOTS)}
            for rid in ("r0", "r1", f"r{ROBOTS - 1}"):
                streams = {k: [m for m in v if getattr(m, "robot_id", None) == rid] for k, v in decoded.items()}
                want = run_metrics(
                    robot_run(streams["odom"], streams["reference"], streams["cmd"], time_origin=EPOCH,
                              reference_timeout=TIMEOUT)
                )  # fmt: skip
                got = fleet[rid]
                assert want is not None and got is not None
                assert got["steps"] == want["steps"] == 400
                assert got == approx_metrics(want, abs=1e-9, rel=0), rid
            assert monitor.message_counts() == {k: len(v) for k, v in decoded.items()}
            assert sum(monitor.counters.rejected.values()) == 2
            latest = monitor.latest_odometry()
            assert set(latest) == {f"r{i}" for i in range(ROBOTS)} and latest["r0"].seq == 399
            with pytest.raises(ValueError, match="keeps no rows"):
                monitor.robot_columns("r0", time_origin=EPOCH)  # no trace asked for: only the metrics
        finally:
            monitor.close()


def test_the_tally_thread_folds_in_what_comes_in_the_normal_class_and_stops_with_the_monitor() -> None:
    """``start_tally``: what the callbacks keep is ingested by the thread alone, which stays in the normal
    class (an idle launcher thread holding the GIL would stall the launcher); a Zenoh callback's lock (who
    is alive) is not the tally's, so it never waits for that thread."""
    with loopback_session() as session:
        monitor = FleetMonitor(session, FLEET, reference_timeout=TIMEOUT)
        try:
            monitor.start_tally(interval=0.02)
            thread = monitor._tally_thread
            assert thread is not None and thread.native_id is not None
            rng = random.Random(3)
            for k in range(50):
                for key, payload in step_payloads(k, rng):
                    monitor._received(key, payload)
            deadline = time.monotonic() + 10
            while monitor._raw and time.monotonic() < deadline:
                time.sleep(0.01)
            assert not monitor._raw  # taken by the thread: nothing here called ingest
            with monitor._tally_lock:
                assert monitor._counts["odom"] == ROBOTS * 50
            if hasattr(os, "SCHED_IDLE"):
                assert thread_policy(thread.native_id) == "normal"
                assert thread_policy() == "normal"
            with monitor._tally_lock:  # the tally thread busy: who is alive still answers at once
                answered = threading.Event()
                asking = threading.Thread(target=lambda: (monitor.alive_of("robot-sim"), answered.set()))
                asking.start()
                assert answered.wait(timeout=2.0)
                asking.join()
        finally:
            monitor.close()
        assert not thread.is_alive()


def test_the_clock_the_launcher_knows_pairs_an_outside_robot_stamping_from_0_by_stamp() -> None:
    """A real-time fleet and an outside robot whose clock starts at 0, its planner's seqs 5 ahead of its own:
    told ``clock="real-time"``, the monitor pairs it by stamp, as ``robot_run`` with that clock (``log report``
    from the recording's metadata); left to guess, its stamps say lockstep and it pairs by seq."""
    rng = random.Random(11)
    sent: list[tuple[str, bytes]] = []
    outside: dict[str, list[object]] = {"odom": [], "reference": [], "cmd": []}
    for k in range(200):
        sent.extend(step_payloads(k, rng))
        t = k * DT
        messages = {
            "reference": ReferencePosture(robot_id="outside", seq=k + 5, stamp=t, x=t, y=0, theta=0, v=1, omega=0),
            "odom": Odometry(robot_id="outside", seq=k, stamp=t, x=t - 0.01, y=0.02, theta=0.0, v=1.0, omega=0.0),
            "cmd": AccelerationCommand(robot_id="outside", seq=k, stamp=t, linear_accel=0.1, angular_accel=0.0),
        }
        for kind, message in messages.items():
            outside[kind].append(message)
            sent.append((TOPIC_BY_KIND[kind].key(FLEET, "outside"), msgspec.json.encode(message)))
    got: dict[str, object] = {}
    with loopback_session() as session:
        for clock in ("real-time", None):
            monitor = FleetMonitor(session, FLEET, reference_timeout=TIMEOUT, clock=clock)
            try:
                for key, payload in sent:
                    monitor._received(key, payload)
                got[str(clock)] = monitor.robot_metrics("outside", time_origin=0.0)
                assert monitor.robot_metrics("r0", time_origin=EPOCH) is not None
            finally:
                monitor.close()
    for clock in ("real-time", None):
        want = run_metrics(robot_run(outside["odom"], outside["reference"], outside["cmd"], time_origin=0.0,
                                     clock=clock, reference_timeout=TIMEOUT))  # fmt: skip
        assert want is not None and got[str(clock)] == approx_metrics(want, abs=1e-9, rel=0), clock
    assert got["real-time"] != got["None"]  # the guess pairs it by seq: other errors


def test_a_tally_that_falls_behind_holds_at_most_its_bound_and_counts_what_it_dropped(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Payloads that come while the tally is a bound's worth behind are dropped and counted (``monitor_behind``),
    never held: the launcher's memory stays bounded at any load. Once the tally has caught up, it takes again."""
    monkeypatch.setattr("zentrack.services.fleet.monitor.RAW_LIMIT_BYTES", 20_000)
    rng = random.Random(3)
    with loopback_session() as session:
        monitor = FleetMonitor(session, FLEET, reference_timeout=TIMEOUT)
        try:
            sent = 0
            for k in range(200):  # no ingest: the tally has stalled
                for key, payload in step_payloads(k, rng):
                    monitor._received(key, payload)
                    sent += 1
            held = len(monitor._raw)
            assert 0 < held < sent
            assert sum(len(p) for _, p in monitor._raw) <= 20_000 + max(len(p) for _, p in monitor._raw)
            assert monitor.counters.rejected["monitor_behind"] == sent - held
            monitor.ingest()  # caught up: the next step is taken whole
            for key, payload in step_payloads(200, rng):
                monitor._received(key, payload)
            assert len(monitor._raw) == 3 and monitor.counters.rejected["monitor_behind"] == sent - held
        finally:
            monitor.close()
