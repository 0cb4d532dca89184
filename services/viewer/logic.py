"""The viewer's decisions, without Zenoh or a server: the latest state of each robot in, Foxglove frames out.

The intake (``intake.py``) hands in what it decoded: a columnar batch's
columns go into the fleet-wide columns of ``latest.py`` with a few numpy
assignments, a message (from a robot's own key) into its
robot's row; a status becomes a line of the Log panel when the robot's
state changes. A separate loop calls ``frame`` at the viewing rate
(``Decimator`` says when): it encodes what the latest states show, on the
channels the recorder writes derived messages to
(``services/logs/layout.py``), in the bytes of the recorder's structs, so a
Foxglove layout made for a recording works live. A frame reads columns and
writes JSON for the whole fleet at once (``fleet_frames.py``,
``trail.py``): no message per robot is made.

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

Commands are decoded (and validated, counted) but not kept: nothing in the
view draws them.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple

import msgspec
import numpy as np

from ...schemas.fleet import FleetConfig
from ...schemas.messages import Odometry, ReferencePosture, RobotStatus
from ...schemas.missions import MissionStatus
from ..core.error_posture import error_posture
from ..core.reference_path import ReferenceArrays, advance_reference
from ..logs.foxglove import LOG_INFO, LOG_WARNING, Log, Time
from ..logs.layout import (
    FRAME_TRANSFORM,
    FRAME_TRANSFORMS,
    LOG,
    SCENE_UPDATE,
    TRACKING_ERRORS,
    TRACKING_ERRORS_BATCH,
    derived_topic,
    fleet_derived_topic,
    foxglove_schema,
    log_topic,
    paths_topic,
    reference_frame,
    struct_schema,
)
from ..logs.messages import TrackingErrors, TrackingErrorsBatch
from ..logs.mission_scene import mission_deletion, mission_entity, reached
from ..logs.scene import (
    GROW_AT,
    PALETTE,
    PATH_HORIZON_S,
    grow_if_near_end,
    path_duration,
    path_end,
    scene_update,
)
from ..logs.traffic_scene import traffic_deletions, traffic_entities
from ..runtime.fleet_step import FleetStep
from .fleet_frames import FleetErrors, FleetTransforms, rotation_z, transform
from .latest import Latest
from .trail import Trails

DEFAULT_VIEW_RATE = 10.0
"""Hz: frames a second sent to Foxglove; the fleet's own rate (50 Hz) is never needed to watch it."""
TRAIL_S = 5.0
"""s of travel a robot's trail shows."""
TRAIL_POINTS = 20
"""Samples a trail holds: one every TRAIL_S / TRAIL_POINTS s (0.25 s), so a 1,000-robot frame stays small."""

CUT_POINTS = 3
"""An active mission's path is drawn again once its robot's reference has passed this many more of its
points (of at most 100: a drawing every few percent of the way, not every frame)."""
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
    """What the viewer holds of one robot besides its columns: its place, its drawn path, its safety state."""

    robot_id: str
    index: int
    horizon: float
    closed: bool
    path_end: tuple[float, float]
    state: str = ""


Wanted = Callable[[str, str], bool]
"""``wanted(topic, schema)``: whether anyone listens to that channel (the node asks its server)."""


def _always(_topic: str, _schema: str) -> bool:
    return True


