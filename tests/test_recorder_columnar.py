"""The recorder and the log tools on the columnar batch wire (schemas/columnar.py).

A columnar batch is recorded as received on a ``cdr`` channel of its key
with its ``ros2msg`` schema; malformed payloads, and JSON batches (the
retired wire), are counted and kept apart; the log tools read a recording
of it as they read one made with JSON batches (``as_json_batch_recording``
writes those with the mcap library), a key that carried both included.
"""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from log_helpers import (
    KINDS,
    SENDERS,
    Item,
    as_json_batch_recording,
    assert_valid_mcap,
    columnar_batch,
    json_batch,
    step_messages,
    traffic,
    wire_items,
)
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from zentrack.schemas.columnar import COLUMNAR_KINDS, ODOMETRY_COLUMNS, join_ids
from zentrack.schemas.fleet import FleetConfig, generated_fleet
from zentrack.services.logs.columns import read_columns, run_of, time_origin_of
from zentrack.services.logs.foxglove import FrameTransform, FrameTransforms, Quaternion, Time, Vector3
from zentrack.services.logs.json_rows import frame_transforms, tracking_errors_batch
from zentrack.services.logs.messages import TrackingErrors, TrackingErrorsBatch
from zentrack.services.logs.process_replay import process_replay
from zentrack.services.logs.reader import McapLog
from zentrack.services.logs.streams import read_streams, run_columns, time_origin
from zentrack.services.recorder.logic import FleetRecording
from zentrack.services.runtime import columnar

pytestmark = pytest.mark.timeout(60)


def _record(fleet: FleetConfig, clock: str, items: list[Item], *, derived_rate: float = 0.0) -> bytes:
    stream = io.BytesIO()
    recording = FleetRecording(stream, fleet, clock=clock, derived_rate=derived_rate)  # type: ignore[arg-type]
    for start in range(0, len(items), 7):  # several passes, as the service's loop takes them
        recording.write(items[start : start + 7])
    recording.finish()
    return stream.getvalue()


def _records(data: bytes, source: str) -> list[tuple[str, int, int, int, bytes]]:
    return [
        (c.topic, m.log_time, m.publish_time, m.sequence, m.data)
        for _, c, m in make_reader(io.BytesIO(data)).iter_messages(log_time_order=False)
        if c.metadata["source"] == source
    ]


def test_derived_json_rows_are_what_msgspec_writes() -> None:
    rng = np.random.default_rng(3)
    n = 40
    x, y, theta = rng.normal(size=(3, n)) * 100
    x[:4] = [-0.0, 5e-324, 1e16, 0.1]
    ids = [f"r{i}" for i in range(n)]
    at = 1_700_000_000_123_456_789
    structs = FrameTransforms([
        FrameTransform(Time.of(at), "world", rid, Vector3(float(a), float(b), 0.0),
                       Quaternion(0.0, 0.0, float(np.sin(0.5 * t)), float(np.cos(0.5 * t))))
        for rid, a, b, t in zip(ids, x, y, theta, strict=True)
    ])  # fmt: skip
    frames = [msgspec.json.encode(rid) for rid in ids]
    assert frame_transforms(at, frames, x, y, theta) == msgspec.json.encode(structs)
    assert frame_transforms(at, [], x[:0], y[:0], theta[:0]) == msgspec.json.encode(FrameTransforms([]))
    seq = rng.integers(0, 2**40, n)
    errors = TrackingErrorsBatch([
        TrackingErrors(rid, int(k), float(a), float(b), float(t), float(a), float(b))
        for rid, k, a, b, t in zip(ids, seq, x, y, theta, strict=True)
    ])  # fmt: skip
    assert tracking_errors_batch(frames, seq, x, y, theta, x, y) == msgspec.json.encode(errors)


