"""The columnar batch wire (schemas/columnar.py, services/runtime/columnar.py): its layout is CDR as an
independent reader (rosbags) reads it, every value comes back bit for bit, and every malformed payload is
refused with a reason."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from zentrack.schemas.columnar import (
    COLUMNAR_KINDS,
    COMMAND_COLUMNS,
    ODOMETRY_COLUMNS,
    REFERENCE_COLUMNS,
    ColumnarError,
    ColumnarKind,
    is_columnar,
    join_ids,
)
from zentrack.schemas.messages import AccelerationCommand, Odometry
from zentrack.services.logs.robot_major import RobotMajorStream
from zentrack.services.runtime.columnar import decode, decode_from, encode
from zentrack.services.runtime.fleet_step import COLUMNS, ROBOT, as_steps, joined, of_messages

KINDS = (ODOMETRY_COLUMNS, REFERENCE_COLUMNS, COMMAND_COLUMNS)


def typestore(kind: ColumnarKind):  # type: ignore[no-untyped-def]
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(kind.definition(), kind.name))
    return store


def sample(kind: ColumnarKind, n: int, seed: int = 0, sender: str = "robot-sim-1") -> tuple[bytes, tuple[str, ...]]:
    rng = np.random.default_rng(seed)
    ids = tuple(f"r{i}" for i in range(n))
    values = tuple(rng.uniform(-bound, bound, n) for bound in kind.bounds)
    return encode(kind, sender, join_ids(ids), rng.integers(0, 2**62, n), values), ids


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.name)
@pytest.mark.parametrize("n", [0, 1, 3, 1000])
@pytest.mark.parametrize("sender", ["a", "ab", "abc", "robot-sim-12"])  # every string padding
def test_rosbags_reads_what_we_write_and_writes_what_we_read(kind: ColumnarKind, n: int, sender: str) -> None:
    payload, ids = sample(kind, n, sender=sender)
    store = typestore(kind)
    message = store.deserialize_cdr(payload, kind.name)
    assert message.version == 1 and message.sender == sender
    assert message.robot_ids == ",".join(ids)
    ours = decode(kind, payload)
    assert (message.seq == ours.seq).all()
    for name, column in zip(kind.fields, ours.values, strict=True):
        assert getattr(message, name).tobytes() == column.tobytes()
    assert store.serialize_cdr(message, kind.name) == payload


def test_values_come_back_bit_for_bit() -> None:
    awkward = np.array([0.0, -0.0, 5e-324, 0.1, -3.25, np.nextafter(1.0, 2.0)])
    seq = np.array([0, 1, 2**53 + 1, 2**62, 7, 8])
    ids = tuple("abcdef")
    payload = encode(ODOMETRY_COLUMNS, "planner", join_ids(ids), seq, (awkward,) * 6)
    back = decode(ODOMETRY_COLUMNS, payload)
    assert back.robot_ids == ids and back.sender == "planner"
    assert back.seq.tolist() == seq.tolist()
    assert all(column.tobytes() == awkward.tobytes() for column in back.values[1:])


def test_a_step_as_messages_equals_the_per_robot_wire() -> None:
    payload, ids = sample(ODOMETRY_COLUMNS, 4)
    columns = decode(ODOMETRY_COLUMNS, payload)
    assert columns.via.tolist() == [COLUMNS] * 4
    items = columns.messages()
    assert all(isinstance(m, Odometry) for m in items)
    assert [m.robot_id for m in items] == list(ids)  # type: ignore[attr-defined]
    assert items[2].x == float(columns.column("x")[2])  # type: ignore[attr-defined]
    assert columns.first() == items[0]
    # The per-robot edge: the same messages gathered into a step are the same columns, bit for bit.
    again = of_messages(ODOMETRY_COLUMNS, items)
    assert again.robot_ids == columns.robot_ids and again.ids_key == columns.ids_key and again.sender == ""
    assert again.seq.tolist() == columns.seq.tolist() and again.via.tolist() == [ROBOT] * 4
    assert all(a.tobytes() == b.tobytes() for a, b in zip(again.values, columns.values, strict=True))
    commands = decode(COMMAND_COLUMNS, sample(COMMAND_COLUMNS, 2)[0]).messages()
    assert all(isinstance(c, AccelerationCommand) for c in commands)


def test_steps_join_in_order_and_messages_among_them_become_steps() -> None:
    batch = decode(ODOMETRY_COLUMNS, sample(ODOMETRY_COLUMNS, 3)[0])
    one = Odometry(robot_id="x", seq=5, stamp=1.0, x=0.0, y=0.0, theta=0.0, v=0.0, omega=0.0)
    steps = as_steps(ODOMETRY_COLUMNS, [one, one, batch, one])
    assert [len(s) for s in steps] == [2, 3, 1] and steps[1] is batch
    both = joined(steps)
    assert both.robot_ids == ("x", "x", "r0", "r1", "r2", "x")
    assert both.via.tolist() == [ROBOT, ROBOT, COLUMNS, COLUMNS, COLUMNS, ROBOT]
    assert both.seq.tolist()[:2] == [5, 5] and both.seq.tolist()[2:5] == batch.seq.tolist()


def test_a_json_batch_is_refused_with_a_reason_that_says_so() -> None:
    with pytest.raises(ColumnarError, match="JSON batches are read in old recordings only") as caught:
        decode(ODOMETRY_COLUMNS, b'{"sender": "robot-sim", "items": []}')
    assert caught.value.reason == "malformed"
    with pytest.raises(ColumnarError) as mismatch:
        decode_from(ODOMETRY_COLUMNS, "planner", sample(ODOMETRY_COLUMNS, 1)[0])
    assert mismatch.value.reason == "key_mismatch"


@pytest.mark.parametrize("kind", [ODOMETRY_COLUMNS, REFERENCE_COLUMNS, COMMAND_COLUMNS], ids=lambda k: k.name)
def test_every_item_carries_its_rows_values_field_by_field(kind: ColumnarKind) -> None:
    columns = decode(kind, sample(kind, 5)[0])
    for row, item in enumerate(columns.messages()):
        assert item.robot_id == columns.robot_ids[row] and item.seq == int(columns.seq[row])
        for name in kind.fields:
            assert getattr(item, name) == float(columns.column(name)[row]), name


def test_json_and_cdr_are_told_apart_by_the_first_byte() -> None:
    assert is_columnar(sample(COMMAND_COLUMNS, 1)[0])
    assert not is_columnar(b'{"sender": "x", "items": []}') and not is_columnar(b"")
    assert not is_columnar(bytes(range(8)))  # junk is not a columnar batch either


def test_every_topic_kind_has_a_columnar_kind() -> None:
    assert set(COLUMNAR_KINDS) == {"odom", "reference", "cmd"}


def reason(kind: ColumnarKind, payload: bytes) -> str:
    with pytest.raises(ColumnarError) as caught:
        decode(kind, payload)
    return caught.value.reason


def with_value(kind: ColumnarKind, field: str, value: float) -> bytes:
    ids = ("r0", "r1")
    values = tuple(np.array([0.5, value if f == field else 0.5]) for f in kind.fields)
    return encode(kind, "s", join_ids(ids), np.array([1, 2]), values)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.name)
def test_non_finite_and_out_of_range_values_are_refused(kind: ColumnarKind) -> None:
    for field, bound in zip(kind.fields, kind.bounds, strict=True):
        assert reason(kind, with_value(kind, field, float("nan"))) == "non_finite"
        assert reason(kind, with_value(kind, field, float("-inf"))) == "non_finite"
        assert reason(kind, with_value(kind, field, bound * 1.5)) == "out_of_range"
        decode(kind, with_value(kind, field, bound))  # the bound itself is allowed


def test_structure_errors_have_their_reasons() -> None:
    good, _ = sample(ODOMETRY_COLUMNS, 3)
    assert reason(ODOMETRY_COLUMNS, b"\x00\x00\x00\x00" + good[4:]) == "malformed"  # big-endian CDR
    assert reason(ODOMETRY_COLUMNS, good[:4] + struct.pack("<I", 2) + good[8:]) == "unsupported_version"
    assert reason(ODOMETRY_COLUMNS, good + b"\x00" * 8) == "malformed"  # trailing bytes
    assert reason(ODOMETRY_COLUMNS, good[:-1]) == "malformed"
    assert reason(COMMAND_COLUMNS, good) == "malformed"  # odometry on a command key: its counts do not fit
    negative = encode(COMMAND_COLUMNS, "s", b"a", np.array([-1]), (np.zeros(1),) * 3)
    assert reason(COMMAND_COLUMNS, negative) == "out_of_range"


@pytest.mark.parametrize(
    ("ids", "sender", "expected"),
    [
        (b"r0,,r2", "s", "bad_robot_id"),
        (b"r0,r/1", "s", "bad_robot_id"),
        (b"r0,@x", "s", "bad_robot_id"),
        ("r0,\u00e9".encode(), "s", "bad_robot_id"),
        (b"r0,r1", "a/b", "bad_sender"),
        (b"r0,r1", "x" * 65, "malformed"),
    ],
)
def test_bad_names_are_refused(ids: bytes, sender: str, expected: str) -> None:
    n = len(ids.split(b","))
    payload = encode(COMMAND_COLUMNS, sender, ids, np.arange(n), (np.zeros(n),) * 3)
    assert reason(COMMAND_COLUMNS, payload) == expected


def test_a_count_that_is_not_the_number_of_robots_is_refused() -> None:
    payload = encode(COMMAND_COLUMNS, "s", b"a,b,c", np.arange(2), (np.zeros(2),) * 3)
    assert reason(COMMAND_COLUMNS, payload) == "malformed"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 400), st.binary(max_size=8))
def test_any_corruption_is_refused_never_raised_otherwise(noise: bytes, cut: int, splice: bytes) -> None:
    good, _ = sample(REFERENCE_COLUMNS, 3)
    for payload in (noise, b"\x00\x01\x00\x00" + noise, good[:cut], good[:cut] + splice + good[cut + len(splice) :]):
        try:
            decode(REFERENCE_COLUMNS, payload)
        except ColumnarError as error:
            assert error.reason in {"malformed", "unsupported_version", "bad_sender", "bad_robot_id",
                                    "out_of_range", "non_finite"}  # fmt: skip


def test_the_protocol_page_states_the_definitions_and_its_example_bytes() -> None:
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    assert ODOMETRY_COLUMNS.definition() in page and COMMAND_COLUMNS.definition() in page
    dump = page.split("A two-robot command batch from `controller`")[1].split("```")[1]
    shown = bytes.fromhex("".join(line.split("   ")[0] for line in dump.strip().splitlines()))
    stamps = np.array([1797081561.34] * 2)
    values = (stamps, np.array([0.5, -0.25]), np.array([0.0, 2.0]))
    assert shown == encode(COMMAND_COLUMNS, "controller", b"r0,r1", np.array([217, 217]), values)


def robot_major(kind: ColumnarKind, payloads: list[bytes], block: int) -> RobotMajorStream:
    stream = RobotMajorStream(kind, len(payloads), block=block)
    for payload in payloads:
        stream.add(payload)
    return stream


@pytest.mark.parametrize("block", [1, 3, 512])  # full blocks, a part block at the end, one part block
def test_robot_major_arrays_equal_the_batches_decoded_one_by_one(block: int) -> None:
    payloads = [sample(ODOMETRY_COLUMNS, 5, seed=k)[0] for k in range(7)]
    stream = robot_major(ODOMETRY_COLUMNS, payloads, block)
    out = stream.robot_major()
    assert not stream.broken and stream.first is not None and stream.first.robot_ids == tuple(f"r{i}" for i in range(5))
    assert set(out) == {"seq", *ODOMETRY_COLUMNS.fields} and out["x"].shape == (5, 7)
    for i, payload in enumerate(payloads):
        one = decode(ODOMETRY_COLUMNS, payload)
        assert out["seq"][:, i].tolist() == one.seq.tolist()
        for name, column in zip(ODOMETRY_COLUMNS.fields, one.values, strict=True):
            assert out[name][:, i].tobytes() == column.tobytes()


def test_a_stream_breaks_where_one_batch_differs_so_that_the_batches_are_read_one_by_one() -> None:
    payloads = [sample(COMMAND_COLUMNS, 3, seed=k)[0] for k in range(3)]

    def command(sender: str = "robot-sim-1", ids: bytes = b"r0,r1,r2", seq: int = 1, a: float = 0.0) -> bytes:
        return encode(COMMAND_COLUMNS, sender, ids, np.full(3, seq), (np.zeros(3), np.full(3, a), np.zeros(3)))

    odd = [command(ids=b"r0,r1,rX"), command(sender="robot-sim-2"), sample(COMMAND_COLUMNS, 2)[0],
           command(a=float("nan")), command(seq=-1), command(a=1e3)]  # fmt: skip
    for payload in odd:
        stream = robot_major(COMMAND_COLUMNS, [*payloads, payload], block=2)
        stream.robot_major()
        assert stream.broken
    assert robot_major(COMMAND_COLUMNS, [payloads[0][:-1], *payloads], block=2).broken  # the first is refused
    assert robot_major(COMMAND_COLUMNS, [command(ids=b"r0,r0,r1")], block=2).broken  # a robot twice
    one_too_many = RobotMajorStream(COMMAND_COLUMNS, 2, block=2)
    for payload in payloads:
        one_too_many.add(payload)
    assert one_too_many.broken
