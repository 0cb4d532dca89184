"""Process replay: a recording's odometry and references fed through the controller's own logic, and its
commands compared with the recorded ones (``zentrack log check``).

The controller here is ``ControllerLogic``, the code the controller service
runs, built from the recording's fleet (its ``[controller]`` parameters,
unless the caller changes them, and its ``[services]`` timeouts, as the
recorder stored them). Each robot is replayed by a logic of its own: the
controller's decisions for one robot never depend on another's. The inputs go
in as the recorder received them, one message at a time, with its receive
time (``log_time``) as both of the logic's clocks: the wall clock of the
stale and future checks, and the monotonic one of joins and expiry. What the
logic answers is compared with the recorded command of the same ``seq``.

What the check sees, and what it cannot:

* It steps only the odometry the recorded controller answered (a command with
  its ``seq`` exists): an unanswered one was replaced by a newer one in the
  same pass of the controller's loop, or refused, and stepping it would
  advance the shunting state once more than the controller did.
* Lockstep: step k pairs odometry k with reference k whatever their order,
  and step k + 1 starts only once step k is answered, so the inputs go in
  step by step (in receive order within a step: the recorder may get
  neighbouring steps' messages overtaking each other) and the check is exact
  (default tolerance 1e-9). A recording whose ``seq`` starts again (a
  lockstep fleet restarted into the same file) is not checked correctly.
* Real time: a reference and the odometry of the same period race to the
  controller and to the recorder, and may reach them in different orders.
  The recording bounds the controller's order: a reference the recorder had
  ``REORDER_SLACK_S`` before an odometry was at the controller before it,
  and one the recorder got after the odometry's command was not. Every order
  in between (which of the racing references came before the odometry) is
  tried on a ``fork`` of the logic; one within the tolerance (the recorded
  order first), else the closest, is kept and the replay goes on from it.
  The planner sends a step's reference half a period before its odometry,
  well within the slack, so nearly every step is raced; only a step whose
  orders disagree (one within the tolerance, one not) is *ambiguous*: the
  recording cannot say which the controller took. A reference brought to the
  odometry's stamp along its arc is one posture up to the rounding of
  Unix-time stamps (2.4e-7 s), which moves a command by about 1e-6, so the
  order mostly shows only where it decides braking or tracking; a change of
  the controller moves every order's command (default tolerance 1e-4). The
  check cannot see a pass of the loop that took several messages at once
  other than as one of these orders, nor the controller's 50 ms cadence of
  expiry (it expires at each message).
* A recorded command the replay never answered (it had no reference for the
  step) is counted (``no_reference``), not compared.
"""

from __future__ import annotations

import bisect
import logging
from dataclasses import dataclass, field

import msgspec

from ...schemas.columnar import ODOMETRY_COLUMNS, REFERENCE_COLUMNS
from ...schemas.config import ControllerParams
from ...schemas.fleet import FleetConfig
from ...schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from ...schemas.settings import Clock
from ..controller.logic import Answers, ControllerLogic
from ..runtime.fleet_step import of_messages
from .streams import RobotStreams

DEFAULT_TOLERANCE = {"lockstep": 1e-9, "real-time": 1e-4}
"""Largest command difference (m/s², rad/s²) that passes, by the recording's clock (see the module)."""

REORDER_SLACK_S = 0.05
"""Real time: how much earlier than the recorder the controller may have received a message."""

_QUIET = logging.getLogger("zentrack.log_check.controller")
_QUIET.setLevel(logging.ERROR)  # the replayed robots' joins and brakes are counted in the result, not logged


@dataclass
class RobotCheck:
    """How the controller logic's commands compare with one robot's recorded ones."""

    steps: int = 0
    max_linear_diff: float = 0.0
    max_angular_diff: float = 0.0
    first_seq_over: int | None = None
    unanswered: int = 0  # odometry the recorded controller did not answer (not stepped here either)
    no_reference: int = 0  # recorded commands the replay did not answer: it had no reference for the step
    braked: int = 0  # steps answered with the braking command (no usable reference)
    raced: int = 0  # real time: steps a reference raced (every order it could have reached the controller in tried)
    ambiguous: int = 0  # raced steps whose orders disagree: some within the tolerance, some not
    resets: int = 0  # robots that left (no odometry for odometry_timeout) and start afresh

    @property
    def max_diff(self) -> float:
        return max(self.max_linear_diff, self.max_angular_diff)


