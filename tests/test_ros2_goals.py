"""ROS 2 goals as missions, without Zenoh: PoseStamped and Path in CDR, their frames, their refusals by reason."""

from __future__ import annotations

import math

import pytest

from zentrack.schemas.errors import ConfigError
from zentrack.schemas.missions import Goto, Waypoints
from zentrack.schemas.ros2 import Ros2Robot
from zentrack.services.ros2.cdr import PATH, POSE_STAMPED, STORE, TYPE_HASHES, CdrError
from zentrack.services.ros2.goals import GoalCounts, GoalFrames, goal_mission, odom_frames
from zentrack.services.ros2.wire import data_key
from zentrack.services.runtime.counters import Counters

T = STORE.types


def _quaternion(theta: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)


def _pose_stamped(frame_id: str, x: float, y: float, q: tuple[float, float, float, float]) -> object:
    return T[POSE_STAMPED](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=frame_id),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def pose_cdr(frame_id: str = "map", x: float = 3.0, y: float = -1.5, theta: float = 0.7,
             q: tuple[float, float, float, float] | None = None) -> bytes:  # fmt: skip
    return bytes(STORE.serialize_cdr(_pose_stamped(frame_id, x, y, q or _quaternion(theta)), POSE_STAMPED))


def path_cdr(frame_id: str, poses: list[tuple[float, float, float]], pose_frame: str | None = None) -> bytes:
    stamped = [_pose_stamped(frame_id if pose_frame is None else pose_frame, x, y, _quaternion(t)) for x, y, t in poses]
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=frame_id)
    return bytes(STORE.serialize_cdr(T[PATH](header=header, poses=stamped), PATH))


FLEET_FRAME = GoalFrames("/tb3", (0.0, 0.0, 0.0))
SHIFTED = GoalFrames("/tb3", (10.0, -2.0, math.pi / 2))


def test_goal_keys_and_hashes_are_rmw_zenohs() -> None:
    assert data_key("rmw_zenoh", 0, "/tb3/goal_pose", POSE_STAMPED) == (
        "0/tb3/goal_pose/geometry_msgs::msg::dds_::PoseStamped_/"
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    )
    assert data_key("rmw_zenoh", 0, "/tb3/plan", PATH) == (
        "0/tb3/plan/nav_msgs::msg::dds_::Path_/RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b"
    )
    assert data_key("ros2dds", 0, "/tb3/goal_pose", POSE_STAMPED) == "tb3/goal_pose"
    assert TYPE_HASHES[PATH].startswith("RIHS01_")


@pytest.mark.parametrize("frame_id", ["map", "world", ""])
def test_a_pose_in_the_fleets_frame_is_a_goto_as_it_is(frame_id: str) -> None:
    mission = goal_mission(SHIFTED, POSE_STAMPED, pose_cdr(frame_id, 3.0, -1.5, 2.5))
    assert isinstance(mission, Goto)
    assert (mission.x, mission.y) == (3.0, -1.5) and mission.theta == pytest.approx(2.5)
    assert mission.speed is None and not mission.append


@pytest.mark.parametrize("frame_id", ["odom", "tb3/odom", "/tb3/odom"])
def test_a_pose_in_the_odom_frame_is_moved_by_odom_origin(frame_id: str) -> None:
    mission = goal_mission(SHIFTED, POSE_STAMPED, pose_cdr(frame_id, 1.0, 2.0, 3.0))
    assert isinstance(mission, Goto)
    # odom at (10, -2) turned by 90°: (1, 2) in odom is (10 - 2, -2 + 1) in the fleet's frame.
    assert mission.x == pytest.approx(8.0) and mission.y == pytest.approx(-1.0)
    assert mission.theta == pytest.approx(math.remainder(3.0 + math.pi / 2, math.tau))


def test_a_path_is_waypoints_through_its_positions_heading_its_last_pose() -> None:
    poses = [(1.0, 0.0, 0.0), (2.0, 1.0, 1.0), (2.0, 3.0, -2.0)]
    mission = goal_mission(FLEET_FRAME, PATH, path_cdr("map", poses))
    assert isinstance(mission, Waypoints)
    assert mission.points == [(1.0, 0.0), (2.0, 1.0), (2.0, 3.0)]
    assert mission.theta == pytest.approx(-2.0)
    odom = goal_mission(SHIFTED, PATH, path_cdr("odom", poses, pose_frame=""))
    assert isinstance(odom, Waypoints)
    assert odom.points[0] == pytest.approx((10.0, -1.0)) and odom.theta == pytest.approx(-2.0 + math.pi / 2)


def _refusal(ros_type: str, payload: bytes, frames: GoalFrames = FLEET_FRAME) -> str:
    with pytest.raises(CdrError) as error:
        goal_mission(frames, ros_type, payload)
    return error.value.reason


