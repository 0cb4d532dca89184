"""The viewer's decisions, without Zenoh or a server: the latest state of each robot in, Foxglove frames out.

The node's Zenoh callbacks hand every decoded message to ``ViewerLogic.take``,
which only keeps the newest odometry, reference, command and status of each
robot (under a short lock); nothing is encoded there, so a burst of traffic
costs the callbacks a dictionary update per robot. A separate loop calls
``frame`` at the viewing rate (``Decimator`` says when): it encodes what the
latest states show, on the channels the recorder writes derived messages to
(``services/logs/layout.py``), with the recorder's builders, so a Foxglove
layout made for a recording works live:

* ``/derived/<fleet>/tf`` and ``.../reference_tf`` (``foxglove.FrameTransforms``):
  world → each robot and each ``<robot>/reference`` whose messages came
  batched; robots on their own keys get ``/derived/<fleet>/<robot>/tf``
  (``foxglove.FrameTransform``), as in a recording;
* ``/derived/<fleet>/errors`` (``zentrack.TrackingErrorsBatch``) and
  ``/derived/<fleet>/<robot>/errors`` (``zentrack.TrackingErrors``): eq. 2 for
  each robot's latest odometry against its reference, paired by the rule of
  ``core.pairing`` (newest reference by stamp, at most ``reference_timeout``
  older, brought to the odometry's stamp along its arc);
* ``/derived/<fleet>/paths`` (``foxglove.SceneUpdate``): every frame each
  robot's fading trail; with the recording's scene (reference paths, each
  robot's box and heading arrow, its reference's ball) when a client
  subscribes, and when a path is drawn further;
* ``/derived/<fleet>/log`` (``foxglove.Log``): each change of a robot's safety
  state (``zentrack/<fleet>/<robot>/status``), for the Log panel.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple

import msgspec
import numpy as np

from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture, RobotStatus
from zentrack.services.core.error_posture import error_posture
from zentrack.services.core.pairing import replaces_one, usable_one
from zentrack.services.core.reference_path import ReferenceArrays, advance_reference
from zentrack.services.logs.foxglove import (
    LOG_INFO,
    LOG_WARNING,
    FrameTransform,
    FrameTransforms,
    Log,
    Quaternion,
    Time,
    Vector3,
)
from zentrack.services.logs.layout import (
    FRAME_TRANSFORM,
    FRAME_TRANSFORMS,
    LOG,
    SCENE_UPDATE,
    TRACKING_ERRORS,
    TRACKING_ERRORS_BATCH,
    WORLD_FRAME,
    derived_topic,
    fleet_derived_topic,
    foxglove_schema,
    log_topic,
    paths_topic,
    reference_frame,
    struct_schema,
)
from zentrack.services.logs.messages import TrackingErrors, TrackingErrorsBatch
from zentrack.services.logs.scene import (
    PALETTE,
    PATH_HORIZON_S,
    grow_paths,
    path_duration,
    path_end,
    scene_update,
)
from zentrack.services.viewer.trail import Trail, TrailEntity

DEFAULT_VIEW_RATE = 10.0
"""Hz: frames a second sent to Foxglove; the fleet's own rate (50 Hz) is never needed to watch it."""
TRAIL_S = 5.0
"""s of travel a robot's trail shows."""
TRAIL_POINTS = 20
"""Samples a trail holds: one every TRAIL_S / TRAIL_POINTS s (0.25 s), so a 1,000-robot frame stays small."""

LEVELS = {"tracking": LOG_INFO, "waiting": LOG_INFO, "braking": LOG_WARNING, "stopped": LOG_WARNING}
"""The Log panel's level of each safety state: braking and stopped are what an operator must notice."""


class Publication(NamedTuple):
    """One message for Foxglove: its channel's topic and schema name, and the JSON payload."""

    topic: str
    schema: str
    payload: bytes


def channel_schema(schema: str) -> bytes:
    """The JSON Schema a channel of ``schema`` carries: the recording's, byte for byte."""
    if schema in (FRAME_TRANSFORM, FRAME_TRANSFORMS, SCENE_UPDATE):
        return foxglove_schema(schema)
    if schema == TRACKING_ERRORS:
        return struct_schema(TrackingErrors, TRACKING_ERRORS)
    if schema == TRACKING_ERRORS_BATCH:
        return struct_schema(TrackingErrorsBatch, TRACKING_ERRORS_BATCH)
    if schema == LOG:
        return struct_schema(Log, LOG)
    raise ValueError(f"no schema {schema!r}")


