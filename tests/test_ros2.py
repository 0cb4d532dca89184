"""ROS 2 robots over rmw_zenoh, end to end: real processes, real Zenoh, a stand-in robot that speaks rmw_zenoh.

The robot side is ``tests/fakes/ros2_standin.py`` (zenoh-python and rosbags only,
nothing of zentrack): it subscribes its cmd_vel on the exact key with the type
hash, drops samples without a valid attachment, publishes Odometry with
attachments from its own odom frame, and is a velocity-controlled base with a
first-order lag, its own acceleration limits and a 0.5 s cmd_vel timeout. It
sits behind a Zenoh router session on loopback opened by the test, playing
``rmw_zenohd``; the fleet has a hub of its own, so the two networks are apart.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from fakes.ros2_standin import (
    PATH,
    POSE_STAMPED,
    TYPE_HASHES,
    encode_odometry,
    encode_path,
    encode_pose_stamped,
    make_attachment,
)
from fault_helpers import FaultFleet
from fleet_helpers import REPO, Started, free_port, run_cli
from support import loopback_options, wait_for

from zentrack.schemas.fleet import FleetConfig, decode_fleet
from zentrack.services.core.simulation import initial_state
from zentrack.services.runtime.mission_client import mission_states
from zentrack.services.runtime.transport import zenoh_config

pytestmark = pytest.mark.system

STANDIN = REPO / "tests" / "fakes" / "ros2_standin.py"
DT = 0.02
A_MAX, BETA_MAX = 0.3, 1.2
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"


@contextmanager
def ros2_router() -> Iterator[tuple[str, zenoh.Session]]:
    """The robots' router (rmw_zenohd's part): a Zenoh router session on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(loopback_options(mode="router", listen=[endpoint])))
    try:
        yield endpoint, session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def start_pose(fleet: FleetConfig, robot_id: str) -> tuple[float, float, float]:
    """Where a robot must start, in its own odom frame, for the paper's initial errors (eq. 2) to its reference."""
    robot = fleet.robot(robot_id)
    assert robot.ros2 is not None
    state = initial_state([robot])
    ox, oy, otheta = robot.ros2.odom_origin
    dx, dy = float(state.x[0]) - ox, float(state.y[0]) - oy
    c, s = math.cos(otheta), math.sin(otheta)
    return c * dx + s * dy, -s * dx + c * dy, float(state.theta[0]) - otheta


class StandIn:
    """One stand-in robot process and its results file."""

    def __init__(self, tmp_path: Path, router: str, fleet: FleetConfig, robot_id: str, *extra: str) -> None:
        robot = fleet.robot(robot_id)
        assert robot.ros2 is not None
        self.out = tmp_path / f"{robot_id}.json"
        x, y, theta = start_pose(fleet, robot_id)
        command = [
            sys.executable, str(STANDIN), "--connect", router, "--listen", "tcp/127.0.0.1:0",
            "--namespace", robot.ros2.namespace, "--x", repr(x), "--y", repr(y), "--theta", repr(theta),
            "--out", str(self.out), *extra,
        ]  # fmt: skip
        self.process = Started(command, tmp_path / "logs", f"standin-{robot_id}")
        wait_for(lambda: "READY" in self.process.stdout() or self.process.popen.poll() is not None, timeout=20.0,
                 what=f"the stand-in {robot_id} to declare itself")  # fmt: skip
        assert self.process.popen.poll() is None, self.process.report()
        self.zid = self.process.stdout().split("READY", 1)[1].split()[0]

    def stop(self) -> dict[str, Any]:
        assert self.process.stop(grace=10.0) == 0, self.process.report()
        results: dict[str, Any] = json.loads(self.out.read_text())
        return results


def launch_ros2_fleet(tmp_path: Path, fleet_file: Path, router: str, summary: Path, *, duration: float) -> Started:
    """``fleet launch FILE`` for ``duration`` s with its ROS 2 robots behind ``router``, its summary to
    ``summary`` and its services' logs under ``tmp_path``."""
    return Started(
        [sys.executable, "-m", "zentrack.cli", "fleet", "launch", str(fleet_file), "--duration", f"{duration:g}",
         "--ros2-connect", router, "--json-out", str(summary), "--log-dir", str(tmp_path / "services")],
        tmp_path / "logs", "launch",
    )  # fmt: skip


