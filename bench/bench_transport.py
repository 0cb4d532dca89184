"""The transport baseline: raw zenoh-python publish-to-subscribe messages per second on this machine.

One publisher process (this one) and one subscriber process (a child), over
TCP on loopback, with the payload sizes of zentrack's real messages
(odometry, reference, command, JSON-encoded by the services' encoder) on
1,000 per-robot keys ``zentrack/b/rNNN/<kind>``, one declared publisher per
key, as the services do. The subscriber's callback only counts (and reads
the payload's bytes, as every service must): this is the ceiling any
service's rate is measured against. Congestion control BLOCK, so nothing is
dropped; batching (``express=False``) against ``express=True``.

    python bench/bench_transport.py [--messages 300000] [--quick]

Prints a table and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import msgspec
import zenoh

from zentrack.schemas.messages import AccelerationCommand, Odometry, OdometryBatch, ReferencePosture

BATCH_ROBOTS = 1000
BATCH_KIND = "odom-batch"


def payloads() -> dict[str, bytes]:
    """One real payload of each control message, as the services encode them."""
    enc = msgspec.json.Encoder()
    posture = dict(robot_id="r123", seq=123456, stamp=1765540000.02, x=123.456789012, y=-45.678901234,
                   theta=1.2345678901, v=0.987654321, omega=0.0123456789)  # fmt: skip
    return {
        "odom": enc.encode(Odometry(**posture)),  # type: ignore[arg-type]
        "reference": enc.encode(ReferencePosture(**posture)),  # type: ignore[arg-type]
        "cmd": enc.encode(
            AccelerationCommand(
                robot_id="r123", seq=123456, stamp=1765540000.02, linear_accel=0.123456789, angular_accel=-0.0123456789
            )
        ),
    }


def batch_payload(robots: int = BATCH_ROBOTS) -> bytes:
    """An odometry batch of ``robots`` items, as a robot-sim encodes one step of its fleet."""
    items = [
        Odometry(robot_id=f"r{i:03d}", seq=123456, stamp=1765540000.02, x=123.456789012 + i, y=-45.678901234,
                 theta=1.2345678901, v=0.987654321, omega=0.0123456789)
        for i in range(robots)
    ]  # fmt: skip
    return msgspec.json.encode(OdometryBatch(sender="robot-sim", items=items))


def _config(*, listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps([connect]))
    return config


def subscriber(endpoint: str, expected: int, idle: float) -> None:
    """Child: count messages on zentrack/b/*/*; print {received, first_to_last_s} as JSON."""
    zenoh.init_log_from_env_or("error")
    count = 0
    first = last = 0.0

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal count, first, last
        sample.payload.to_bytes()
        last = time.monotonic()
        if count == 0:
            first = last
        count += 1

    with zenoh.open(_config(listen=endpoint)) as session:
        sub = session.declare_subscriber("zentrack/b/*/*", on_sample)
        print("ready", flush=True)
        deadline = time.monotonic() + 120.0
        while count < expected and time.monotonic() < deadline:
            time.sleep(0.02)
            if count and time.monotonic() - last > idle:
                break
        sub.undeclare()  # type: ignore[no-untyped-call]
    print(json.dumps({"received": count, "first_to_last_s": last - first}), flush=True)


def free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def measure(kind: str, payload: bytes, *, messages: int, express: bool, robots: int = 1000) -> dict[str, float]:
    """Publish ``messages`` of ``payload`` round-robin over ``robots`` keys; the subscriber's rate."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    child = subprocess.Popen(
        [sys.executable, __file__, "--role", "sub", "--endpoint", endpoint, "--messages", str(messages)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        with zenoh.open(_config(connect=endpoint)) as session:
            publishers = [
                session.declare_publisher(
                    f"zentrack/b/r{i:03d}/{kind}",
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.INTERACTIVE_HIGH,
                    express=express,
                )
                for i in range(robots)
            ]
            time.sleep(0.5)  # routes established
            started = time.monotonic()
            for _ in range(messages // robots):
                for publisher in publishers:
                    publisher.put(payload)
            put_s = time.monotonic() - started
            out, _ = child.communicate(timeout=150)
        result = json.loads(out.strip().splitlines()[-1])
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    received, wall = int(result["received"]), float(result["first_to_last_s"])
    sent = (messages // robots) * robots
    return {
        "kind": kind,  # type: ignore[dict-item]
        "bytes": len(payload),
        "express": express,
        "sent": sent,
        "received": received,
        "msg_per_s": received / wall if wall > 0 else 0.0,
        "put_us": put_s / sent * 1e6,
    }


def transport_baseline(
    *, messages: int = 300_000, express_too: bool = True, batch_too: bool = True
) -> list[dict[str, float]]:
    """Rows of the baseline: every per-robot control payload, the odometry with express, a 1,000-robot batch."""
    rows = [measure(kind, p, messages=messages, express=False) for kind, p in payloads().items()]
    if express_too:
        rows.append(measure("odom", payloads()["odom"], messages=messages // 3, express=True))
    if batch_too:
        rows.append(measure(BATCH_KIND, batch_payload(), messages=max(1, messages // 100), express=False, robots=1))
    return rows


def raw_rate(rows: list[dict[str, float]]) -> float:
    """The rate of the per-robot control messages: the mean over the three kinds (one of each per robot-step)."""
    batched = [r["msg_per_s"] for r in rows if not r["express"] and str(r["kind"]) != BATCH_KIND]
    return sum(batched) / len(batched)


def raw_batch_rate(rows: list[dict[str, float]]) -> float:
    """The rate of 1,000-robot batches (0 when not measured)."""
    return next((r["msg_per_s"] for r in rows if str(r["kind"]) == BATCH_KIND), 0.0)


def print_table(rows: list[dict[str, float]]) -> None:
    print(f"{'payload':<10} {'bytes':>6} {'express':>7} {'sent':>8} {'received':>8} {'msg/s':>10} {'put µs':>7}")
    for r in rows:
        print(f"{r['kind']!s:<10} {r['bytes']:>6} {r['express']!s:>7} {r['sent']:>8} {r['received']:>8} "
              f"{r['msg_per_s']:>10,.0f} {r['put_us']:>7.2f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=("pub", "sub"), default="pub")
    parser.add_argument("--endpoint", default="")
    parser.add_argument("--messages", type=int, default=300_000)
    parser.add_argument("--quick", action="store_true", help="fewer messages: a smoke run")
    args = parser.parse_args()
    if args.role == "sub":
        subscriber(args.endpoint, args.messages, idle=2.0)
        return
    messages = 60_000 if args.quick else args.messages
    rows = transport_baseline(messages=messages)
    print_table(rows)
    figures = {"raw_msg_per_s": raw_rate(rows), "raw_batch_per_s": raw_batch_rate(rows)}
    print(json.dumps({"benchmark": "transport", **figures, "rows": rows}))


if __name__ == "__main__":
    main()
