"""Goals published from Foxglove, without a fleet: decoded into gotos, refused by reason, offered only when asked.

* A ``geometry_msgs/msg/PoseStamped`` and a ``foxglove.PoseInFrame`` (JSON)
  decode into the ``Goto`` they ask for; the heading is the quaternion's yaw,
  normalised first; the frame is the fleet's for ``map``, ``world`` or empty.
* Malformed JSON, NaN, a zero quaternion, an unknown frame, a topic that is not
  ``/<robot>/goal_pose`` or names no robot of the fleet: each refused and counted
  under its reason, the planner never asked.
* The server a real WebSocket client connects to offers ``clientPublish`` only
  with publishing, and a pose the client publishes then reaches the viewer.
* Publishing on an address other machines reach needs the second flag: a clear
  error, and nothing is started.
"""

from __future__ import annotations

import json
import math
import threading

import msgspec
import pytest
import zenoh
from foxglove_client import FoxgloveClient
from support import wait_for
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.missions import Goto, MissionReply, MissionStatus
from zentrack.schemas.topics import MISSION_STATE
from zentrack.services.viewer.address import check_publishing, is_loopback
from zentrack.services.viewer.goals import REFUSALS, decode_goal, yaw_of
from zentrack.services.viewer.node import Viewer
from zentrack.services.viewer.publishing import GoalDesk, Published
from zentrack.services.viewer.server import FoxgloveSink

ROBOTS = frozenset({"r1", "r2"})


def quaternion(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def pose_stamped(x: float, y: float, yaw: float, frame: str = "map") -> bytes:
    return json.dumps({
        "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": frame},
        "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": quaternion(yaw)},
    }).encode()  # fmt: skip


def pose_in_frame(x: float, y: float, yaw: float, frame: str = "world") -> bytes:
    return json.dumps({
        "timestamp": {"sec": 1, "nsec": 2}, "frame_id": frame,
        "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": quaternion(yaw)},
    }).encode()  # fmt: skip


@pytest.mark.parametrize("frame", ["map", "world", ""])
def test_a_pose_stamped_becomes_a_goto_in_the_fleets_frame(frame: str) -> None:
    goto = decode_goal(pose_stamped(3.0, -2.0, 0.7, frame), schema_name="geometry_msgs/msg/PoseStamped")
    assert isinstance(goto, Goto) and (goto.x, goto.y) == (3.0, -2.0) and goto.speed is None and not goto.append
    assert goto.theta == pytest.approx(0.7, abs=1e-12)
    # Without a schema name, the shape tells.
    assert decode_goal(pose_stamped(3.0, -2.0, 0.7, frame)) == goto


def test_a_pose_in_frame_becomes_a_goto() -> None:
    goto = decode_goal(pose_in_frame(-1.5, 4.0, -2.5), schema_name="foxglove.PoseInFrame")
    assert (goto.x, goto.y) == (-1.5, 4.0) and goto.theta == pytest.approx(-2.5, abs=1e-12)
    assert decode_goal(pose_in_frame(-1.5, 4.0, -2.5, frame="")) == goto


@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2, math.pi / 2, 3.0, -3.0])
def test_yaw_is_the_quaternions_rotation_about_z_normalised_first(yaw: float) -> None:
    q = quaternion(yaw)
    assert yaw_of(q["x"], q["y"], q["z"], q["w"]) == pytest.approx(yaw, abs=1e-12)
    assert yaw_of(0.0, 0.0, 5.0 * q["z"], 5.0 * q["w"]) == pytest.approx(yaw, abs=1e-12)  # not of norm 1
    assert yaw_of(0.0, 0.0, -q["z"], -q["w"]) == pytest.approx(yaw, abs=1e-12)  # -q is the same rotation
    # A heading tilted about x keeps its yaw (ZYX): yaw then roll.
    roll = 0.2
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    assert yaw_of(cy * sr, sy * sr, sy * cr, cy * cr) == pytest.approx(yaw, abs=1e-12)


WRONG_TYPE = b'{"header": {"frame_id": "map"}, "pose": {"position": {"x": "one"}, "orientation": {"w": 1.0}}}'
BAD_GOALS = [
    ("unknown_topic", "/r1/cmd_vel", pose_stamped(1.0, 1.0, 0.0)),
    ("unknown_topic", "/goal_pose", pose_stamped(1.0, 1.0, 0.0)),
    ("unknown_robot", "/nobody/goal_pose", pose_stamped(1.0, 1.0, 0.0)),
    ("malformed", "/r1/goal_pose", b"{not json"),
    ("malformed", "/r1/goal_pose", b'{"header": {"frame_id": "map"}}'),
    ("malformed", "/r1/goal_pose", WRONG_TYPE),
    ("not_finite", "/r1/goal_pose", pose_stamped(1.0, 1.0, 0.0).replace(b'"x": 1.0', b'"x": NaN')),
    ("not_finite", "/r2/goal_pose", pose_stamped(1.0, 1.0, 0.0).replace(b'"y": 1.0', b'"y": -Infinity')),
    ("zero_quaternion", "/r1/goal_pose", pose_stamped(1.0, 1.0, 0.0).replace(b'"w": 1.0', b'"w": 0.0')),
    ("unknown_frame", "/r1/goal_pose", pose_stamped(1.0, 1.0, 0.0, frame="odom")),
    ("unknown_frame", "/r2/goal_pose", pose_in_frame(1.0, 1.0, 0.0, frame="r2")),
    ("out_of_range", "/r1/goal_pose", pose_stamped(1.0e12, 1.0, 0.0)),
]