class Errors(NamedTuple):
    """Eq. 2 for the robots at ``at`` (fleet indices), from their latest odometry (its seq and stamp)."""

    at: np.ndarray
    seq: np.ndarray
    stamp: np.ndarray
    e_x: np.ndarray
    e_y: np.ndarray
    e_theta: np.ndarray
    distance: np.ndarray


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
        self._missions: dict[str, MissionStatus] = {}  # each robot's newest mission status
        self._missions_changed: set[str] = set()
        self._mission_cut: dict[str, int] = {}  # the point of each mission's path its reference has reached
        self._held: set[str] = set()  # robots whose hold by shared space the scene draws (traffic_scene.py)
        self._encode = msgspec.json.Encoder().encode
        ids = [spec.id for spec in fleet.robots]
        count = len(ids)
        self.odometry = Latest(count, by_stamp=False)
        self.references = Latest(count, by_stamp=True)
        self.trails = Trails(ids, [PALETTE[i % len(PALETTE)] for i in range(count)], trail_points)
        self._robot_transforms = FleetTransforms(ids)
        self._reference_transforms = FleetTransforms([reference_frame(rid) for rid in ids])
        self._fleet_errors = FleetErrors(ids)
        self.robots: dict[str, RobotView] = {}
        for i, spec in enumerate(fleet.robots):
            duration, closed = path_duration(spec, PATH_HORIZON_S)
            self.robots[spec.id] = RobotView(spec.id, i, PATH_HORIZON_S, closed, path_end(spec, duration))
        self._views = list(self.robots.values())
        self._starts = np.array([(spec.x0, spec.y0) for spec in fleet.robots], dtype=float).reshape(count, 2)
        self._reach = np.array([self._reach_of(robot) for robot in self._views], dtype=float)

    # -- what the intake hands in: kept, not encoded -------------------------------------

    def mission_of(self, robot_id: str) -> MissionStatus | None:
        """The newest mission status heard for ``robot_id`` (None: none yet)."""
        with self._lock:
            return self._missions.get(robot_id)

    def take(self, kind: str, messages: Iterable[Any], *, batched: bool, receive_ns: int) -> None:
        """Keep the newest of ``messages`` (of ``kind``: odom, reference, cmd, status) for each robot."""
        robots = self.robots
        latest = self._latest(kind)
        with self._lock:
            for message in messages:
                robot = robots.get(message.robot_id)
                if robot is None:
                    continue  # another fleet's robot: the inbox has counted it
                if latest is not None:
                    latest.put_message(robot.index, message, batched=batched)
                elif kind == "status":
                    self._status(robot, message, receive_ns)
                elif kind == "mission_state":
                    before = self._missions.get(robot.robot_id)
                    self._missions[robot.robot_id] = message
                    self._missions_changed.add(robot.robot_id)
                    if before is None or (before.mission, before.state) != (message.mission, message.state):
                        self._mission_cut[robot.robot_id] = 0  # a hold told on the same mission keeps its cut

    def take_columns(self, kind: str, at: np.ndarray, columns: FleetStep, *, repeats: bool = False) -> None:
        """Keep a columnar batch of ``kind`` whose entries are the fleet's robots at indices ``at`` (with
        ``repeats``, some robot more than once: taken in order)."""
        latest = self._latest(kind)
        if latest is None:
            return  # commands: nothing in the view draws them
        with self._lock:
            latest.put(at, columns.seq, columns.values, batched=True, repeats=repeats)

    def _latest(self, kind: str) -> Latest | None:
        return self.odometry if kind == "odom" else self.references if kind == "reference" else None

    def odometry_of(self, robot_id: str) -> Odometry | None:
        """A robot's latest odometry as a message (None before one)."""
        with self._lock:
            odometry: Odometry | None = self.odometry.message(self.robots[robot_id].index, Odometry, robot_id)
        return odometry

    def reference_of(self, robot_id: str) -> ReferencePosture | None:
        """A robot's newest reference (by stamp) as a message (None before one)."""
        with self._lock:
            reference: ReferencePosture | None = self.references.message(
                self.robots[robot_id].index, ReferencePosture, robot_id
            )
        return reference

    def note_goal(self, robot_id: str, line: str, taken: bool) -> None:
        """A goal a Foxglove client published, taken or refused: a line of the Log panel (any thread)."""
        level = LOG_INFO if taken else LOG_WARNING
        with self._lock:
            self._logs.append(Log(Time.of(time.time_ns()), level, line, robot_id or "viewer"))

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
            odometry, references = self.odometry.copy(), self.references.copy()
            logs, self._logs = self._logs, []
            if self.frames % self.spacing == 0:
                self._cut_missions()
            changed, self._missions_changed = self._missions_changed, set()
            missions = {rid: self._missions[rid] for rid in (self._missions if full_scene else changed)}
            if full_scene:  # a client just subscribed: tell it where every robot stands
                logs += [self._state_line(r, r.state, "", now_ns) for r in self._views if r.state]
        self.frames += 1
        if self.frames % self.spacing == 0 and odometry.held.any():
            self.trails.sample(odometry.held, odometry.column("x"), odometry.column("y"))
        fleet = self.fleet.name
        stamp = Time.of(now_ns)
        out: list[Publication] = []
        self._transforms(out, stamp, odometry, references, wanted)
        self._errors(out, odometry, references, wanted)
        scene = paths_topic(fleet)
        if wanted(scene, SCENE_UPDATE):
            out.append(Publication(scene, SCENE_UPDATE, self.scene(now_ns, full_scene, odometry, references, missions)))
        topic = log_topic(fleet)
        if logs and wanted(topic, LOG):
            out.extend(Publication(topic, LOG, self._encode(line)) for line in logs)
        return out

    def _cut_missions(self) -> None:
        """Each active mission's path drawn from where its robot's reference is: a robot whose reference has
        passed ``CUT_POINTS`` more of its points is drawn again (the caller holds the lock)."""
        x, y, held = self.references.column("x"), self.references.column("y"), self.references.held
        for rid, status in self._missions.items():
            i = self.robots[rid].index
            if status.state != "active" or len(status.path) < 2 or not held[i]:
                continue
            cut = self._mission_cut.get(rid, 0)
            now = reached(status.path, cut, float(x[i]), float(y[i]))
            if now >= cut + CUT_POINTS:
                self._mission_cut[rid] = now
                self._missions_changed.add(rid)

    def _transforms(self, out: list[Publication], stamp: Time, odometry: Latest, references: Latest,
                    wanted: Wanted) -> None:  # fmt: skip
        """world → robot from each odometry, world → robot/reference from each reference."""
        fleet = self.fleet.name
        for name, latest, fleet_transforms in (
            ("tf", odometry, self._robot_transforms),
            ("reference_tf", references, self._reference_transforms),
        ):
            x, y, theta = latest.column("x"), latest.column("y"), latest.column("theta")
            fleet_topic = fleet_derived_topic(fleet, name)
            in_batches = np.flatnonzero(latest.held & latest.batched)
            if len(in_batches) and wanted(fleet_topic, FRAME_TRANSFORMS):
                payload = fleet_transforms.json(stamp, in_batches, x, y, theta)
                out.append(Publication(fleet_topic, FRAME_TRANSFORMS, payload))
            for i in np.flatnonzero(latest.held & ~latest.batched).tolist():
                topic = derived_topic(fleet, self._views[i].robot_id, name)
                if wanted(topic, FRAME_TRANSFORM):
                    qz, qw = rotation_z(theta[i : i + 1])
                    one = transform(stamp, fleet_transforms.children[i], float(x[i]), float(y[i]), float(qz[0]),
                                    float(qw[0]))  # fmt: skip
                    out.append(Publication(topic, FRAME_TRANSFORM, self._encode(one)))

    def errors(self, odometry: Latest, references: Latest) -> Errors:
        """Eq. 2 for each robot's latest odometry against its reference, where the pairing rule allows it: the
        controller's pairing by the streaming pairer that holds the references (``Pairer.pair_held``)."""
        if references.pairer is None:
            raise ValueError("the references are to be held by stamp (Latest(by_stamp=True))")
        o_stamp, held = odometry.column("stamp"), np.flatnonzero(odometry.held)
        paired = references.pairer.pair_held(
            held, odometry.seq[held], o_stamp[held], lockstep=False, reference_timeout=self.reference_timeout
        )  # either clock: the latest odometry with the newest reference, brought to its stamp (as before)
        at, row = held[paired.found], paired.reference[paired.found]
        reference = advance_reference(ReferenceArrays(*row[:, 1:].T), o_stamp[at] - row[:, 0])
        e = error_posture(
            reference.x, reference.y, reference.theta,
            odometry.column("x")[at], odometry.column("y")[at], odometry.column("theta")[at],
        )  # fmt: skip
        return Errors(at, odometry.seq[at], o_stamp[at], e.e_x, e.e_y, e.e_theta, np.hypot(e.e_x, e.e_y))

    def _errors(self, out: list[Publication], odometry: Latest, references: Latest, wanted: Wanted) -> None:
        fleet = self.fleet.name
        batch_topic = fleet_derived_topic(fleet, "errors")
        batch_wanted = wanted(batch_topic, TRACKING_ERRORS_BATCH)
        if not batch_wanted and odometry.batched.all():
            return  # nobody plots them: not even computed
        e = self.errors(odometry, references)
        in_batch = odometry.batched[e.at]
        if batch_wanted and in_batch.any():
            picked = Errors(*(column[in_batch] for column in e))
            out.append(Publication(batch_topic, TRACKING_ERRORS_BATCH, self._fleet_errors.json(*picked)))
        for k in np.flatnonzero(~in_batch).tolist():
            robot_id = self._views[int(e.at[k])].robot_id
            if wanted(topic := derived_topic(fleet, robot_id, "errors"), TRACKING_ERRORS):
                step = TrackingErrors(robot_id, int(e.seq[k]), float(e.stamp[k]), float(e.e_x[k]), float(e.e_y[k]),
                                      float(e.e_theta[k]), float(e.distance[k]))  # fmt: skip
                out.append(Publication(topic, TRACKING_ERRORS, self._encode(step)))

    def scene(self, now_ns: int, full: bool, odometry: Latest, references: Latest,
              missions: dict[str, MissionStatus] | None = None) -> bytes:  # fmt: skip
        """The trails, encoded; with the recording's whole scene when ``full`` or when a path was drawn
        further. A ``foxglove.SceneUpdate`` in JSON, put together from the trails' encoded parts
        (``trail.py``): the same bytes as the update encoded whole."""
        held = np.flatnonzero(odometry.held)
        trails = self.trails.entities_json(Time.of(now_ns), held, odometry.column("x"), odometry.column("y"))
        entities = [trails] if trails else []
        if self._extend_paths(references) or full:
            horizons = {robot.robot_id: robot.horizon for robot in self._views}
            entities[:0] = [self._encode(e) for e in scene_update(self.fleet, horizons, now_ns).entities]
        deletions: list[bytes] = []
        for rid, status in (missions or {}).items():  # each robot's active mission, drawn again when it changes
            rgb, cut = PALETTE[self.robots[rid].index % len(PALETTE)], self._mission_cut.get(rid, 0)
            entity = mission_entity(rid, rgb, status, Time.of(now_ns), cut)
            if entity is None:
                deletions.append(self._encode(mission_deletion(rid, Time.of(now_ns))))
            else:
                entities.append(self._encode(entity))
            self._draw_hold(rid, status, Time.of(now_ns), entities, deletions)
        return b'{"deletions":[' + b",".join(deletions) + b'],"entities":[' + b",".join(entities) + b"]}"

    def _draw_hold(self, rid: str, status: MissionStatus, stamp: Time, entities: list[bytes],
                   deletions: list[bytes]) -> None:  # fmt: skip
        """A robot shared space holds back, as the recording draws it: its disc and why, the section it
        waits for; deleted once a status says it goes on."""
        held = traffic_entities(rid, self.fleet.robots[self.robots[rid].index].robot_radius, status, stamp)
        if rid in self._held:
            deletions.extend(self._encode(d) for d in traffic_deletions(rid, stamp, keep=held))
        entities.extend(self._encode(e) for e in held)
        if held:
            self._held.add(rid)
        else:
            self._held.discard(rid)

    def _reach_of(self, robot: RobotView) -> float:
        """How far from its start a robot's open path is drawn (inf for a closed one: never drawn further)."""
        spec = self.fleet.robots[robot.index]
        return math.inf if robot.closed else math.hypot(robot.path_end[0] - spec.x0, robot.path_end[1] - spec.y0)

    def _extend_paths(self, references: Latest) -> bool:
        """Draw an open path further once its reference nears the end drawn (as the recorder does); True if any.

        ``scene.grow_if_near_end`` decides for each robot; numpy first picks the few it could say yes to."""
        x, y = references.column("x"), references.column("y")
        away = np.hypot(x - self._starts[:, 0], y - self._starts[:, 1])
        # A hair below the threshold: numpy's hypot may differ from math's in the last bit; the rule decides.
        near = np.flatnonzero(references.held & (away > GROW_AT * self._reach * (1.0 - 1e-9)))
        grown = False
        for i in near.tolist():
            robot = self._views[i]
            if grow_if_near_end(self.fleet.robots[i], robot, float(x[i]), float(y[i])):
                self._reach[i] = self._reach_of(robot)
                grown = True
        return grown

    def states(self) -> dict[str, str]:
        """Each robot's latest safety state ('' before its first status), for the health answer."""
        with self._lock:
            return {rid: robot.state for rid, robot in self.robots.items()}
