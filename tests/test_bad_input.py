"""Bad input at the unit level: payloads the inbox refuses, the rejection log's rate limit, the safe stop.

* ``Inbox.decode`` gives every kind of bad payload its reason (``classify_rejection``) and counts it
  once, and never raises, whatever the bytes (hypothesis); ``BatchInbox.decode`` refuses a batch
  whole with the reason of its bad item, its sender's, or its JSON's, and never raises either.
* ``Counters.reject`` counts every rejection but logs a burst of one reason in a line or two.
* ``braking_command`` never leaves the acceleration box, never reverses a velocity, and brings the
  robot model to rest exactly (hypothesis).
* The services' loops refuse valid messages that would lock a robot out: the robot-sim a command
  for a step it has not taken, the controller an older or future-stamped reference, and take a
  newer reference whatever its seq (a planner restarted with another epoch).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from zentrack.schemas.columnar import COLUMNAR_KINDS, ENCAPSULATION, join_ids
from zentrack.schemas.config import RobotLimits
from zentrack.schemas.fleet import generated_fleet
from zentrack.schemas.health import ControllerRobot
from zentrack.schemas.messages import (
    MAX_BATCH_ITEMS,
    AccelerationCommand,
    CommandBatch,
    Odometry,
    OdometryBatch,
    ReferencePosture,
)
from zentrack.schemas.topics import (
    BATCH_TOPICS,
    COMMAND,
    MISSION_STATE,
    ODOMETRY,
    REFERENCE,
    STATUS,
    TOPICS,
    BatchTopic,
    Topic,
)
from zentrack.services.controller.logic import ControllerLogic
from zentrack.services.core.braking import braking_command
from zentrack.services.core.robot_model import RobotState, robot_step
from zentrack.services.robot_sim.node import RobotSim
from zentrack.services.runtime import columnar
from zentrack.services.runtime import counters as counters_module
from zentrack.services.runtime.counters import Counters, classify_rejection
from zentrack.services.runtime.inbox import BatchInbox, Inbox, steps_of

pytestmark = pytest.mark.timeout(60)

FLEET = "bad"
ROBOTS = {"r0", "r1"}

ODOM = {"robot_id": "r0", "seq": 7, "stamp": 1.7e9, "x": 1.0, "y": 2.0, "theta": 0.5, "v": 0.3, "omega": 0.1}
CMD = {"robot_id": "r0", "seq": 7, "stamp": 1.7e9, "linear_accel": 0.1, "angular_accel": -0.2}
STATUS_MESSAGE = {"robot_id": "r0", "seq": 7, "stamp": 1.7e9, "state": "tracking", "reason": ""}
MISSION_STATE_MESSAGE = {"robot_id": "r0", "seq": 7, "stamp": 1.7e9, "mission": "m1", "kind": "goto",
                         "state": "active", "progress": 0.5, "distance_to_go_m": 3.0, "given_step": 7,
                         "start_step": 7, "spec": None}  # fmt: skip
VALID = {ODOMETRY.kind: ODOM, REFERENCE.kind: ODOM, COMMAND.kind: CMD, STATUS.kind: STATUS_MESSAGE,
         MISSION_STATE.kind: MISSION_STATE_MESSAGE}  # fmt: skip
NUMBER = {ODOMETRY.kind: "x", REFERENCE.kind: "y", COMMAND.kind: "linear_accel", STATUS.kind: "stamp",
          MISSION_STATE.kind: "progress"}  # fmt: skip


def key(topic: Topic, robot_id: str = "r0") -> str:
    return topic.key(FLEET, robot_id)


def dumps(document: object) -> bytes:
    return json.dumps(document, allow_nan=True).encode()


def with_field(topic: Topic, name: str, value: object) -> bytes:
    return dumps({**VALID[topic.kind], name: value})


def decode(topic: Topic, payload: bytes, robot_key: str = "r0") -> tuple[Any, Counters]:
    counters = Counters()
    message = Inbox(topic, counters, accept=ROBOTS).decode(key(topic, robot_key), payload)
    return message, counters


# (case, payload builder, reason): one row per kind of bad payload, checked on every topic.
BAD_PAYLOADS: list[tuple[str, Any, str]] = [
    ("empty", lambda t: b"", "not_json"),
    ("binary junk", lambda t: bytes(range(256)) * 3, "not_json"),
    ("text", lambda t: b"hello, robot", "not_json"),
    ("truncated", lambda t: dumps(VALID[t.kind])[:-7], "not_json"),
    ("trailing garbage", lambda t: dumps(VALID[t.kind]) + b"}}", "not_json"),
    ("NaN literal", lambda t: with_field(t, NUMBER[t.kind], math.nan), "not_json"),
    ("Infinity literal", lambda t: with_field(t, NUMBER[t.kind], math.inf), "not_json"),
    ("invalid UTF-8", lambda t: dumps(VALID[t.kind]).replace(b'"r0"', b'"r\xff"'), "not_json"),
    ("NaN as a string", lambda t: with_field(t, NUMBER[t.kind], "NaN"), "wrong_schema"),
    ("1e400", lambda t: dumps(VALID[t.kind]).replace(b"1700000000.0", b"1e400"), "non_finite"),
    ("-1e400", lambda t: dumps(VALID[t.kind]).replace(b"1700000000.0", b"-1e400"), "non_finite"),
    ("stamp beyond 1e12", lambda t: with_field(t, "stamp", 1e13), "out_of_range"),
    ("negative seq", lambda t: with_field(t, "seq", -1), "out_of_range"),
    ("seq a float", lambda t: with_field(t, "seq", 1.5), "wrong_schema"),
    ("seq a string", lambda t: with_field(t, "seq", "7"), "wrong_schema"),
    ("seq a bool", lambda t: with_field(t, "seq", True), "wrong_schema"),
    ("number is null", lambda t: with_field(t, NUMBER[t.kind], None), "wrong_schema"),
    ("missing field", lambda t: dumps({k: v for k, v in VALID[t.kind].items() if k != "seq"}), "wrong_schema"),
    ("missing robot_id", lambda t: dumps({k: v for k, v in VALID[t.kind].items() if k != "robot_id"}), "wrong_schema"),
    ("an array", lambda t: dumps([VALID[t.kind]]), "wrong_schema"),
    ("a number", lambda t: b"42", "wrong_schema"),
    ("null", lambda t: b"null", "wrong_schema"),
    ("robot_id with a space", lambda t: with_field(t, "robot_id", "r 0"), "bad_robot_id"),
    ("robot_id empty", lambda t: with_field(t, "robot_id", ""), "bad_robot_id"),
    ("robot_id too long", lambda t: with_field(t, "robot_id", "r" * 65), "bad_robot_id"),
    ("robot_id a number", lambda t: with_field(t, "robot_id", 0), "bad_robot_id"),
    ("another robot's message", lambda t: with_field(t, "robot_id", "r1"), "key_mismatch"),
]


@pytest.mark.parametrize("topic", TOPICS, ids=[t.kind for t in TOPICS])
@pytest.mark.parametrize(("case", "build", "reason"), BAD_PAYLOADS, ids=[c for c, _, _ in BAD_PAYLOADS])
def test_bad_payload_is_refused_with_its_reason(topic: Topic, case: str, build: Any, reason: str) -> None:
    message, counters = decode(topic, build(topic))
    assert message is None, case
    assert counters.snapshot()["rejected"] == {reason: 1}, case


# -- batches: a JSON batch (the retired wire) is refused whole; columnar ones are below -------------


def batch_decode(topic: BatchTopic, payload: bytes, sender: str = "robot-sim") -> tuple[Any, Counters]:
    counters = Counters()
    inbox = BatchInbox(topic, Inbox(topic.item, counters, accept=ROBOTS), fleet_robots=ROBOTS | {"r2"})
    return inbox.decode(topic.key(FLEET, sender), payload), counters


@pytest.mark.parametrize("topic", BATCH_TOPICS, ids=[t.kind for t in BATCH_TOPICS])
@pytest.mark.parametrize(
    ("case", "payload"),
    [
        ("a valid JSON batch", b'{"sender": "robot-sim", "items": [' + dumps({**ODOM, "robot_id": "r1"}) + b"]}"),
        ("an empty one", b'{"sender": "robot-sim", "items": []}'),
        ("not JSON", b"{sender: robot-sim"),
        ("binary junk", bytes(range(256))),
    ],
)
def test_a_json_batch_or_junk_is_refused_whole_as_malformed(topic: BatchTopic, case: str, payload: bytes) -> None:
    """Zentrack's services send columnar batches only: JSON on a batch key is refused with a clear reason."""
    batch, counters = batch_decode(topic, payload)
    assert batch is None, case
    assert counters.snapshot()["rejected"] == {"malformed": 1}, case


