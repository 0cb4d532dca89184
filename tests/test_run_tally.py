"""The incremental tally of a run (``fleet.run_tally``) gives the figures of the batch rebuilding.

``RunTally`` keeps each robot's metrics as its messages come, in bounded
memory; ``run_record.robot_run`` + ``run_metrics`` rebuild them from every
message of the run. On the same sequence, fed in passes of random sizes, both
must agree to 1e-9, on an awkward sequence: messages out of order, repeated
odometry and commands with other values (the last received counts),
references missing for longer than the timeout, repeated and out of order, a
planner restarted (its seq from 0 again), a robot whose odometry starts
before its first reference, one that leaves while its references go on, one
that never gets a command; in real time and in lockstep.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from support import approx_metrics

from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.settings import Clock
from zentrack.services.core.run_record import robot_run, run_metrics
from zentrack.services.fleet.run_tally import KINDS, LAG, Kind, MessageColumns, RunTally

DT = 0.02
TIMEOUT = 0.25
EPOCH = 1.7e9
STEPS = 700  # several times the rings: steps and references are closed and evicted many times over


@dataclass
class Arrival:
    at: float  # receive time: the order of the sequence
    kind: Kind
    message: Any


def _odometry(rid: str, seq: int, stamp: float, rng: random.Random, scale: float) -> Odometry:
    t = seq * DT
    error = scale * math.exp(-t / 3.0) + (0.2 if rng.random() < 0.01 else 0.0)  # landing, with rare spikes
    return Odometry(
        robot_id=rid, seq=seq, stamp=stamp, x=t + error * rng.uniform(-1, 1), y=error * rng.uniform(-1, 1),
        theta=0.1 * error * rng.uniform(-1, 1), v=1.0 + rng.uniform(-0.1, 0.1), omega=rng.uniform(-0.5, 0.5),
    )  # fmt: skip


def _reference(rid: str, seq: int, stamp: float, t: float, rng: random.Random) -> ReferencePosture:
    return ReferencePosture(
        robot_id=rid, seq=seq, stamp=stamp, x=t + rng.uniform(-1e-3, 1e-3), y=0.0, theta=rng.uniform(-1e-3, 1e-3),
        v=1.0, omega=rng.choice([0.0, 0.1]),
    )  # fmt: skip


def _command(rid: str, seq: int, stamp: float, rng: random.Random) -> AccelerationCommand:
    return AccelerationCommand(
        robot_id=rid, seq=seq, stamp=stamp, linear_accel=rng.uniform(-0.3, 0.3), angular_accel=rng.uniform(-1.2, 1.2)
    )


def awkward_run(clock: str, seed: int, *, epoch: float = EPOCH) -> list[Arrival]:
    """Every message of five robots, in a receive order that is not the send order (real-time stamps from
    ``epoch``)."""
    rng = random.Random(seed)
    arrivals: list[Arrival] = []

    def stamp_of(seq: int) -> float:
        return epoch + seq * DT if clock == "real-time" else seq * DT

    def jitter() -> float:
        return rng.expovariate(1 / 0.04) if rng.random() < 0.3 else rng.uniform(0.0, 0.01)  # up to ~20 steps late

    for rid in ("steady", "gappy", "leaver", "early", "mute"):
        scale = rng.uniform(0.05, 1.0)
        last_step = 250 if rid == "leaver" else STEPS
        first_reference = 15 if rid == "early" else 0
        restart = 400  # the planner restarts: its seq from 0 again, stamps go on
        for k in range(STEPS):
            now = k * DT
            gap = rid == "gappy" and (100 <= k < 140 or 300 <= k < 306)  # longer than the timeout, then shorter
            if k >= first_reference and not gap:
                ref_seq = k if clock == "lockstep" or k < restart else k - restart
                if clock == "lockstep" and rid == "gappy" and k % 17 == 0:
                    continue  # lockstep: some steps without their reference
                reference = _reference(rid, ref_seq, stamp_of(k), now, rng)
                arrivals.append(Arrival(now - DT / 2 + jitter(), "reference", reference))
                if rng.random() < 0.05:  # sent again (same stamp, other values): the later one is held
                    again = _reference(rid, ref_seq, stamp_of(k), now, rng)
                    arrivals.append(Arrival(now + jitter() + rng.uniform(0, 0.05), "reference", again))
            if k >= last_step:
                continue
            odometry = _odometry(rid, k, stamp_of(k), rng, scale)
            arrivals.append(Arrival(now + jitter(), "odometry", odometry))
            if rng.random() < 0.03:  # a repeated step with other values: the last received counts
                arrivals.append(Arrival(now + 0.2 + jitter(), "odometry", _odometry(rid, k, stamp_of(k), rng, scale)))
            if rid == "mute" and k > 50:
                continue  # its commands stop: its later steps are not complete
            if rng.random() < 0.02:
                continue  # a command lost
            arrivals.append(Arrival(now + 0.004 + jitter(), "command", _command(rid, k, stamp_of(k), rng)))
            if rng.random() < 0.03:
                arrivals.append(Arrival(now + 0.1 + jitter(), "command", _command(rid, k, stamp_of(k), rng)))
    arrivals.sort(key=lambda a: a.at)
    return arrivals


def passes_of(arrivals: list[Arrival], rng: random.Random) -> list[list[MessageColumns]]:
    """The sequence cut into passes of random sizes, each pass's runs of one kind as one chunk."""
    passes: list[list[MessageColumns]] = []
    i = 0
    while i < len(arrivals):
        size = rng.choice([1, 3, 20, 150, 900])
        chunk_of_pass: list[MessageColumns] = []
        run: list[Any] = []
        kind: Kind | None = None
        for arrival in arrivals[i : i + size]:
            if arrival.kind != kind and run:
                assert kind is not None
                chunk_of_pass.append(MessageColumns.of(kind, run))
                run = []
            kind = arrival.kind
            run.append(arrival.message)
        if run and kind is not None:
            chunk_of_pass.append(MessageColumns.of(kind, run))
        passes.append(chunk_of_pass)
        i += size
    return passes