def command_steps(results: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """|Δv|, |Δω| between commands the robot received one after the other (consecutive attachment seqs)."""
    commands = np.array(results["commands"], dtype=np.float64).reshape(-1, 3)
    seqs = [m["seq"] for m in results["command_meta"]]
    consecutive = np.diff(seqs) == 1 if any(seqs) else np.ones(len(seqs) - 1, dtype=bool)
    return np.abs(np.diff(commands[:, 1]))[consecutive], np.abs(np.diff(commands[:, 2]))[consecutive]


def assert_within_box(results: dict[str, Any], a_max: float = A_MAX, beta_max: float = BETA_MAX) -> None:
    dv, dw = command_steps(results)
    assert len(dv) > 50
    assert dv.max() <= a_max * DT + 1e-9, dv.max()
    assert dw.max() <= beta_max * DT + 1e-9, dw.max()


def graph_tokens(session: zenoh.Session, domain: int = 0) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=1.0) if r.ok]


def inject(session: zenoh.Session, key: str, payload: bytes, attachment: bytes | None, count: int) -> None:
    """``count`` puts on the robot's odom key, blocking rather than dropping (each must arrive to be counted)."""
    for _ in range(count):
        session.put(key, payload, attachment=attachment, congestion_control=zenoh.CongestionControl.BLOCK)


FLEET = """\
name = "{name}"
[ros2]
connect = ["{router}"]
[[robots]]
id = "tb3"
path = "line"
[robots.ros2]
namespace = "/tb3"
cmd_vel_type = "auto"
odom_origin = [1.0, -2.0, 0.5]
[[robots]]
id = "tb4"
path = "circle"
omega_ref = 0.1
y0 = 30.0
[robots.ros2]
namespace = "/tb4"
cmd_vel_type = "auto"
[[robots]]
id = "tb5"
path = "line"
y0 = 60.0
[robots.ros2]
namespace = "/tb5"
key_format = "ros2dds"
odom_origin = [0.0, 60.0, 0.0]
"""

NO_ATTACHMENT, BAD_CDR, WRONG_HASH, LEGACY = 20, 15, 10, 5


