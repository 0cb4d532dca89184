"""The viewer's logic without Zenoh or a server: what a frame holds for given states, decimation, trails.

* A frame carries, on the recorder's derived channels and with the
  recorder's schemas (checked against a real recording's channels), every
  robot's transforms, its tracking errors by the pairing rule, the scene
  with its fading trail, and each change of its safety state.
* The intake keeps the newest payload of each key and decodes it when a
  frame is made; statuses are all kept, in order, and decoded then too.
* ``Decimator`` keeps the viewing rate and drops, not bunches, the frames a
  slow pass missed; the trail is sampled at its spacing and fades from its
  oldest point.
* ``docs/foxglove-layout.json`` is the layout generated for the demo fleet,
  and names only channels the viewer serves.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
from log_helpers import step_messages, wire_items
from mcap.reader import make_reader
from support import batch_payload

from zentrack.schemas.errors import ZentrackError
from zentrack.schemas.fleet import FleetConfig, decode_fleet, default_fleet, generated_fleet
from zentrack.schemas.messages import Odometry, ReferencePosture, RobotStatus
from zentrack.schemas.settings import Wire
from zentrack.services.logs.foxglove import LOG_INFO, LOG_WARNING, SceneUpdate, Time
from zentrack.services.logs.layout import foxglove_schema
from zentrack.services.logs.scene import scene_update
from zentrack.services.recorder.logic import FleetRecording
from zentrack.services.runtime import columnar
from zentrack.services.runtime.counters import Counters
from zentrack.services.viewer.address import parse_address, urls
from zentrack.services.viewer.intake import Intake
from zentrack.services.viewer.layout import error_series, layout_text
from zentrack.services.viewer.logic import Decimator, Publication, ViewerLogic, channel_schema, fleet_channels
from zentrack.services.viewer.server import FoxgloveSink
from zentrack.services.viewer.trail import Trails

pytestmark = pytest.mark.timeout(30)

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
NOW = 1_800_000_000_000_000_000


def fleet(robots: int = 3) -> FleetConfig:
    return generated_fleet(robots=robots, path="mixed", name="view")


def odometry(rid: str, *, seq: int = 10, stamp: float = 100.0, x: float = 1.0, y: float = 2.0) -> Odometry:
    return Odometry(robot_id=rid, seq=seq, stamp=stamp, x=x, y=y, theta=0.5, v=0.3, omega=0.0)


def reference(rid: str, *, seq: int = 10, stamp: float = 100.0, x: float = 1.0, y: float = 2.0) -> ReferencePosture:
    return ReferencePosture(robot_id=rid, seq=seq, stamp=stamp, x=x, y=y, theta=0.5, v=0.3, omega=0.0)


def by_topic(publications: list[Publication]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for p in publications:
        out.setdefault(p.topic, []).append(json.loads(p.payload))
    return out


def test_a_frame_shows_every_batched_robot_on_the_fleet_channels() -> None:
    config = fleet()
    logic = ViewerLogic(config)
    ids = [r.id for r in config.robots]
    logic.take("odom", [odometry(rid, x=i) for i, rid in enumerate(ids)], batched=True, receive_ns=NOW)
    logic.take("reference", [reference(rid, x=i) for i, rid in enumerate(ids)], batched=True, receive_ns=NOW)
    frame = by_topic(logic.frame(NOW, full_scene=True))
    (tf,) = frame["/derived/view/tf"]
    assert [t["child_frame_id"] for t in tf["transforms"]] == ids
    assert tf["transforms"][2]["translation"] == {"x": 2.0, "y": 2.0, "z": 0.0}
    assert tf["transforms"][0]["rotation"]["z"] == pytest.approx(math.sin(0.25))
    (reference_tf,) = frame["/derived/view/reference_tf"]
    assert [t["child_frame_id"] for t in reference_tf["transforms"]] == [f"{rid}/reference" for rid in ids]
    (errors,) = frame["/derived/view/errors"]
    assert [e["robot_id"] for e in errors["items"]] == ids
    assert all(e["position_error"] == 0.0 for e in errors["items"])  # odometry on its reference
    (scene,) = frame["/derived/view/paths"]
    entity_ids = {e["id"] for e in scene["entities"]}
    for rid in ids:  # the recording's scene (a full frame) and the trail
        assert {f"{rid}/path", f"{rid}/body", f"{rid}/reference", f"{rid}/trail"} <= entity_ids
    # Each message validates against the schema its channel advertises.
    for publication in logic.frame(NOW + 1, full_scene=True):
        jsonschema.validate(json.loads(publication.payload), json.loads(channel_schema(publication.schema)))


def test_robots_on_their_own_keys_get_the_per_robot_channels() -> None:
    logic = ViewerLogic(fleet(2))
    logic.take("odom", [odometry("r0")], batched=False, receive_ns=NOW)
    logic.take("reference", [reference("r0", x=0.0)], batched=False, receive_ns=NOW)
    logic.take("odom", [odometry("r1")], batched=True, receive_ns=NOW)
    frame = by_topic(logic.frame(NOW))
    assert frame["/derived/view/r0/tf"][0]["child_frame_id"] == "r0"
    assert frame["/derived/view/r0/reference_tf"][0]["child_frame_id"] == "r0/reference"
    (step,) = frame["/derived/view/r0/errors"]
    assert step["seq"] == 10 and step["position_error"] == pytest.approx(1.0)  # 1 m behind its reference
    assert [t["child_frame_id"] for t in frame["/derived/view/tf"][0]["transforms"]] == ["r1"]
    assert "/derived/view/errors" not in frame  # r1 has no reference yet: no errors


def test_errors_follow_the_pairing_rule() -> None:
    config = fleet(1)
    logic = ViewerLogic(config)
    timeout = config.services.reference_timeout
    logic.take("reference", [reference("r0", stamp=100.0, x=0.0)], batched=True, receive_ns=NOW)
    logic.take("odom", [odometry("r0", stamp=100.0 + timeout + 0.1)], batched=True, receive_ns=NOW)
    assert "/derived/view/errors" not in by_topic(logic.frame(NOW))  # its reference is stale: the controller brakes
    logic.take("reference", [reference("r0", stamp=99.0, x=5.0)], batched=True, receive_ns=NOW)
    assert "/derived/view/errors" not in by_topic(logic.frame(NOW))  # an older reference does not replace it
    logic.take("reference", [reference("r0", stamp=100.0 + timeout, x=0.0, y=2.0)], batched=True, receive_ns=NOW)
    (errors,) = by_topic(logic.frame(NOW))["/derived/view/errors"]
    # The reference is brought to the odometry's stamp along its arc: 0.1 s at 0.3 m/s ahead of where it was.
    (step,) = errors["items"]
    assert step["position_error"] == pytest.approx(
        math.hypot(1.0 - 0.3 * 0.1 * math.cos(0.5), 0.3 * 0.1 * math.sin(0.5))
    )


def test_each_change_of_a_safety_state_is_one_log_line() -> None:
    logic = ViewerLogic(fleet(2))

    def status(rid: str, state: str, reason: str = "") -> None:
        message = RobotStatus(robot_id=rid, seq=1, stamp=1.0, state=state, reason=reason)
        logic.take("status", [message], batched=False, receive_ns=NOW)

    status("r0", "tracking")
    status("r0", "tracking")  # the once-a-second repeat
    status("r1", "braking", "no valid command for 0.5 s")
    lines = by_topic(logic.frame(NOW))["/derived/view/log"]
    assert [(line["name"], line["level"], line["message"]) for line in lines] == [
        ("r0", LOG_INFO, "r0: tracking"),
        ("r1", LOG_WARNING, "r1: braking (no valid command for 0.5 s)"),
    ]
    assert "/derived/view/log" not in by_topic(logic.frame(NOW))  # nothing changed since
    # A client that subscribes (a full frame) is told where every robot stands.
    assert [line["message"] for line in by_topic(logic.frame(NOW, full_scene=True))["/derived/view/log"]] == [
        "r0: tracking",
        "r1: braking",
    ]
    assert logic.states() == {"r0": "tracking", "r1": "braking"}


def test_nothing_is_encoded_for_a_channel_nobody_listens_to() -> None:
    logic = ViewerLogic(fleet(2))
    logic.take("odom", [odometry("r0"), odometry("r1")], batched=True, receive_ns=NOW)
    logic.take("reference", [reference("r0"), reference("r1")], batched=True, receive_ns=NOW)
    asked: list[tuple[str, str]] = []

    def only_tf(topic: str, schema: str) -> bool:
        asked.append((topic, schema))
        return topic == "/derived/view/tf"

    assert [p.topic for p in logic.frame(NOW, wanted=only_tf)] == ["/derived/view/tf"]
    assert set(asked) <= set(fleet_channels("view"))  # asked with the schema its channel is made with


def test_trails_are_sampled_at_their_spacing_and_fade_from_the_oldest_point() -> None:
    logic = ViewerLogic(fleet(1), view_rate=10.0, trail_s=2.0, trail_points=4)
    assert logic.spacing == 5  # a sample every 0.5 s of frames at 10 Hz
    lines = []
    for k in range(40):
        logic.take("odom", [odometry("r0", seq=k, x=0.1 * k)], batched=True, receive_ns=NOW)
        (scene,) = by_topic(logic.frame(NOW + k))["/derived/view/paths"]
        (trail,) = [e for e in scene["entities"] if e["id"] == "r0/trail"]
        lines.append(trail["lines"][0])
    first, last = lines[0], lines[-1]
    assert len(first["points"]) == 1  # no sample yet: the current position only
    assert len(last["points"]) == 5  # 4 samples (2 s) and the current position
    assert [p["x"] for p in last["points"]] == pytest.approx([2.4, 2.9, 3.4, 3.9, 3.9])
    alphas = [c["a"] for c in last["colors"]]
    assert alphas == sorted(alphas) and alphas[0] < 0.5 and alphas[-1] == 1.0  # faded behind, solid at the robot
    assert len(last["colors"]) == len(last["points"])
    assert all(e["id"].endswith("/trail") for e in scene["entities"])  # not a full frame: the trails alone


def test_a_trail_holds_its_last_points() -> None:
    trails = Trails(["a"], [(1.0, 0.0, 0.0)], 3)
    for x in range(5):
        trails.sample(np.array([True]), np.array([float(x)]), np.zeros(1))
    line = msgspec.json.decode(msgspec.json.encode(trails.line(0, 9.0, 0.0)))
    assert [p["x"] for p in line["points"]] == [2.0, 3.0, 4.0, 9.0]
    assert [c["a"] for c in line["colors"]] == [0.25, 0.5, 0.75, 1.0]
    assert [p.x for p in trails.points(0, 9.0, 0.0)] == [2.0, 3.0, 4.0, 9.0]
    assert trails.counts.tolist() == [3]


@pytest.mark.parametrize("seed", range(5))
def test_the_trails_encode_to_the_bytes_of_the_entities_built_point_by_point(seed: int) -> None:
    """All trails put together from their encoded parts are exactly each trail entity encoded whole: robots
    with odometry from different samples on (so trails of different lengths), and any subset of them."""
    rng = np.random.default_rng(seed)
    count = int(rng.integers(1, 12))
    ids = [f"r{i}" for i in range(count)]
    trails = Trails(ids, [(0.2, 0.4, 0.6), (1.0, 0.5, 0.0)] * count, int(rng.integers(1, 30)))
    held = np.zeros(count, dtype=bool)
    stamp = Time(1_800_000_000, 123)
    for _ in range(int(rng.integers(1, 60))):
        held |= rng.random(count) < 0.3  # robots appear one by one, and stay
        x, y = rng.normal(scale=300.0, size=(2, count))
        at = np.flatnonzero(held & (rng.random(count) < 0.8))
        expected = b",".join(msgspec.json.encode(trails.entity(i, stamp, x[i], y[i])) for i in at.tolist())
        assert trails.entities_json(stamp, at, x, y) == expected
        trails.sample(held, *rng.normal(scale=300.0, size=(2, count)))
    assert trails.counts.tolist() == [len(trails.points(i, 0.0, 0.0)) - 1 for i in range(count)]


def test_a_frames_scene_is_the_bytes_of_the_scene_update_built_entity_by_entity() -> None:
    """The trails, and the recording's whole scene with them: the same bytes as ``SceneUpdate`` encoded."""
    config = generated_fleet(robots=6, path="mixed")
    logic = ViewerLogic(config, view_rate=10.0)
    for k in range(12):
        items = [odometry(r.id, seq=k, x=0.3 * k + i, y=-0.2 * k) for i, r in enumerate(config.robots)]
        logic.take("odom", items, batched=True, receive_ns=NOW)
        logic.frame(NOW + k)  # samples the trails
    odometry_now, references = logic.odometry.copy(), logic.references.copy()
    stamp = Time.of(NOW + 99)
    x, y = odometry_now.column("x"), odometry_now.column("y")
    trails = [logic.trails.entity(i, stamp, x[i], y[i]) for i in range(len(config.robots))]
    scene = logic.scene(NOW + 99, False, odometry_now, references)
    assert scene == msgspec.json.encode(SceneUpdate(deletions=[], entities=trails))
    whole = logic.scene(NOW + 99, True, odometry_now, references)
    horizons = {robot.robot_id: robot.horizon for robot in logic.robots.values()}
    entities = [*scene_update(config, horizons, NOW + 99).entities, *trails]
    assert whole == msgspec.json.encode(SceneUpdate(deletions=[], entities=entities))


