"""Process replay: a recording's odometry and references fed through a fresh controller, and its commands
compared with the recorded ones (``zentrack log check``)."""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from zentrack.schemas.config import ControllerParams
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.services.core.angles import FloatArray
from zentrack.services.core.braking import braking_command
from zentrack.services.core.control import ControlInputs, ShuntingActivities, control_step
from zentrack.services.core.reference_path import ReferenceArrays, advance_reference
from zentrack.services.logs.streams import RobotStreams


@dataclass
class RobotCheck:
    """How a fresh controller's commands compare with one robot's recorded ones."""

    steps: int = 0
    max_linear_diff: float = 0.0
    max_angular_diff: float = 0.0
    first_seq_over: int | None = None
    unanswered: int = 0  # odometry the recorded controller did not answer (not stepped here either)
    no_reference: int = 0  # answered odometry without its reference (lockstep: not checked)
    braked: int = 0  # steps answered with the braking command (no usable reference)
    ambiguous: int = 0  # steps where the controller may have had one of several references
    resets: int = 0  # odometry gaps after which the controller starts the robot afresh (real time)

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
    def passed(self) -> bool:
        return self.steps > 0 and self.max_diff <= self.tolerance


@dataclass
class _Step:
    reset: bool
    candidates: list[ReferencePosture | None]  # what the controller may have had; None: it had none (brake)
    odometry: Odometry
    command: AccelerationCommand


DEFAULT_TOLERANCE = {"lockstep": 1e-9, "real-time": 1e-4}
"""Largest command difference (m/s², rad/s²) that passes, by the recording's clock (see ``process_replay``)."""

REORDER_SLACK_S = 0.05
"""Real time: how much earlier than the recorder the controller may have received a message."""


def _robot_steps(
    streams: RobotStreams, clock: str, check: RobotCheck, *, reference_timeout: float, odometry_timeout: float
) -> list[_Step]:
    """The control steps the recorded controller computed for a robot, with the inputs it may have had."""
    commands: dict[int, tuple[int, AccelerationCommand]] = {}
    for log_time, recorded in streams.commands:
        commands.setdefault(recorded.seq, (log_time, recorded))
    steps: list[_Step] = []
    done: set[int] = set()
    if clock == "lockstep":
        # Step k waits for the reference of step k (same seq), whatever order they arrived in.
        by_seq: dict[int, ReferencePosture] = {}
        for _, published in streams.references:
            by_seq.setdefault(published.seq, published)
        for _, odometry in streams.odometry:
            if odometry.seq in done:
                continue  # a resent step is answered with the same command, not recomputed
            done.add(odometry.seq)
            answer = commands.get(odometry.seq)
            if answer is None:
                check.unanswered += 1
                continue
            reference = by_seq.get(odometry.seq)
            if reference is None:
                check.no_reference += 1
                continue
            steps.append(_Step(False, [reference], odometry, answer[1]))
        return steps
    # Real time: the controller answers with the newest reference (by stamp) it has when it
    # computes. That is at the latest the newest one the recorder had when the command reached
    # it, and at the earliest the newest one a little before the odometry reached the recorder:
    # every reference that was the newest in between is a candidate.
    times = [t for t, _ in streams.references]
    newest_upto: list[ReferencePosture] = []
    for _, reference in streams.references:
        newest_upto.append(
            reference if not newest_upto or reference.stamp >= newest_upto[-1].stamp else newest_upto[-1]
        )
    last_odometry_at: int | None = None
    reset = False  # the robot left (no odometry for odometry_timeout) since the last step
    for log_time, odometry in streams.odometry:
        if last_odometry_at is not None and (log_time - last_odometry_at) / 1e9 > odometry_timeout:
            reset = bool(steps)
            done.clear()  # a robot that comes back starts afresh, its seq too
        last_odometry_at = log_time
        if odometry.seq in done:
            continue
        done.add(odometry.seq)
        answer = commands.get(odometry.seq)
        if answer is None:
            check.unanswered += 1
            continue
        first = bisect.bisect_left(times, log_time - int(REORDER_SLACK_S * 1e9))
        last = bisect.bisect_left(times, answer[0])
        candidates: list[ReferencePosture | None] = [] if first else [None]
        for i in range(max(first - 1, 0), last):
            if not candidates or newest_upto[i] is not candidates[-1]:
                candidates.append(newest_upto[i])
        if not candidates:
            candidates = [None]
        # A reference too old for the odometry means braking, as having none does.
        usable = [r if r is not None and odometry.stamp - r.stamp <= reference_timeout else None for r in candidates]
        unique = list(dict.fromkeys(usable))
        check.ambiguous += int(len(unique) > 1)
        check.resets += int(reset)
        steps.append(_Step(reset, unique, odometry, answer[1]))
        reset = False
    return steps