def batch_metrics(
    arrivals: list[Arrival], rid: str, origin: float | None, clock: Clock | None = None
) -> dict[str, Any] | None:
    streams: dict[str, list[Any]] = {k: [a.message for a in arrivals if a.kind == k and a.message.robot_id == rid]
                                     for k in KINDS}  # fmt: skip
    columns = robot_run(
        streams["odometry"], streams["reference"], streams["command"], time_origin=origin, clock=clock,
        reference_timeout=TIMEOUT,
    )  # fmt: skip
    metrics = run_metrics(columns)
    return None if metrics is None else dict(metrics)


def assert_same(got: dict[str, Any] | None, want: dict[str, Any] | None, what: str) -> None:
    assert (got is None) == (want is None), f"{what}: {got} vs {want}"
    if got is None or want is None:
        return
    assert got["steps"] == want["steps"], what
    assert got == approx_metrics(want, abs=1e-9, rel=0), f"{what}: {got} vs {want}"  # settled and None exactly


@pytest.mark.parametrize("clock", ["real-time", "lockstep"])
@pytest.mark.parametrize("seed", [1, 2])
def test_incremental_metrics_equal_the_batch_computation(clock: str, seed: int) -> None:
    """At every few passes and at the end, every robot's metrics, with and without a time origin."""
    arrivals = awkward_run(clock, seed)
    rng = random.Random(seed + 100)
    tally = RunTally(reference_timeout=TIMEOUT, trace_rows=10_000)
    robots = sorted({a.message.robot_id for a in arrivals})
    origin = EPOCH if clock == "real-time" else 0.0
    fed = 0
    passes = passes_of(arrivals, rng)
    for n, chunks in enumerate(passes):
        tally.add(chunks)
        fed += sum(len(c.seq) for c in chunks)
        if n % 25 == 0 or n == len(passes) - 1:
            for rid in robots:
                for time_origin in (origin, None):
                    want = batch_metrics(arrivals[:fed], rid, time_origin)
                    assert_same(tally.metrics(rid, time_origin=time_origin), want, f"{rid} after {fed} messages")
            for time_origin in (origin, None):  # the fleet-wide pass: the per-robot figures, exactly
                assert tally.metrics_all(time_origin=time_origin) == {
                    rid: tally.metrics(rid, time_origin=time_origin) for rid in tally.ids
                }
    assert tally.late == dict.fromkeys(KINDS, 0)
    final = {rid: tally.metrics(rid, time_origin=origin) for rid in robots}
    assert all(m is not None and m["steps"] > 0 for m in final.values())
    assert final["leaver"] is not None and final["leaver"]["steps"] < final["steady"]["steps"]
    # The rows too (the trace of fleet launch --trace-dir), every one while the trace is not full.
    for rid in robots:
        got = tally.columns(rid, time_origin=origin)
        streams = {k: [a.message for a in arrivals if a.kind == k and a.message.robot_id == rid] for k in KINDS}
        want = robot_run(
            streams["odometry"], streams["reference"], streams["command"], time_origin=origin, reference_timeout=TIMEOUT
        )
        assert set(got) == set(want)
        for name, column in want.items():
            np.testing.assert_allclose(got[name], column, rtol=0, atol=1e-9, err_msg=f"{rid}.{name}")