@pytest.mark.parametrize("topic", TOPICS, ids=[t.kind for t in TOPICS])
def test_out_of_range_values_are_refused(topic: Topic) -> None:
    out_of_range = {
        ODOMETRY.kind: [("x", 1e7), ("y", -2e6), ("v", 101.0), ("omega", -1e3), ("theta", 100.0)],
        REFERENCE.kind: [("x", 1e300), ("v", 1e9)],
        COMMAND.kind: [("linear_accel", 1e3), ("angular_accel", -101.0)],
        STATUS.kind: [("stamp", -1e15)],
        MISSION_STATE.kind: [("progress", 1.5), ("distance_to_go_m", -1.0), ("stamp", 1e13)],
    }[topic.kind]
    for name, value in out_of_range:
        message, counters = decode(topic, with_field(topic, name, value))
        assert message is None and counters.snapshot()["rejected"] == {"out_of_range": 1}, (name, value)


def test_status_with_an_unknown_state_is_wrong_schema() -> None:
    message, counters = decode(STATUS, with_field(STATUS, "state", "flying"))
    assert message is None and counters.snapshot()["rejected"] == {"wrong_schema": 1}


@pytest.mark.parametrize("topic", TOPICS, ids=[t.kind for t in TOPICS])
def test_valid_message_of_an_unknown_robot_or_on_another_kind_of_key(topic: Topic) -> None:
    ghost = dumps({**VALID[topic.kind], "robot_id": "ghost"})
    message, counters = decode(topic, ghost, robot_key="ghost")
    assert message is None and counters.snapshot()["rejected"] == {"unknown_robot": 1}
    counters = Counters()
    other = COMMAND if topic is not COMMAND else ODOMETRY
    assert Inbox(topic, counters).decode(key(other), dumps(VALID[other.kind])) is None
    assert counters.snapshot()["rejected"] == {"bad_key": 1}
    counters = Counters()
    assert Inbox(topic, counters).decode(f"zentrack/{FLEET}/@alive/r0/{topic.kind}", dumps(VALID[topic.kind])) is None
    assert counters.snapshot()["rejected"] == {"bad_key": 1}


