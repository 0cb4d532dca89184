"""A recording's streams as numpy columns per robot: what ``log report`` reads, without a Python object per item.

``read_streams`` (streams.py) gives each robot's messages as Structs, which
``log check`` needs (it feeds them to the controller's logic one by one). A
report needs only columns, and a 10-minute recording of 1,000 robots holds 90
million robot messages: here every recorded message is read as a step
(``recorded.RecordedSteps``: a columnar batch's arrays are views of the
payload), and the rows of every kind are grouped by robot with one stable
sort, so the order received is kept within each robot.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from ...schemas.columnar import COLUMNAR_KINDS
from ...schemas.settings import Clock
from ..core.run_record import Columns, RunColumns, robot_run_columns
from ..runtime import columnar
from .reader import McapLog
from .recorded import STEP_KINDS, RecordedSteps, channel_kind
from .robot_major import RobotMajorStream

FIELDS = {kind: COLUMNAR_KINDS[kind].fields for kind in STEP_KINDS}
"""The float fields of each kind, in the order of the columnar wire (``seq`` and ``log_time`` besides)."""


@dataclass
class _Gathered:
    """One kind's rows from every channel, in the order received: robot ids (by message), columns."""

    robots: list[np.ndarray] = field(default_factory=list)
    seq: list[np.ndarray] = field(default_factory=list)
    log_time: list[np.ndarray] = field(default_factory=list)
    values: list[list[np.ndarray]] = field(default_factory=list)


@dataclass
class RobotColumns:
    """One robot's odometry, references and commands as columns (``seq``, ``log_time``, the fields)."""

    odometry: Columns
    references: Columns
    commands: Columns


def read_columns(log: McapLog, robots: Iterable[str] | None = None) -> dict[str, RobotColumns]:
    """Every robot's streams of ``log`` as columns, per-robot keys and batches (of any wire) alike."""
    wanted = None if robots is None else set(robots)
    names: dict[str, int] = {}  # robot id -> its number here

    def number(ids: tuple[str, ...]) -> np.ndarray:
        return np.array([names.setdefault(rid, len(names)) for rid in ids], dtype=np.int64)

    recorded = RecordedSteps()
    channels: dict[str, tuple[str, bool]] = {}  # topic -> kind, batch or not
    for channel in log.raw_channels():
        known = channel_kind(channel.topic)
        if known is not None and (known[1] is None or wanted is None or known[1] in wanted):
            channels[channel.topic] = (known[0], known[1] is None)
    # A kind carried by one sender's columnar batches alone (a recording of one robot-sim, one planner,
    # one controller) is read as it streams by, into robot-major arrays; any other, batch by batch.
    raw = {c.topic: c for c in log.raw_channels()}
    streams: dict[str, tuple[str, RobotMajorStream, list[int]]] = {}
    for kind in FIELDS:
        mine = [topic for topic, (k, _) in channels.items() if k == kind]
        if len(mine) == 1 and channels[mine[0]][1] and raw[mine[0]].message_encoding == columnar.MESSAGE_ENCODING:
            total = log.count(raw[mine[0]])  # 0 without a summary (a recovered file): then batch by batch
            streams[kind] = (mine[0], RobotMajorStream(COLUMNAR_KINDS[kind], total), [])
    received: dict[str, list[tuple[str, str, bytes, int]]] = {kind: [] for kind in FIELDS}
    for item in log.messages(channels):
        kind, _ = channels[item.channel.topic]
        if kind in streams:
            streams[kind][1].add(item.message.data)
            streams[kind][2].append(item.message.log_time)
            continue
        received[kind].append((item.channel.topic, item.channel.message_encoding, item.message.data,
                               item.message.log_time))  # fmt: skip
    gathered = {kind: _Gathered() for kind in FIELDS}
    tables: dict[str, tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]] = {}
    for kind, (topic, stream, log_times) in streams.items():
        if stream.first is not None and not stream.broken and stream.total > 0:
            by_robot = stream.robot_major()
            if not stream.broken:
                tables[kind] = (number(stream.first.robot_ids), np.array(log_times, dtype=np.int64), by_robot)
                continue
        # Not one layout throughout, or a batch the recorder should not have kept: read it batch by batch.
        received[kind] = [(item.channel.topic, item.channel.message_encoding, item.message.data,
                           item.message.log_time) for item in log.messages([topic])]  # fmt: skip
    ids_numbers: dict[bytes, np.ndarray] = {}
    for kind, entries in received.items():
        if kind in tables:
            continue
        for topic, encoding, data, log_time in entries:
            step = recorded.step(kind, channels[topic][1], encoding, data)
            if step.sender:  # a batch: its sender repeats its robots, so their numbers are kept
                places = ids_numbers.get(step.ids_key)
                if places is None:
                    places = ids_numbers[step.ids_key] = number(step.robot_ids)
            else:
                places = number(step.robot_ids)
            seq, values = step.seq, list(step.values)
            rows = gathered[kind]
            rows.robots.append(places)
            rows.seq.append(seq)
            rows.log_time.append(np.full(len(seq), log_time, dtype=np.int64))
            rows.values.append(values)
    ids = list(names)
    per_kind = {
        kind: _table_by_robot(*tables[kind], len(ids)) if kind in tables else _by_robot(rows, FIELDS[kind], len(ids))
        for kind, rows in gathered.items()
    }
    out: dict[str, RobotColumns] = {}
    for number_of, rid in enumerate(ids):
        if wanted is not None and rid not in wanted:
            continue
        out[rid] = RobotColumns(*(per_kind[kind][number_of] for kind in STEP_KINDS))
    return out