def test_bad_goals_are_refused_and_counted_by_reason_and_the_planner_is_never_asked() -> None:
    asked: list[tuple[str, Goto]] = []
    lines: list[tuple[str, str, bool]] = []

    def ask(robot: str, goto: Goto) -> MissionReply:
        asked.append((robot, goto))
        return MissionReply(robot=robot, accepted=True, mission=f"m{len(asked)}", kind="goto", step=7)

    desk = GoalDesk(ROBOTS, ask, lambda robot, line, taken: lines.append((robot, line, taken)))
    for reason, topic, payload in BAD_GOALS:
        assert reason in REFUSALS
        assert desk.take(Published(3, topic, "json", "", payload)) is None, (reason, topic, payload)
    # An encoding or a schema the goals are not in.
    desk.take(Published(3, "/r1/goal_pose", "cdr", "geometry_msgs/msg/PoseStamped", pose_stamped(1.0, 1.0, 0.0)))
    desk.take(Published(3, "/r1/goal_pose", "json", "geometry_msgs/msg/Twist", pose_stamped(1.0, 1.0, 0.0)))
    assert not asked
    expected: dict[str, int] = {}
    for reason, _, _ in BAD_GOALS:
        expected[reason] = expected.get(reason, 0) + 1
    expected["wrong_encoding"] = 2
    counts = desk.counts()
    assert counts.accepted == 0 and counts.refused == expected
    assert all(not taken for _, _, taken in lines) and len(lines) == len(BAD_GOALS) + 2
    # A good one is sent, counted and named with its client in the line.
    reply = desk.take(Published(3, "/r2/goal_pose", "json", "foxglove.PoseInFrame", pose_in_frame(2.0, 1.0, 0.5)))
    assert reply is not None and reply.accepted and asked[0][0] == "r2"
    assert desk.counts().accepted == 1
    robot, line, taken = lines[-1]
    assert robot == "r2" and taken and "client 3" in line and "m1" in line and "x=2.000" in line


def test_a_goal_the_planner_refuses_or_nobody_answers_is_counted() -> None:
    replies: list[MissionReply | None] = [None, MissionReply(robot="r1", accepted=False, reason="too_fast: 9 m/s")]
    desk = GoalDesk(ROBOTS, lambda robot, goto: replies.pop(0), lambda robot, line, taken: None)
    for _ in range(2):
        desk.take(Published(1, "/r1/goal_pose", "json", "", pose_stamped(1.0, 1.0, 0.0)))
    assert desk.counts().refused == {"no_planner": 1, "refused": 1}


# -- the server: offered only when asked, and what a client publishes reaches the desk -----------------------


@pytest.mark.timeout(20)
def test_without_publishing_the_server_does_not_offer_client_publish() -> None:
    sink = FoxgloveSink("fleet", host="127.0.0.1", port=0)
    client = None
    try:
        client = FoxgloveClient.open(f"ws://127.0.0.1:{sink.port}", timeout=5.0)
        assert "clientPublish" not in client.server_info["capabilities"], client.server_info
        assert not client.server_info.get("supportedEncodings"), client.server_info
    finally:
        if client is not None:
            client.close()
        sink.close()


@pytest.mark.timeout(20)
def test_with_publishing_a_clients_goal_pose_reaches_the_viewer() -> None:
    got: list[Published] = []
    arrived = threading.Event()

    def on_publish(published: Published) -> None:
        got.append(published)
        arrived.set()

    sink = FoxgloveSink("fleet", host="127.0.0.1", port=0, on_publish=on_publish)
    client = None
    try:
        client = FoxgloveClient.open(f"ws://127.0.0.1:{sink.port}", timeout=5.0)
        assert "clientPublish" in client.server_info["capabilities"]
        assert client.server_info["supportedEncodings"] == ["json"]
        client.advertise(5, "/r1/goal_pose", "geometry_msgs/msg/PoseStamped")
        payload = pose_stamped(1.0, 2.0, 0.5)

        def delivered() -> bool:
            client.publish(5, payload)  # the advertisement is taken on the server's own time: publish until it is
            return arrived.wait(0.05)

        wait_for(delivered, timeout=5.0, what="the published pose")
        first = got[0]
        assert (first.topic, first.encoding, first.schema_name, first.data) == (
            "/r1/goal_pose", "json", "geometry_msgs/msg/PoseStamped", payload
        )  # fmt: skip
        assert decode_goal(first.data, schema_name=first.schema_name) == msgspec.convert(
            {"kind": "goto", "x": 1.0, "y": 2.0, "theta": decode_goal(payload).theta}, Goto
        )
    finally:
        if client is not None:
            client.close()
        sink.close()


