"""CPU of the live viewer at 100 and 1,000 robots: synthetic fleet traffic in, a real Foxglove server out.

    python bench/bench_viewer.py [--robots 100,1000] [--rate 50] [--view-rate 10] [--seconds 5]
                                 [--quick]

The traffic is what ``fleet launch`` sends: per period of the fleet
(``--rate`` Hz) one odometry, one reference and one command batch of every
robot, columnar batches encoded before any timing, handed to the viewer's intake
(``services/viewer/intake.py``: what its Zenoh callbacks run) as they would
arrive, paced in real time. Timed in the same run, each for ``--seconds``:

* **baseline**: the traffic only (the callbacks' work), no frame made;
* **no client**: the viewer as it runs when nobody watches: frames at
  ``--view-rate`` into a real ``foxglove-sdk`` WebSocket server on a free
  loopback port, no client connected (nothing is encoded);
* **one client**: the same with one Foxglove WebSocket client (a process of
  its own, not counted) subscribed to every channel and reading: every frame
  encoded and sent.

Reported: CPU-seconds of this process (every thread, the server's too) per
wall second, the frames made and dropped, and the mean time of a frame,
split into decoding the newest payloads, encoding the frame and handing it
to the server. Prints a table, then one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from zentrack.schemas.columnar import COMMAND_COLUMNS, ODOMETRY_COLUMNS, REFERENCE_COLUMNS, ColumnarKind, join_ids
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.schemas.messages import (
    AccelerationCommand,
    Odometry,
    ReferencePosture,
)
from zentrack.schemas.topics import COMMAND_BATCH, ODOMETRY_BATCH, REFERENCE_BATCH
from zentrack.services.runtime import columnar
from zentrack.services.runtime.counters import Counters
from zentrack.services.viewer.intake import Intake
from zentrack.services.viewer.logic import Decimator, ViewerLogic
from zentrack.services.viewer.server import FoxgloveSink

SUBPROTOCOL = "foxglove.sdk.v1"
PERIODS = 50
"""Distinct periods of traffic generated, sent in a loop (each with fresh stamps)."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def traffic(fleet: FleetConfig, rate: float) -> list[list[tuple[str, bytes]]]:
    """PERIODS periods of (key, payload): every robot's odometry, reference and command, in columnar batches."""
    name = fleet.name
    periods = []
    ids_key = join_ids([r.id for r in fleet.robots])
    for k in range(PERIODS):
        t = k / rate
        odometry, references, commands = [], [], []
        for i, spec in enumerate(fleet.robots):
            x, y = spec.x0 + 0.3 * t, spec.y0 + 0.01 * i
            odometry.append(Odometry(robot_id=spec.id, seq=k, stamp=t, x=x - 0.02, y=y, theta=0.01, v=0.3, omega=0.0))
            references.append(ReferencePosture(robot_id=spec.id, seq=k, stamp=t, x=x, y=y, theta=0.0, v=0.3, omega=0.0))
            commands.append(AccelerationCommand(robot_id=spec.id, seq=k, stamp=t, linear_accel=0.1, angular_accel=0.0))
        periods.append([
            (REFERENCE_BATCH.key(name, "planner"), _columns(REFERENCE_COLUMNS, "planner", ids_key, references)),
            (ODOMETRY_BATCH.key(name, "robot-sim"), _columns(ODOMETRY_COLUMNS, "robot-sim", ids_key, odometry)),
            (COMMAND_BATCH.key(name, "controller"), _columns(COMMAND_COLUMNS, "controller", ids_key, commands)),
        ])  # fmt: skip
    return periods


def _columns(kind: ColumnarKind, sender: str, ids_key: bytes, items: list[Any]) -> bytes:
    """``items`` as one columnar batch (the wire's own encoder)."""
    seq = np.array([item.seq for item in items], dtype=np.int64)
    values = tuple(np.array([getattr(item, name) for item in items]) for name in kind.fields)
    return columnar.encode(kind, sender, ids_key, seq, values)


@dataclass
class Run:
    cpu_per_s: float
    frames: int
    dropped: int
    frame_ms: float
    decode_ms: float
    encode_ms: float
    messages_sent: int
    bytes_sent: int


