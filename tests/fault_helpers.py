"""Helpers of the fault tests: a fleet whose services the test starts and kills one by one.

``FaultFleet`` writes a small fleet file (two robots that start on their
paths), opens the hub — a Zenoh session in router mode on a free loopback
port, multicast scouting off — and starts each service as its own process
(``python -m zentrack.cli <service> ... --connect HUB``) in its own process
group, so that a test can ``kill -9`` exactly one of them by its pid. The
hub's ``Observer`` keeps every message of the fleet (odometry, references,
commands, status) with its arrival time, and the liveliness tokens; the hub
also answers the tests' health queries. ``close()`` stops only the processes
started here (by their process groups) and closes the session.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh
from fleet_helpers import Started, cli_command, free_port
from support import decode_batch, loopback_options, wait_for

from zentrack.schemas.fleet import FleetConfig, load_fleet
from zentrack.schemas.health import HealthAnswer, decode_health, role_of
from zentrack.schemas.messages import Odometry
from zentrack.schemas.topics import (
    TOPIC_BY_KIND,
    alive_all,
    batch_keys,
    health_key,
    parse_batch_key,
    parse_key,
)
from zentrack.services.core.run_record import robot_run
from zentrack.services.runtime.transport import zenoh_config

DT = 0.02
COMMAND_TIMEOUT = 0.5
REFERENCE_TIMEOUT = 0.5
START_DELAY = 4.0
"""Seconds from writing the epoch to the paths' start: every service is up by then."""

# Two robots that start on their paths (zero initial errors, reference velocities), slow enough
# to stop in about half a second; B = D = 2 and a_max = 0.5 catch up a metre in about 3 s.
FLEET_TOML = """\
name = "{name}"

[controller]
B = 2.0
D = 2.0
a_max = 0.5
beta_max = 1.2
dt = {dt}

[[robots]]
id = "line"
path = "line"
v_ref = 0.3
ex0 = 0.0
ey0 = 0.0
etheta0 = 0.0
v0 = 0.3
omega0 = 0.0

[[robots]]
id = "circle"
path = "circle"
y0 = 20.0
v_ref = 0.3
omega_ref = 0.1
ex0 = 0.0
ey0 = 0.0
etheta0 = 0.0
v0 = 0.3
omega0 = 0.1
"""


@dataclass(frozen=True)
class Arrival:
    at: float  # time.monotonic() when the hub received it
    message: Any


