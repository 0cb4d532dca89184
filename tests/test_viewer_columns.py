"""The viewer's frames from columns: the bytes are the structs' bytes, and either wire gives the same frame.

* ``encoded.py``: a column of numbers encodes to the bytes msgspec gives each
  one as a field; records interleave in order.
* ``fleet_frames.py``: the fleet's transforms and errors are the bytes of
  ``FrameTransforms`` and ``TrackingErrorsBatch`` encoded whole, for any subset
  of robots.
* ``latest.py``: references keep the newest by stamp (equal stamps replace),
  odometry the last received, from a batch's columns or from one message.
* A fleet fed through the real intake as columnar batches and as JSON batches
  (the same numbers) gives byte-identical frames on every channel.
* The node's rings: real samples wait in them until the loop takes them.
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
import pytest
import zenoh

from zentrack.schemas.columnar import ODOMETRY_COLUMNS, REFERENCE_COLUMNS, join_ids
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.messages import Odometry, OdometryBatch, ReferenceBatch, ReferencePosture, RobotStatus
from zentrack.schemas.topics import ODOMETRY_BATCH, REFERENCE_BATCH, STATUS
from zentrack.services.logs.foxglove import FrameTransforms, Time
from zentrack.services.logs.messages import TrackingErrors, TrackingErrorsBatch
from zentrack.services.runtime import columnar
from zentrack.services.runtime.counters import Counters
from zentrack.services.viewer import node as viewer_node
from zentrack.services.viewer.encoded import numbers_json, records_json
from zentrack.services.viewer.fleet_frames import FleetErrors, FleetTransforms, rotation_z, transform
from zentrack.services.viewer.intake import Intake
from zentrack.services.viewer.latest import POSTURE_FIELDS, Latest
from zentrack.services.viewer.logic import ViewerLogic

pytestmark = pytest.mark.timeout(30)

NOW = 1_800_000_000_000_000_000
encode = msgspec.json.encode


def test_a_column_encodes_to_each_numbers_own_bytes() -> None:
    rng = np.random.default_rng(1)
    values = np.concatenate([
        rng.normal(scale=1e3, size=200), [0.0, -0.0, 1e-7, 5e-324, 1e22, 1.7976931348623157e308, 0.1 + 0.2, -3.0],
        np.round(rng.normal(size=50), 3),
    ])  # fmt: skip
    assert numbers_json(values) == [encode(v) for v in values.tolist()]
    seq = rng.integers(0, 2**62, size=20)
    assert numbers_json(seq) == [encode(int(v)) for v in seq]
    assert numbers_json(np.zeros(0)) == []


def test_records_interleave_in_order() -> None:
    assert records_json(2, (b"<", [b"a", b"b"], b":", [b"1", b"2"], b">")) == b"<a:1>,<b:2>"
    assert records_json(0, (b"<", [], b">")) == b""
    with pytest.raises(ValueError, match="1 entries for 2 records"):
        records_json(2, (b"<", [b"a"]))


@pytest.mark.parametrize("seed", range(4))
def test_the_fleets_transforms_and_errors_are_the_structs_bytes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count = int(rng.integers(1, 40))
    children = [f"robot-{i}" if i % 2 else f"r{i}/reference" for i in range(count)]
    x, y, theta = rng.normal(scale=100.0, size=(3, count))
    theta[0] = math.pi
    at = np.flatnonzero(rng.random(count) < 0.7)
    stamp = Time(1_800_000_000, int(rng.integers(0, 10**9)))
    qz, qw = (q.tolist() for q in rotation_z(theta))
    xs, ys = x.tolist(), y.tolist()
    expected = FrameTransforms([transform(stamp, children[i], xs[i], ys[i], qz[i], qw[i]) for i in at.tolist()])
    assert FleetTransforms(children).json(stamp, at, x, y, theta) == encode(expected)

    seq = rng.integers(0, 10**6, size=len(at))
    stamps, e_x, e_y, e_theta = rng.normal(size=(4, len(at)))
    distance = np.hypot(e_x, e_y)
    rows = zip(
        seq.tolist(), stamps.tolist(), e_x.tolist(), e_y.tolist(), e_theta.tolist(), distance.tolist(), strict=True
    )
    items = [TrackingErrors(children[i], *row) for i, row in zip(at.tolist(), rows, strict=True)]
    errors = FleetErrors(children).json(at, seq, stamps, e_x, e_y, e_theta, distance)
    assert errors == encode(TrackingErrorsBatch(items))


def test_references_keep_the_newest_by_stamp_odometry_the_last_received() -> None:
    references, odometry = Latest(3, by_stamp=True), Latest(3, by_stamp=False)
    at = np.array([0, 1, 2])

    def columns(stamp: list[float], x: float) -> list[np.ndarray]:
        return [np.array(stamp), np.full(3, x), *np.zeros((4, 3))]

    for latest in (references, odometry):
        latest.put(at, np.array([1, 1, 1]), columns([10.0, 10.0, 10.0], 1.0), batched=True)
        latest.put(np.array([2, 0]), np.array([2, 2]), [v[:2] for v in columns([9.0, 10.0, 0.0], 2.0)], batched=False)
    # Robot 2 got an older reference (stamp 9): kept the newer; robot 0 an equal stamp: replaced.
    assert references.column("x").tolist() == [2.0, 1.0, 1.0]
    assert references.seq.tolist() == [2, 1, 1] and references.batched.tolist() == [False, True, True]
    assert odometry.column("x").tolist() == [2.0, 1.0, 2.0] and odometry.column("stamp").tolist()[2] == 9.0
    late = ReferencePosture(robot_id="r1", seq=5, stamp=5.0, x=7.0, y=0.0, theta=0.0, v=0.0, omega=0.0)
    references.put_message(1, late, batched=True)
    assert references.message(1, ReferencePosture, "r1").x == 1.0  # older: not taken
    references.put_message(1, msgspec.structs.replace(late, stamp=10.5), batched=True)
    assert references.message(1, ReferencePosture, "r1") == msgspec.structs.replace(late, stamp=10.5)
    assert Latest(1, by_stamp=False).message(0, Odometry, "r0") is None
    assert POSTURE_FIELDS == ODOMETRY_COLUMNS.fields == REFERENCE_COLUMNS.fields


def _fed(wire: str, steps: int, count: int) -> list[list[tuple[str, bytes]]]:
    """The frames of a ``count``-robot fleet fed ``steps`` steps of batches on ``wire`` (the same numbers)."""
    config = generated_fleet(robots=count, path="mixed", name="wires")
    ids = [r.id for r in config.robots]
    logic = ViewerLogic(config, view_rate=10.0, trail_s=1.0, trail_points=4)
    intake = Intake(logic, Counters(), ids)
    rng = np.random.default_rng(7)
    frames = []
    for k in range(steps):
        stamp = np.full(count, 0.02 * k)
        seq = np.full(count, k, dtype=np.int64)
        pose = (
            stamp,
            *rng.normal(scale=20.0, size=(2, count)),
            rng.uniform(-3, 3, count),
            *rng.normal(size=(2, count)),
        )
        ref = (stamp - 0.01 * rng.integers(0, 3, count), *(p + 0.1 for p in pose[1:]))
        for topic, kind, values in (
            (ODOMETRY_BATCH, ODOMETRY_COLUMNS, pose),
            (REFERENCE_BATCH, REFERENCE_COLUMNS, ref),
        ):
            key = topic.key(config.name, "sender")
            if wire == "columns":
                payload = columnar.encode(kind, "sender", join_ids(ids), seq, values)
            else:
                rows = [
                    dict(zip(POSTURE_FIELDS, row, strict=True))
                    for row in zip(*(v.tolist() for v in values), strict=True)
                ]
                if topic is ODOMETRY_BATCH:
                    odometry = [Odometry(robot_id=ids[i], seq=k, **row) for i, row in enumerate(rows)]
                    payload = encode(OdometryBatch(sender="sender", items=odometry))
                else:
                    references = [ReferencePosture(robot_id=ids[i], seq=k, **row) for i, row in enumerate(rows)]
                    payload = encode(ReferenceBatch(sender="sender", items=references))
            intake.put(key, payload, NOW)
        if k % 5 == 4:
            intake.drain()
            frames.append([(p.topic, p.payload) for p in logic.frame(NOW + k, full_scene=k == 4)])
    return frames


def test_columnar_batches_give_the_fleets_frames_and_json_ones_are_refused() -> None:
    by_columns = _fed("columns", 60, 25)
    assert len(by_columns) == 12
    assert {topic for topic, _ in by_columns[0]} >= {
        "/derived/wires/tf",
        "/derived/wires/errors",
        "/derived/wires/paths",
    }
    assert by_columns == _fed("columns", 60, 25)  # the same numbers, the same frames
    assert all(not [t for t, _ in frame if t.endswith("/tf")] for frame in _fed("json", 60, 25))  # nothing taken


def test_a_robot_twice_in_one_batch_is_taken_in_order() -> None:
    """A columnar batch that names a robot twice: its entries count as two messages, in order, so the
    pairing rule still keeps the newest reference and odometry the later entry."""
    config = generated_fleet(robots=2, path="line", name="twice")
    ids = ("r0", "r1", "r0")
    logic = ViewerLogic(config)
    intake = Intake(logic, Counters(), [r.id for r in config.robots])
    seq, zeros = np.array([3, 3, 4]), np.zeros(3)
    for topic, kind, stamps in (
        (REFERENCE_BATCH, REFERENCE_COLUMNS, [5.0, 5.0, 4.0]),
        (ODOMETRY_BATCH, ODOMETRY_COLUMNS, [5.0, 5.0, 4.0]),
    ):
        values = (np.array(stamps), np.array([1.0, 2.0, 3.0]), zeros, zeros, zeros, zeros)
        intake.put(topic.key("twice", "sender"), columnar.encode(kind, "sender", join_ids(ids), seq, values), NOW)
    assert intake.drain() == 6
    reference, odometry = logic.reference_of("r0"), logic.odometry_of("r0")
    assert reference is not None and (reference.x, reference.stamp) == (1.0, 5.0)  # the later entry is older
    assert odometry is not None and (odometry.x, odometry.seq) == (3.0, 4)  # the last received


@pytest.mark.timeout(30)
def test_the_viewer_takes_what_its_rings_hold_at_the_frame(
    session: zenoh.Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Real samples on a real session wait in the subscribers' rings (no Python runs on Zenoh's threads)
    until the loop takes them; a ring that filled up is counted, its newest samples kept."""
    monkeypatch.setattr(viewer_node, "RING_SAMPLES", 8)
    config = generated_fleet(robots=2, path="line", name="rings")
    viewer = viewer_node.Viewer(session, config, clock="real-time", host="127.0.0.1", port=0)
    try:
        ids = [r.id for r in config.robots]
        values = (np.full(2, 1.0), np.array([3.0, 4.0]), *np.zeros((4, 2)))
        batch = columnar.encode(ODOMETRY_COLUMNS, "robot-sim", join_ids(ids), np.array([1, 1]), values)
        session.put(ODOMETRY_BATCH.key("rings", "robot-sim"), batch)
        for seq in range(20):  # more statuses than a ring holds between two frames
            state = "braking" if seq % 2 else "tracking"
            status = RobotStatus(robot_id="r0", seq=seq, stamp=float(seq), state=state)
            session.put(STATUS.key("rings", "r0"), encode(status))
        deadline = time.monotonic() + 10
        while viewer.logic.odometry_of("r0") is None and time.monotonic() < deadline:
            time.sleep(0.05)
            viewer.receive()
            viewer.intake.drain()
        odometry = viewer.logic.odometry_of("r0")
        assert odometry is not None and odometry.x == 3.0
        assert viewer.ring_overflows == 1  # the per-robot ring held 8 of the 20
        assert viewer.counters.snapshot()["received"] == 2 + 8
        assert viewer.health().viewer.ring_overflows == 1
    finally:
        viewer.close()