@pytest.mark.parametrize("topic", TOPICS, ids=[t.kind for t in TOPICS])
def test_valid_message_is_accepted_and_not_counted(topic: Topic) -> None:
    message, counters = decode(topic, dumps(VALID[topic.kind]))
    assert message is not None and message.robot_id == "r0"
    assert counters.snapshot()["rejected"] == {}
    extra = dumps({**VALID[topic.kind], "added_in_a_later_version": [1, 2]})
    assert decode(topic, extra)[0] == message  # unknown fields are ignored


def test_classify_rejection_tells_a_decode_error_from_a_validation_error() -> None:
    # ValidationError is a subclass of DecodeError: every reason used to come out as not_json.
    assert issubclass(msgspec.ValidationError, msgspec.DecodeError)
    assert classify_rejection(b"{", msgspec.DecodeError("JSON is malformed")) == "not_json"


# msgspec's own error texts, as decoding the messages raises them: the reason follows the field
# the error is at (the path) and the kind of error (type, bound, pattern, missing field, overflow).
VALIDATION_ERRORS = [
    ("Expected `int`, got `str` - at `$.seq`", "wrong_schema"),
    ("Expected `float`, got `null` - at `$.items[2].theta`", "wrong_schema"),
    ("Expected `object`, got `array`", "wrong_schema"),
    ("Object missing required field `robot_id`", "wrong_schema"),
    ("Object missing required field `robot_id` - at `$.items[3]`", "wrong_schema"),
    ("Object missing required field `sender`", "wrong_schema"),
    ("Expected `str` matching regex '^(tracking|braking|stopped|waiting)$(?!\\n)' - at `$.state`", "wrong_schema"),
    ("Expected `float` <= 1000000.0 - at `$.x`", "out_of_range"),
    ("Expected `float` >= -100.0 - at `$.items[0].angular_accel`", "out_of_range"),
    ("Expected `int` >= 0 - at `$.seq`", "out_of_range"),
    ("Expected `array` of length <= 100000 - at `$.items`", "out_of_range"),
    ("Number out of range - at `$.stamp`", "non_finite"),
    ("Number out of range - at `$.items[5].x`", "non_finite"),
    ("Expected `str` matching regex '^[A-Za-z0-9_-]{1,64}$(?!\\n)' - at `$.robot_id`", "bad_robot_id"),
    ("Expected `str`, got `int` - at `$.items[3].robot_id`", "bad_robot_id"),
    ("Expected `str` matching regex '^[A-Za-z0-9_-]{1,64}$(?!\\n)' - at `$.sender`", "bad_sender"),
]