def test_the_decimator_keeps_the_rate_and_drops_missed_frames() -> None:
    decimator = Decimator(10.0, start=0.0)
    assert decimator.wait(0.0) == 0.0
    decimator.done(0.01)
    assert decimator.wait(0.01) == pytest.approx(0.09)
    decimator.done(0.1)
    assert decimator.due == pytest.approx(0.2)
    decimator.done(0.55)  # a pass that took 0.35 s: the frames due at 0.3, 0.4 and 0.5 are dropped
    assert decimator.dropped == 3
    assert decimator.due == pytest.approx(0.6)
    assert decimator.wait(0.55) == pytest.approx(0.05)  # not a burst of catch-up frames
    with pytest.raises(ValueError, match="> 0"):
        Decimator(0.0, start=0.0)


def test_the_viewer_channels_are_the_recording_channels() -> None:
    """Same topics, schema names and schema bytes as the recorder writes for a batched fleet."""
    config = fleet(2)
    stream = io.BytesIO()
    recording = FleetRecording(stream, config, clock="real-time")
    messages = step_messages(config, 1, stamp=100.0)
    for kind in ("reference", "odom"):
        recording.write(wire_items(config.name, kind, messages[kind], NOW, batched=True))
    recording.finish()
    stream.seek(0)
    summary = make_reader(stream).get_summary()
    assert summary is not None
    recorded = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    for topic, schema in fleet_channels(config.name):
        if topic.endswith("/log"):
            continue  # live only: a recording has the statuses themselves
        assert recorded[topic].name == schema, topic
        assert recorded[topic].data == channel_schema(schema), topic
    assert channel_schema("foxglove.FrameTransform") == foxglove_schema("foxglove.FrameTransform")


