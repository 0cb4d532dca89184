"""Sustained rate of the recorder's write path against the raw ``mcap`` writer, on the same messages.

    python bench/bench_recorder.py [--robots 1000] [--rate 50] [--seconds 4] [--quick]

The messages are those of a fleet of ``--robots`` robots at ``--rate`` Hz:
per robot and period a reference, an odometry and a command, JSON-encoded by
the services' own encoder, generated before any timing (real-time stamps,
receive times spaced as they would arrive). Timed, in the same run, on the
same payloads, each written to a file in a temporary folder:

* **raw mcap Writer**: the library's ``mcap.writer.Writer`` (chunked, zstd),
  one channel per key registered beforehand, ``add_message`` for each payload
  with a precomputed publish time: no decoding, no validation, nothing derived;
* **recorder**: ``services.recorder.FleetRecording.write``, what the recorder
  service's loop runs on what its Zenoh callback queued: decode and validate
  each payload, write it to its typed channel, derive the Foxglove transforms
  (robot and reference), the tracking errors and the scene, with a chunk
  boundary every 0.5 s of log time (the service's flush timer), then finish
  the file (summary, indexes). Its first period, when every channel is
  created, is timed apart and not in the sustained rate;
* **recorder, raw channels only**: the same with ``derived=False``
  (``zentrack recorder --no-derived``): validated messages, nothing derived;
* **recorder at the derived rate**: every raw message, the derived channels
  at ``--derived-rate`` Hz (10, the recorder's default) by the messages'
  stamps; the "recorder write path" rows derive every step
  (``--derived-rate 0``).

The same three are timed on the **columnar wire** (``--wire columns``, what
``fleet launch`` sends: schemas/columnar.py): per period one reference batch,
one odometry batch and one command batch of ``--robots`` items each, the same
messages as above, so ``robots × rate × 3`` items in ``rate × 3`` payloads a
second. For those the table gives both payloads (msg/s) and items (robot
messages) a second.

It also times the Zenoh callback of the recorder service (queueing receive
time, key and payload) in one local session, and from it estimates the whole
service's capacity (callback and write path share the GIL).

Rates are wall-clock messages per second (best of ``--repeats``), and per CPU
second of the process. The **headroom** of a write path is the robot messages
it takes per second over those that arrive per second, robots × rate × 3
(150,000 for 1,000 robots at 50 Hz); the target is 5× at the derived rate on
the columnar wire. The headroom table also gives each recording's size in
bytes per robot-step (one robot's reference, odometry and command of one
period, with whatever is derived from them). Prints the tables, then one
line of JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import queue
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from mcap.writer import CompressionType, Writer

from zentrack.schemas.columnar import COLUMNAR_KINDS, join_ids
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.schemas.messages import (
    AccelerationCommand,
    Odometry,
    ReferencePosture,
)
from zentrack.schemas.topics import (
    COMMAND,
    COMMAND_BATCH,
    ODOMETRY,
    ODOMETRY_BATCH,
    REFERENCE,
    REFERENCE_BATCH,
    BatchTopic,
    Topic,
    parse_batch_key,
    parse_key,
)
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.logs.layout import DEFAULT_CHUNK_SIZE, to_nanoseconds, topic_schema
from zentrack.services.recorder.logic import DEFAULT_DERIVED_RATE, FleetRecording
from zentrack.services.runtime.columnar import encode as encode_columns

Item = tuple[int, str, bytes]


@dataclass
class Workload:
    fleet: FleetConfig
    periods: list[list[Item]]  # one list of (receive ns, key, payload) per control period
    publish_ns: dict[int, int]  # id(payload) -> publish time, for the raw writer (it decodes nothing)
    rate: float
    items_per_message: int = 1  # robot messages in a payload: the fleet's size on the batched wire

    @property
    def messages(self) -> int:
        return sum(len(p) for p in self.periods)

    @property
    def items(self) -> int:
        return self.messages * self.items_per_message

    @property
    def payload_bytes(self) -> int:
        return sum(len(i[2]) for p in self.periods for i in p)


def workload(robots: int, rate: float, seconds: float) -> Workload:
    fleet = generated_fleet(robots=robots, path="mixed", name="bench")
    dt = 1.0 / rate
    paths = ReferencePaths.from_specs(fleet.robots)
    encode = msgspec.json.Encoder().encode
    epoch = time.time()
    start_ns = time.time_ns()
    rng = np.random.default_rng(7)
    periods: list[list[Item]] = []
    publish_ns: dict[int, int] = {}
    ids = [r.id for r in fleet.robots]
    for k in range(round(seconds * rate)):
        t = k * dt
        ref = posture_at(paths, t)
        noise = rng.normal(0.0, 0.05, size=(3, robots)).tolist()
        stamp = epoch + t
        base = start_ns + int(t * 1e9)
        period: list[Item] = []
        for i, rid in enumerate(ids):
            x, y, th = float(ref.x[i]), float(ref.y[i]), float(ref.theta[i])
            messages = (
                (REFERENCE.key("bench", rid), ReferencePosture(robot_id=rid, seq=k, stamp=stamp, x=x, y=y, theta=th,
                                                               v=float(ref.v[i]), omega=float(ref.omega[i]))),
                (ODOMETRY.key("bench", rid), Odometry(robot_id=rid, seq=k, stamp=stamp, x=x + noise[0][i],
                                                      y=y + noise[1][i], theta=th + noise[2][i], v=1.0, omega=0.1)),
                (COMMAND.key("bench", rid), AccelerationCommand(robot_id=rid, seq=k, stamp=stamp,
                                                                linear_accel=0.3 * math.tanh(noise[0][i]),
                                                                angular_accel=-1.2 * math.tanh(noise[1][i]))),
            )  # fmt: skip
            for j, (key, message) in enumerate(messages):
                payload = encode(message)
                publish_ns[id(payload)] = to_nanoseconds(stamp)
                period.append((base + (3 * i + j) * 1000, key, payload))
        periods.append(period)
    return Workload(fleet, periods, publish_ns, rate)


def columnar_wire(work: Workload) -> Workload:
    """The same messages on the columnar wire (schemas/columnar.py): per period the same three batches, as CDR
    columns (what ``--wire columns`` sends), same keys, same receive times."""
    decoders = {t.kind: msgspec.json.Decoder(t.schema) for t in (ODOMETRY, REFERENCE, COMMAND)}
    senders = {"reference": "planner", "odom": "robot-sim", "cmd": "controller"}
    name = work.fleet.name
    ids = join_ids([r.id for r in work.fleet.robots])
    periods: list[list[Item]] = []
    publish_ns: dict[int, int] = {}
    for period in work.periods:
        base = period[0][0]
        by_kind: dict[str, list[Any]] = {}
        for _, key, payload in period:
            kind = key.rsplit("/", 1)[1]
            by_kind.setdefault(kind, []).append(decoders[kind].decode(payload))
        batches: list[Item] = []
        for j, topic in enumerate((REFERENCE_BATCH, ODOMETRY_BATCH, COMMAND_BATCH)):
            items = by_kind[topic.kind]
            columns = COLUMNAR_KINDS[topic.kind]
            seq = np.array([m.seq for m in items], dtype=np.int64)
            values = tuple(np.array([getattr(m, f) for m in items]) for f in columns.fields)
            payload = encode_columns(columns, senders[topic.kind], ids, seq, values)
            publish_ns[id(payload)] = to_nanoseconds(items[0].stamp)
            batches.append((base + j * 1_000_000, topic.key(name, senders[topic.kind]), payload))
        periods.append(batches)
    return Workload(work.fleet, periods, publish_ns, work.rate, items_per_message=len(work.fleet.robots))


def _topic_of(key: str) -> Topic | BatchTopic:
    parsed = parse_key(key)
    if parsed is not None:
        return parsed[2]
    batch = parse_batch_key(key)
    assert batch is not None, key
    return batch[2]


@dataclass
class Timing:
    wall: float
    cpu: float
    warmup: float = 0.0
    records: int = 0
    bytes: int = 0


def best_of(repeats: int, runs: dict[str, Callable[[Path], Timing]]) -> dict[str, Timing]:
    """Each run's fastest of ``repeats``, the runs interleaved so that a busy moment hits them all alike."""
    results: dict[str, list[Timing]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            with tempfile.TemporaryDirectory(prefix="zentrack-bench-") as folder:
                results[name].append(run(Path(folder) / "out.mcap"))
    return {name: min(timings, key=lambda r: r.wall) for name, timings in results.items()}


def raw_writer(work: Workload) -> Callable[[Path], Timing]:
    def run(path: Path) -> Timing:
        with path.open("wb") as handle:
            writer = Writer(handle, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
            writer.start()
            schemas: dict[str, int] = {}
            channels: dict[str, int] = {}
            for _, key, _ in work.periods[0]:
                topic = _topic_of(key)
                if topic.schema_name not in schemas:
                    schemas[topic.schema_name] = writer.register_schema(
                        topic.schema_name, "jsonschema", topic_schema(topic)
                    )
                channels[key] = writer.register_channel(key, "json", schemas[topic.schema_name])
            publish = work.publish_ns
            add = writer.add_message
            wall, cpu = time.perf_counter(), time.process_time()
            for period in work.periods:
                for receive_ns, key, payload in period:
                    add(channels[key], receive_ns, payload, publish[id(payload)])
            writer.finish()  # type: ignore[no-untyped-call]
            timing = Timing(time.perf_counter() - wall, time.process_time() - cpu, records=work.messages)
        timing.bytes = path.stat().st_size
        return timing

    return run


def recorder(work: Workload, *, derived: bool, derived_rate: float = 0.0) -> Callable[[Path], Timing]:
    flush_every = max(1, round(0.5 * work.rate))

    def run(path: Path) -> Timing:
        with path.open("wb") as handle:
            recording = FleetRecording(
                handle, work.fleet, clock="real-time", chunk_size=DEFAULT_CHUNK_SIZE, derived=derived,
                derived_rate=derived_rate,
            )  # fmt: skip
            warm = time.perf_counter()
            recording.write(work.periods[0])  # every channel is created here
            recording.flush()
            warmup = time.perf_counter() - warm
            wall, cpu = time.perf_counter(), time.process_time()
            for k, period in enumerate(work.periods[1:], start=1):
                recording.write(period)
                if k % flush_every == 0:
                    recording.flush()
            recording.finish()
            timing = Timing(time.perf_counter() - wall, time.process_time() - cpu, warmup=warmup,
                            records=recording.writer.message_count)  # fmt: skip
        timing.bytes = path.stat().st_size
        return timing

    return run


def zenoh_callback_cost(samples: int = 50_000) -> float | None:
    """Seconds of the recorder's Zenoh callback per sample, measured in one local session."""
    try:
        import zenoh
    except ImportError:
        return None
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    payload = msgspec.json.encode(Odometry(robot_id="r0001", seq=1, stamp=time.time(), x=1.2345678, y=-2.3456789,
                                           theta=0.5, v=1.0, omega=0.1))  # fmt: skip
    with zenoh.open(config) as session:
        publisher = session.declare_publisher("zentrack/bench/r0001/odom")

        def timed() -> float:
            start = time.process_time()
            for _ in range(samples):
                publisher.put(payload)
            return time.process_time() - start

        alone = min(timed() for _ in range(3))
        inbox: queue.SimpleQueue[Item] = queue.SimpleQueue()

        def on_sample(sample: zenoh.Sample) -> None:  # what Recorder._on_sample does
            inbox.put((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))

        subscriber = session.declare_subscriber("zentrack/bench/*/*", on_sample)
        time.sleep(0.3)
        with_callback = min(timed() for _ in range(3))
        subscriber.undeclare()  # type: ignore[no-untyped-call]
        publisher.undeclare()  # type: ignore[no-untyped-call]
    return max(0.0, with_callback - alone) / samples


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=50.0, help="control rate, Hz")
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds of fleet traffic to write")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--derived-rate", type=float, default=DEFAULT_DERIVED_RATE, help="Hz, for the rate rows")
    parser.add_argument("--quick", action="store_true", help="200 robots, 2 s, 2 repeats (for a smoke run)")
    args = parser.parse_args(argv)
    if args.quick:
        args.robots, args.seconds, args.repeats = 200, 2.0, 2
    needed = args.robots * args.rate * 3
    work = workload(args.robots, args.rate, args.seconds)
    cols = columnar_wire(work)
    timed = best_of(
        args.repeats,
        {
            "raw": raw_writer(work), "recorder": recorder(work, derived=True),
            "recorder_rate": recorder(work, derived=True, derived_rate=args.derived_rate),
            "raw_only": recorder(work, derived=False), "cols_raw": raw_writer(cols),
            "cols_recorder": recorder(cols, derived=True),
            "cols_recorder_rate": recorder(cols, derived=True, derived_rate=args.derived_rate),
            "cols_raw_only": recorder(cols, derived=False),
        },
    )  # fmt: skip
    callback = zenoh_callback_cost()

    def rate(count: int, seconds: float) -> float:
        return count / seconds if seconds > 0 else float("inf")

    # (name, workload, timing, timed from the second period on)
    runs = [
        ("raw mcap Writer (no decode, nothing derived)", work, timed["raw"], False),
        ("recorder write path", work, timed["recorder"], True),
        ("recorder write path, raw channels only", work, timed["raw_only"], True),
        (f"recorder write path, derived at {args.derived_rate:g} Hz", work, timed["recorder_rate"], True),
        ("columnar: raw mcap Writer", cols, timed["cols_raw"], False),
        ("columnar: recorder write path", cols, timed["cols_recorder"], True),
        ("columnar: recorder, raw channels only", cols, timed["cols_raw_only"], True),
        (f"columnar: recorder, derived at {args.derived_rate:g} Hz", cols, timed["cols_recorder_rate"], True),
    ]
    rows = []
    for name, load, timing, sustained in runs:
        messages = load.messages - (len(load.periods[0]) if sustained else 0)
        items = messages * load.items_per_message
        rows.append((name, rate(messages, timing.wall), rate(items, timing.wall), rate(items, timing.cpu), timing))
    by_name = {row[0]: row for row in rows}
    recorder_rate = by_name["recorder write path"][1]
    raw_only_rate = by_name["recorder write path, raw channels only"][1]
    cols_items_rate = by_name["columnar: recorder write path"][2]
    service_rate = None if callback is None else 1.0 / (1.0 / recorder_rate + callback)
    service_raw_only = None if callback is None else 1.0 / (1.0 / raw_only_rate + callback)
    print(f"{args.robots} robots x {args.rate:g} Hz x 3 topics = {needed:,.0f} msg/s needed; "
          f"{work.messages:,} messages ({work.payload_bytes / 1e6:.1f} MB of JSON) over {args.seconds:g} s "
          f"of traffic, or {cols.messages:,} batches ({cols.payload_bytes / 1e6:.1f} MB columnar); "
          f"best of {args.repeats}")  # fmt: skip
    print(f"{'':46s} {'msg/s':>11s} {'items/s':>11s} {'items/CPU-s':>11s} {'x needed':>9s} {'records':>10s} "
          f"{'file MB':>8s}")  # fmt: skip
    for name, messages_rate, items_rate, cpu_rate, timing in rows:
        print(f"{name:46s} {messages_rate:11,.0f} {items_rate:11,.0f} {cpu_rate:11,.0f} {items_rate / needed:9.2f} "
              f"{timing.records:10,d} {timing.bytes / 1e6:8.1f}")  # fmt: skip
    rec = timed["recorder"]
    print(f"recorder first period (creates {len(work.periods[0]) * 2:,} channels and the scene): {rec.warmup:.3f} s; "
          f"columnar: {timed['cols_recorder'].warmup:.3f} s")  # fmt: skip
    if callback is not None and service_rate is not None and service_raw_only is not None:
        print(
            f"Zenoh callback (queue receive time, key, payload): {callback * 1e6:.2f} us/sample; estimated "
            f"recorder service capacity {service_rate:,.0f} msg/s ({service_rate / needed:.2f} x needed), "
            f"{service_raw_only:,.0f} msg/s with --no-derived (per-robot wire; on the columnar wire the callback "
            f"runs {args.rate * 3:g} times a second)"
        )
    # Headroom: robot messages the write path takes a second / those arriving a second; size per robot-step.
    robot_steps = args.robots * len(work.periods)
    rate_label = f"{args.derived_rate:g} Hz"
    headroom_rows = [
        ("columnar", "every step", "columnar: recorder write path", "cols_recorder"),
        ("columnar", rate_label, f"columnar: recorder, derived at {args.derived_rate:g} Hz", "cols_recorder_rate"),
        ("columnar", "none (--no-derived)", "columnar: recorder, raw channels only", "cols_raw_only"),
        ("per robot", "every step", "recorder write path", "recorder"),
        ("per robot", rate_label, f"recorder write path, derived at {args.derived_rate:g} Hz", "recorder_rate"),
        ("per robot", "none (--no-derived)", "recorder write path, raw channels only", "raw_only"),
    ]
    print(f"\nwrite path headroom at {args.robots} robots x {args.rate:g} Hz ({needed:,.0f} robot messages/s "
          f"arrive), same run:")  # fmt: skip
    print(f"{'wire':10s} {'derived':20s} {'items/s':>11s} {'headroom':>9s} {'bytes/robot-step':>17s}")
    headroom: dict[str, float] = {}
    per_step: dict[str, float] = {}
    for wire_name, derived_name, row_name, key in headroom_rows:
        items_rate = by_name[row_name][2]
        headroom[key] = items_rate / needed
        per_step[key] = timed[key].bytes / robot_steps
        print(f"{wire_name:10s} {derived_name:20s} {items_rate:11,.0f} {headroom[key]:8.2f}x {per_step[key]:17.1f}")
    result = {
        "bench": "recorder",
        "derived_rate_hz": args.derived_rate,
        "headroom_columnar_every_step": round(headroom["cols_recorder"], 2),
        "headroom_columnar_derived_rate": round(headroom["cols_recorder_rate"], 2),
        "headroom_columnar_raw_only": round(headroom["cols_raw_only"], 2),
        "headroom_robot_every_step": round(headroom["recorder"], 2),
        "headroom_robot_derived_rate": round(headroom["recorder_rate"], 2),
        "headroom_robot_raw_only": round(headroom["raw_only"], 2),
        "bytes_per_robot_step": {k: round(v, 1) for k, v in per_step.items()},
        "robots": args.robots,
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "messages": work.messages,
        "needed_msg_per_s": needed,
        "raw_writer_msg_per_s": round(by_name["raw mcap Writer (no decode, nothing derived)"][1]),
        "recorder_msg_per_s": round(recorder_rate),
        "recorder_msg_per_cpu_s": round(by_name["recorder write path"][3]),
        "recorder_raw_only_msg_per_s": round(raw_only_rate),
        "recorder_records": rec.records,
        "recorder_vs_raw": round(recorder_rate / by_name["raw mcap Writer (no decode, nothing derived)"][1], 3),
        "raw_file_mb": round(timed["raw"].bytes / 1e6, 2),
        "recorder_file_mb": round(rec.bytes / 1e6, 2),
        "recorder_warmup_s": round(rec.warmup, 3),
        "columnar_batches": cols.messages,
        "columnar_raw_writer_items_per_s": round(by_name["columnar: raw mcap Writer"][2]),
        "columnar_recorder_msg_per_s": round(by_name["columnar: recorder write path"][1]),
        "columnar_recorder_items_per_s": round(cols_items_rate),
        "columnar_recorder_items_per_cpu_s": round(by_name["columnar: recorder write path"][3]),
        "columnar_recorder_raw_only_items_per_s": round(by_name["columnar: recorder, raw channels only"][2]),
        "columnar_recorder_records": timed["cols_recorder"].records,
        "columnar_recorder_file_mb": round(timed["cols_recorder"].bytes / 1e6, 2),
        "zenoh_callback_us": None if callback is None else round(callback * 1e6, 3),
        "service_capacity_estimate_msg_per_s": None if service_rate is None else round(service_rate),
        "service_capacity_no_derived_msg_per_s": None if service_raw_only is None else round(service_raw_only),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        # Issue 14, target 3: 5x headroom at the derived rate on fleet launch's (columnar) wire.
        "columnar_payload_mb": round(cols.payload_bytes / 1e6, 2),
        "targets_met": headroom["cols_recorder_rate"] >= 5.0,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
