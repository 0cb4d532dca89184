"""Shared space in a recording: each robot's time slowed and the fleet's deadlocks, from when to when.

Both are read from the planners' ``MissionStatus`` on each robot's ``mission_state`` channel (docs/traffic.md):
a planner puts a robot's status when its hold changes and once more as it stops, each with the robot's
``traffic_wait_s`` so far and its ``traffic`` hold (the robots of its deadlock, if it is in one). Times
are the planner's steps × dt, from the run's origin (t = 0 at the fleet's epoch), as in ``log report``.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec

from ...schemas.missions import MissionStatus
from ...schemas.topics import MISSION_STATE, parse_key
from .reader import McapLog


@dataclass(frozen=True)
class Deadlock:
    """A deadlock as the recording holds it: its robots, when it formed and when it ended (``resolved``
    false: it held until the planner's last status, ``to_s``)."""

    robots: list[str]
    from_s: float
    to_s: float
    resolved: bool

    def as_json(self) -> dict[str, object]:
        return {"robots": self.robots, "from_s": self.from_s, "to_s": self.to_s, "resolved": self.resolved}


@dataclass(frozen=True)
class RecordedTraffic:
    """Each robot's largest recorded ``traffic_wait_s`` (robots never slowed: absent), and the deadlocks."""

    waits: dict[str, float]
    deadlocks: list[Deadlock]


def recorded_traffic(log: McapLog, *, dt: float) -> RecordedTraffic:
    """What the recording's mission states say of shared space (nothing for a run with traffic off)."""
    topics = [c.topic for c in log.raw_channels() if (p := parse_key(c.topic)) is not None and p[2] is MISSION_STATE]
    decoder = msgspec.json.Decoder(MissionStatus)
    waits: dict[str, float] = {}
    member_of: dict[str, tuple[str, ...]] = {}  # each robot in a deadlock now: its deadlock's robots
    open_: dict[tuple[str, ...], tuple[int, set[str]]] = {}  # each deadlock now: its first step, robots still in
    last: dict[str, int] = {}
    done: list[Deadlock] = []
    for item in log.few_messages(topics):
        try:
            status = decoder.decode(item.message.data)
        except msgspec.DecodeError:
            continue  # the recorder keeps only valid payloads on a typed channel; an edited file may not
        rid, step = status.robot_id, status.seq
        last[rid] = step
        if status.traffic_wait_s > 0.0:
            waits[rid] = max(waits.get(rid, 0.0), status.traffic_wait_s)
        group = tuple(status.traffic.deadlock) if status.traffic is not None and status.traffic.deadlock else None
        before = member_of.get(rid)
        if before == group:
            continue
        if before is not None:  # it left its deadlock: the deadlock ends once all its robots have
            del member_of[rid]
            first, inside = open_[before]
            inside.discard(rid)
            if not inside:
                del open_[before]
                done.append(Deadlock(list(before), first * dt, step * dt, True))
        if group is not None:
            member_of[rid] = group
            first, inside = open_.setdefault(group, (step, set()))
            inside.add(rid)
    for group, (first, inside) in open_.items():  # held until the planner's last word
        done.append(Deadlock(list(group), first * dt, max(last[r] for r in inside) * dt, False))
    return RecordedTraffic(waits, sorted(done, key=lambda d: (d.from_s, d.robots)))