@pytest.mark.parametrize("told", ["real-time", "lockstep"])
def test_the_clock_told_is_every_robots_clock_whatever_its_stamps(told: Clock) -> None:
    """A real-time run stamped from 0 (an outside robot's own clock), and a lockstep one: told its clock, the
    tally gives ``robot_run``'s figures with that clock (real time: references paired by stamp, the restarted
    planner's seqs from 0 again included); left to guess from the stamps, real time from 0 is taken for
    lockstep (paired by seq), and only that guess is wrong."""
    arrivals = awkward_run(told, 1, epoch=0.0)
    rng = random.Random(7)
    told_tally, guessing = RunTally(reference_timeout=TIMEOUT, clock=told), RunTally(reference_timeout=TIMEOUT)
    for chunks in passes_of(arrivals, rng):
        told_tally.add(chunks)
        guessing.add(chunks)
    robots = sorted({a.message.robot_id for a in arrivals})
    for time_origin in (0.0, None):
        for rid in robots:
            want = batch_metrics(arrivals, rid, time_origin, clock=told)
            assert_same(told_tally.metrics(rid, time_origin=time_origin), want, f"{rid}, told {told}")
    differs = [
        rid for rid in robots if told_tally.metrics(rid, time_origin=0.0) != guessing.metrics(rid, time_origin=0.0)
    ]
    assert bool(differs) == (told == "real-time"), differs  # the guess is wrong for real time from 0 only


def test_a_message_later_than_the_window_is_counted_not_kept() -> None:
    """A command for a step closed long ago does not change the figures; it is counted in ``late``."""
    tally = RunTally(reference_timeout=TIMEOUT)
    rng = random.Random(3)
    for k in range(3 * LAG):
        stamp = EPOCH + k * DT
        tally.add([
            MessageColumns.of("reference", [_reference("r", k, stamp, k * DT, rng)]),
            MessageColumns.of("odometry", [_odometry("r", k, stamp, rng, 0.5)]),
            MessageColumns.of("command", [_command("r", k, stamp, rng)] if k != 3 else []),
        ])  # fmt: skip
    before = tally.metrics("r", time_origin=EPOCH)
    tally.add([MessageColumns.of("command", [_command("r", 3, EPOCH + 3 * DT, rng)])])
    assert tally.late["command"] == 1
    assert tally.metrics("r", time_origin=EPOCH) == before