@pytest.mark.timeout(150)
def test_ros2_robots_track_a_line_and_a_circle(tmp_path: Path) -> None:
    """fleet launch with three ROS 2 robots: TwistStamped and Twist (20 Hz odometry) found by auto, and one behind
    zenoh-bridge-ros2dds with the default TwistStamped."""
    with ros2_router() as (router, ros):
        fleet_file = tmp_path / "fleet.toml"
        fleet_file.write_text(FLEET.format(name="ros", router="tcp/127.0.0.1:1"))  # overridden by --ros2-connect
        fleet = decode_fleet(fleet_file.read_text())
        robots = {
            "tb3": StandIn(tmp_path, router, fleet, "tb3", "--cmd-vel-type", "TwistStamped"),
            "tb4": StandIn(tmp_path, router, fleet, "tb4", "--cmd-vel-type", "Twist", "--rate", "20"),
            "tb5": StandIn(tmp_path, router, fleet, "tb5", "--cmd-vel-type", "TwistStamped", "--key-format", "ros2dds"),
        }
        standin_zids = {r.zid for r in robots.values()}
        summary = tmp_path / "run.json"
        launch = launch_ros2_fleet(tmp_path, fleet_file, router, summary, duration=26)
        try:
            # The adapter in the robots' graph: a node per robot, its subscriptions and publishers typed and hashed.
            def adapter_tokens() -> list[str]:
                return [t for t in graph_tokens(ros) if t.split("/")[2] not in standin_zids]

            def every_token() -> bool:  # each robot's node, its odom subscription and its cmd_vel publisher
                tokens = adapter_tokens()
                return all(
                    any(f"/{kind}/%/%{ns}/zentrack_adapter{topic}" in t for t in tokens)
                    for ns in ("tb3", "tb4")
                    for kind, topic in (("NN", ""), ("MS", f"/%{ns}%odom/"), ("MP", f"/%{ns}%cmd_vel/"))
                )

            # The tokens come one by one: wait for all of them, not for a count that fewer of another kind meet.
            wait_for(every_token, timeout=30.0, what="the adapter's graph tokens")
            tokens = adapter_tokens()
            for ns in ("tb3", "tb4"):
                assert any(t.endswith(f"/NN/%/%{ns}/zentrack_adapter") for t in tokens), tokens
                odom = [t for t in tokens if f"/MS/%/%{ns}/zentrack_adapter/%{ns}%odom/" in t]
                assert odom == [odom[0]] and odom[0].endswith(
                    f"/nav_msgs::msg::dds_::Odometry_/{TYPE_HASHES[ODOMETRY_TYPE]}/::,10:,:,:,,"
                ), tokens
            cmd_vel = {t.split("/")[7]: t.split("/")[10:12] for t in tokens if "/MP/" in t}
            assert cmd_vel["%tb3"] == ["geometry_msgs::msg::dds_::TwistStamped_",
                                      TYPE_HASHES["geometry_msgs/msg/TwistStamped"]]  # fmt: skip
            assert cmd_vel["%tb4"] == ["geometry_msgs::msg::dds_::Twist_", TYPE_HASHES["geometry_msgs/msg/Twist"]]
            assert not any("%tb5" in t for t in tokens)  # behind the bridge: no rmw_zenoh graph
            # Garbage on tb3's odom key: counted and refused, tracking goes on.
            key = f"0/tb3/odom/nav_msgs::msg::dds_::Odometry_/{TYPE_HASHES[ODOMETRY_TYPE]}"
            valid = encode_odometry(time.time_ns(), 0.0, 0.0, 0.0, 0.0, 0.0)
            gid = bytes(range(16))
            inject(ros, key, valid, None, NO_ATTACHMENT)
            inject(ros, key, b"\x00\x01\x00\x00not cdr", make_attachment(1, time.time_ns(), gid), BAD_CDR)
            inject(ros, key.rsplit("/", 1)[0] + "/TypeHashNotSupported", valid, None, WRONG_HASH)
            inject(ros, key, valid, b"\x0fsequence_number" + bytes(61), LEGACY)
            assert launch.wait(timeout=90.0) == 0, launch.report()
            assert adapter_tokens() == []  # undeclared as the adapter exits
        finally:
            launch.stop()
            results = {rid: robot.stop() for rid, robot in robots.items()}
    run = json.loads(summary.read_text())
    for rid, metrics in run["robots"].items():
        assert metrics["final_position_error_m"] < 0.05, (rid, metrics)
        assert metrics["final_heading_error_rad"] < 0.05, (rid, metrics)
    assert run["services"]["ros2-adapter"]["rejected"] == {
        "no_attachment": NO_ATTACHMENT, "bad_cdr": BAD_CDR, "type_hash": WRONG_HASH, "legacy_attachment": LEGACY,
    }  # fmt: skip
    for rid, result in results.items():
        assert_within_box(result)
        assert result["commands"][-1][1:] == [0.0, 0.0], rid  # the fleet stopped: left commanded to zero
        assert sum(result["rejected"].values()) == 0, (rid, result["rejected"])
    assert results["tb3"]["attachment_seqs_ok"] and results["tb4"]["attachment_seqs_ok"]
    for rid in ("tb3", "tb5"):
        assert all(m["stamp_ns"] for m in results[rid]["command_meta"]), rid  # TwistStamped, stamped
    assert all(m["stamp_ns"] is None for m in results["tb4"]["command_meta"])  # Twist, as auto found


FAULT_FLEET = """\
name = "{{name}}"
[controller]
dt = {{dt}}
[ros2]
connect = ["{router}"]
[[robots]]
id = "tb3"
path = "line"
[robots.ros2]
namespace = "/tb3"
"""