def run(fleet: FleetConfig, periods: list[list[tuple[str, bytes]]], *, rate: float, view_rate: float,
        seconds: float, frames: bool, client: bool) -> Run:  # fmt: skip
    """Pace the traffic in real time for ``seconds``; with ``frames``, make them into a server (and a client)."""
    logic = ViewerLogic(fleet, view_rate=view_rate)
    intake = Intake(logic, Counters(), [r.id for r in fleet.robots])
    sink = FoxgloveSink(fleet.name, host="127.0.0.1", port=free_port()) if frames else None
    reader = None
    try:
        if sink is not None and client:
            reader = subprocess.Popen([sys.executable, __file__, "--client", f"ws://127.0.0.1:{sink.port}"],
                                      stdout=subprocess.PIPE, text=True)  # fmt: skip
            assert reader.stdout is not None
            assert reader.stdout.readline().strip() == "subscribed"
            time.sleep(0.5)  # its subscriptions reach the server
        start = time.monotonic()
        decimator = Decimator(view_rate, start)
        cpu0 = time.process_time()
        frame_s, decode_s, encode_s, sent, sent_bytes, step = 0.0, 0.0, 0.0, 0, 0, 0
        period = 1.0 / rate
        while (now := time.monotonic()) - start < seconds:
            feed_due = start + step * period
            if sink is not None and decimator.due <= feed_due:
                time.sleep(max(0.0, decimator.due - now))
                began = time.perf_counter()
                intake.drain()
                decoded = time.perf_counter()
                now_ns = time.time_ns()
                publications = logic.frame(now_ns, full_scene=sink.scene_wanted(), wanted=sink.wanted)
                encoded = time.perf_counter()
                sink.send(publications, now_ns)
                frame_s += time.perf_counter() - began
                decode_s += decoded - began
                encode_s += encoded - decoded
                sent += len(publications)
                sent_bytes += sum(len(p.payload) for p in publications)
                decimator.done(time.monotonic())
                continue
            time.sleep(max(0.0, feed_due - now))
            receive_ns = time.time_ns()
            for key, payload in periods[step % len(periods)]:
                intake.put(key, payload, receive_ns)
            step += 1
        wall = time.monotonic() - start
        cpu = time.process_time() - cpu0
        made = logic.frames
        per_frame = 1e3 / made if made else 0.0
        return Run(cpu / wall, made, decimator.dropped, frame_s * per_frame, decode_s * per_frame,
                   encode_s * per_frame, sent, sent_bytes)  # fmt: skip
    finally:
        if reader is not None:
            reader.terminate()
            reader.wait(timeout=5.0)
        if sink is not None:
            sink.close()


def client_main(url: str) -> None:
    """A Foxglove WebSocket client that subscribes to every advertised channel and reads until terminated."""
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    def leave(_signum: int, _frame: object) -> None:
        raise SystemExit(0)  # out of the with block: the connection is closed properly

    signal.signal(signal.SIGTERM, leave)
    with connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)], max_size=None) as connection:
        subscribed = False
        while True:
            frame = connection.recv()
            if isinstance(frame, str) and not subscribed:
                message: dict[str, Any] = json.loads(frame)
                if message["op"] == "advertise":
                    channels = message["channels"]
                    subscriptions = [{"id": i, "channelId": c["id"]} for i, c in enumerate(channels)]
                    connection.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                    subscribed = True
                    print("subscribed", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default="100,1000", help="comma-separated fleet sizes")
    parser.add_argument("--rate", type=float, default=50.0, help="the fleet's rate, Hz")
    parser.add_argument("--view-rate", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--quick", action="store_true", help="1 s per case (a smoke run)")
    parser.add_argument("--client", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.client:
        client_main(args.client)
        return
    seconds = 1.0 if args.quick else args.seconds
    cases = (("baseline", False, False), ("no client", True, False), ("one client", True, True))
    results: dict[str, dict[str, Any]] = {}
    print(f"viewer at {args.view_rate:g} Hz on a fleet at {args.rate:g} Hz (batched), {seconds:g} s per case")
    header = ("wire", "robots", "case", "CPU-s/s", "frames", "dropped", "ms/frame", "decode", "encode", "send",
              "MB/s out")  # fmt: skip
    print("{:8s} {:>7s} {:12s} {:>8s} {:>7s} {:>8s} {:>9s} {:>7s} {:>7s} {:>7s} {:>9s}".format(*header))
    for wire in ("columns",):
        for robots in (int(n) for n in args.robots.split(",")):
            fleet = generated_fleet(robots=robots, path="mixed", name="bench")
            periods = traffic(fleet, args.rate)
            for case, frames, client in cases:
                r = run(fleet, periods, rate=args.rate, view_rate=args.view_rate, seconds=seconds, frames=frames,
                        client=client)  # fmt: skip
                out = r.bytes_sent / seconds / 1e6
                send = r.frame_ms - r.decode_ms - r.encode_ms
                row = (wire, robots, case, r.cpu_per_s, r.frames, r.dropped, r.frame_ms, r.decode_ms, r.encode_ms,
                       send, out)  # fmt: skip
                print("{:8s} {:7d} {:12s} {:8.3f} {:7d} {:8d} {:9.2f} {:7.2f} {:7.2f} {:7.2f} {:9.2f}".format(*row))
                results[f"{wire}/{robots}/{case}"] = {
                    "wire": wire, "robots": robots, "case": case, "cpu_s_per_s": round(r.cpu_per_s, 4),
                    "frames": r.frames, "dropped_frames": r.dropped, "ms_per_frame": round(r.frame_ms, 3),
                    "decode_ms": round(r.decode_ms, 3), "encode_ms": round(r.encode_ms, 3),
                    "send_ms": round(send, 3), "messages_sent": r.messages_sent, "mb_per_s_out": round(out, 3),
                }  # fmt: skip
    print(json.dumps({"bench": "viewer", "rate": args.rate, "view_rate": args.view_rate, "seconds": seconds,
                      "results": results}))  # fmt: skip


if __name__ == "__main__":
    main()