class Observer:
    """Every message of the fleet as the hub sees it, and the fleet's liveliness tokens.

    Per-robot keys zentrack/<fleet>/*/* and batches zentrack/<fleet>/@batch/*/*: a batch's items are
    kept per robot as if each had come alone (at the batch's arrival), so a test reads one robot's
    messages whatever the wire.
    """

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self.fleet = fleet
        self._lock = threading.Lock()
        self._messages: dict[tuple[str, str], list[Arrival]] = defaultdict(list)
        self.valid: Counter[str] = Counter()  # per key: decodes, and its robot_id is the key's
        self.invalid: Counter[str] = Counter()
        self.alive: set[str] = set()  # role/name
        self.token_events: list[tuple[float, str, str]] = []  # (at, "put"/"delete", role/name)
        self._decoders = {kind: msgspec.json.Decoder(topic.schema) for kind, topic in TOPIC_BY_KIND.items()}
        self._entities = [
            session.declare_subscriber(f"zentrack/{fleet}/*/*", self._on_sample),
            session.declare_subscriber(batch_keys(fleet), self._on_batch),
            session.liveliness().declare_subscriber(alive_all(fleet, "*"), self._on_token, history=True),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        at = time.monotonic()
        key = str(sample.key_expr)
        parsed = parse_key(key)
        if parsed is None:
            return
        _, robot_id, topic = parsed
        try:
            message = self._decoders[topic.kind].decode(sample.payload.to_bytes())
        except msgspec.DecodeError:  # ValidationError included
            message = None
        with self._lock:
            if message is None or message.robot_id != robot_id:
                self.invalid[key] += 1
                return
            self.valid[key] += 1
            self._messages[topic.kind, robot_id].append(Arrival(at, message))

    def _on_batch(self, sample: zenoh.Sample) -> None:
        at = time.monotonic()
        key = str(sample.key_expr)
        parsed = parse_batch_key(key)
        if parsed is None:
            return
        _, sender, topic = parsed
        try:
            batch = decode_batch(topic, sample.payload.to_bytes())
        except msgspec.DecodeError:  # ValidationError included
            batch = None
        with self._lock:
            if batch is None or batch.sender != sender:
                self.invalid[key] += 1
                return
            self.valid[key] += 1
            for item in batch.messages():
                self._messages[topic.kind, item.robot_id].append(Arrival(at, item))

    def _on_token(self, sample: zenoh.Sample) -> None:
        who = "/".join(str(sample.key_expr).split("/")[-2:])
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(who)
                self.token_events.append((time.monotonic(), "put", who))
            else:
                self.alive.discard(who)
                self.token_events.append((time.monotonic(), "delete", who))

    def arrivals(self, kind: str, robot_id: str, since: float = float("-inf")) -> list[Arrival]:
        with self._lock:
            return [a for a in self._messages[kind, robot_id] if a.at >= since]

    def messages(self, kind: str, robot_id: str, since: float = float("-inf")) -> list[Any]:
        return [a.message for a in self.arrivals(kind, robot_id, since)]

    def count(self, kind: str, robot_id: str, since: float = float("-inf")) -> int:
        return len(self.arrivals(kind, robot_id, since))

    def latest(self, kind: str, robot_id: str) -> Any | None:
        with self._lock:
            found = self._messages[kind, robot_id]
            return found[-1].message if found else None

    def is_alive(self, who: str) -> bool:
        with self._lock:
            return who in self.alive

    def close(self) -> None:
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:  # the session may be closing already
                pass


class FaultFleet:
    """A fleet run by a test: hub, observer, and the service processes it starts and kills."""

    def __init__(self, tmp_path: Path, name: str, *, fleet_toml: str = FLEET_TOML) -> None:
        self.tmp_path = tmp_path
        self.name = name
        self.fleet_file = tmp_path / "fleet.toml"
        self.fleet_file.write_text(fleet_toml.format(name=name, dt=DT))
        self.fleet: FleetConfig = load_fleet(self.fleet_file)
        self.ids = [r.id for r in self.fleet.robots]
        self.hub = f"tcp/127.0.0.1:{free_port()}"
        self.processes: list[Started] = []
        self.epoch = time.time() + START_DELAY
        self._started = 0
        self.session = zenoh.open(zenoh_config(loopback_options(mode="router", listen=[self.hub])))
        try:
            self.observer = Observer(self.session, name)
        except BaseException:
            self.session.close()
            raise

    # -- processes ---------------------------------------------------------------

    def command(self, service: str, name: str, *extra: str) -> list[str]:
        epoch = ["--epoch", repr(self.epoch)] if service in ("planner", "robot-sim") else []
        return cli_command(
            service, "--fleet", str(self.fleet_file), "--clock", "real-time", "--name", name, *epoch,
            "--zenoh-mode", "peer", "--connect", self.hub, "--listen", "tcp/127.0.0.1:0",
            "--no-multicast-scouting", *extra,
        )  # fmt: skip

    def start(self, service: str, name: str | None = None, *extra: str) -> Started:
        """Start one service process (its own process group); its output goes to files under tmp_path."""
        name = name or service
        self._started += 1
        process = Started(self.command(service, name, *extra), self.tmp_path / "logs", f"{self._started:02d}-{name}")
        self.processes.append(process)
        return process

    def start_fleet(self) -> dict[str, Started]:
        """Planner, controller and robot-sim, all up before the epoch (START_DELAY from now); by role."""
        self.epoch = time.time() + START_DELAY  # the paths' start: planner and robot-sim, restarts too
        started = {role: self.start(role) for role in ("planner", "controller", "robot-sim")}
        for role, process in started.items():
            self.wait_alive(role, role, process=process, timeout=START_DELAY + 10.0)
        return started

    def wait_alive(self, role: str, name: str, *, process: Started, timeout: float = 15.0) -> None:
        def up() -> bool:
            if process.popen.poll() is not None:
                raise AssertionError(f"{role}/{name} exited before it came up: {process.report()}")
            return self.observer.is_alive(f"{role}/{name}")

        wait_for(up, timeout=timeout, what=f"the liveliness token of {role}/{name}")

    def kill9(self, process: Started) -> float:
        """SIGKILL to the process group of ``process`` (started here); the time.monotonic() it died."""
        os.killpg(process.pid, signal.SIGKILL)
        process.popen.wait(timeout=5.0)
        return time.monotonic()

    def freeze(self, process: Started) -> float:
        """SIGSTOP to its process group: the slowest consumer there is. The time.monotonic() it froze."""
        os.killpg(process.pid, signal.SIGSTOP)
        return time.monotonic()

    def thaw(self, process: Started) -> float:
        os.killpg(process.pid, signal.SIGCONT)
        return time.monotonic()

    def assert_running(self, *processes: Started) -> None:
        for process in processes:
            assert process.popen.poll() is None, f"{process.name} died: {process.report()}"

    # -- health ------------------------------------------------------------------

    def health(self, role: str, name: str | None = None, *, timeout: float = 2.0) -> HealthAnswer | None:
        """The health answer of ``role``/``name``, decoded into its role's Struct, or None when none came within
        ``timeout``."""
        for reply in self.session.get(health_key(self.name, role, name or role), timeout=timeout):
            if reply.ok is not None:
                answer = decode_health(reply.ok.payload.to_bytes())
                assert role_of(answer) == role, answer
                return answer
        return None

    def require_health(self, role: str, name: str | None = None) -> HealthAnswer:
        answer = self.health(role, name)
        assert answer is not None, f"{role}/{name or role} did not answer its health query"
        return answer

    # -- the robots, from the hub's messages ----------------------------------------

    def statuses(self, robot_id: str, since: float = float("-inf")) -> list[str]:
        return [m.state for m in self.observer.messages("status", robot_id, since)]

    def position_errors(self, robot_id: str, since: float = float("-inf")) -> np.ndarray:
        """|(e_x, e_y)| of every control step after ``since``, rebuilt from odometry, references, commands."""
        o = self.observer
        columns = robot_run(
            o.messages("odom", robot_id, since),
            o.messages("reference", robot_id),
            o.messages("cmd", robot_id, since),
            time_origin=self.epoch,
        )
        return np.asarray(np.hypot(columns["e_x"], columns["e_y"]))

    def wait_tracking(self, *, since: float = float("-inf"), steps: int = 25, timeout: float = 15.0) -> float:
        """Every robot reports 'tracking' and ``steps`` of commands arrived after ``since``."""

        def tracking() -> bool:
            return all(
                "tracking" in self.statuses(rid, since) and self.observer.count("cmd", rid, since) >= steps
                for rid in self.ids
            )

        return wait_for(tracking, timeout=timeout, what=f"every robot tracking again ({self.ids})")

    def wait_converged(self, *, since: float, below: float = 0.05, timeout: float = 15.0) -> float:
        """Every robot's position error after ``since`` fell below ``below`` (the latest 10 steps)."""

        def converged() -> bool:
            for rid in self.ids:
                errors = self.position_errors(rid, since)
                if errors.size < 10 or not np.all(errors[-10:] < below):
                    return False
            return True

        try:
            return wait_for(converged, timeout=timeout, what=f"position errors below {below} m", interval=0.2)
        except AssertionError as exc:
            latest = {rid: self.position_errors(rid, since)[-3:].tolist() for rid in self.ids}
            raise AssertionError(f"{exc}; latest errors {latest}") from None

    def wait_at_rest(self, robot_id: str, *, since: float, timeout: float) -> Odometry:
        """The first odometry after ``since`` with v = ω = 0 exactly."""
        found: list[Odometry] = []

        def at_rest() -> bool:
            for m in self.observer.messages("odom", robot_id, since):
                if m.v == 0.0 and m.omega == 0.0:
                    found.append(m)
                    return True
            return False

        wait_for(at_rest, timeout=timeout, what=f"{robot_id} at rest (v = omega = 0)")
        return found[0]

    # -- the end -----------------------------------------------------------------

    def close(self) -> None:
        try:
            for process in reversed(self.processes):
                if process.popen.poll() is None:
                    os.killpg(process.pid, signal.SIGCONT)  # a frozen process cannot handle SIGINT
                process.stop(grace=3.0)
        finally:
            self.observer.close()
            self.session.close()


def assert_acceleration_box(odometry: Sequence[Odometry], *, a_max: float, beta_max: float, dt: float) -> int:
    """|Δv/Δt| ≤ a_max and |Δω/Δt| ≤ β_max (+1e-9) between every pair of consecutive odometry seqs.

    A message the network dropped leaves a gap of n periods, over which the
    change is bounded by n dt times the bound. Returns the number of pairs checked.
    """
    by_seq = {m.seq: m for m in odometry}
    seqs = sorted(by_seq)
    checked = 0
    for before, after in pairwise(seqs):
        span = (after - before) * dt
        o0, o1 = by_seq[before], by_seq[after]
        dv, dw = abs(o1.v - o0.v) / span, abs(o1.omega - o0.omega) / span
        assert dv <= a_max + 1e-9, f"{o1.robot_id}: |dv/dt| = {dv} > a_max {a_max} at seq {before}->{after}"
        assert dw <= beta_max + 1e-9, f"{o1.robot_id}: |dω/dt| = {dw} > beta_max {beta_max} at seq {before}->{after}"
        checked += 1
    return checked


def in_order(states: Sequence[str], *wanted: str) -> bool:
    """True when ``wanted`` occur in ``states`` in that order (not necessarily adjacent)."""
    i = 0
    for state in states:
        if i < len(wanted) and state == wanted[i]:
            i += 1
    return i == len(wanted)


# -- garbage -----------------------------------------------------------------------

GHOST = "ghost"
"""A robot id of no fleet: valid messages for it are refused as unknown_robot."""

CALLBACK_LABELS = (
    "empty", "binary", "text", "truncated", "nan_literal", "nan_string", "huge_float", "out_of_range",
    "negative_seq", "wrong_type", "missing_field", "other_kind", "not_an_object", "bad_robot_id",
    "key_mismatch", "unknown_robot",
)  # fmt: skip
"""Garbage a service's Zenoh callback refuses (Inbox.decode): counted at once."""
LOOP_LABELS = ("replay", "future_seq")
"""Valid messages a service's loop refuses: an old message again (out of order), a command of no step yet."""
HARMLESS_LABELS = ("duplicate", "huge_seq_reference")
"""Valid messages that are not refused and change nothing: the newest message again, a reference copy
with a huge seq (references are ordered by stamp)."""

SUBSCRIBER = {"odom": "controller", "reference": "controller", "cmd": "robot-sim", "status": None}
"""Who, besides the hub and a recorder, receives each kind (real time: the planner subscribes to nothing)."""


def _dumps(document: object) -> bytes:
    return json.dumps(document, allow_nan=True).encode()


class Garbage:
    """Random and malformed payloads for the keys of a fleet, each with what should become of it."""

    def __init__(self, fleet: FaultFleet, seed: int) -> None:
        self.fleet = fleet
        self.rng = np.random.default_rng(seed)
        self._oracles = {kind: msgspec.json.Decoder(topic.schema) for kind, topic in TOPIC_BY_KIND.items()}

    def _template(self, kind: str, robot_id: str) -> dict[str, Any]:
        """A valid message of ``kind`` (the newest one the hub saw, else a made-up one) as a dict."""
        source = robot_id if robot_id in self.fleet.ids else self.fleet.ids[0]
        latest = self.fleet.observer.latest(kind, source)
        if latest is not None:
            document = msgspec.to_builtins(latest)
        elif kind == "cmd":
            document = {"seq": 1, "stamp": time.time(), "linear_accel": 0.0, "angular_accel": 0.0}
        elif kind == "status":
            document = {"seq": 1, "stamp": time.time(), "state": "tracking", "reason": ""}
        else:
            document = {"seq": 1, "stamp": time.time(), "x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0}
        document["robot_id"] = robot_id
        return dict(document)

    def _number_field(self, kind: str) -> str:
        return {"cmd": "linear_accel", "status": "stamp"}.get(kind, "x")

    def payload(self, label: str, kind: str, robot_id: str) -> bytes | None:
        """The payload of ``label`` for zentrack/<fleet>/<robot_id>/<kind>; None when it cannot be made yet."""
        rng = self.rng
        message = self._template(kind, robot_id)
        field = self._number_field(kind)
        if label == "empty":
            return b""
        if label == "binary":
            return rng.integers(0, 256, size=int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
        if label == "text":
            return [b"hello", b"{", b"}", b"NaN", b"null,", b"\xff\xfe\xfd", b"{'robot_id': 'x'}"][int(rng.integers(7))]
        if label == "truncated":
            text = _dumps(message)
            return text[: int(rng.integers(1, len(text) - 1))]
        if label == "nan_literal":
            return _dumps({**message, field: float("nan")})
        if label == "nan_string":
            return _dumps({**message, field: ["NaN", "nan", "Infinity", "-inf"][int(rng.integers(4))]})
        if label == "huge_float":
            return _dumps({**message, field: 0.5}).replace(
                b"0.5", [b"1e400", b"-1e400", b"1e999"][int(rng.integers(3))]
            )
        if label == "out_of_range":
            bad = {"cmd": ("linear_accel", 1e3), "status": ("stamp", 1e15)}.get(kind, ("x", 1e7))
            return _dumps({**message, bad[0]: bad[1]})
        if label == "negative_seq":
            return _dumps({**message, "seq": -int(rng.integers(1, 10**6))})
        if label == "wrong_type":
            return _dumps(
                {
                    **message,
                    ["seq", "stamp", field][int(rng.integers(3))]: ["1", None, [], {}, True][int(rng.integers(5))],
                }
            )
        if label == "missing_field":
            present = [k for k in message if k != "reason"]
            gone = present[int(rng.integers(len(present)))]
            return _dumps({k: v for k, v in message.items() if k != gone})
        if label == "other_kind":
            other = {"odom": "cmd", "reference": "status", "cmd": "odom", "status": "cmd"}[kind]
            return _dumps(self._template(other, robot_id))
        if label == "not_an_object":
            return _dumps([[], 1, "odom", None, True, [message]][int(rng.integers(6))])
        if label == "bad_robot_id":
            return _dumps({**message, "robot_id": ["", "a b", "@alive", "x" * 65, "r/0", 7][int(rng.integers(6))]})
        if label == "key_mismatch":
            others = [r for r in self.fleet.ids if r != robot_id]
            return _dumps({**message, "robot_id": others[int(rng.integers(len(others)))]})
        if label == "unknown_robot":
            return _dumps(message)  # sent on the ghost's key
        if label in ("replay", "duplicate"):
            if robot_id not in self.fleet.ids:
                return None
            arrivals = self.fleet.observer.arrivals(kind, robot_id)
            if label == "duplicate":
                return _dumps(msgspec.to_builtins(arrivals[-1].message)) if arrivals else None
            old = [a for a in arrivals if a.at < time.monotonic() - 1.0]
            if not old:
                return None
            return _dumps(msgspec.to_builtins(old[int(rng.integers(len(old)))].message))
        if label == "future_seq":
            return _dumps({**message, "seq": int(message["seq"]) + int(rng.integers(10**3, 10**15))})
        if label == "huge_seq_reference":
            return _dumps({**message, "seq": 10**15 + int(rng.integers(10**6))})
        raise ValueError(label)

    def decodes(self, kind: str, robot_id: str, payload: bytes) -> bool:
        """True when ``payload`` is a valid message of ``robot_id`` on its ``kind`` key (the protocol's test)."""
        try:
            message = self._oracles[kind].decode(payload)
        except msgspec.DecodeError:  # ValidationError included
            return False
        return bool(message.robot_id == robot_id)

    def plan(self, total: int) -> list[tuple[str, str, str]]:
        """(label, kind, robot_id) of ``total`` payloads, shuffled; each label on each key it applies to."""
        kinds = ("odom", "reference", "cmd", "status")
        robots = (*self.fleet.ids, GHOST)
        combos = []
        for kind in kinds:
            for robot_id in robots:
                for label in (*CALLBACK_LABELS, *LOOP_LABELS, *HARMLESS_LABELS):
                    if (label == "unknown_robot") != (robot_id == GHOST):
                        continue
                    if label in ("replay", "duplicate", "key_mismatch") and robot_id == GHOST:
                        continue
                    if label == "future_seq" and kind != "cmd":
                        continue  # odometry and references with a seq ahead are valid messages
                    if label == "huge_seq_reference" and kind != "reference":
                        continue
                    combos.append((label, kind, robot_id))
        picks = self.rng.integers(len(combos), size=total)
        return [combos[int(i)] for i in picks]