def test_the_shipped_layout_is_the_demo_fleets_and_names_served_channels() -> None:
    text = LAYOUT.read_text()
    assert text == layout_text(default_fleet()), "stale: run `zentrack viewer --layout docs/foxglove-layout.json`"
    layout = json.loads(text)
    panels: dict[str, Any] = {}

    def walk(node: dict[str, Any]) -> None:
        if node["type"] == "panel":
            panels[node["panelType"]] = node["config"]
        for item in node.get("items", []):
            walk(item["content"])

    walk(layout["content"])
    assert set(panels) == {"ThreeDee", "Plot", "Log"}
    served = {topic for topic, _ in fleet_channels("demo")}
    assert panels["ThreeDee"]["followTf"] == "world"
    assert set(panels["ThreeDee"]["topics"]) <= served
    assert panels["Log"]["topicToRender"] in served
    plotted = {series["value"].split(".items")[0] for series in panels["Plot"]["paths"]}
    assert plotted == {"/derived/demo/errors"}
    values = [series["value"] for series in panels["Plot"]["paths"]]
    for robot in default_fleet().robots:
        assert f'/derived/demo/errors.items[:]{{robot_id=="{robot.id}"}}.position_error' in values


MIXED_FLEET = """
name = "mix"
[[robots]]
id = "r0"
path = "line"
[[robots]]
id = "r1"
path = "circle"
y0 = 5.0
[[robots]]
id = "visitor"
path = "line"
y0 = 30.0
external = true
[[robots]]
id = "tb3"
path = "line"
y0 = -5.0
[robots.ros2]
namespace = "/tb3"
"""
"""Two simulated robots, an outside one and a ROS 2 one: the last two talk on their own keys."""


