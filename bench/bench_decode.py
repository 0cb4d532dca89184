"""Decode cost of the protocol messages: what every receiver pays per payload to get a validated Struct.

Decodes real payloads (as the services encode them) with one ``msgspec.json.Decoder``
per type, as the inboxes do: one per-robot ``Odometry``, ``ReferencePosture`` and
``AccelerationCommand``, and an ``OdometryBatch`` and a ``CommandBatch`` of 1,000
robots. Imports nothing but ``zentrack.schemas`` (and msgspec), so the same file
measures any version of the schemas installed in the interpreter that runs it.

    python bench/bench_decode.py [--seconds 0.5] [--repeats 5]

Prints a table (CPU time, best of ``--repeats`` runs, each about ``--seconds`` long) and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import msgspec

from zentrack.schemas.messages import AccelerationCommand, CommandBatch, Odometry, OdometryBatch, ReferencePosture

BATCH_ROBOTS = 1000


def _posture(i: int = 123) -> dict[str, Any]:
    return dict(robot_id=f"r{i}", seq=123456, stamp=1765540000.02, x=123.456789012 + i, y=-45.678901234,
                theta=1.2345678901, v=0.987654321, omega=0.0123456789)  # fmt: skip


def payloads() -> dict[str, tuple[type[msgspec.Struct], bytes]]:
    """Each case's type and payload: the JSON the services put on the wire."""
    command = dict(robot_id="r123", seq=123456, stamp=1765540000.02, linear_accel=0.123456789, angular_accel=-0.01234)
    batch = {"sender": "robot-sim", "items": [_posture(i) for i in range(BATCH_ROBOTS)]}
    commands = {"sender": "controller", "items": [{**command, "robot_id": f"r{i}"} for i in range(BATCH_ROBOTS)]}
    return {
        "odom": (Odometry, msgspec.json.encode(_posture())),
        "reference": (ReferencePosture, msgspec.json.encode(_posture())),
        "cmd": (AccelerationCommand, msgspec.json.encode(command)),
        f"odom batch of {BATCH_ROBOTS}": (OdometryBatch, msgspec.json.encode(batch)),
        f"cmd batch of {BATCH_ROBOTS}": (CommandBatch, msgspec.json.encode(commands)),
    }


def best_seconds_per_call(call: Callable[[], object], seconds: float, repeats: int) -> float:
    """The least mean CPU time of one call over ``repeats`` runs of about ``seconds`` each.

    CPU time of this process (``time.process_time``), not wall time: on a shared machine the
    time other processes hold the core is not this code's; the least disturbed run is its cost.
    """
    start, n = time.process_time(), 0
    while time.process_time() - start < seconds / 10:
        call()
        n += 1
    per_run = max(1, int(n * seconds / max(time.process_time() - start, 1e-9)))
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(per_run):
            call()
        best = min(best, (time.process_time() - start) / per_run)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=0.1, help="length of one timed run per case")
    parser.add_argument("--repeats", type=int, default=20, help="timed runs per case (the best is reported)")
    args = parser.parse_args(argv)
    results: dict[str, dict[str, float]] = {}
    print(f"{'case':<22} {'bytes':>8} {'us/decode':>10} {'ns/robot':>9}")
    for case, (schema, payload) in payloads().items():
        decoder = msgspec.json.Decoder(schema)
        decoded = decoder.decode(payload)  # decodes (and validates) before it is timed
        robots = len(decoded.items) if isinstance(decoded, (OdometryBatch, CommandBatch)) else 1
        seconds = best_seconds_per_call(partial(decoder.decode, payload), args.seconds, args.repeats)
        results[case] = {"bytes": len(payload), "us_per_decode": seconds * 1e6, "ns_per_robot": seconds * 1e9 / robots}
        print(f"{case:<22} {len(payload):>8} {seconds * 1e6:>10.3f} {seconds * 1e9 / robots:>9.0f}")
    print(
        json.dumps(
            {
                "bench": "decode",
                "python": platform.python_version(),
                "msgspec": msgspec.__version__,
                "schemas": sys.modules[Odometry.__module__].__file__,
                "results": results,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