def fleet_channels(fleet: str) -> list[tuple[str, str]]:
    """(topic, schema) of the fleet-level channels, advertised from the start (per-robot ones as robots appear)."""
    return [
        (fleet_derived_topic(fleet, "tf"), FRAME_TRANSFORMS),
        (fleet_derived_topic(fleet, "reference_tf"), FRAME_TRANSFORMS),
        (fleet_derived_topic(fleet, "errors"), TRACKING_ERRORS_BATCH),
        (paths_topic(fleet), SCENE_UPDATE),
        (log_topic(fleet), LOG),
    ]


class Decimator:
    """When the next frame is due: every ``1 / rate`` s, never catching up on frames a slow pass missed.

    A pass that overran its period does not make the next ones come back to
    back: the missed frames are dropped (counted in ``dropped``) and the
    schedule restarts from now.
    """

    def __init__(self, rate: float, start: float) -> None:
        if not rate > 0.0:
            raise ValueError(f"the viewing rate must be > 0 Hz, got {rate}")
        self.period = 1.0 / rate
        self.due = start
        self.dropped = 0

    def wait(self, now: float) -> float:
        """Seconds until the next frame (0: now)."""
        return max(0.0, self.due - now)

    def done(self, now: float) -> None:
        """A frame was sent at ``now``: schedule the next one."""
        self.due += self.period
        if self.due <= now:
            missed = int((now - self.due) // self.period) + 1
            self.dropped += missed
            self.due += missed * self.period


@dataclass(eq=False, slots=True)
class RobotView:
    """What the viewer holds of one robot: its newest messages, where they came from, its trail."""

    robot_id: str
    index: int
    trail: Trail
    horizon: float
    closed: bool
    path_end: tuple[float, float]
    odometry: Odometry | None = None
    odometry_batched: bool = True
    reference: ReferencePosture | None = None
    reference_batched: bool = True
    command: AccelerationCommand | None = None
    state: str = ""


def _transform(stamp: Time, child: str, x: float, y: float, theta: float) -> FrameTransform:
    half = 0.5 * theta
    return FrameTransform(
        stamp, WORLD_FRAME, child, Vector3(x, y, 0.0), Quaternion(0.0, 0.0, math.sin(half), math.cos(half))
    )


Wanted = Callable[[str, str], bool]
"""``wanted(topic, schema)``: whether anyone listens to that channel (the node asks its server)."""


def _always(_topic: str, _schema: str) -> bool:
    return True


class ViewerLogic:
    """The latest state of every robot of a fleet, and the Foxglove frames that show it."""

    def __init__(
        self,
        fleet: FleetConfig,
        *,
        view_rate: float = DEFAULT_VIEW_RATE,
        trail_s: float = TRAIL_S,
        trail_points: int = TRAIL_POINTS,
    ) -> None:
        self.fleet = fleet
        self.view_rate = view_rate
        self.reference_timeout = fleet.services.reference_timeout
        # A trail sample every ``spacing`` frames: trail_points samples cover trail_s seconds.
        self.spacing = max(1, round(trail_s * view_rate / trail_points))
        self.frames = 0
        self._lock = threading.Lock()
        self._logs: list[Log] = []
        self._encode = msgspec.json.Encoder().encode
        self._trail_entities: dict[str, TrailEntity] = {}
        self.robots: dict[str, RobotView] = {}
        for i, spec in enumerate(fleet.robots):
            duration, closed = path_duration(spec, PATH_HORIZON_S)
            self.robots[spec.id] = RobotView(
                spec.id, i, Trail(trail_points, PALETTE[i % len(PALETTE)]), PATH_HORIZON_S, closed,
                path_end(spec, duration),
            )  # fmt: skip

    # -- what the Zenoh callbacks hand in: kept, not encoded ---------------------------

    def take(self, kind: str, messages: Iterable[Any], *, batched: bool, receive_ns: int) -> None:
        """Keep the newest of ``messages`` (of ``kind``: odom, reference, cmd, status) for each robot."""
        robots = self.robots
        with self._lock:
            for message in messages:
                robot = robots.get(message.robot_id)
                if robot is None:
                    continue  # another fleet's robot: the inbox has counted it
                if kind == "odom":
                    robot.odometry, robot.odometry_batched = message, batched
                elif kind == "reference":
                    held = robot.reference
                    if replaces_one(message.stamp, None if held is None else held.stamp):
                        robot.reference, robot.reference_batched = message, batched
                elif kind == "cmd":
                    robot.command = message
                elif kind == "status":
                    self._status(robot, message, receive_ns)

    def _status(self, robot: RobotView, status: RobotStatus, receive_ns: int) -> None:
        if status.state == robot.state:
            return  # the once-a-second repeat: nothing new for the Log panel
        robot.state = status.state
        self._logs.append(self._state_line(robot, status.state, status.reason, receive_ns))

    @staticmethod
    def _state_line(robot: RobotView, state: str, reason: str, at_ns: int) -> Log:
        why = f" ({reason})" if reason else ""
        return Log(Time.of(at_ns), LEVELS.get(state, LOG_INFO), f"{robot.robot_id}: {state}{why}", robot.robot_id)

    # -- one frame ---------------------------------------------------------------------

    def frame(self, now_ns: int, *, full_scene: bool = False, wanted: Wanted = _always) -> list[Publication]:
        """What Foxglove is sent now: transforms, errors, trails (and the whole scene), state changes.

        ``wanted(topic, schema)`` says whether anyone listens to a channel; nothing is
        encoded for one that nobody does. The trails are sampled whatever is
        wanted, so a client that subscribes later sees them whole.
        """
        with self._lock:
            held = [(r, r.odometry, r.odometry_batched, r.reference, r.reference_batched) for r in self.robots.values()]
            logs, self._logs = self._logs, []
            if full_scene:  # a client just subscribed: tell it where every robot stands
                logs += [self._state_line(r, r.state, "", now_ns) for r in self.robots.values() if r.state]
        self.frames += 1
        sampling = self.frames % self.spacing == 0
        for robot, odometry, *_ in held:
            if sampling and odometry is not None:
                robot.trail.sample(odometry.x, odometry.y)
        fleet = self.fleet.name
        stamp = Time.of(now_ns)
        out: list[Publication] = []
        self._transforms(out, stamp, held, wanted)
        self._errors(out, held, wanted)
        scene = paths_topic(fleet)
        if wanted(scene, SCENE_UPDATE):
            out.append(Publication(scene, SCENE_UPDATE, self.scene(now_ns, full_scene, held)))
        topic = log_topic(fleet)
        if logs and wanted(topic, LOG):
            out.extend(Publication(topic, LOG, self._encode(line)) for line in logs)
        return out

    def _transforms(self, out: list[Publication], stamp: Time, held: list[Any], wanted: Wanted) -> None:
        """world → robot from each odometry, world → robot/reference from each reference."""
        fleet = self.fleet.name
        encode = self._encode
        odometry_tf = [(robot.robot_id, odometry, batched) for robot, odometry, batched, _, _ in held]
        reference_tf = [(reference_frame(r.robot_id), reference, batched) for r, _, _, reference, batched in held]
        for name, frames in (("tf", odometry_tf), ("reference_tf", reference_tf)):
            fleet_topic = fleet_derived_topic(fleet, name)
            batch_wanted = wanted(fleet_topic, FRAME_TRANSFORMS)
            in_batches: list[FrameTransform] = []
            for (child, message, batched), (robot, *_) in zip(frames, held, strict=True):
                if message is None:
                    continue
                if batched:
                    if batch_wanted:
                        in_batches.append(_transform(stamp, child, message.x, message.y, message.theta))
                elif wanted(topic := derived_topic(fleet, robot.robot_id, name), FRAME_TRANSFORM):
                    transform = _transform(stamp, child, message.x, message.y, message.theta)
                    out.append(Publication(topic, FRAME_TRANSFORM, encode(transform)))
            if in_batches:
                out.append(Publication(fleet_topic, FRAME_TRANSFORMS, encode(FrameTransforms(in_batches))))

    def errors(self, held: list[Any]) -> list[tuple[RobotView, bool, TrackingErrors]]:
        """Eq. 2 for each robot's latest odometry against its reference, where the pairing rule allows it."""
        timeout = self.reference_timeout
        pairs = [
            (robot, odometry, reference, batched)
            for robot, odometry, batched, reference, _ in held
            if odometry is not None and reference is not None and usable_one(odometry.stamp, reference.stamp, timeout)
        ]
        if not pairs:
            return []
        column = np.array
        refs = [p[2] for p in pairs]
        odoms = [p[1] for p in pairs]
        reference_arrays = advance_reference(
            ReferenceArrays(
                column([r.x for r in refs]), column([r.y for r in refs]), column([r.theta for r in refs]),
                column([r.v for r in refs]), column([r.omega for r in refs]),
            ),
            column([o.stamp for o in odoms]) - column([r.stamp for r in refs]),
        )  # fmt: skip
        e = error_posture(
            reference_arrays.x, reference_arrays.y, reference_arrays.theta,
            column([o.x for o in odoms]), column([o.y for o in odoms]), column([o.theta for o in odoms]),
        )  # fmt: skip
        distance = np.hypot(e.e_x, e.e_y)
        return [
            (robot, batched, TrackingErrors(robot.robot_id, odometry.seq, odometry.stamp, e_x, e_y, e_theta, d))
            for (robot, odometry, _, batched), e_x, e_y, e_theta, d in zip(
                pairs, e.e_x.tolist(), e.e_y.tolist(), e.e_theta.tolist(), distance.tolist(), strict=True
            )
        ]

    def _errors(self, out: list[Publication], held: list[Any], wanted: Wanted) -> None:
        fleet = self.fleet.name
        batch_topic = fleet_derived_topic(fleet, "errors")
        if not wanted(batch_topic, TRACKING_ERRORS_BATCH) and all(
            odometry_batched for _, _, odometry_batched, _, _ in held
        ):
            return  # nobody plots them: not even computed
        batched: list[TrackingErrors] = []
        for robot, in_batch, step in self.errors(held):
            if in_batch:
                batched.append(step)
            elif wanted(topic := derived_topic(fleet, robot.robot_id, "errors"), TRACKING_ERRORS):
                out.append(Publication(topic, TRACKING_ERRORS, self._encode(step)))
        if batched and wanted(batch_topic, TRACKING_ERRORS_BATCH):
            out.append(Publication(batch_topic, TRACKING_ERRORS_BATCH, self._encode(TrackingErrorsBatch(batched))))

    def scene(self, now_ns: int, full: bool, held: list[Any]) -> bytes:
        """The trails, encoded; with the recording's whole scene when ``full`` or when a path was drawn
        further. A ``foxglove.SceneUpdate`` in JSON, put together from each trail's encoded parts
        (``trail.py``): the same bytes as the update encoded whole."""
        stamp = self._encode(Time.of(now_ns))
        entities = self._trail_entities
        trails = [
            (entities.get(robot.robot_id) or self._trail_entity(robot.robot_id)).entity_json(
                stamp, robot.trail.line_json(odometry.x, odometry.y)
            )
            for robot, odometry, *_ in held
            if odometry is not None
        ]
        if self._extend_paths() or full:
            horizons = {robot.robot_id: robot.horizon for robot in self.robots.values()}
            trails = [*(self._encode(e) for e in scene_update(self.fleet, horizons, now_ns).entities), *trails]
        return b'{"deletions":[],"entities":[' + b",".join(trails) + b"]}"

    def _trail_entity(self, robot_id: str) -> TrailEntity:
        """A robot's trail entity, its encoded parts made once."""
        entity = self._trail_entities[robot_id] = TrailEntity(robot_id)
        return entity

    def _extend_paths(self) -> bool:
        """Draw an open path further once its reference nears the end drawn (as the recorder does); True if any."""
        return grow_paths(self.fleet, self.robots.values())

    def states(self) -> dict[str, str]:
        """Each robot's latest safety state ('' before its first status), for the health answer."""
        with self._lock:
            return {rid: robot.state for rid, robot in self.robots.items()}