def _recorded_errors(config: FleetConfig, own_keys: set[str], wire: Wire) -> dict[str, list[Any]]:
    """The errors channels of a recording, made by the recorder's write path, of a run where the robots in
    ``own_keys`` send odometry on their own keys and the others batched, as the services send them: on a batched
    wire the planner's batch holds every robot's reference, and those of ``own_keys`` go on their own keys too."""
    stream = io.BytesIO()
    recording = FleetRecording(stream, config, clock="real-time")
    messages = step_messages(config, 1, stamp=100.0)
    for kind in ("reference", "odom"):
        apart = own_keys if kind == "odom" or wire == "robot" else set()  # not in the batch
        batched = [m for m in messages[kind] if m.robot_id not in apart]  # type: ignore[attr-defined]
        single = [m for m in messages[kind] if m.robot_id in own_keys]  # type: ignore[attr-defined]
        recording.write(wire_items(config.name, kind, batched, NOW, batched=True) if batched else [])
        recording.write(wire_items(config.name, kind, single, NOW + 100, batched=False))
    recording.finish()
    stream.seek(0)
    recorded: dict[str, list[Any]] = {}
    for _, channel, message in make_reader(stream).iter_messages():
        if channel.topic.endswith("errors"):
            recorded.setdefault(channel.topic, []).append(json.loads(message.data))
    return recorded