@pytest.mark.parametrize(("text", "reason"), VALIDATION_ERRORS, ids=[t for t, _ in VALIDATION_ERRORS])
def test_classify_rejection_by_the_field_and_kind_of_error(text: str, reason: str) -> None:
    assert classify_rejection(b"", msgspec.ValidationError(text)) == reason


def _batch_of(topic: BatchTopic, item: dict[str, Any], count: int = 3) -> bytes:
    return dumps({"sender": "robot-sim", "items": [{**VALID[topic.kind], "robot_id": "r1"}] * (count - 1) + [item]})


BATCH_DECODES: list[tuple[str, bytes, str]] = [
    ("item's robot_id", _batch_of(BATCH_TOPICS[0], {**ODOM, "robot_id": "a/b"}), "bad_robot_id"),
    ("item's x beyond the float range", _batch_of(BATCH_TOPICS[0], ODOM).replace(b"1.0,", b"1e400,"), "non_finite"),
    ("item's accel", _batch_of(BATCH_TOPICS[2], {**CMD, "angular_accel": -101.0}), "out_of_range"),
    ("item missing robot_id", _batch_of(BATCH_TOPICS[1], {k: v for k, v in ODOM.items() if k != "robot_id"}),
     "wrong_schema"),
    ("too many items", _batch_of(BATCH_TOPICS[2], CMD, MAX_BATCH_ITEMS + 1), "out_of_range"),
    ("sender", b'{"sender": "@batch", "items": []}', "bad_sender"),
]  # fmt: skip


@pytest.mark.parametrize(("case", "payload", "reason"), BATCH_DECODES, ids=[c for c, _, _ in BATCH_DECODES])
def test_classify_rejection_of_a_real_batch_error(case: str, payload: bytes, reason: str) -> None:
    """The errors a batch's decoding raises, at the paths of its items, get the item's reason."""
    with pytest.raises(msgspec.ValidationError) as caught:
        msgspec.json.decode(payload, type=OdometryBatch if b"angular_accel" not in payload else CommandBatch)
    assert classify_rejection(payload, caught.value) == reason, str(caught.value)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=10), children, max_size=4),
    max_leaves=12,
)


def _refused_or_valid(topic: Topic, payload: bytes, robot_key: str = "r0") -> None:
    """Never an exception: a message of the key's robot, or None and exactly one rejection counted."""
    message, counters = decode(topic, payload, robot_key)
    rejected = sum(counters.snapshot()["rejected"].values())
    if message is None:
        assert rejected == 1
    else:
        assert rejected == 0 and message.robot_id == robot_key


@settings(max_examples=150, deadline=None)
@given(topic=st.sampled_from(TOPICS), payload=st.binary(max_size=300))
def test_any_bytes_never_raise(topic: Topic, payload: bytes) -> None:
    _refused_or_valid(topic, payload)


@settings(max_examples=150, deadline=None)
@given(topic=st.sampled_from(TOPICS), document=JSON_VALUES)
def test_any_json_document_never_raises(topic: Topic, document: object) -> None:
    _refused_or_valid(topic, dumps(document))


@settings(max_examples=150, deadline=None)
@given(
    topic=st.sampled_from(TOPICS),
    changes=st.dictionaries(
        st.sampled_from(["robot_id", "seq", "stamp", "x", "y", "theta", "v", "omega", "linear_accel", "state"]),
        JSON_VALUES | st.integers(min_value=-(2**70), max_value=2**70) | st.floats(),
        min_size=1,
        max_size=3,
    ),
    robot_key=st.sampled_from(["r0", "r1", "ghost"]),
)
def test_any_field_values_never_raise(topic: Topic, changes: dict[str, object], robot_key: str) -> None:
    _refused_or_valid(topic, dumps({**VALID[topic.kind], "robot_id": robot_key, **changes}), robot_key)


# -- the rejection log ---------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeClock]:
    fake = FakeClock()
    monkeypatch.setattr(counters_module, "time", fake)  # Counters reads time.monotonic()
    yield fake


