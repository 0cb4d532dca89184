"""The streams of a recording: each robot's odometry, references and commands, decoded, and its run rebuilt.

* ``read_streams``: each robot's messages in the order the recorder received
  them, from its own keys' channels and from the batches alike (so nothing
  downstream knows the wire);
* ``time_origin``: the run's t = 0 (simulated time 0, or the fleet's epoch);
* ``run_columns``: a robot's run rebuilt with ``core.run_record`` (so the
  report's metrics are the launcher's).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from ...schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from ...schemas.settings import Clock
from ...schemas.topics import ODOMETRY, REFERENCE
from ..core.run_record import RunColumns, robot_run
from .reader import McapLog
from .recorded import RecordedSteps, channel_kind


@dataclass
class RobotStreams:
    """One robot's recorded messages, each with its receive time (ns), in the order received."""

    odometry: list[tuple[int, Odometry]] = field(default_factory=list)
    references: list[tuple[int, ReferencePosture]] = field(default_factory=list)
    commands: list[tuple[int, AccelerationCommand]] = field(default_factory=list)
    events: list[tuple[int, Odometry | ReferencePosture]] = field(default_factory=list)  # both, interleaved


def read_streams(log: McapLog, robots: Iterable[str] | None = None) -> dict[str, RobotStreams]:
    """Every robot's odometry, references and commands from the raw channels of ``log``.

    A batch (columnar, or an old recording's JSON batch: ``recorded.RecordedSteps``) is expanded into
    its entries, each with the batch's receive time, at the batch's place in
    the receive order: a robot's lists are the same whether its messages came
    on its own keys or in batches.
    """
    wanted = None if robots is None else set(robots)
    recorded = RecordedSteps()
    # topic -> (kind, robot id or None for a batch), for the channels to read
    channels: dict[str, tuple[str, str | None]] = {}
    for channel in log.raw_channels():
        known = channel_kind(channel.topic)
        if known is not None and (known[1] is None or wanted is None or known[1] in wanted):
            channels[channel.topic] = known
    streams: dict[str, RobotStreams] = {}
    for item in log.messages(channels):
        kind, robot_id = channels[item.channel.topic]
        log_time = item.message.log_time
        messages = recorded.messages(kind, robot_id is None, item.channel.message_encoding, item.message.data)
        if robot_id is None and wanted is not None:
            messages = [m for m in messages if m.robot_id in wanted]
        for message in messages:
            robot = streams.get(message.robot_id)
            if robot is None:
                robot = streams[message.robot_id] = RobotStreams()
            entry = (log_time, message)
            if kind == ODOMETRY.kind:
                robot.odometry.append(entry)
                robot.events.append(entry)
            elif kind == REFERENCE.kind:
                robot.references.append(entry)
                robot.events.append(entry)
            else:
                robot.commands.append(entry)
    return streams


def time_origin(streams: dict[str, RobotStreams], clock: str, *, epoch: float | None = None, dt: float = 0.02) -> float:
    """The run's t = 0: simulated time 0 in lockstep; in real time the fleet's epoch (the paths' start).

    The recorder started by ``fleet launch`` is given the epoch and keeps it in the file's metadata;
    without it, step k of a robot is stamped epoch + k dt, so the epoch is inferred from the earliest
    odometry (exact when a robot's step 0 was recorded).
    """
    if clock == "lockstep":
        return 0.0
    if epoch is not None:
        return epoch
    firsts = [min(s.odometry, key=lambda e: e[1].seq)[1] for s in streams.values() if s.odometry]
    if not firsts:
        return 0.0
    return min(o.stamp if o.seq == 0 else o.stamp - o.seq * dt for o in firsts)


def run_columns(
    streams: RobotStreams, *, origin: float, reference_timeout: float, clock: Clock | None = None
) -> RunColumns:
    """A robot's run rebuilt from its recorded messages, exactly as the fleet launcher rebuilds it
    (``reference_timeout``: the run's, from its recorded ``[services]``; ``clock``: the recording's,
    ``McapLog.recorded_clock``, None for a recording without it: lockstep if its stamps are simulated time)."""
    return robot_run(
        [m for _, m in streams.odometry],
        [m for _, m in streams.references],
        [m for _, m in streams.commands],
        time_origin=origin,
        clock=clock,
        reference_timeout=reference_timeout,
    )