def _value_at(recorded: dict[str, list[Any]], path: str) -> list[float]:
    """What a Plot series reads from a recording: the field of its channel's messages, or of their items whose
    ``robot_id`` the path's filter names."""
    topic, _, rest = path.partition(".")
    if topic not in recorded:
        return []
    if rest.startswith("items[:]"):
        robot = rest.split('"')[1]
        field = rest.rsplit(".", 1)[1]
        return [i[field] for m in recorded[topic] for i in m["items"] if i["robot_id"] == robot]
    return [m[rest] for m in recorded[topic]]


@pytest.mark.parametrize("wire", ["columns", "robot"])
def test_every_plotted_series_reads_a_recorded_channel(wire: Wire) -> None:
    """Each robot's Plot series (position error, heading error) finds its values in a recording of the fleet:
    the outside and the ROS 2 robot's on their own channels, the simulated robots' on the wire's."""
    config = decode_fleet(MIXED_FLEET, source="mixed fleet")
    own_keys = {r.id for r in config.robots if not r.simulated or wire == "robot"}
    recorded = _recorded_errors(config, own_keys, wire)
    series = error_series(config, wire)
    assert len(series) == 2 * len(config.robots)
    for path in series:
        assert len(_value_at(recorded, path)) == 1, f"{path} reads nothing in channels {sorted(recorded)}"
    assert "/derived/mix/visitor/errors.position_error" in series
    layout = layout_text(config, wire)
    assert all(json.dumps(path)[1:-1] in layout for path in series)


@pytest.mark.parametrize(
    ("address", "parsed"),
    [
        ("8765", ("127.0.0.1", 8765)),
        ("0.0.0.0:9000", ("0.0.0.0", 9000)),
        ("[::1]:1", ("::1", 1)),
        (":0", ("127.0.0.1", 0)),
    ],
)
def test_addresses(address: str, parsed: tuple[str, int]) -> None:
    assert parse_address(address) == parsed