def test_burst_of_rejections_is_counted_but_logged_once(caplog: pytest.LogCaptureFixture, clock: FakeClock) -> None:
    counters = Counters()
    with caplog.at_level(logging.WARNING, logger="zentrack"):
        for i in range(1000):
            counters.reject("not_json", f"payload {i}")
            clock.now += 0.001  # a burst of 1000 in one second
    records = [r for r in caplog.records if r.name == "zentrack"]
    assert len(records) <= 2, [r.getMessage() for r in records]
    assert "not_json" in records[0].getMessage()
    assert counters.snapshot()["rejected"] == {"not_json": 1000}


def test_rate_limit_is_per_reason_and_reports_what_it_held_back(
    caplog: pytest.LogCaptureFixture, clock: FakeClock
) -> None:
    counters = Counters()
    with caplog.at_level(logging.WARNING, logger="zentrack"):
        for _ in range(500):
            counters.reject("not_json", "junk")
            counters.reject("key_mismatch", "someone else's")
        assert len(caplog.records) == 2  # the first of each reason
        clock.now += 5.0  # log_every later: one line that says how many were held back
        counters.reject("not_json", "junk")
    assert len(caplog.records) == 3
    assert "(and 499 more since the last report)" in caplog.records[-1].getMessage()
    assert counters.snapshot()["rejected"] == {"not_json": 501, "key_mismatch": 500}


# -- the safe stop -------------------------------------------------------------------

bounds = st.floats(min_value=1e-3, max_value=100.0)
periods = st.floats(min_value=1e-4, max_value=1.0)
velocities = st.floats(min_value=-100.0, max_value=100.0) | st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-300])


def _velocity_step(v: float, omega: float, a: float, beta: float, a_max: float, beta_max: float, dt: float) -> Any:
    """One period of the robot model under (a, β): its new (v, ω)."""
    one = np.zeros(1)
    state = RobotState(one, one, one, np.array([v]), np.array([omega]))
    after = robot_step(state, np.array([a]), np.array([beta]), RobotLimits(a_max=a_max, beta_max=beta_max), dt)
    return float(after.v[0]), float(after.omega[0])


@settings(max_examples=250, deadline=None)
@given(v=velocities, omega=velocities, a_max=bounds, beta_max=bounds, dt=periods)
def test_braking_stays_in_the_box_and_never_reverses(
    v: float, omega: float, a_max: float, beta_max: float, dt: float
) -> None:
    a, beta = braking_command(np.array([v]), np.array([omega]), a_max=a_max, beta_max=beta_max, dt=dt)
    a, beta = float(a[0]), float(beta[0])
    assert abs(a) <= a_max and abs(beta) <= beta_max
    assert a * v <= 0.0 and beta * omega <= 0.0  # always against the motion
    v1, omega1 = _velocity_step(v, omega, a, beta, a_max, beta_max, dt)
    assert v1 * v >= 0.0 and abs(v1) <= abs(v), (v, v1)  # never past zero, never faster
    assert omega1 * omega >= 0.0 and abs(omega1) <= abs(omega), (omega, omega1)


@pytest.mark.system
@settings(max_examples=1000, deadline=None)
@given(
    periods_v=st.floats(min_value=0.0, max_value=300.0),
    periods_omega=st.floats(min_value=0.0, max_value=300.0),
    sign_v=st.sampled_from([-1.0, 1.0]),
    sign_omega=st.sampled_from([-1.0, 1.0]),
    a_max=bounds,
    beta_max=bounds,
    dt=periods,
)
def test_braking_reaches_rest_exactly_in_the_stopping_time(
    periods_v: float, periods_omega: float, sign_v: float, sign_omega: float, a_max: float, beta_max: float, dt: float
) -> None:
    """Repeated braking, as the watchdog does it, never changes a velocity's sign, is at rest to
    rounding (1e-12 of the scale) within ceil(max(|v|/a_max, |ω|/β_max) / dt) + 2 periods, and at
    v = ω = 0 exactly soon after (each period after the last full one divides what rounding left by
    about 2^52; the robot reports 'stopped' on exact zeros)."""
    v = np.array([sign_v * periods_v * a_max * dt])
    omega = np.array([sign_omega * periods_omega * beta_max * dt])
    v0, omega0 = float(v[0]), float(omega[0])
    at_rest = math.ceil(max(periods_v, periods_omega)) + 2
    for k in range(at_rest + 25):
        if k == at_rest:
            assert abs(v[0]) <= 1e-12 * (abs(v0) + a_max * dt), (v0, v[0])
            assert abs(omega[0]) <= 1e-12 * (abs(omega0) + beta_max * dt), (omega0, omega[0])
        if v[0] == 0.0 and omega[0] == 0.0:
            break
        a, beta = braking_command(v, omega, a_max=a_max, beta_max=beta_max, dt=dt)
        assert abs(a[0]) <= a_max and abs(beta[0]) <= beta_max
        v, omega = v + a * dt, omega + beta * dt  # eq. 9, as robot_step computes it
        assert v[0] * v0 >= 0.0 and omega[0] * omega0 >= 0.0
    assert v[0] == 0.0 and omega[0] == 0.0, (v0, omega0, v[0], omega[0])


