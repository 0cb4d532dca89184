"""The ros2-adapter's node: two Zenoh sessions, the ROS 2 graph on one, the fleet on the other.

* The fleet session is the one every zentrack service has (``run_service``):
  the adapter publishes each ROS 2 robot's odometry and status on the robot's
  per-robot keys and takes its commands from them, as an outside robot does
  (docs/protocol.md).
* The ROS 2 session is the adapter's own, a client (or peer) of the robots'
  ``rmw_zenohd`` router with multicast scouting off, as rmw_zenoh's sessions
  are. It subscribes each robot's ``nav_msgs/msg/Odometry`` (any type hash,
  then checked), publishes its velocity commands with rmw_zenoh's attachment,
  and declares the graph tokens that make ``ros2 node list`` and ``ros2 topic
  info`` on the robot show a ``zentrack_adapter`` node in the robot's
  namespace. Two sessions keep the graphs apart: nothing of the robots' ROS 2
  traffic reaches the fleet's keys, and nothing of the fleet's reaches the
  robots.

The loop runs at the fleet's dt on the monotonic clock. A command is turned
into a velocity command and sent the moment it arrives; the tick sends the
held or ramping velocities and the next odometry. On SIGINT/SIGTERM every
robot is ramped to zero within its box (at most ``STOP_RAMP_MAX_S``, inside
the launcher's grace period) and left commanded to zero.
"""

from __future__ import annotations

import itertools
import logging
import queue
import time
from typing import Any

import msgspec
import zenoh

from ...schemas.config import RobotSpec
from ...schemas.errors import ConfigError
from ...schemas.fleet import FleetConfig
from ...schemas.health import Ros2AdapterHealth, Ros2Link
from ...schemas.messages import AccelerationCommand, RobotStatus
from ...schemas.ros2 import Ros2Robot
from ...schemas.topics import COMMAND, ODOMETRY, STATUS, alive_key
from ..runtime.inbox import Inbox
from ..runtime.service import Service
from ..runtime.transport import ZenohOptions, declare_control_publisher, open_session
from .cdr import (
    CMD_VEL_TYPES,
    PATH,
    POSE_STAMPED,
    TYPE_HASHES,
    CdrError,
    decode_odometry,
    encode_cmd_vel,
)
from .cdr import ODOMETRY as ODOMETRY_TYPE
from .goals import GoalCounts, GoalFrames, goal_mission
from .logic import CmdVel, Ros2AdapterLogic, router_unreachable
from .mission_relay import MissionRelay
from .wire import (
    BRIDGE_GRAPH_KEY,
    HUMBLE_HASH,
    PUBLISHER,
    SUBSCRIPTION,
    AttachmentError,
    NodeName,
    data_key,
    gid_of,
    graph_key,
    make_attachment,
    parse_attachment,
    parse_bridge_subscription,
    parse_entity_token,
    type_hash_of,
)

log = logging.getLogger("zentrack.ros2_adapter")

NODE_NAME = "zentrack_adapter"
"""The ROS 2 node the adapter appears as, in each robot's namespace."""
STOP_RAMP_MAX_S = 4.0
"""Longest stop ramp on exit: the launcher's grace period (5 s) must not cut it. At the default box
(a_max 0.3 m/s², β_max 1.2 rad/s²) it stops a robot from 1.2 m/s."""
TYPE_OF_NAME = {v: k for k, v in CMD_VEL_TYPES.items()}


class CmdVelPublisher:
    """One robot's velocity command publisher on the ROS 2 session, with rmw_zenoh's attachment on every put."""

    def __init__(self, session: zenoh.Session, key: str, gid: bytes, *, attach: bool) -> None:
        self.key = key
        self._publisher: Any = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self._gid = gid
        self._attach = attach
        self._sequence = itertools.count(1)  # rmw_zenoh's sequence numbers start at 1, +1 per message

    def put(self, payload: bytes) -> None:
        attachment = make_attachment(next(self._sequence), time.time_ns(), self._gid) if self._attach else None
        self._publisher.put(payload, attachment=attachment)

    def undeclare(self) -> None:
        self._publisher.undeclare()