def _candidate_commands(
    plans: dict[str, list[_Step]],
    j: int,
    c: int,
    braking: list[str],
    ready: list[str],
    v_s1: FloatArray,
    omega_s1: FloatArray,
    row: dict[str, int],
    params: ControllerParams,
    clock: str,
) -> Iterator[tuple[str, float, float, float, float, bool]]:
    """(robot, a, β, new v_s1, new ω_s1, braked) of candidate ``c`` of step ``j``, for the robots given."""
    column = np.array
    if braking:
        odoms = [plans[r][j].odometry for r in braking]
        a, beta = braking_command(
            column([o.v for o in odoms]), column([o.omega for o in odoms]),
            a_max=params.a_max, beta_max=params.beta_max, dt=params.dt,
        )  # fmt: skip
        for r, a_c, b_c in zip(braking, a.tolist(), beta.tolist(), strict=True):
            yield r, a_c, b_c, float(v_s1[row[r]]), float(omega_s1[row[r]]), True
    if not ready:
        return
    refs = [plans[r][j].candidates[c] for r in ready]
    odoms = [plans[r][j].odometry for r in ready]
    reference = ReferenceArrays(
        column([x.x for x in refs]), column([x.y for x in refs]),  # type: ignore[union-attr]
        column([x.theta for x in refs]), column([x.v for x in refs]),  # type: ignore[union-attr]
        column([x.omega for x in refs]),  # type: ignore[union-attr]
    )  # fmt: skip
    if clock != "lockstep":
        elapsed = column([o.stamp - x.stamp for o, x in zip(odoms, refs, strict=True)])  # type: ignore[union-attr]
        reference = advance_reference(reference, elapsed)
    inputs = ControlInputs(
        *reference,
        column([o.x for o in odoms]), column([o.y for o in odoms]), column([o.theta for o in odoms]),
        column([o.v for o in odoms]), column([o.omega for o in odoms]),
    )  # fmt: skip
    rows = np.array([row[r] for r in ready], dtype=np.intp)
    updated, output = control_step(ShuntingActivities(v_s1[rows], omega_s1[rows]), inputs, params)
    yield from zip(
        ready, output.linear_accel.tolist(), output.angular_accel.tolist(),
        updated.v_s1.tolist(), updated.omega_s1.tolist(), [False] * len(ready), strict=True,
    )  # fmt: skip


def process_replay(
    streams: dict[str, RobotStreams],
    params: ControllerParams,
    *,
    clock: str,
    tolerance: float = 1e-9,
    reference_timeout: float = 0.5,
    odometry_timeout: float = 0.5,
) -> CheckResult:
    """Feed each robot's recorded inputs through a fresh controller; compare with the recorded commands.

    This is ``TrackingController.step`` unrolled: each robot's shunting
    activities (v_s1, ω_s1) start at zero and advance by ``control_step`` on
    every step the recorded controller tracked (a braking step leaves them
    as they are, as the controller does). All robots' j-th steps are computed
    in one vectorised call, as the controller service computes whatever
    robots are ready; a robot's state only depends on its own steps. Where
    the recording leaves open which of several references the controller had
    (real time: a reference and the odometry of the same period race to it),
    each is tried and the closest command is taken. Brought to the
    odometry's stamp they are one posture up to the rounding of Unix-time
    stamps (2.4e-7 s), which moves a command by about 1e-6 at most, while a
    change of the controller moves every candidate's command: hence the
    looser default tolerance for real-time recordings (``DEFAULT_TOLERANCE``).
    A lockstep recording has one candidate per step and checks exactly.
    """
    checks = {rid: RobotCheck() for rid in streams}
    plans = {
        rid: _robot_steps(s, clock, checks[rid], reference_timeout=reference_timeout, odometry_timeout=odometry_timeout)
        for rid, s in streams.items()
    }
    robots = list(plans)
    row = {rid: i for i, rid in enumerate(robots)}
    v_s1 = np.zeros(len(robots))
    omega_s1 = np.zeros(len(robots))
    longest = max((len(p) for p in plans.values()), default=0)
    for j in range(longest):
        present = [rid for rid in robots if j < len(plans[rid])]
        for rid in present:
            if plans[rid][j].reset:
                v_s1[row[rid]] = omega_s1[row[rid]] = 0.0
        # best[rid] = (difference, a, β, new v_s1, new ω_s1, braked) of the closest candidate so far
        best: dict[str, tuple[float, float, float, float, float, bool]] = {}
        for c in range(max(len(plans[rid][j].candidates) for rid in present)):
            braking = [r for r in present if c < len(plans[r][j].candidates) and plans[r][j].candidates[c] is None]
            ready = [r for r in present if c < len(plans[r][j].candidates) and plans[r][j].candidates[c] is not None]
            for r, a_c, b_c, v, w, braked in _candidate_commands(
                plans, j, c, braking, ready, v_s1, omega_s1, row, params, clock
            ):  # fmt: skip
                command = plans[r][j].command
                difference = max(abs(a_c - command.linear_accel), abs(b_c - command.angular_accel))
                if r not in best or difference < best[r][0]:
                    best[r] = (difference, a_c, b_c, v, w, braked)
        for rid in present:
            step = plans[rid][j]
            _, a_c, b_c, v, w, braked = best[rid]
            v_s1[row[rid]], omega_s1[row[rid]] = v, w
            check = checks[rid]
            check.steps += 1
            check.braked += int(braked)
            linear = abs(a_c - step.command.linear_accel)
            angular = abs(b_c - step.command.angular_accel)
            check.max_linear_diff = max(check.max_linear_diff, linear)
            check.max_angular_diff = max(check.max_angular_diff, angular)
            if check.first_seq_over is None and max(linear, angular) > tolerance:
                check.first_seq_over = step.odometry.seq
    return CheckResult(robots=checks, tolerance=tolerance, params=params)