def test_braking_a_fleet_of_random_velocities_reaches_rest_exactly() -> None:
    rng = np.random.default_rng(7)
    for dt in (0.02, 0.03, 0.01, 0.05, 0.1, 0.007):
        v, omega = rng.uniform(-3.0, 3.0, 5_000), rng.uniform(-3.0, 3.0, 5_000)
        sign_v, sign_omega = np.sign(v), np.sign(omega)
        for _ in range(int(3.0 / (0.5 * dt)) + 2):
            a, beta = braking_command(v, omega, a_max=0.5, beta_max=1.2, dt=dt)
            v, omega = v + a * dt, omega + beta * dt
            assert np.all(v * sign_v >= 0.0) and np.all(omega * sign_omega >= 0.0), dt
        assert np.all(v == 0.0) and np.all(omega == 0.0), dt


# -- messages the services' loops refuse ------------------------------------------------


def test_robot_sim_refuses_a_command_for_a_step_not_taken(session: zenoh.Session) -> None:
    """A command with a seq ahead of the robot's step answers no odometry; taken, it made every real
    command after it 'out of order', so the robot braked and stayed stopped for good."""
    fleet = generated_fleet(robots=2, path="line", name=FLEET)
    sim = RobotSim(session, fleet, clock="real-time")
    try:
        sim.logic.k = 100

        def command(seq: int, a: float) -> None:
            message = AccelerationCommand(robot_id="r0", seq=seq, stamp=1.7e9, linear_accel=a, angular_accel=0.0)
            sim.inbox.queue.put((COMMAND, message))
            sim.take_commands(timeout=0)

        command(99, 0.1)
        assert sim.logic.command_of("r0").seq == 99
        command(10**15, 0.3)  # corrupted or forged: ahead of step 100
        assert sim.logic.command_of("r0").seq == 99 and sim.logic.command_of("r0").linear_accel == 0.1
        command(100, 0.2)  # the real next command still counts
        assert sim.logic.command_of("r0").seq == 100 and sim.logic.command_of("r0").linear_accel == 0.2
        command(98, 0.0)  # an old one does not
        assert sim.logic.command_of("r0").seq == 100
        assert sim.counters.snapshot()["rejected"] == {"out_of_order": 2}
    finally:
        sim.close()


def test_controller_orders_references_by_stamp() -> None:
    """Real time: the newest reference is the latest stamped one. An older one is refused and counted
    (it used to be dropped silently), one stamped in the future is refused, and one with a lower seq
    but a newer stamp (a planner restarted with another epoch) or a huge seq is taken. The logic
    runs with no session, given the clocks."""
    fleet = generated_fleet(robots=2, path="line", name=FLEET)
    controller = ControllerLogic(fleet, clock="real-time")
    now = time.time()

    def reference(seq: int, stamp: float) -> ReferencePosture | None:
        message = ReferencePosture(robot_id="r0", seq=seq, stamp=stamp, x=0.0, y=0.0, theta=0.0, v=1.0, omega=0.0)
        controller.receive(steps_of([(REFERENCE, message)]), wall=now, now=time.monotonic())
        return controller.reference_of("r0")

    assert reference(500, now) is not None
    assert reference(499, now - 0.02).seq == 500  # type: ignore[union-attr]
    assert reference(10**15, now + 0.02).seq == 10**15  # type: ignore[union-attr]
    assert reference(3, now + 0.04).seq == 3  # type: ignore[union-attr]
    assert reference(4, now + 3600.0).seq == 3  # type: ignore[union-attr]
    assert controller.counters.snapshot()["rejected"] == {"out_of_order": 1, "out_of_range": 1}