@pytest.mark.parametrize("clock", ["lockstep", "real-time"])
@pytest.mark.parametrize("rate", [0.0, 10.0])
@pytest.mark.parametrize("mixed", [False, True], ids=["all-batched", "one-robot-on-its-keys"])
def test_columnar_batches_are_recorded_as_received_with_their_schema(clock: str, rate: float, mixed: bool) -> None:
    """The raw channels hold each batch's bytes as received, on a cdr channel with its ros2msg schema, stamped
    with its first entry's stamp and seq; something is derived from them (what is derived equals what the same
    steps on the robots' own keys derive: test_recorder's ``test_both_wires_derive_the_same_errors_and_transforms``)."""
    fleet = generated_fleet(robots=3, path="mixed", name="cols")
    wire = {r.id: not (mixed and r.id == "r2") for r in fleet.robots}
    cdr_items = traffic(fleet, clock, wire, steps=30)
    cdr_data = _record(fleet, clock, cdr_items, derived_rate=rate)
    derived = _records(cdr_data, "derived")
    assert sum(t.endswith("/errors") for t, *_ in derived) > 0
    raw = _records(cdr_data, "zenoh")
    assert [(t, r, p) for t, r, _, _, p in raw] == [(k, r, p) for r, k, p in cdr_items]
    for topic, _, publish, sequence, payload in raw:
        if "@batch" in topic:
            step = columnar.decode(COLUMNAR_KINDS[topic.split("/")[3]], payload)
            assert (publish, sequence) == (round(float(step.stamp[0]) * 1e9), int(step.seq[0]))
    summary = make_reader(io.BytesIO(cdr_data)).get_summary()
    assert summary is not None
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        if "@batch" in channel.topic:
            kind = COLUMNAR_KINDS[channel.metadata["kind"]]
            assert (channel.message_encoding, schema.encoding, schema.name) == ("cdr", "ros2msg", kind.name)
            assert schema.data.decode() == kind.definition()
        else:
            assert channel.message_encoding == "json"


