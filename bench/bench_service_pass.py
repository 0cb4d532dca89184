"""One pass of the controller and one tick of the robot-sim on real batches, without the network.

Every service is its logic (``logic.py``), driven with no session. Each pass
is fed the batches a fleet of N robots sends in a period (odometry and
reference for the controller, commands for the robot-sim), timed by parts:

* controller: decoding the odometry and references (as its node's Zenoh callbacks do),
  taking them into its columns (``receive``), the control law
  (``compute``), and encoding the command batch its node puts;
* robot-sim: decoding the commands (as its callback does), taking them
  (``take_commands``), stepping the robot model (``advance``), the odometry
  of the step, and encoding their batch (the put is the node's);
* planner: every robot's reference from its path, and encoding them.

    python bench/bench_service_pass.py [--robots 1000] [--passes 200] [--wires columns,robot]

Each part is timed on each wire in the same run: ``columns`` (the binary
columnar batches, schemas/columnar.py) and ``robot`` (one JSON message per
robot on its own key, decoded one by one as a robot of another make's are,
and gathered into one ``FleetStep`` as ``runtime.inbox.drain`` gathers them),
so the rows compare on the same machine state. Prints a table (median and p99 per
part and wire, ms) and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

from zentrack.schemas.columnar import COMMAND_COLUMNS, ODOMETRY_COLUMNS, REFERENCE_COLUMNS, join_ids
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.topics import COMMAND, COMMAND_BATCH, ODOMETRY, ODOMETRY_BATCH, REFERENCE, REFERENCE_BATCH
from zentrack.services.controller.logic import Answers, ControllerLogic
from zentrack.services.planner.logic import PlannerLogic, References
from zentrack.services.robot_sim.logic import RobotSimLogic
from zentrack.services.runtime import columnar
from zentrack.services.runtime.counters import Counters
from zentrack.services.runtime.fleet_step import FleetStep, IdsOf
from zentrack.services.runtime.inbox import BatchInbox, Inbox, steps_of


def _timed(parts: dict[str, list[float]], name: str, work: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    started = time.perf_counter()
    result = work(*args, **kwargs)
    parts.setdefault(name, []).append(time.perf_counter() - started)
    return result


def _posture_payloads(wire: str, kind: Any, item: Any, sender: str, ids: list[str], k: int,
                      now: float, x: float) -> list[bytes]:  # fmt: skip
    """A step of odometry or references of robots ``ids``: one columnar batch, or one JSON message per robot."""
    if wire == "columns":
        n = len(ids)
        values = (np.full(n, now), np.full(n, x), np.full(n, 2.0), np.full(n, 0.1), np.ones(n), np.zeros(n))
        return [columnar.encode(kind, sender, join_ids(ids), np.full(n, k), values)]
    encode = msgspec.json.encode
    return [encode(item(robot_id=i, seq=k, stamp=now, x=x, y=2.0, theta=0.1, v=1.0, omega=0.0)) for i in ids]


def controller_pass(robots: int, passes: int, wire: str) -> dict[str, list[float]]:
    """The controller's logic, with no session: its inboxes' decoding, ``receive``, ``compute`` and the
    encoding of the command batch its node puts."""
    fleet = generated_fleet(robots=robots, path="mixed", name="bench")
    logic = ControllerLogic(fleet, clock="real-time")
    fleet_robots = set(logic.ids)
    odometry_inbox: Inbox[Odometry] = Inbox(ODOMETRY, logic.counters, accept=logic.row)
    reference_inbox: Inbox[ReferencePosture] = Inbox(REFERENCE, logic.counters, accept=logic.row)
    batched_odometry = BatchInbox(ODOMETRY_BATCH, odometry_inbox, fleet_robots=fleet_robots)
    batched_references = BatchInbox(REFERENCE_BATCH, reference_inbox, fleet_robots=fleet_robots)
    encode = msgspec.json.Encoder().encode
    ids = logic.ids
    parts: dict[str, list[float]] = {}
    odometry_key = ODOMETRY_BATCH.key(fleet.name, "robot-sim")
    reference_key = REFERENCE_BATCH.key(fleet.name, "planner")
    odometry_keys = [ODOMETRY.key(fleet.name, rid) for rid in logic.ids]
    reference_keys = [REFERENCE.key(fleet.name, rid) for rid in logic.ids]

    def decode(odometry: list[bytes], references: list[bytes]) -> list[FleetStep]:
        entries: list[tuple[Any, Any]] = []
        if wire == "columns":  # each batch is one step, as the inbox queues it
            for inbox, key, payload in ((batched_references, reference_key, references[0]),
                                        (batched_odometry, odometry_key, odometry[0])):  # fmt: skip
                batch = inbox.decode(key, payload)
                assert batch is not None
                entries.append((inbox.topic, inbox.accepted(batch)))
        else:  # as the per-robot callbacks queue them, then gathered into steps as the loop drains them
            for one, keys, payloads in ((reference_inbox, reference_keys, references),
                                        (odometry_inbox, odometry_keys, odometry)):  # fmt: skip
                entries += [(one.topic, one.decode(key, p)) for key, p in zip(keys, payloads, strict=True)]
        return steps_of(entries)

    ids_of = IdsOf(ids)

    def encode_commands(answers: Answers) -> list[bytes]:
        if wire == "columns":
            values = (answers.stamp, answers.linear_accel, answers.angular_accel)
            return [columnar.encode(COMMAND_COLUMNS, "controller", ids_of(answers.rows)[1], answers.seq, values)]
        return [encode(command) for command in answers.commands]

    def receive(items: list[FleetStep]) -> None:
        logic.receive(items, wall=time.time(), now=time.monotonic())

    def compute() -> Answers:
        return logic.compute(now=time.monotonic())

    for k in range(passes + 10):
        now = time.time()
        odometry = _posture_payloads(wire, ODOMETRY_COLUMNS, Odometry, "robot-sim", ids, k, now, 1.0)
        references = _posture_payloads(wire, REFERENCE_COLUMNS, ReferencePosture, "planner", ids, k, now, 1.1)
        step: dict[str, list[float]] = {}
        items = _timed(step, "decode odometry and references", decode, odometry, references)
        _timed(step, "receive", receive, items)
        answers = _timed(step, "compute (law)", compute)
        _timed(step, "encode the commands", encode_commands, answers)
        if k >= 10:  # the first passes add 1,000 robots to the law
            for name, values in step.items():
                parts.setdefault(f"controller: {name}", []).extend(values)
    return parts


def robot_sim_tick(robots: int, passes: int, wire: str) -> dict[str, list[float]]:
    """The robot-sim's logic with no session: the batch decoded as its callback does, then its tick."""
    fleet = generated_fleet(robots=robots, path="mixed", name="bench")
    counters = Counters()
    sim = RobotSimLogic(fleet, clock="real-time", counters=counters, epoch=time.time(), started=time.monotonic())
    inbox = Inbox[AccelerationCommand](COMMAND, counters, accept=sim.row)
    batches = BatchInbox(COMMAND_BATCH, inbox, fleet_robots=sim.row)
    encode = msgspec.json.Encoder().encode
    key = COMMAND_BATCH.key(fleet.name, "controller")
    keys = [COMMAND.key(fleet.name, rid) for rid in sim.ids]

    def decode(payloads: list[bytes]) -> list[FleetStep]:
        if wire == "columns":
            batch = batches.decode(key, payloads[0])
            assert batch is not None
            accepted = batches.accepted(batch)
            return [] if accepted is None else [accepted]
        return steps_of([(COMMAND, inbox.decode(k, p)) for k, p in zip(keys, payloads, strict=True)])

    parts: dict[str, list[float]] = {}
    sim.start_real_time(time.time(), time.monotonic())
    for k in range(passes + 5):
        n = len(sim.ids)
        if wire == "columns":
            columns = (np.ones(n), np.full(n, 0.1), np.zeros(n))
            payloads = [columnar.encode(COMMAND_COLUMNS, "controller", join_ids(sim.ids), np.full(n, sim.k), columns)]
        else:
            payloads = [
                encode(AccelerationCommand(robot_id=i, seq=sim.k, stamp=1.0, linear_accel=0.1, angular_accel=0.0))
                for i in sim.ids
            ]
        step: dict[str, list[float]] = {}
        commands = _timed(step, "decode the commands", decode, payloads)
        _timed(step, "take_commands", sim.take_commands, commands, time.monotonic())
        _timed(step, "advance", sim.advance, time.monotonic())
        if wire == "columns":
            odometry = _timed(step, "odometry", sim.odometry_columns, time.monotonic(), "robot-sim")
            _timed(step, "encode the odometry", columnar.encode_step, odometry)
        else:
            messages = _timed(step, "odometry", sim.odometry, time.monotonic())
            _timed(step, "encode the odometry", lambda ms: [encode(m) for m in ms], messages)
        if k >= 5:
            for name, values in step.items():
                parts.setdefault(f"robot-sim: {name}", []).extend(values)
    return parts