def test_controller_refuses_stale_and_out_of_order_odometry_and_answers_a_duplicate_alike() -> None:
    """Odometry stamped more than odometry_timeout ago is refused ('stale'), one older than the step
    answered is refused ('out_of_order'), and the same step again is answered with the same command,
    not recomputed (the shunting state advances once per step)."""
    fleet = generated_fleet(robots=2, path="line", name=FLEET)
    controller = ControllerLogic(fleet, clock="real-time")
    now = time.time()
    clocks = {"wall": now, "now": 100.0}

    def odometry(seq: int, stamp: float) -> tuple[Topic, Odometry]:
        return ODOMETRY, Odometry(robot_id="r0", seq=seq, stamp=stamp, x=0.0, y=1.0, theta=0.0, v=1.0, omega=0.0)

    reference = ReferencePosture(robot_id="r0", seq=1, stamp=now, x=0.0, y=0.0, theta=0.0, v=1.0, omega=0.0)
    assert len(controller.receive(steps_of([(REFERENCE, reference), odometry(10, now)]), **clocks)) == 0
    answers = controller.compute(now=100.0)
    assert [c.seq for c in answers.commands] == [10] and not answers.braking.any()
    answer = controller.last_command_of("r0")
    assert answer is not None and answers.commands[0].linear_accel == answer.linear_accel
    resent = controller.receive(steps_of([odometry(10, now)]), **clocks)  # the same step again
    assert [(c.seq, c.linear_accel, c.angular_accel) for c in resent.commands] == [
        (10, answer.linear_accel, answer.angular_accel)
    ]
    assert len(controller.compute(now=100.0)) == 0  # answered already: not recomputed
    assert controller.last_command_of("r0") == answer and controller.pending_of("r0") is None
    controller.receive(steps_of([odometry(9, now - 0.02)]), **clocks)
    controller.receive(steps_of([odometry(11, now - 2.0)]), **clocks)
    assert controller.pending_of("r0") is None
    assert controller.counters.snapshot()["rejected"] == {"out_of_order": 1, "stale": 1}


def test_controller_brakes_on_a_stale_reference_and_forgets_a_robot_that_left() -> None:
    """Real time, with the clocks given: a reference more than reference_timeout older than the
    odometry gives the braking command (eq. 6); without odometry for odometry_timeout the robot
    leaves, and it starts afresh when it comes back."""
    fleet = generated_fleet(robots=1, path="line", name=FLEET)
    controller = ControllerLogic(fleet, clock="real-time")
    wall = time.time()
    reference = ReferencePosture(robot_id="r0", seq=1, stamp=wall, x=0.0, y=0.0, theta=0.0, v=1.0, omega=0.0)
    controller.receive(steps_of([(REFERENCE, reference)]), wall=wall, now=0.0)
    timeout = fleet.services.reference_timeout
    for seq, age, braking in ((1, 0.0, False), (2, timeout + 0.01, True), (3, 0.0, False)):
        message = Odometry(robot_id="r0", seq=seq, stamp=wall + age, x=0.0, y=0.0, theta=0.0, v=0.8, omega=0.1)
        controller.receive(steps_of([(ODOMETRY, message)]), wall=wall + age, now=age)
        answers = controller.compute(now=age)
        assert [c.seq for c in answers.commands] == [seq] and answers.braking.tolist() == [braking]
        if braking:
            a, beta = braking_command(
                np.array([0.8]), np.array([0.1]), a_max=fleet.controller.a_max,
                beta_max=fleet.controller.beta_max, dt=fleet.controller.dt,
            )  # fmt: skip
            assert (answers.commands[0].linear_accel, answers.commands[0].angular_accel) == (a[0], beta[0])
        if seq == 2:  # fresh again for the next step
            fresh = msgspec.structs.replace(reference, seq=2, stamp=wall + 2 * timeout)
            controller.receive(steps_of([(REFERENCE, fresh)]), wall=wall + age, now=age)
            wall += 2 * timeout
    assert controller.expire(now=0.1) == []
    assert controller.expire(now=fleet.services.odometry_timeout + 0.1) == ["r0"]
    assert controller.last_command_of("r0") is None and controller.robot_states()["r0"] == ControllerRobot(
        active=False, state="idle", last_seq=-1, commands=3
    )


@settings(max_examples=200, deadline=None)
@given(topic=st.sampled_from(BATCH_TOPICS), payload=st.binary(max_size=300) | JSON_VALUES.map(lambda d: dumps(d)))
def test_any_batch_payload_never_raises(topic: BatchTopic, payload: bytes) -> None:
    batch, counters = batch_decode(topic, payload)
    assert (batch is None) == (sum(counters.snapshot()["rejected"].values()) == 1)