def _table_by_robot(
    places: np.ndarray, log_time: np.ndarray, by_robot: dict[str, np.ndarray], robots: int
) -> list[Columns]:
    """Each robot's columns of one kind from robot-major arrays (``RobotMajorStream``): row j is robot j's."""
    out: list[Columns] = [{} for _ in range(robots)]
    for column, number in enumerate(places.tolist()):
        out[number] = {"log_time": log_time, **{k: c[column] for k, c in by_robot.items()}}
    empty: Columns = {"log_time": log_time[:0], **{k: c[0, :0] for k, c in by_robot.items()}}
    return [o or dict(empty) for o in out]


def _by_robot(rows: _Gathered, fields: tuple[str, ...], robots: int) -> list[Columns]:
    """Each robot's columns of one kind, in the order received."""
    if not rows.seq:
        empty: Columns = {"seq": np.zeros(0, dtype=np.int64), "log_time": np.zeros(0, dtype=np.int64),
                          **{f: np.zeros(0) for f in fields}}  # fmt: skip
        return [empty] * robots
    first = rows.robots[0]
    if all(places is first for places in rows.robots) and len(set(first.tolist())) == len(first):
        # Every message of this kind had the same robots in the same order (one sender's batches, the usual
        # case): each robot's rows are one column of a (messages, robots) table, no sort needed.
        table: Columns = {"seq": np.stack(rows.seq), "log_time": np.stack(rows.log_time)}
        for j, name in enumerate(fields):
            table[name] = np.stack([v[j] for v in rows.values])
        out: list[Columns] = [{} for _ in range(robots)]
        for k, c in table.items():
            for column, number in enumerate(first.tolist()):
                out[number][k] = c[:, column]  # a strided view: a transposed copy costs more than its reads
        empty = {k: c[:0, 0] if c.shape[1] else np.zeros(0, dtype=c.dtype) for k, c in table.items()}
        return [o or dict(empty) for o in out]
    robot = np.concatenate(rows.robots)
    order = np.argsort(robot, kind="stable")  # stable: each robot's rows stay in the order received
    bounds = np.searchsorted(robot[order], np.arange(robots + 1))
    columns: Columns = {"seq": np.concatenate(rows.seq)[order], "log_time": np.concatenate(rows.log_time)[order]}
    for j, name in enumerate(fields):
        columns[name] = np.concatenate([v[j] for v in rows.values])[order]
    return [{k: c[bounds[i] : bounds[i + 1]] for k, c in columns.items()} for i in range(robots)]


def run_of(robot: RobotColumns, *, origin: float, reference_timeout: float, clock: Clock | None = None) -> RunColumns:
    """A robot's run rebuilt from its columns, as ``streams.run_columns`` rebuilds it from its messages
    (``clock``: the recording's, ``McapLog.recorded_clock``)."""
    return robot_run_columns(robot.odometry, robot.references, robot.commands, time_origin=origin, clock=clock,
                             reference_timeout=reference_timeout)  # fmt: skip


def time_origin_of(robots: dict[str, RobotColumns], clock: str, *, epoch: float | None, dt: float) -> float:
    """``streams.time_origin`` from columns: 0 in lockstep, else the epoch, else inferred from the odometry."""
    if clock == "lockstep":
        return 0.0
    if epoch is not None:
        return epoch
    firsts = []
    for robot in robots.values():
        odometry = robot.odometry
        if len(odometry["seq"]):
            i = int(np.argmin(odometry["seq"]))
            firsts.append(float(odometry["stamp"][i]) - int(odometry["seq"][i]) * dt)
    return min(firsts, default=0.0)