def test_a_full_trace_is_decimated_to_its_bound() -> None:
    """With trace_rows=32 and 500 steps: at most 32 rows, evenly spaced, the metrics unchanged."""
    rng = random.Random(4)
    full, small = (
        RunTally(reference_timeout=TIMEOUT, trace_rows=10_000),
        RunTally(reference_timeout=TIMEOUT, trace_rows=32),
    )
    for k in range(500):
        stamp = EPOCH + k * DT
        chunks = [
            MessageColumns.of("reference", [_reference("r", k, stamp, k * DT, rng)]),
            MessageColumns.of("odometry", [_odometry("r", k, stamp, rng, 0.5)]),
            MessageColumns.of("command", [_command("r", k, stamp, rng)]),
        ]
        full.add(chunks)
        small.add(chunks)
    assert full.metrics("r", time_origin=EPOCH) == small.metrics("r", time_origin=EPOCH)
    t_full, t_small = full.columns("r", time_origin=EPOCH)["t"], small.columns("r", time_origin=EPOCH)["t"]
    assert len(t_full) == 500
    closed = t_small[t_small < t_full[-LAG - 16]]  # the kept rows; the open steps follow them, every one
    assert len(closed) <= 32 and np.all(np.isin(closed, t_full))
    assert len(set(np.round(np.diff(closed) / DT).astype(int).tolist())) == 1  # one stride
    with pytest.raises(ValueError, match="keeps no rows"):
        RunTally(reference_timeout=TIMEOUT).columns("r", time_origin=EPOCH)


def test_commanded_names_the_robots_a_command_was_heard_for() -> None:
    tally = RunTally(reference_timeout=TIMEOUT)
    odometry = [Odometry(robot_id=rid, seq=0, stamp=EPOCH, x=0.0, y=0.0, theta=0.0, v=0.0, omega=0.0)
                for rid in ("r0", "r1")]  # fmt: skip
    command = AccelerationCommand(robot_id="r0", seq=0, stamp=EPOCH, linear_accel=0.0, angular_accel=0.0)
    tally.add([MessageColumns.of("odometry", odometry), MessageColumns.of("command", [command])])
    assert tally.commanded() == {"r0"}  # r1's odometry came, no command for it: the verdict's never commanded


def test_each_robots_closest_approach_to_another_is_kept_from_the_odometry() -> None:
    """``min_separation_m``: the closest any other robot's centre came, step by step from the latest
    odometry of each; a robot never within 10 m of another has none."""
    tally = RunTally(reference_timeout=0.5)

    def at(seq: int, places: dict[str, tuple[float, float]]) -> None:
        messages = [Odometry(robot_id=rid, seq=seq, stamp=seq * DT, x=x, y=y, theta=0.0, v=0.0, omega=0.0)
                    for rid, (x, y) in places.items()]  # fmt: skip
        tally.add([MessageColumns.of("odometry", messages)])

    at(1, {"a": (0.0, 0.0), "b": (3.0, 4.0), "far": (100.0, 0.0)})
    at(2, {"a": (0.0, 0.0), "b": (0.6, 0.8), "far": (100.0, 0.0)})  # b comes to 1 m of a
    at(3, {"a": (0.0, 0.0), "b": (6.0, 8.0), "far": (100.0, 0.0)})  # and leaves again
    assert tally.separations() == pytest.approx({"a": 1.0, "b": 1.0})


def test_closest_approaches_compare_robots_at_the_steps_they_share() -> None:
    from zentrack.services.core.separation import closest_approaches

    steps = [np.arange(5), np.arange(2, 7), np.arange(5)]
    x = [np.zeros(5), np.array([5.0, 3.0, 0.5, 4.0, 9.0]), np.full(5, 50.0)]
    y = [np.zeros(5), np.zeros(5), np.zeros(5)]
    # Robot 1's step 4 (x 0.5) meets robot 0's step 4 (x 0): 0.5 m; robot 2 is never within 10 m.
    closest = closest_approaches(steps, x, y)
    assert closest[:2].tolist() == [0.5, 0.5] and closest[2] == np.inf