# -- the columnar wire (schemas/columnar.py) ----------------------------------------------------------


def columnar_batch(topic: BatchTopic, ids: list[str], sender: str = "robot-sim", **change: float) -> bytes:
    """A valid columnar batch of ``ids`` (every value 0.5, seq 7), with ``change``'s field set in the
    second robot's entry."""
    kind = COLUMNAR_KINDS[topic.kind]
    values = []
    for name in kind.fields:
        column = np.full(len(ids), 0.5)
        if name in change:
            column[1] = change[name]
        values.append(column)
    return columnar.encode(kind, sender, join_ids(ids), np.full(len(ids), 7), tuple(values))


@pytest.mark.parametrize("topic", BATCH_TOPICS, ids=[t.kind for t in BATCH_TOPICS])
@pytest.mark.parametrize(
    ("case", "build", "reason"),
    [
        ("NaN in one robot's entry", lambda t: columnar_batch(t, ["r0", "r1"], stamp=math.nan), "non_finite"),
        ("-inf", lambda t: columnar_batch(t, ["r0", "r1"], stamp=-math.inf), "non_finite"),
        ("stamp beyond 1e12", lambda t: columnar_batch(t, ["r0", "r1"], stamp=1e13), "out_of_range"),
        ("cut short", lambda t: columnar_batch(t, ["r0", "r1"])[:-3], "malformed"),
        ("trailing bytes", lambda t: columnar_batch(t, ["r0", "r1"]) + b"\0" * 8, "malformed"),
        ("version 2", lambda t: (b := columnar_batch(t, ["r0", "r1"]))[:4] + b"\x02\0\0\0" + b[8:],
         "unsupported_version"),
        ("a robot id with a slash", lambda t: columnar_batch(t, ["r0", "r/1"]), "bad_robot_id"),
        ("sender is not the key's", lambda t: columnar_batch(t, ["r0", "r1"], sender="planner"), "key_mismatch"),
        ("another kind's columns", lambda t: columnar_batch(
            next(b for b in BATCH_TOPICS if len(COLUMNAR_KINDS[b.kind].fields) != len(COLUMNAR_KINDS[t.kind].fields)),
            ["r0", "r1"]), "malformed"),
    ],
)  # fmt: skip
def test_a_bad_columnar_batch_is_refused_whole_with_its_reason(
    topic: BatchTopic, case: str, build: Any, reason: str
) -> None:
    batch, counters = batch_decode(topic, build(topic))
    assert batch is None, case
    assert counters.snapshot()["rejected"] == {reason: 1}, case


def test_columnar_entries_of_a_ghost_robot_are_counted_every_time_and_another_shards_skipped() -> None:
    """r2 is the fleet's but another shard's (skipped), 'ghost' is no robot of the fleet (unknown_robot) —
    counted on every batch, though the sorting of the ids is remembered."""
    topic = BATCH_TOPICS[0]
    counters = Counters()
    inbox = BatchInbox(topic, Inbox(topic.item, counters, accept=ROBOTS), fleet_robots=ROBOTS | {"r2"})
    for k in range(3):
        batch = inbox.decode(topic.key(FLEET, "robot-sim"), columnar_batch(topic, ["r0", "r2", "ghost", "r1"]))
        taken = inbox.accepted(batch)
        assert taken.robot_ids == ("r0", "r1") and taken.ids_key == b"r0,r1"
        assert taken.seq.tolist() == [7, 7] and len(taken.values) == len(COLUMNAR_KINDS[topic.kind].fields)
        assert counters.snapshot()["rejected"] == {"unknown_robot": k + 1}
    only_others = inbox.decode(topic.key(FLEET, "robot-sim"), columnar_batch(topic, ["r2", "r2"]))
    assert inbox.accepted(only_others) is None  # nothing served here: nothing queued


@settings(max_examples=200, deadline=None)
@given(topic=st.sampled_from(BATCH_TOPICS), tail=st.binary(max_size=300), cut=st.integers(0, 200))
def test_any_columnar_payload_never_raises(topic: BatchTopic, tail: bytes, cut: int) -> None:
    good = columnar_batch(topic, ["r0", "r1", "r2"])
    for payload in (ENCAPSULATION + tail, good[:cut] + tail, good[: len(good) - cut]):
        batch, counters = batch_decode(topic, payload)
        assert (batch is None) == (sum(counters.snapshot()["rejected"].values()) == 1)