@pytest.mark.timeout(120)
def test_controller_killed_ramps_the_robot_to_zero_within_the_box(tmp_path: Path) -> None:
    with ros2_router() as (router, _ros):
        fleet = FaultFleet(tmp_path, "rosfault", fleet_toml=FAULT_FLEET.format(router=router))
        robot = StandIn(tmp_path, router, fleet.fleet, "tb3", "--cmd-vel-type", "TwistStamped")
        try:
            services = {role: fleet.start(role) for role in ("planner", "controller", "ros2-adapter")}
            for role, process in services.items():
                fleet.wait_alive(role, role, process=process, timeout=20.0)
            fleet.wait_tracking(steps=200, timeout=30.0)
            status = run_cli("fleet", "status", "--connect", fleet.hub, "--fleet-name", "rosfault", timeout=30.0)
            assert status.returncode == 0, status.stderr
            assert "ROS 2 robots" in status.stdout and "TwistStamped" in status.stdout, status.stdout
            assert "tracking" in status.stdout.split("ROS 2 robots", 1)[1], status.stdout
            killed_at = time.time()
            fleet.kill9(services["controller"])
            wait_for(lambda: "stopped" in fleet.statuses("tb3"), timeout=15.0, what="tb3 stopped by the adapter")
            time.sleep(1.0)  # and then zero, every period
            assert services["ros2-adapter"].stop() == 0, services["ros2-adapter"].report()
        finally:
            fleet.close()
            results = robot.stop()
    commands = np.array(results["commands"]).reshape(-1, 3)
    after = commands[commands[:, 0] > killed_at]
    assert abs(after[0, 1]) > 0.5  # it was moving when the controller died
    assert_within_box(results)
    zero = np.flatnonzero((after[:, 1] == 0.0) & (after[:, 2] == 0.0))
    assert len(zero) and np.all((after[zero[0] :, 1] == 0.0) & (after[zero[0] :, 2] == 0.0))
    ramp_s = after[zero[0], 0] - killed_at
    assert ramp_s < 0.5 + abs(after[0, 1]) / A_MAX + 0.5, ramp_s  # command_timeout, then at most a_max
    gaps = np.diff(after[:, 0])
    assert gaps.max() < 0.1, gaps.max()  # never silent: a command every period, zero once stopped
    assert int(np.count_nonzero(after[zero[0] :, 0] - after[zero[0], 0] < 1.0)) > 30
    assert "braking" in fleet.statuses("tb3")


def test_the_adapter_refuses_a_fleet_without_ros2_robots(tmp_path: Path) -> None:
    fleet = tmp_path / "fleet.toml"
    fleet.write_text('[[robots]]\nid = "r0"\n')
    result = run_cli("ros2-adapter", "--fleet", str(fleet), timeout=30.0)
    assert result.returncode == 2 and "no ROS 2 robot" in result.stderr, result.stderr
    lockstep = run_cli("fleet", "launch", str(REPO / "docs" / "examples" / "ros2_fleet.toml"), "--clock", "lockstep",
                       timeout=30.0)  # fmt: skip
    assert lockstep.returncode != 0 and "real time" in lockstep.stderr, lockstep.stderr
    nobody = f"tcp/127.0.0.1:{free_port()}"
    unreachable = run_cli(
        "ros2-adapter", "--fleet", str(REPO / "docs" / "examples" / "ros2_fleet.toml"), "--ros2-connect", nobody,
        "--listen", "tcp/127.0.0.1:0", "--no-multicast-scouting", timeout=30.0,
    )  # fmt: skip
    assert unreachable.returncode == 2 and "cannot reach the robots' router" in unreachable.stderr, unreachable.stderr
    assert f"port {nobody.rsplit(':', 1)[1]} open?" in unreachable.stderr, unreachable.stderr


def test_a_launch_whose_ros2_router_is_unreachable_ends_on_that_error_not_a_metrics_table(tmp_path: Path) -> None:
    port = free_port()  # nothing listens there
    result = run_cli(
        "fleet", "launch", str(REPO / "docs" / "examples" / "ros2_fleet.toml"), "--ros2-connect",
        f"tcp/127.0.0.1:{port}", "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "3",
        "--log-dir", str(tmp_path / "logs"), timeout=60.0,
    )  # fmt: skip
    assert result.returncode == 1, result.stdout + result.stderr
    assert f"cannot reach the robots' router at tcp/127.0.0.1:{port}" in result.stderr, result.stderr
    assert f"port {port} open?" in result.stderr and "7447" not in result.stderr, result.stderr
    assert "settle s" not in result.stdout and "1 robots" not in result.stdout, result.stdout  # no empty table
    assert "No complete control step" not in result.stderr, result.stderr


