"""The live viewer with a real fleet and a real WebSocket client speaking the Foxglove protocol.

* ``fleet launch --foxglove``: a client connects, sees the channels with
  their schemas, subscribes, and receives ``foxglove.FrameTransforms`` and
  ``foxglove.SceneUpdate`` messages holding every robot at about the viewing
  rate; the launcher prints the address to open and exits 0.
* A client that connects, subscribes and never reads does not slow the
  fleet: measured at the hub, every robot still gets a command every period,
  while another client keeps receiving frames.
* ``fleet launch --foxglove ... --foxglove-publish``: a client advertises a
  JSON channel on ``/<robot>/goal_pose`` and publishes a PoseStamped; the
  idle robot comes to rest within 5 cm and 3° of it, the goal is on the log
  channel and in the viewer's log with the client's address, and counted.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fault_helpers import FLEET_TOML, FaultFleet
from fleet_helpers import fleet_session, free_port, read_json, robot_table, start_cli, wait_for_alive, write_fleet
from foxglove_client import FoxgloveClient, Received
from support import wait_for
from test_fleet_lockstep import read_csv

from zentrack.schemas.fleet import default_fleet
from zentrack.services.logs.foxglove import FrameTransforms, SceneUpdate
from zentrack.services.runtime.mission_client import mission_states

VIEW_RATE = 10.0

# Thirty more robots, each on its own line, for frames large enough (about 80 kB of scene at 50 Hz) that
# a client that does not read fills the socket buffers in a second and the server's queue soon after.
MORE_ROBOTS = "".join(
    f'\n[[robots]]\nid = "extra{i}"\npath = "line"\ny0 = {2.0 * i + 40.0}\nv_ref = 0.3\n'
    "ex0 = 0.0\ney0 = 0.0\netheta0 = 0.0\nv0 = 0.3\nomega0 = 0.0\n"
    for i in range(30)
)


def rate(received: list[Received], topic: str) -> float:
    """Messages a second on ``topic``, from the first to the last received."""
    times = [r.at for r in received if r.topic == topic]
    assert len(times) >= 3, f"{len(times)} messages on {topic}"
    return (len(times) - 1) / (times[-1] - times[0])


@pytest.mark.system
@pytest.mark.timeout(120)
def test_fleet_launch_serves_every_robot_to_a_foxglove_client(tmp_path: Path) -> None:
    port = free_port()
    launch = start_cli(
        "fleet", "launch", "--duration", "12", "--foxglove", f"127.0.0.1:{port}",
        "--json-out", str(tmp_path / "run.json"),
        "--log-dir", str(tmp_path / "logs"), out_dir=tmp_path, name="launch",
    )  # fmt: skip
    client = None
    try:
        client = FoxgloveClient.open(f"ws://127.0.0.1:{port}", timeout=30.0)
        fleet = default_fleet()
        ids = [r.id for r in fleet.robots]
        tf, scene, errors, log = (f"/derived/{fleet.name}/{n}" for n in ("tf", "paths", "errors", "log"))
        client.read_advertised({tf, scene, errors, log})
        for topic, schema in ((tf, "foxglove.FrameTransforms"), (scene, "foxglove.SceneUpdate"),
                              (errors, "zentrack.TrackingErrorsBatch"), (log, "foxglove.Log")):  # fmt: skip
            channel = client.channels[topic]
            assert (channel["schemaName"], channel["encoding"], channel["schemaEncoding"]) == (
                schema, "json", "jsonschema"
            )  # fmt: skip
            assert json.loads(channel["schema"])["title"] == schema
        client.subscribe([tf, scene, errors])
        first = client.receive(1.0)  # the first second: the robots appear once the paths start
        received = client.receive(4.0)
        transforms = [msgspec.json.decode(r.payload, type=FrameTransforms) for r in received if r.topic == tf]
        scenes = [msgspec.json.decode(r.payload, type=SceneUpdate) for r in received if r.topic == scene]
        assert transforms and scenes
        for message in transforms[-5:]:
            assert sorted(t.child_frame_id for t in message.transforms) == sorted(ids)
            assert {t.parent_frame_id for t in message.transforms} == {"world"}
        for update in scenes[-5:]:
            assert {e.id for e in update.entities} >= {f"{rid}/trail" for rid in ids}
        # The first frame after subscribing carries the recording's scene too: paths, bodies, references.
        first_scenes = [msgspec.json.decode(r.payload, type=SceneUpdate) for r in first + received if r.topic == scene]
        assert any({f"{rid}/path" for rid in ids} <= {e.id for e in update.entities} for update in first_scenes)
        for topic in (tf, scene):
            assert 0.6 * VIEW_RATE <= rate(received, topic) <= 1.4 * VIEW_RATE, topic
        batch = json.loads(next(r.payload for r in reversed(received) if r.topic == errors))
        assert sorted(item["robot_id"] for item in batch["items"]) == sorted(ids)
    finally:
        if client is not None:
            client.close()
        code = launch.wait(timeout=60.0) if launch.popen.poll() is None else launch.popen.returncode
        launch.stop()
    assert code == 0, launch.report()
    assert f"ws://127.0.0.1:{port}" in launch.stderr()
    assert f"https://app.foxglove.dev/?ds=foxglove-websocket&ds.url=ws://127.0.0.1:{port}" in launch.stderr()
    summary = read_json(tmp_path / "run.json")
    viewer = summary["services"]["viewer"]["viewer"]
    assert viewer["frames"] >= 0.6 * VIEW_RATE * 10 and summary["exit_codes"]["viewer"] in (0, None)


@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_client_that_never_reads_does_not_slow_the_fleet(tmp_path: Path) -> None:
    fleet = FaultFleet(tmp_path, "stuck", fleet_toml=FLEET_TOML + MORE_ROBOTS)
    stuck = reader = None
    try:
        port = free_port()
        viewer = fleet.start("viewer", "viewer", "--foxglove", f"127.0.0.1:{port}", "--view-rate", "50")
        fleet.start_fleet()
        fleet.wait_alive("viewer", "viewer", process=viewer)
        fleet.wait_tracking()
        topics = [f"/derived/stuck/{n}" for n in ("tf", "reference_tf", "paths", "errors")]
        stuck = FoxgloveClient.open(f"ws://127.0.0.1:{port}", stuck=True)
        stuck.read_advertised(set(topics))
        stuck.subscribe(topics)
        reader = FoxgloveClient.open(f"ws://127.0.0.1:{port}")
        reader.read_advertised(set(topics))
        reader.subscribe(topics)
        since = time.monotonic()
        received = reader.receive(8.0)
        window = time.monotonic() - since
        for rid in fleet.ids:
            arrivals = np.array([a.at for a in fleet.observer.arrivals("cmd", rid, since=since)])
            gaps = np.diff(arrivals)
            # A command every period (dt = 20 ms), as the hub receives them, with the stuck client connected.
            assert arrivals.size >= 0.9 * window / 0.02, (rid, arrivals.size, window)
            assert np.percentile(gaps, 99) < 0.1, (rid, np.percentile(gaps, 99))
        assert rate(received, topics[0]) >= 0.6 * 50.0  # the other client is served all along
        # The server keeps a client's newest 1,024 messages: reading the stuck client now, the window's
        # oldest frames are gone for it (dropped by the server), and nothing of it waited in the fleet.
        window_ns = (received[0].log_time, received[-1].log_time)
        late = [r for r in stuck.receive(2.0) if window_ns[0] <= r.log_time <= window_ns[1]]
        sent = len(received)
        assert len(late) < sent, (len(late), sent)
        fleet.assert_running(viewer)
        health = fleet.require_health("viewer")
        assert health.viewer.frames > 0
    finally:
        for client in (stuck, reader):
            if client is not None:
                client.close()
        fleet.close()


GOAL = (3.0, 2.0, math.radians(45.0))


def goal_pose(x: float, y: float, theta: float) -> bytes:
    """A ``geometry_msgs/msg/PoseStamped`` in JSON, as the 3D panel's publish tool sends it."""
    return json.dumps({
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "map"},
        "pose": {"position": {"x": x, "y": y, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}},
    }).encode()  # fmt: skip