@pytest.mark.parametrize("ros_type", [POSE_STAMPED, PATH])
def test_truncated_or_garbage_cdr_is_refused_as_bad_cdr(ros_type: str) -> None:
    valid = pose_cdr() if ros_type == POSE_STAMPED else path_cdr("map", [(1.0, 2.0, 0.0)])
    for payload in (b"", b"\x00\x01\x00\x00", valid[: len(valid) // 2], valid[:-3], b"\x00\x01\x00\x00not cdr",
                    b"\x01\x00\x00\x00" + valid[4:], bytes(range(256))):  # fmt: skip
        assert _refusal(ros_type, payload) == "bad_cdr", payload


BAD_GOALS = {
    "nan_x": (POSE_STAMPED, pose_cdr(x=math.nan), "non_finite"),
    "inf_y": (POSE_STAMPED, pose_cdr(y=math.inf), "non_finite"),
    "nan_quaternion": (POSE_STAMPED, pose_cdr(q=(0.0, 0.0, math.nan, 1.0)), "non_finite"),
    "zero_quaternion": (POSE_STAMPED, pose_cdr(q=(0.0, 0.0, 0.0, 0.0)), "bad_quaternion"),
    "short_quaternion": (POSE_STAMPED, pose_cdr(q=(0.0, 0.0, 0.5, 0.5)), "bad_quaternion"),
    "long_quaternion": (POSE_STAMPED, pose_cdr(q=(0.0, 0.0, 2.0, 0.0)), "bad_quaternion"),
    "base_link": (POSE_STAMPED, pose_cdr("base_link"), "unknown_frame"),
    "another_robots_odom": (POSE_STAMPED, pose_cdr("tb4/odom"), "unknown_frame"),
    "path_nan": (PATH, path_cdr("map", [(1.0, 2.0, 0.0), (math.nan, 0.0, 0.0)]), "non_finite"),
    "path_empty": (PATH, path_cdr("map", []), "empty_path"),
    "path_mixed_frames": (PATH, path_cdr("map", [(1.0, 2.0, 0.0)], pose_frame="odom"), "mixed_frames"),
    "path_unknown_frame": (PATH, path_cdr("earth", [(1.0, 2.0, 0.0)]), "unknown_frame"),
    "path_too_long": (PATH, path_cdr("map", [(float(i), 0.0, 0.0) for i in range(1001)]), "too_long"),
}


@pytest.mark.parametrize(("ros_type", "payload", "reason"), BAD_GOALS.values(), ids=BAD_GOALS.keys())
def test_bad_goals_are_refused_by_reason(ros_type: str, payload: bytes, reason: str) -> None:
    assert _refusal(ros_type, payload) == reason


def test_a_slightly_denormalised_quaternion_is_read_as_meant() -> None:
    q = tuple(c * 1.0004 for c in _quaternion(1.2))
    mission = goal_mission(FLEET_FRAME, POSE_STAMPED, pose_cdr(q=q))  # type: ignore[arg-type]
    assert isinstance(mission, Goto) and mission.theta == pytest.approx(1.2)


def test_refusals_are_counted_by_reason_as_goals_and_as_rejected_messages() -> None:
    counters = Counters()
    counts = GoalCounts(counters)
    for payload in (pose_cdr("base_link"), pose_cdr("laser"), pose_cdr(q=(0.0, 0.0, 0.0, 0.0))):
        try:
            goal_mission(FLEET_FRAME, POSE_STAMPED, payload)
        except CdrError as exc:
            counts.refuse("tb3", "0/tb3/goal_pose/...", exc.reason, str(exc))
    counts.tally("too_fast")  # the planner's refusal: a goal refused, not a message the adapter rejected
    counts.accept()
    health = counts.health()
    assert health.accepted == 1
    assert health.refused == {"unknown_frame": 2, "bad_quaternion": 1, "too_fast": 1}
    assert dict(counters.rejected) == {"unknown_frame": 2, "bad_quaternion": 1}


def test_odom_frames_of_the_root_namespace() -> None:
    assert odom_frames("/") == {"odom", "/odom"}
    assert odom_frames("/fleet/tb3") == {"odom", "fleet/tb3/odom", "/fleet/tb3/odom"}


def test_goal_topics_are_named_in_the_robots_table_and_can_be_turned_off() -> None:
    robot = Ros2Robot(namespace="/tb3")
    assert (robot.goal_pose, robot.plan) == ("/tb3/goal_pose", "/tb3/plan")
    off = Ros2Robot(namespace="/tb3", plan_topic="", goal_pose_topic="/rviz/goal")
    assert (off.goal_pose, off.plan) == ("/rviz/goal", None)
    with pytest.raises(ConfigError, match="odom_topic and plan_topic are both 'odom'"):
        Ros2Robot(plan_topic="odom")
    with pytest.raises(ConfigError, match="plan_topic"):
        Ros2Robot(plan_topic="a//b")