@dataclass
class CheckResult:
    robots: dict[str, RobotCheck]
    tolerance: float
    params: ControllerParams

    @property
    def steps(self) -> int:
        return sum(r.steps for r in self.robots.values())

    @property
    def max_diff(self) -> float:
        return max((r.max_diff for r in self.robots.values()), default=0.0)

    @property
    def ambiguous(self) -> int:
        return sum(r.ambiguous for r in self.robots.values())

    @property
    def passed(self) -> bool:
        return self.steps > 0 and self.max_diff <= self.tolerance


@dataclass
class _Outcome:
    """What feeding some messages to a logic gave: its answers, and how many robots left."""

    answers: list[Answers] = field(default_factory=list)
    left: int = 0


def _feed(logic: ControllerLogic, message: Odometry | ReferencePosture, log_time: int, outcome: _Outcome) -> None:
    """One message as one pass of the controller's loop, at the recorded receive time."""
    at = log_time / 1e9
    outcome.left += len(logic.expire(now=at))
    kind = ODOMETRY_COLUMNS if isinstance(message, Odometry) else REFERENCE_COLUMNS
    outcome.answers.append(logic.receive([of_messages(kind, [message])], wall=at, now=at))
    outcome.answers.append(logic.compute(now=at))


class _RobotReplay:
    """One robot's recording through a logic of its own, compared as it goes."""

    def __init__(self, robot_id: str, streams: RobotStreams, fleet: FleetConfig, clock: str, tolerance: float):
        chosen: Clock = "lockstep" if clock == "lockstep" else "real-time"
        self.logic = ControllerLogic(fleet, clock=chosen, robots=[robot_id], log=_QUIET)
        self.tolerance = tolerance
        self.recorded: dict[int, tuple[int, AccelerationCommand]] = {}
        for log_time, command in streams.commands:
            self.recorded.setdefault(command.seq, (log_time, command))
        self.check = RobotCheck()
        self.stepped: set[int] = set()  # seqs answered since the robot (re)joined
        self.expected: set[int] = set()  # seqs fed that the recorded controller answered

    def gaps(self, command: AccelerationCommand) -> tuple[float, float] | None:
        """|Δa|, |Δβ| of ``command`` from the recorded command of its step (None: none was recorded)."""
        recorded = self.recorded.get(command.seq)
        if recorded is None:
            return None
        c = recorded[1]
        return abs(command.linear_accel - c.linear_accel), abs(command.angular_accel - c.angular_accel)

    def difference(self, outcome: _Outcome) -> float:
        """The largest difference of ``outcome``'s answers from the recorded commands."""
        gaps = [g for answers in outcome.answers for c in answers.commands if (g := self.gaps(c)) is not None]
        return max((max(g) for g in gaps), default=0.0)

    def commit(self, outcome: _Outcome) -> None:
        """Count and compare what was answered."""
        check = self.check
        if outcome.left:
            check.resets += outcome.left
            self.stepped.clear()  # a robot that comes back starts afresh, its seq too
        for answers in outcome.answers:
            for command, braked in zip(answers.commands, answers.braking.tolist(), strict=True):
                gaps = self.gaps(command)
                if gaps is None or command.seq in self.stepped:
                    continue  # a resent step, answered alike
                self.stepped.add(command.seq)
                self.expected.discard(command.seq)
                linear, angular = gaps
                check.steps += 1
                check.braked += int(braked)
                check.max_linear_diff = max(check.max_linear_diff, linear)
                check.max_angular_diff = max(check.max_angular_diff, angular)
                if check.first_seq_over is None and max(linear, angular) > self.tolerance:
                    check.first_seq_over = command.seq

    def feed(self, message: Odometry | ReferencePosture, log_time: int) -> None:
        outcome = _Outcome()
        _feed(self.logic, message, log_time, outcome)
        self.commit(outcome)

    def odometry(self, odometry: Odometry) -> bool:
        """Whether to step it: the recorded controller answered it."""
        if odometry.seq not in self.recorded:
            self.check.unanswered += 1
            return False
        if odometry.seq not in self.stepped:
            self.expected.add(odometry.seq)
        return True

    def racing(self, odometry: Odometry, log_time: int, racing: list[tuple[int, ReferencePosture]]) -> int:
        """Real time: feed ``odometry`` after each prefix of the references ``racing`` it, and keep an order within
        the tolerance (the recorded one first), else the closest. Returns how many of them went before it.

        Every order is tried: the step is *ambiguous* only when the orders that answer the odometry, as the
        recorded controller did, disagree (one within the tolerance and one not), the recording then not saying
        which the controller took. A step that every order passes (the usual case: the racing reference is
        brought to the odometry's stamp along its arc), or that every order fails, is checked as well as one
        that no reference raced."""
        recorded_order = sum(1 for t, _ in racing if t <= log_time)
        tried: list[tuple[float, int, ControllerLogic, _Outcome]] = []
        for m in [recorded_order, *(m for m in range(len(racing) + 1) if m != recorded_order)]:
            logic, outcome = self.logic.fork(), _Outcome()
            for t, reference in racing[:m]:
                _feed(logic, reference, t, outcome)
            _feed(logic, odometry, log_time, outcome)
            answered = any(c.seq == odometry.seq for a in outcome.answers for c in a.commands)
            tried.append((self.difference(outcome) if answered else float("inf"), m, logic, outcome))
        within = [t for t in tried if t[0] <= self.tolerance]
        possible = [t for t in tried if t[0] != float("inf")]  # an order left unanswered is not what happened
        self.check.raced += 1
        self.check.ambiguous += int(0 < len(within) < len(possible))
        _, m, self.logic, outcome = within[0] if within else min(tried, key=lambda t: t[0])
        self.commit(outcome)
        return m

    def finish(self) -> RobotCheck:
        self.check.no_reference = len(self.expected)
        return self.check


