"""The operator's side of the mission keys (docs/protocol.md, *Missions*), for any process that gives work.

``ask_mission`` puts one mission to the planner that serves a robot (a get on
``zentrack/<fleet>/<robot>/mission``) and returns its typed reply;
``mission_states`` asks every planner for its robots' mission state. The
``mission`` CLI, the launcher's ``--until-done``, the ROS 2 adapter's
``goal_pose`` and the viewer's Foxglove publishing all go through these two.
"""

from __future__ import annotations

import msgspec
import zenoh

from ...schemas.missions import Mission, MissionReply, MissionStatus
from ...schemas.topics import MISSION_STATE, mission_key
from .counters import Counters

_REPLY = msgspec.json.Decoder(MissionReply)
_STATUS = msgspec.json.Decoder(MissionStatus)


def ask_mission(
    session: zenoh.Session, fleet: str, robot: str, mission: Mission, *, timeout: float
) -> MissionReply | None:
    """The serving planner's reply to ``mission`` for ``robot`` (None: no planner answered in ``timeout`` s).

    The planner holds the query to its next step, so the reply says at which step the mission took
    effect. A reply that is not a ``MissionReply`` is skipped as if it had not come.
    """
    payload = msgspec.json.encode(mission)
    for reply in session.get(mission_key(fleet, robot), payload=payload, timeout=max(0.1, timeout)):
        if reply.ok is None:
            continue
        try:
            return _REPLY.decode(reply.ok.payload.to_bytes())
        except (msgspec.ValidationError, msgspec.DecodeError):
            continue
    return None


def mission_states(
    session: zenoh.Session, fleet: str, robot: str | None = None, *, timeout: float, counters: Counters | None = None,
    path: bool = False,
) -> list[MissionStatus]:  # fmt: skip
    """Each robot's mission as its planner has it now, by robot id (``robot`` None: every robot of
    ``fleet``, which may be '*'); ``path``: with the drawing of each queued or active mission's path. An
    answer that does not decode is counted as ``wrong_schema`` when ``counters`` is given, and skipped."""
    found: dict[str, MissionStatus] = {}
    key = MISSION_STATE.key(fleet, robot or "*")
    selector = zenoh.Selector(key, "path") if path else key
    for reply in session.get(selector, timeout=max(0.1, timeout), target=zenoh.QueryTarget.ALL):
        if reply.ok is None:
            continue
        try:
            status = _STATUS.decode(reply.ok.payload.to_bytes())
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            if counters is not None:
                counters.reject("wrong_schema", f"{reply.ok.key_expr}: {exc}")
            continue
        found[status.robot_id] = status
    return sorted(found.values(), key=lambda s: s.robot_id)