@pytest.mark.system
@pytest.mark.timeout(150)
def test_a_foxglove_client_publishing_a_goal_pose_moves_the_robot(tmp_path: Path) -> None:
    fleet_file = write_fleet(
        tmp_path / "fleet.toml", "goals",
        [robot_table("idle-a", path="idle", x0=0.0, y0=0.0, theta0=0.0, v_ref=0.6)],
    )  # fmt: skip
    port, zenoh_port = free_port(), free_port()
    launcher = start_cli(
        "fleet", "launch", str(fleet_file), "--duration", "30", "--foxglove", f"127.0.0.1:{port}",
        "--foxglove-publish", "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--trace-dir", str(tmp_path / "traces"),
        "--json-out", str(tmp_path / "run.json"), "--log-dir", str(tmp_path / "logs"), out_dir=tmp_path,
        name="launcher",
    )  # fmt: skip
    client = None
    try:
        with fleet_session(launcher, zenoh_port, "goals") as session:
            wait_for_alive(session, "goals", "planner", timeout=30, process=launcher)
            wait_for_alive(session, "goals", "viewer", timeout=30, process=launcher)
            client = FoxgloveClient.open(f"ws://127.0.0.1:{port}", timeout=30.0)
            assert "clientPublish" in client.server_info["capabilities"]
            log = "/derived/goals/log"
            client.read_advertised({log})
            client.subscribe([log])
            client.advertise(1, "/idle-a/goal_pose", "geometry_msgs/msg/PoseStamped")

            def taken() -> bool:
                (status,) = mission_states(session, "goals", "idle-a", timeout=2.0) or [None]
                if status is not None and status.kind == "goto":
                    return True
                # Not yet: the viewer may not know of the planner yet. A goal again replaces the first, if any.
                client.publish(1, goal_pose(*GOAL))
                return False

            wait_for(taken, timeout=30, what="the goal to become idle-a's mission", interval=1.0)
            lines = [json.loads(r.payload)["message"] for r in client.receive(1.0) if r.topic == log]
            assert any("idle-a: goto x=3.000 y=2.000" in line and "accepted" in line for line in lines), lines

            def done() -> bool:
                (status,) = mission_states(session, "goals", "idle-a", timeout=2.0) or [None]
                return status is not None and status.state == "done"

            wait_for(done, timeout=60, what="the goto to be done", interval=1.0)
        code = launcher.wait(timeout=60)
    finally:
        if client is not None:
            client.close()
        launcher.stop()
    assert code == 0, launcher.report()
    trace = read_csv(tmp_path / "traces" / "idle-a.csv")
    error = math.hypot(trace["x"][-1] - GOAL[0], trace["y"][-1] - GOAL[1])
    heading = abs(math.degrees(np.remainder(trace["theta"][-1] - GOAL[2] + np.pi, 2 * np.pi) - np.pi))
    print(f"arrival error: {100 * error:.2f} cm, {heading:.3f} deg")
    assert error < 0.05 and heading < 3.0, (error, heading)
    goals = read_json(tmp_path / "run.json")["services"]["viewer"]["goals"]
    assert goals["accepted"] >= 1 and set(goals["refused"]) <= {"no_planner"}, goals
    logged = "\n".join(p.read_text() for p in (tmp_path / "logs").rglob("*viewer*"))
    assert "from Foxglove client" in logged and "(127.0.0.1:" in logged and "accepted as mission" in logged, logged