def _replay_lockstep(replay: _RobotReplay, streams: RobotStreams) -> None:
    # Step k + 1 starts only once step k is answered, so the controller got the steps in order;
    # on their way to the recorder, neighbouring steps' messages can overtake each other.
    for log_time, message in sorted(streams.events, key=lambda e: e[1].seq):
        if isinstance(message, Odometry) and not replay.odometry(message):
            continue
        replay.feed(message, log_time)


def _replay_real_time(replay: _RobotReplay, streams: RobotStreams) -> None:
    references = streams.references
    times = [t for t, _ in references]
    fed = 0  # references fed so far, in receive order
    slack = int(REORDER_SLACK_S * 1e9)
    for log_time, odometry in streams.odometry:
        if not replay.odometry(odometry):
            continue
        # At the controller before this odometry for sure: what the recorder had well before it.
        certain = bisect.bisect_left(times, log_time - slack, lo=fed)
        for t, reference in references[fed:certain]:
            replay.feed(reference, t)
        fed = max(fed, certain)
        # Racing it: what the recorder got from then until the odometry's command.
        answered_at = replay.recorded[odometry.seq][0]
        until = max(fed, bisect.bisect_left(times, max(answered_at, log_time + 1), lo=fed))
        if until == fed:
            replay.feed(odometry, log_time)
            continue
        fed += replay.racing(odometry, log_time, references[fed:until])
    for t, reference in references[fed:]:
        replay.feed(reference, t)


def process_replay(
    streams: dict[str, RobotStreams],
    fleet: FleetConfig,
    *,
    clock: str,
    tolerance: float = 1e-9,
    params: ControllerParams | None = None,
) -> CheckResult:
    """Feed each robot's recorded inputs through ``ControllerLogic`` built from ``fleet`` (with the
    controller parameters ``params`` when given); compare with the recorded commands (see the module).

    A robot of the recording that is not the fleet's is left out (the recorder keeps only the fleet's).
    """
    if params is not None:
        fleet = msgspec.structs.replace(fleet, controller=params)
    served = {r.id for r in fleet.robots}
    checks: dict[str, RobotCheck] = {}
    for robot_id, robot_streams in streams.items():
        if robot_id not in served:
            continue
        replay = _RobotReplay(robot_id, robot_streams, fleet, clock, tolerance)
        if clock == "lockstep":
            _replay_lockstep(replay, robot_streams)
        else:
            _replay_real_time(replay, robot_streams)
        checks[robot_id] = replay.finish()
    return CheckResult(robots=checks, tolerance=tolerance, params=fleet.controller)