# -- where publishing is allowed --------------------------------------------------------------------------


def test_publishing_is_for_loopback_unless_the_second_flag_says_so() -> None:
    for host in ("127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost"):
        assert is_loopback(host), host
        check_publishing(host, publish=True, remote=False)
    for host in ("0.0.0.0", "::", "192.168.1.5", "example.org"):
        assert not is_loopback(host), host
        with pytest.raises(ValueError, match="--foxglove-publish-any"):
            check_publishing(host, publish=True, remote=False)
        check_publishing(host, publish=True, remote=True)
        check_publishing(host, publish=False, remote=False)


@pytest.mark.parametrize(
    "argv",
    [
        ["viewer", "--foxglove", "0.0.0.0:0", "--foxglove-publish"],
        ["fleet", "launch", "--foxglove", "0.0.0.0:0", "--foxglove-publish", "--duration", "1"],
    ],
)
def test_publishing_on_a_non_loopback_address_without_the_second_flag_is_a_clear_error(argv: list[str]) -> None:
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 2, result.output
    assert "--foxglove-publish-any" in result.output and "no authentication" in result.output, result.output
    assert "serving" not in result.output and "Foxglove: open connection" not in result.output


def test_fleet_launch_publishing_needs_a_viewer() -> None:
    result = CliRunner().invoke(app, ["fleet", "launch", "--foxglove-publish", "--duration", "1"])
    assert result.exit_code == 2 and "needs --foxglove" in result.output, result.output


def test_the_scene_draws_each_robots_active_mission_and_deletes_it_when_done() -> None:
    from zentrack.schemas.fleet import default_fleet
    from zentrack.schemas.missions import Waypoints
    from zentrack.services.logs.foxglove import SceneUpdate
    from zentrack.services.viewer.logic import ViewerLogic

    fleet = default_fleet()
    rid = fleet.robots[0].id
    logic = ViewerLogic(fleet)
    spec = Waypoints(points=[(1.0, 0.0), (2.0, 1.0)])
    status = MissionStatus(robot_id=rid, seq=1, stamp=1.0, mission="m1", kind="waypoints", state="active", spec=spec)
    logic.take("mission_state", [status], batched=False, receive_ns=0)
    (scene,) = [p for p in logic.frame(1) if p.topic.endswith("/paths")]
    update = msgspec.json.decode(scene.payload, type=SceneUpdate)
    (drawn,) = [e for e in update.entities if e.id == f"{rid}/mission"]
    assert [(p.x, p.y) for p in drawn.lines[0].points] == [(1.0, 0.0), (2.0, 1.0)]
    assert (drawn.arrows[0].pose.position.x, drawn.arrows[0].pose.position.y) == (2.0, 1.0)
    done = msgspec.structs.replace(status, state="done")
    logic.take("mission_state", [done], batched=False, receive_ns=0)
    (scene,) = [p for p in logic.frame(2) if p.topic.endswith("/paths")]
    update = msgspec.json.decode(scene.payload, type=SceneUpdate)
    assert update.deletions[0]["id"] == f"{rid}/mission" and not any(e.id == f"{rid}/mission" for e in update.entities)


@pytest.mark.timeout(30)
def test_a_viewer_started_late_asks_for_the_missions_already_given(session: zenoh.Session) -> None:
    """Missions are put only when they change: a viewer asks the planners for them as it starts (a real
    get, answered here on a real queryable as a planner answers it)."""
    fleet = generated_fleet(robots=2, path="line", name="late")
    status = MissionStatus(robot_id="r1", seq=5, stamp=0.1, mission="m1", kind="goto", state="active",
                           given_step=5, start_step=5, spec=Goto(x=1.0, y=2.0, theta=0.0))  # fmt: skip

    asked_with_path: list[bool] = []

    def answer(query: zenoh.Query) -> None:
        asked_with_path.append("path" in query.parameters)  # the drawing of each path, to draw it
        query.reply(MISSION_STATE.key("late", "r1"), msgspec.json.encode(status))

    planner = session.declare_queryable(MISSION_STATE.all_robots("late"), answer)
    viewer = Viewer(session, fleet, clock="real-time", host="127.0.0.1", port=0)
    try:
        viewer.start()
        assert viewer.logic.mission_of("r1") == status and viewer.logic.mission_of("r0") is None
        assert asked_with_path == [True]
    finally:
        viewer.close()
        planner.undeclare()