def test_a_recorded_columnar_batch_decodes_with_its_schema_alone(tmp_path: Path) -> None:
    """What Foxglove and the mcap CLI do: decode each message with the ros2msg text of its channel's schema."""
    fleet = generated_fleet(robots=4, path="mixed", name="fox")
    items = traffic(fleet, "lockstep", dict.fromkeys((r.id for r in fleet.robots), True), steps=3)
    path = tmp_path / "fox.mcap"
    path.write_bytes(_record(fleet, "lockstep", items))
    assert_valid_mcap(path)
    decoded = 0
    with path.open("rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            if channel.message_encoding != "cdr":
                continue
            store = get_typestore(Stores.EMPTY)
            store.register(get_types_from_msg(schema.data.decode(), schema.name))
            body = store.deserialize_cdr(message.data, schema.name)
            assert body.sender == SENDERS[channel.metadata["kind"]]
            assert body.robot_ids == "r0,r1,r2,r3" and len(body.seq) == 4
            decoded += 1
    assert decoded == len(items)


def test_a_json_batch_is_refused_and_opens_no_channel() -> None:
    """The JSON batch wire is retired: a JSON batch on a batch key is counted as malformed and kept in @rejected,
    and the columnar batches on the same key are recorded."""
    fleet = generated_fleet(robots=2, path="line", name="old")
    messages = step_messages(fleet, 0, stamp=0.0)
    key = f"zentrack/old/@batch/odom/{SENDERS['odom']}"
    stream = io.BytesIO()
    recording = FleetRecording(stream, fleet, clock="lockstep", derived_rate=0.0)
    recording.write([(1, key, json_batch("odom", messages["odom"])), *wire_items("old", "odom", messages["odom"], 2,
                                                                               batched=True)])  # fmt: skip
    recording.finish()
    assert recording.counters.snapshot()["rejected"] == {"malformed": 1}
    assert recording.recorded_counts() == {"odom": 2}
    topics = {c.topic: c.message_encoding for _, c, _ in make_reader(io.BytesIO(stream.getvalue())).iter_messages()}
    assert topics[key] == "cdr" and "zentrack/old/@rejected" in topics


def test_an_old_recordings_key_with_both_encodings_reads_as_one_stream(tmp_path: Path) -> None:
    """A recording made when a sender restarted from JSON batches onto columnar ones (its key has a channel of
    each, the kinds' metadata spelled as older versions did): the log readers read every step once, in order."""
    fleet = generated_fleet(robots=2, path="line", name="swap")
    items: list[Item] = []
    for k in range(6):
        messages = step_messages(fleet, k, stamp=0.02 * k)
        for j, kind in enumerate(KINDS):
            items += wire_items("swap", kind, messages[kind], 1_000_000 * (3 * k + j), batched=True)
    path = tmp_path / "swap.mcap"
    old = {"odom": "odometry", "cmd": "command", "reference": "references"}
    path.write_bytes(as_json_batch_recording(_record(fleet, "lockstep", items), kind_spelling=old, before=9_000_000))
    assert_valid_mcap(path)
    with McapLog(path) as log:
        by_topic: dict[str, list[str]] = {}
        for channel in log.raw_channels():
            by_topic.setdefault(channel.topic, []).append(channel.message_encoding)
            assert log.count(channel) == 3
        assert {t: sorted(e) for t, e in by_topic.items()} == {
            f"zentrack/swap/@batch/{kind}/{SENDERS[kind]}": ["cdr", "json"] for kind in KINDS
        }
        streams = read_streams(log)
        by_columns = read_columns(log)
    assert [m.seq for _, m in streams["r1"].odometry] == list(range(6))
    assert [m.seq for _, m in streams["r0"].commands] == list(range(6))
    assert by_columns["r1"].odometry["seq"].tolist() == list(range(6))
    assert by_columns["r0"].references["x"].tolist() == [m.x for _, m in streams["r0"].references]


def _payload(kind: str, fleet: FleetConfig, **change: Any) -> bytes:
    """A columnar batch of step 0 of ``fleet``, with the values of ``change`` (field: robot 1's new value)."""
    messages = step_messages(fleet, 0, stamp=0.0)[kind]
    messages = [msgspec.structs.replace(m, **change) if i == 1 else m for i, m in enumerate(messages)]
    return columnar_batch(kind, messages)


def _bad_columnar(fleet: FleetConfig) -> list[tuple[str, bytes, str]]:
    """Malformed columnar payloads on a batch key, each with the reason it is counted under."""
    odom = "zentrack/bad/@batch/odom/robot-sim"
    good = _payload("odom", fleet)
    ids = join_ids([r.id for r in fleet.robots])
    zeros = np.zeros(3)
    wrong_version = bytearray(good)
    wrong_version[4] = 2
    return [
        (odom, good[:-5], "malformed"),
        (odom, good + b"\x00" * 8, "malformed"),
        (odom, b"\x00\x01", "malformed"),  # not the encapsulation
        (odom, b"\x00\x00\x00\x00" + good[4:], "malformed"),  # big-endian CDR is not ours
        (odom, b'{"sender": "robot-sim", "items": []}', "malformed"),  # a JSON batch: the retired wire
        (odom, bytes(wrong_version), "unsupported_version"),
        (odom, columnar.encode(ODOMETRY_COLUMNS, "robot sim", ids, np.arange(3), (zeros,) * 6), "bad_sender"),
        (odom, columnar.encode(ODOMETRY_COLUMNS, "robot-sim", b"r0,r 1,r2", np.arange(3), (zeros,) * 6),
         "bad_robot_id"),
        (odom, columnar.encode(ODOMETRY_COLUMNS, "robot-sim", b"r0,ghost,r2", np.arange(3), (zeros,) * 6),
         "unknown_robot"),
        (odom, columnar.encode(ODOMETRY_COLUMNS, "robot-sim-2", ids, np.arange(3), (zeros,) * 6), "key_mismatch"),
        (odom, _payload("odom", fleet, x=float("nan")), "non_finite"),
        (odom, _payload("odom", fleet, y=1e7), "out_of_range"),
        (odom, columnar.encode(ODOMETRY_COLUMNS, "robot-sim", ids, np.array([0, -1, 2]), (zeros,) * 6),
         "out_of_range"),
        ("zentrack/bad/@batch/cmd/controller", _payload("cmd", fleet, linear_accel=float("inf")), "non_finite"),
        ("zentrack/bad/@batch/reference/controller", _payload("cmd", fleet), "malformed"),  # 3 columns, not 6
    ]  # fmt: skip


def test_malformed_columnar_batches_are_counted_kept_apart_and_never_crash(tmp_path: Path) -> None:
    fleet = generated_fleet(robots=3, path="mixed", name="bad")
    bad = _bad_columnar(fleet)
    at = 1_700_000_000_000_000_000
    items: list[Item] = [(at + i, key, payload) for i, (key, payload, _) in enumerate(bad)]
    good = [wire_items("bad", kind, step_messages(fleet, 1, stamp=0.02)[kind], at + 100 + j, batched=True)[0]
            for j, kind in enumerate(KINDS)]  # fmt: skip
    stream = io.BytesIO()
    recording = FleetRecording(stream, fleet, clock="lockstep", derived_rate=0.0)
    recording.write([*items[:5], *good[:1], *items[5:], *good[1:]])
    recording.finish()
    assert recording.counters.snapshot()["rejected"] == Counter(reason for _, _, reason in bad)
    assert recording.recorded_counts() == {"odom": 3, "reference": 3, "cmd": 3}
    path = tmp_path / "bad.mcap"
    path.write_bytes(stream.getvalue())
    assert_valid_mcap(path)
    with McapLog(path) as log:
        rejected = [m for m in log.messages(["zentrack/bad/@rejected"])]
        assert [(r.message.data.count(b'"reason"'), r.message.log_time) for r in rejected] == [
            (1, t) for t, _, _ in items
        ]
        raw = {c.topic: c.message_encoding for c in log.raw_channels()}
        assert raw == {k: "cdr" for _, k, _ in good}  # garbage opened no channel, on no new key either
        assert [m.message.data for m in log.messages(list(raw))] == [p for _, _, p in good]


def test_the_log_tools_read_a_columnar_recording_as_one_made_with_json_batches(tmp_path: Path) -> None:
    """read_streams (what report and check read) and process replay give the same on a recording of columnar
    batches and on the same recording made with JSON batches, the kinds' metadata spelled as older versions did."""
    fleet = generated_fleet(robots=3, path="mixed", name="tools")
    wire = {"r0": True, "r1": True, "r2": False}
    results = []
    recorded = _record(fleet, "lockstep", traffic(fleet, "lockstep", wire, steps=20))
    old = as_json_batch_recording(recorded, kind_spelling={"odom": "odometry", "cmd": "command"})
    for name, data in (("json", old), ("columnar", recorded)):
        path = tmp_path / f"tools-{name}.mcap"
        path.write_bytes(data)
        with McapLog(path) as log:
            assert log.robots() == ["r0", "r1", "r2"]
            streams = read_streams(log)
        check = process_replay(streams, fleet, clock="lockstep")
        results.append(({rid: (s.odometry, s.references, s.commands) for rid, s in streams.items()},
                        {rid: (c.steps, c.unanswered) for rid, c in check.robots.items()}))  # fmt: skip
    assert results[0] == results[1]
    assert results[1][1]["r0"][0] > 0


@pytest.mark.parametrize("clock", ["lockstep", "real-time"])
@pytest.mark.parametrize("columns", [False, True], ids=["json", "columnar"])
def test_report_columns_rebuild_the_runs_the_message_streams_rebuild(tmp_path: Path, clock: str, columns: bool) -> None:
    """``log report`` reads columns (logs/columns.py); each robot's run equals the one rebuilt from its messages."""
    fleet = generated_fleet(robots=3, path="mixed", name="cols")
    path = tmp_path / "run.mcap"
    wire = {"r0": True, "r1": True, "r2": False}
    recorded = _record(fleet, clock, traffic(fleet, clock, wire, steps=25))
    path.write_bytes(recorded if columns else as_json_batch_recording(recorded))
    with McapLog(path) as log:
        streams, by_columns = read_streams(log), read_columns(log)
    assert sorted(by_columns) == sorted(streams) == ["r0", "r1", "r2"]
    origin = time_origin(streams, clock, epoch=None, dt=0.02)
    assert time_origin_of(by_columns, clock, epoch=None, dt=0.02) == origin
    for rid, robot in streams.items():
        expected = run_columns(robot, origin=origin, reference_timeout=0.5)
        got = run_of(by_columns[rid], origin=origin, reference_timeout=0.5)
        assert expected.keys() == got.keys() and len(got["t"]) > 0
        for name in expected:
            np.testing.assert_array_equal(got[name], expected[name], err_msg=name)


@pytest.mark.parametrize("clock", ["lockstep", "real-time"])
@pytest.mark.parametrize("batched", [False])  # a columnar batch's seq is an int64: only a robot's own key holds more
def test_a_seq_beyond_64_bits_is_recorded_and_nothing_is_derived_from_it(clock: str, batched: bool) -> None:
    """The protocol sets no upper bound on ``seq``; the pairing's columns are int64: such a step is recorded."""
    fleet = generated_fleet(robots=2, path="line", name="big")
    items: list[Item] = []
    for k, seq in enumerate((0, 2**70, 1)):
        messages = step_messages(fleet, k, stamp=0.02 * k if clock == "lockstep" else 1.7e9 + 0.02 * k)
        for j, kind in enumerate(KINDS):
            changed = [msgspec.structs.replace(m, seq=seq) for m in messages[kind]]  # type: ignore[type-var]
            items += wire_items("big", kind, changed, 1_000_000 * (3 * k + j), batched=batched)
    stream = io.BytesIO()
    recording = FleetRecording(stream, fleet, clock=clock, derived_rate=0.0)  # type: ignore[arg-type]
    recording.write(items)
    recording.finish()
    assert recording.recorded_counts() == {kind: 6 for kind in KINDS}
    errors = [m for _, c, m in make_reader(io.BytesIO(stream.getvalue())).iter_messages() if c.topic.endswith("errors")]
    assert len(errors) == (2 if batched else 4)  # steps 0 and 1: one message each batched, one per robot otherwise