# FAULT_FLEET's robot, slower, with its odom frame away from the fleet's (a goal in odom is turned by it).
GOAL_FLEET = FAULT_FLEET.replace('path = "line"\n', 'path = "line"\nv_ref = 0.4\n') + "odom_origin = [1.0, -2.0, 0.5]\n"


def _put_goal(ros: zenoh.Session, key: str, payload: bytes, seq: int) -> None:
    """A goal as a ROS 2 node on rmw_zenoh publishes it: the exact key with the type hash, the attachment."""
    gid = bytes(range(16, 32))
    ros.put(key, payload, attachment=make_attachment(seq, time.time_ns(), gid),
            congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip


def _wait_done(fleet: FaultFleet, mission: str | None) -> str:
    """The robot's mission id once a new mission (not ``mission``) is done."""
    found: list[str] = []

    def done() -> bool:
        states = mission_states(fleet.session, fleet.name, "tb3", timeout=1.0)
        if states and states[0].mission != mission and states[0].state == "done":
            found.append(states[0].mission)
            return True
        return False

    wait_for(done, timeout=60.0, what="the goal's mission to be done", interval=0.5)
    return found[0]


def _arrive(fleet: FaultFleet, x: float, y: float, theta: float) -> tuple[float, float]:
    """(position, heading) error of the robot, in the fleet's frame, once it is within 5 cm and 3° of the goal."""
    errors: list[tuple[float, float]] = []

    def there() -> bool:
        odometry = fleet.observer.latest("odom", "tb3")
        if odometry is None:
            return False
        errors.append((math.hypot(odometry.x - x, odometry.y - y), abs(math.remainder(odometry.theta - theta,
                                                                                      math.tau))))  # fmt: skip
        return errors[-1][0] <= 0.05 and errors[-1][1] <= math.radians(3.0)

    try:
        wait_for(there, timeout=20.0, what="the robot at rest at its goal", interval=0.2)
    except AssertionError as exc:
        raise AssertionError(f"{exc}: last errors {errors[-3:]}") from None
    return errors[-1]


@pytest.mark.timeout(180)
def test_a_goal_pose_and_a_plan_sent_in_ros2_are_driven_to(tmp_path: Path) -> None:
    """RViz's "2D Goal Pose" (a PoseStamped on goal_pose, map frame) and a Path on plan (odom frame) become a goto
    and waypoints; the robot comes to rest within 5 cm and 3° of each; bad goals are refused by reason."""
    with ros2_router() as (router, ros):
        fleet = FaultFleet(tmp_path, "rosgoal", fleet_toml=GOAL_FLEET.format(router=router))
        robot = StandIn(tmp_path, router, fleet.fleet, "tb3", "--cmd-vel-type", "TwistStamped")
        origin = (1.0, -2.0, 0.5)
        goal_key = f"0/tb3/goal_pose/geometry_msgs::msg::dds_::PoseStamped_/{TYPE_HASHES[POSE_STAMPED]}"
        plan_key = f"0/tb3/plan/nav_msgs::msg::dds_::Path_/{TYPE_HASHES[PATH]}"
        try:
            services = {role: fleet.start(role) for role in ("planner", "controller", "ros2-adapter")}
            for role, process in services.items():
                fleet.wait_alive(role, role, process=process, timeout=20.0)
            fleet.wait_tracking(steps=100, timeout=30.0)
            here = fleet.observer.latest("odom", "tb3")
            assert here is not None
            # A goal pose in the map (fleet) frame.
            goal = (here.x + 2.0, here.y + 1.5, 1.2)
            _put_goal(ros, goal_key, encode_pose_stamped(time.time_ns(), "map", *goal), 1)
            first = _wait_done(fleet, None)
            pose_error = _arrive(fleet, *goal)
            # A path in the robot's odom frame: waypoints through its positions, at rest heading the last pose's.
            ox, oy, oth = origin
            c, s = math.cos(oth), math.sin(oth)
            now = fleet.observer.latest("odom", "tb3")
            assert now is not None
            hx, hy = c * (now.x - ox) + s * (now.y - oy), -s * (now.x - ox) + c * (now.y - oy)  # in odom
            path = [(hx + 1.5, hy, 0.0), (hx + 2.5, hy - 1.5, -1.0)]
            _put_goal(ros, plan_key, encode_path(time.time_ns(), "tb3/odom", path), 2)
            _wait_done(fleet, first)
            lx, ly, lth = path[-1]
            path_error = _arrive(fleet, ox + c * lx - s * ly, oy + s * lx + c * ly, lth + oth)
            # Bad goals: refused by reason, counted, and the robot stays where it is.
            _put_goal(ros, goal_key, b"\x00\x01\x00\x00not cdr", 3)
            _put_goal(ros, goal_key, encode_pose_stamped(time.time_ns(), "base_link", 0.0, 0.0, 0.0), 4)
            _put_goal(ros, plan_key, encode_path(time.time_ns(), "map", []), 5)

            def goals() -> Any:
                health = fleet.health("ros2-adapter")
                return getattr(health, "goals", None)

            wait_for(lambda: goals() is not None and sum(goals().refused.values()) >= 3, timeout=10.0,
                     what="three goals refused")  # fmt: skip
            counts = goals()
            assert counts.accepted == 2, counts
            assert counts.refused == {"bad_cdr": 1, "unknown_frame": 1, "empty_path": 1}, counts
            assert services["ros2-adapter"].popen.poll() is None
            _arrive(fleet, ox + c * lx - s * ly, oy + s * lx + c * ly, lth + oth)  # nothing changed
            print(f"arrival errors: goal_pose {pose_error}, plan {path_error}")
        finally:
            fleet.close()
            robot.stop()


LAGGING_FLEET = """\
name = "lagging"
[controller.predictor]
enabled = true
lag = 0.3
[ros2]
connect = ["tcp/127.0.0.1:1"]
[[robots]]
id = "measured"
path = "line"
[robots.ros2]
namespace = "/measured"
velocity_feedback = "measured"
[[robots]]
id = "commanded"
path = "line"
y0 = 30.0
[robots.ros2]
namespace = "/commanded"
velocity_feedback = "commanded"
"""


@pytest.mark.timeout(150)
def test_a_lagging_noisy_base_is_tracked_with_either_velocity_feedback(tmp_path: Path) -> None:
    """A base that follows its commands with τ = 0.3 s and reports its pose with 1 cm and 0.01 rad of noise:
    with the law's state predictor told the lag (docs/controller.md, "Bases that lag"), the measured twist
    and the commanded velocity both bring the robot within 5 cm of its reference, inside the box."""
    with ros2_router() as (router, _ros):
        fleet_file = tmp_path / "fleet.toml"
        fleet_file.write_text(LAGGING_FLEET)
        fleet = decode_fleet(LAGGING_FLEET)
        noisy = (
            "--cmd-vel-type",
            "TwistStamped",
            "--lag",
            "0.3",
            "--position-noise",
            "0.01",
            "--heading-noise",
            "0.01",
        )
        robots = {rid: StandIn(tmp_path, router, fleet, rid, *noisy, "--noise-seed", str(i))
                  for i, rid in enumerate(("measured", "commanded"))}  # fmt: skip
        summary = tmp_path / "run.json"
        launch = launch_ros2_fleet(tmp_path, fleet_file, router, summary, duration=34)
        try:
            assert launch.wait(timeout=110.0) == 0, launch.report()
        finally:
            launch.stop()
            results = {rid: robot.stop() for rid, robot in robots.items()}
    run = json.loads(summary.read_text())
    for rid, metrics in run["robots"].items():
        assert metrics["final_position_error_m"] < 0.05, (rid, metrics)
    for rid, result in results.items():
        assert_within_box(result)
        assert result["commands"][-1][1:] == [0.0, 0.0], rid