def test_bad_addresses_and_the_links_to_open() -> None:
    for bad in ("host", "host:port", "70000"):
        with pytest.raises(ValueError):
            parse_address(bad)
    assert urls("0.0.0.0", 8765) == [
        "ws://127.0.0.1:8765",
        "foxglove://open?ds=foxglove-websocket&ds.url=ws://127.0.0.1:8765",
        "https://app.foxglove.dev/?ds=foxglove-websocket&ds.url=ws://127.0.0.1:8765",
    ]


def test_publications_are_json_the_schemas_decode() -> None:
    logic = ViewerLogic(fleet(1))
    logic.take("odom", [odometry("r0")], batched=True, receive_ns=NOW)
    for publication in logic.frame(NOW):
        msgspec.json.decode(publication.payload)


def test_the_intake_keeps_the_newest_payload_of_each_key_and_decodes_it_at_the_frame() -> None:
    config = fleet(2)
    logic = ViewerLogic(config)
    counters = Counters()
    intake = Intake(logic, counters, [r.id for r in config.robots])
    encode = msgspec.json.encode
    for k in range(5):  # five steps between two frames: only the last is decoded
        batch = batch_payload([odometry("r0", seq=k, x=k), odometry("r1", seq=k)])
        intake.put("zentrack/view/@batch/odom/robot-sim", batch, NOW + k)
    intake.put("zentrack/view/r1/odom", b"{not json", NOW)
    for seq, state in ((1, "braking"), (2, "tracking")):  # statuses: every one is kept, not the newest
        intake.put("zentrack/view/r1/status", encode(RobotStatus(robot_id="r1", seq=seq, stamp=1.0, state=state)), NOW)
    assert intake.replaced == 4
    assert logic.odometry_of("r0") is None and logic.states()["r1"] == ""  # nothing decoded before the frame
    assert intake.drain() == 2
    odom = logic.odometry_of("r0")
    assert odom is not None and odom.seq == 4 and odom.x == 4.0
    assert logic.states()["r1"] == "tracking"
    lines = [line["message"] for line in by_topic(logic.frame(NOW, full_scene=False))["/derived/view/log"]]
    assert len(lines) == 2 and "braking" in lines[0] and "tracking" in lines[1]  # each change a Log line, in order
    assert counters.snapshot()["rejected"] == {"not_json": 1}
    assert intake.drain() == 0  # drained: nothing new


def test_a_taken_port_is_an_error_that_says_so() -> None:
    first = FoxgloveSink("view", host="127.0.0.1", port=0)
    try:
        with pytest.raises(ZentrackError, match=f"cannot serve Foxglove on 127.0.0.1:{first.port}"):
            FoxgloveSink("view", host="127.0.0.1", port=first.port)
    finally:
        first.close()


def test_the_intake_takes_a_batch_as_its_step() -> None:
    """A columnar batch: the fleet's robots are taken with numpy, a stranger counted; a JSON batch (the retired
    wire) is refused."""
    config = fleet(2)
    logic = ViewerLogic(config)
    counters = Counters()
    intake = Intake(logic, counters, [r.id for r in config.robots])
    ids = ("r0", "ghost", "r1")
    payload = columnar.encode(
        columnar.ODOMETRY_COLUMNS, "robot-sim", columnar.join_ids(ids), np.array([7, 7, 7]),
        (np.full(3, 100.0), np.array([1.0, 2.0, 3.0]), np.zeros(3), np.full(3, 0.5), np.full(3, 0.3), np.zeros(3)),
    )  # fmt: skip
    intake.put("zentrack/view/@batch/odom/robot-sim", payload, NOW)
    assert intake.drain() == 2
    r0, r1 = logic.odometry_of("r0"), logic.odometry_of("r1")
    assert r0 is not None and r1 is not None and (r0.x, r1.x, r1.seq) == (1.0, 3.0, 7)
    assert counters.snapshot()["rejected"] == {"unknown_robot": 1}
    assert counters.snapshot()["received"] == 3
    intake.put("zentrack/view/@batch/odom/robot-sim", msgspec.json.encode({"sender": "robot-sim", "items": []}), NOW)
    assert intake.drain() == 0 and counters.snapshot()["rejected"] == {"unknown_robot": 1, "malformed": 1}