def planner_tick(robots: int, passes: int, wire: str) -> dict[str, list[float]]:
    """The planner's logic with no session: every robot's reference of a step, and their batch encoded."""
    fleet = generated_fleet(robots=robots, path="mixed", name="bench")
    planner = PlannerLogic(fleet, epoch=time.time())
    encode = msgspec.json.Encoder().encode
    ids_of = IdsOf(planner.ids)

    def encode_references(references: References) -> bytes:
        ids_key = ids_of(references.rows)[1]
        return columnar.encode(REFERENCE_COLUMNS, "planner", ids_key, references.seq,
                               (references.stamp, *references.values))  # fmt: skip

    parts: dict[str, list[float]] = {}
    for k in range(passes + 5):
        step: dict[str, list[float]] = {}
        references = _timed(step, "references", planner.step, k, wire=wire)
        if wire == "columns":
            _timed(step, "encode them", encode_references, references)
        else:
            _timed(step, "encode them", lambda r: [encode(m) for m in r.messages], references)
        if k >= 5:
            for name, values in step.items():
                parts.setdefault(f"planner: {name}", []).extend(values)
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--passes", type=int, default=200)
    parser.add_argument("--wires", default="columns,robot", help="the wires to time, in the same run")
    args = parser.parse_args()
    logging.disable(logging.INFO)  # 1,000 "joined" lines
    wires = args.wires.split(",")
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for wire in wires:
        parts = controller_pass(args.robots, args.passes, wire)
        parts.update(robot_sim_tick(args.robots, args.passes, wire))
        parts.update(planner_tick(args.robots, args.passes, wire))
        rows[wire] = {
            name: {"median_ms": 1e3 * float(np.median(v)), "p99_ms": 1e3 * float(np.percentile(v, 99))}
            for name, v in parts.items()
        }
    print(f"{args.robots} robots, {args.passes} passes; median (p99) ms per pass")
    print(f"{'part':<45}" + "".join(f"{wire:>20}" for wire in wires))
    for name in rows[wires[0]]:
        cells = "".join(f"{rows[w][name]['median_ms']:>11.3f} ({rows[w][name]['p99_ms']:>6.3f})" for w in wires)
        print(f"{name:<45}{cells}")
    for wire in wires:
        total = {s: sum(r["median_ms"] for n, r in rows[wire].items() if n.startswith(s)) for s in
                 ("controller", "robot-sim", "planner")}  # fmt: skip
        print(f"total per pass, {wire}: " + ", ".join(f"{s} {t:.3f} ms" for s, t in total.items()))
    print(json.dumps({"benchmark": "service_pass", "robots": args.robots, "passes": args.passes, "wires": rows}))


if __name__ == "__main__":
    main()