class Ros2Adapter(Service):
    role = "ros2-adapter"

    def __init__(
        self,
        session: zenoh.Session,
        fleet: FleetConfig,
        *,
        robots: list[str] | None = None,
        ros2_connect: tuple[str, ...] | None = None,
        name: str = "ros2-adapter",
    ) -> None:
        super().__init__(session, fleet, name=name, clock="real-time")
        self.logic = Ros2AdapterLogic(fleet, robots=robots, counters=self.counters)
        if not self.logic.ids:
            raise ConfigError(f"fleet {fleet.name!r} has no ROS 2 robot ([robots.ros2]) for the ros2-adapter")
        self.specs: list[RobotSpec] = self.logic.specs
        self.network = fleet.ros2
        self.connect = tuple(ros2_connect or self.network.connect)
        self.events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._encoder = msgspec.json.Encoder()
        options = ZenohOptions(
            mode=self.network.mode, connect=self.connect, config_file=self.network.zenoh_config,
            multicast_scouting=False,
        )  # fmt: skip
        try:
            self.ros: Any = open_session(options)
        except ConfigError as exc:
            raise ConfigError(router_unreachable(self.connect, str(exc))) from None
        self.zid = str(self.ros.info.zid())
        self._ros_entities: list[Any] = []
        self.cmd_vel: list[CmdVelPublisher | None] = [None] * len(self.specs)
        self._ids = itertools.count(0)  # rmw_zenoh: one counter per context for node and entity ids
        self._nodes = [
            NodeName(self.network.domain_id, self.zid, next(self._ids), self._ros2(i).namespace, NODE_NAME)
            for i in range(len(self.specs))
        ]
        # (odom sub, cmd_vel pub, goal_pose sub, plan sub)
        self._entity_ids = [(next(self._ids), next(self._ids), next(self._ids), next(self._ids)) for _ in self.specs]
        self._warned: set[tuple[int, str]] = set()
        # The fleet side: commands in, odometry and status out, on each robot's own keys.
        self.goals = GoalCounts(self.counters)
        self.relay = MissionRelay(session, fleet.name, self.goals)
        self.frames = [GoalFrames(self._ros2(i).namespace, self._ros2(i).odom_origin) for i in range(len(self.specs))]
        self.inbox: Inbox[AccelerationCommand] = Inbox(COMMAND, self.counters, accept=self.logic.row)
        self.keep(session.declare_subscriber(COMMAND.all_robots(fleet.name), self._on_command))
        ids = self.logic.ids
        self.odometry_out = [declare_control_publisher(session, ODOMETRY, ODOMETRY.key(fleet.name, r)) for r in ids]
        self.status_out = [declare_control_publisher(session, STATUS, STATUS.key(fleet.name, r)) for r in ids]
        # The ROS 2 side.
        for row, spec in enumerate(self.specs):
            ros2 = self._ros2(row)
            key = data_key(ros2.key_format, self.network.domain_id, ros2.odom, ODOMETRY_TYPE, "*")
            self._keep_ros(self.ros.declare_subscriber(key, self._odometry_callback(row, ros2)))
            log.info("robot %s: odometry from %s", spec.id, key)
            if ros2.cmd_vel_type != "auto":
                self._declare_cmd_vel(row, CMD_VEL_TYPES[ros2.cmd_vel_type])
            for topic, ros_type in self._goal_topics(row):
                key = data_key(ros2.key_format, self.network.domain_id, topic, ros_type, "*")
                self._keep_ros(self.ros.declare_subscriber(key, self._goal_callback(row, ros2, ros_type)))
                log.info("robot %s: %s goals from %s", spec.id, ros_type, key)
        watch = graph_key(self.network.domain_id)
        if any(self._ros2(i).key_format == "ros2dds" for i in range(len(self.specs))):
            bridge = self.ros.liveliness().declare_subscriber(BRIDGE_GRAPH_KEY, self._on_bridge_token, history=True)
            self._keep_ros(bridge)
        self._keep_ros(self.ros.liveliness().declare_subscriber(watch, self._on_graph_token, history=True))

    def _goal_topics(self, row: int) -> list[tuple[str, str]]:
        """(topic, type) of robot ``row``'s goal topics: its ``goal_pose`` and ``plan``, those not turned off."""
        ros2 = self._ros2(row)
        found = [(ros2.goal_pose, POSE_STAMPED), (ros2.plan, PATH)]
        return [(topic, ros_type) for topic, ros_type in found if topic is not None]

    def _ros2(self, row: int) -> Ros2Robot:
        ros2 = self.specs[row].ros2
        assert ros2 is not None  # Ros2AdapterLogic takes only the robots with a [robots.ros2] table
        return ros2

    def _keep_ros(self, entity: Any) -> Any:
        self._ros_entities.append(entity)
        return entity

    # -- callbacks (Zenoh's threads): decode and queue, never touch the logic ---------

    def _on_command(self, sample: zenoh.Sample) -> None:
        self.counters.count_received()
        command = self.inbox.decode(str(sample.key_expr), sample.payload.to_bytes())
        if command is not None:
            self.events.put(("command", command))

    def _odometry_callback(self, row: int, ros2: Ros2Robot) -> Any:
        rid = self.specs[row].id
        rmw = ros2.key_format == "rmw_zenoh"
        expected_hash = TYPE_HASHES[ODOMETRY_TYPE]

        def on_odometry(sample: zenoh.Sample) -> None:
            received_at = time.monotonic()
            self.counters.count_received()
            key = str(sample.key_expr)
            if rmw and self._check_rmw(sample, rid, key, expected_hash) is not None:
                return
            try:
                odometry = decode_odometry(sample.payload.to_bytes())
            except CdrError as exc:
                self.counters.reject(exc.reason, f"{rid}: {key}: {exc}")
                return
            self.events.put(("odometry", (row, odometry, received_at)))

        return on_odometry

    def _check_rmw(self, sample: zenoh.Sample, rid: str, key: str, expected_hash: str) -> str | None:
        """Why an rmw_zenoh sample is refused (its reason, counted and logged), or None: the key's type hash,
        then the attachment, as an rmw_zenoh subscriber checks them."""
        found = type_hash_of(key)
        if found != expected_hash:
            why = "a Humble robot: its types carry no hash" if found == HUMBLE_HASH else "another definition"
            self.counters.reject("type_hash", f"{rid}: {key}: type hash {found} ({why}), not {expected_hash}")
            return "type_hash"
        attachment = sample.attachment
        try:
            parse_attachment(None if attachment is None else attachment.to_bytes())
        except AttachmentError as exc:
            self.counters.reject(exc.reason, f"{rid}: {key}: {exc}")
            return exc.reason
        return None

    def _goal_callback(self, row: int, ros2: Ros2Robot, ros_type: str) -> Any:
        """A robot's goal_pose (PoseStamped → goto) or plan (Path → waypoints): checked, decoded, placed in the
        fleet's frame and handed to the relay; any refusal counted by reason, and nothing sent."""
        rid = self.specs[row].id
        rmw = ros2.key_format == "rmw_zenoh"
        expected_hash = TYPE_HASHES[ros_type]
        frames = self.frames[row]

        def on_goal(sample: zenoh.Sample) -> None:
            self.counters.count_received()
            key = str(sample.key_expr)
            try:
                if rmw:
                    reason = self._check_rmw(sample, rid, key, expected_hash)
                    if reason is not None:
                        self.goals.tally(reason)
                        return
                mission = goal_mission(frames, ros_type, sample.payload.to_bytes())
            except CdrError as exc:
                self.goals.refuse(rid, key, exc.reason, str(exc))
                return
            except Exception as exc:  # never into Zenoh's thread: whatever it was, the goal is refused
                self.goals.refuse(rid, key, "bad_cdr", f"{type(exc).__name__}: {exc}")
                return
            log.info("robot %s: %s from %s", rid, mission, key)
            self.relay.submit(rid, key, mission)

        return on_goal

    def _on_graph_token(self, sample: zenoh.Sample) -> None:
        entity = parse_entity_token(str(sample.key_expr))
        if entity is None or entity.zid == self.zid or entity.kind != SUBSCRIPTION:
            return
        if sample.kind != zenoh.SampleKind.PUT:
            return
        for row in range(len(self.specs)):
            ros2 = self._ros2(row)
            if ros2.key_format == "rmw_zenoh" and entity.topic == ros2.cmd_vel:
                self.events.put(("subscription", (row, entity.ros_type, entity.dds_type, entity.type_hash)))

    def _on_bridge_token(self, sample: zenoh.Sample) -> None:
        found = parse_bridge_subscription(str(sample.key_expr))
        if found is None or sample.kind != zenoh.SampleKind.PUT:
            return
        key, ros_type = found
        for row in range(len(self.specs)):
            ros2 = self._ros2(row)
            if ros2.key_format == "ros2dds" and key == ros2.cmd_vel.lstrip("/"):
                self.events.put(("subscription", (row, ros_type if ros_type in TYPE_OF_NAME else None, ros_type, "")))

    # -- the robot's cmd_vel ---------------------------------------------------------

    def _declare_cmd_vel(self, row: int, ros_type: str) -> None:
        ros2 = self._ros2(row)
        key = data_key(ros2.key_format, self.network.domain_id, ros2.cmd_vel, ros_type)
        node = self._nodes[row]
        old = self.cmd_vel[row]
        if old is not None:
            if old.key == key:
                return
            old.undeclare()
        attach = ros2.key_format == "rmw_zenoh"
        token = node.entity_token(self._entity_ids[row][1], PUBLISHER, ros2.cmd_vel, ros_type)
        self.cmd_vel[row] = CmdVelPublisher(self.ros, key, gid_of(token), attach=attach)
        if attach:
            self._keep_ros(self.ros.liveliness().declare_token(token))
        self.logic.set_cmd_vel_type(row, TYPE_OF_NAME[ros_type])
        log.info("robot %s: velocity commands (%s) on %s", self.specs[row].id, TYPE_OF_NAME[ros_type], key)

    def _matched(self, row: int, ros_type: str | None, dds_type: str, type_hash: str) -> None:
        """The robot's base subscribes its cmd_vel with ``ros_type``: use it (auto), or warn when it is not ours."""
        ros2, rid = self._ros2(row), self.specs[row].id
        if ros_type is None:
            self._warn_once(row, f"robot {rid} subscribes {ros2.cmd_vel} with {dds_type}: not a Twist or TwistStamped")
            return
        if type_hash and type_hash != TYPE_HASHES[ros_type]:
            self._warn_once(row, f"robot {rid}'s {ros_type} has type hash {type_hash}, not {TYPE_HASHES[ros_type]}: "
                                 "its definition differs (Humble?) and rmw_zenoh will not deliver ours")  # fmt: skip
            return
        if ros2.cmd_vel_type == "auto":
            self._declare_cmd_vel(row, ros_type)
        elif CMD_VEL_TYPES[ros2.cmd_vel_type] != ros_type:
            found = TYPE_OF_NAME[ros_type]
            self._warn_once(row, f"robot {rid} subscribes {ros2.cmd_vel} as {found}, but the fleet file "
                                 f"says cmd_vel_type = {ros2.cmd_vel_type!r}: set that or 'auto'")  # fmt: skip

    def _warn_once(self, row: int, message: str) -> None:
        if (row, message) not in self._warned:
            self._warned.add((row, message))
            log.warning("%s", message)

    def publish_cmd_vel(self, commands: list[CmdVel]) -> None:
        stamp = time.time()
        for command in commands:
            publisher = self.cmd_vel[command.row]
            type_name = self.logic.cmd_vel_type[command.row]
            if publisher is None or type_name is None:
                continue  # auto, and the robot's subscription not seen yet
            payload = encode_cmd_vel(CMD_VEL_TYPES[type_name], v=command.v, omega=command.omega, stamp=stamp)
            publisher.put(payload)

    # -- the service -------------------------------------------------------------------

    def health(self) -> Ros2AdapterHealth:
        ros2 = Ros2Link(connect=list(self.connect), domain_id=self.network.domain_id, zid=self.zid)
        return self.answer(Ros2AdapterHealth, robots=self.logic.robot_states(), ros2=ros2, goals=self.goals.health())

    def start(self) -> None:
        super().start()
        self.relay.start()
        for row, rid in enumerate(self.logic.ids):
            self.keep(self.session.liveliness().declare_token(alive_key(self.fleet.name, "robot", rid)))
            ros2 = self._ros2(row)
            if ros2.key_format == "rmw_zenoh":
                node = self._nodes[row]
                self._keep_ros(self.ros.liveliness().declare_token(node.token()))
                odom = node.entity_token(self._entity_ids[row][0], SUBSCRIPTION, ros2.odom, ODOMETRY_TYPE)
                self._keep_ros(self.ros.liveliness().declare_token(odom))
                for entity_id, (topic, ros_type) in zip(
                    self._entity_ids[row][2:], self._goal_topics(row), strict=False
                ):
                    goal = node.entity_token(entity_id, SUBSCRIPTION, topic, ros_type)
                    self._keep_ros(self.ros.liveliness().declare_token(goal))

    def _take(self, until: float) -> None:
        """Handle what arrives until the monotonic time ``until``; commands are answered as they come."""
        logic = self.logic
        while True:
            timeout = until - time.monotonic()
            try:
                kind, item = self.events.get(timeout=timeout) if timeout > 0 else self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "command":
                commands = [item]
                while True:  # the rest of a burst in one call
                    try:
                        kind2, item2 = self.events.get_nowait()
                    except queue.Empty:
                        break
                    if kind2 != "command":
                        self._handle(kind2, item2)
                        continue
                    commands.append(item2)
                self.publish_cmd_vel(logic.receive_commands(commands, now=time.monotonic()))
            else:
                self._handle(kind, item)

    def _handle(self, kind: str, item: Any) -> None:
        if kind == "odometry":
            row, odometry, received_at = item
            self.logic.receive_odometry(row, odometry, now=received_at)
        elif kind == "subscription":
            self._matched(*item)

    def _tick(self) -> None:
        tick = self.logic.tick(now=time.monotonic(), wall=time.time())
        self.publish_cmd_vel(tick.cmd_vel)
        for message in tick.odometry:
            self.odometry_out[self.logic.row[message.robot_id]].put(self._encoder.encode(message))
        self.counters.count_sent(len(tick.odometry))
        self._publish_statuses(tick.statuses)

    def _publish_statuses(self, statuses: list[tuple[int, RobotStatus]]) -> None:
        for row, status in statuses:
            self.status_out[row].put(self._encoder.encode(status))

    def _loop(self, done: Any) -> None:
        dt = self.logic.dt
        next_tick = time.monotonic()
        while not done():
            self._take(next_tick)
            now = time.monotonic()
            if now >= next_tick:
                self._tick()
                next_tick += dt
                if now - next_tick > dt:  # fell behind by more than a period: start again from now
                    next_tick = now + dt

    def run(self) -> None:
        self._loop(self.stop.is_set)
        # Stopping: every robot commanded ramps to zero within its box, then is left at zero.
        self.logic.stop()
        deadline = time.monotonic() + STOP_RAMP_MAX_S
        self._loop(lambda: self.logic.stopped() or time.monotonic() > deadline)
        if not self.logic.stopped():
            log.warning("stop ramp cut short after %.0f s: commanding zero now", STOP_RAMP_MAX_S)
        final = self.logic.final_commands()
        for _ in range(3):  # a sample lost at this moment would leave the base on its own timeout
            self.publish_cmd_vel(final)
            time.sleep(self.logic.dt)
        self._publish_statuses(self.logic.statuses(time.monotonic(), time.time()))

    def close(self) -> None:
        self.relay.close()
        for entity in reversed(self._ros_entities):
            try:
                entity.undeclare()
            except Exception as exc:  # gone with the session already
                log.debug("undeclare failed: %s", exc)
        self._ros_entities.clear()
        for publisher in self.cmd_vel:
            if publisher is not None:
                try:
                    publisher.undeclare()
                except Exception as exc:
                    log.debug("undeclare failed: %s", exc)
        self.ros.close()
        super().close()
