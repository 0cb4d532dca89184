"""The launcher's verdict: whether a fleet run did its job, and if not, why, in sentences with numbers.

A run whose services all exited as asked can still have failed its robots: commands that never came,
robots braking for want of them, periods missed, steps lost, a service that had to be killed to stop.
``verdict`` holds the figures the launcher has at the end of a run (``VerdictFigures``) against
``Thresholds`` (``fleet launch --max-braking`` ...: docs/reliability.md, "The verdict") and returns every
check that failed, as a reason, in the order of ``CHECKS``; none: the run was healthy, and ``fleet launch``
exits 0. A check whose figure the run does not have (lockstep has no deadline to miss, a fleet of
outside robots only has no robot-sim) is skipped, and says why: a verdict never passes a check it
could not make without saying so.

Pure: no process, no Zenoh, no clock; the figures in, the reasons out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from ...schemas.health import RobotSimHealth

EDGE_STEPS = 10
"""Real time: per simulated robot, the steps a run's edges leave incomplete and are not dropped: the
robot-sim's first ticks, before the controller has the robot's first reference, and its last, whose
commands the stopping controller no longer sends (a 1.5 s run of 4 robots showed 5 a robot)."""

CHECKS = ("never_commanded", "braking", "missed_periods", "dropped_steps", "killed_at_shutdown")
"""The checks, in the order their reasons are given."""

SHOWN = 10
"""Robots named in a reason; the others are counted."""


@dataclass(frozen=True)
class Thresholds:
    """What a healthy run may show. The shares are percentages of the run's robot-periods or steps; a
    figure above its threshold (strictly) fails the check."""

    max_braking_pct: float = 2.0  # robot-periods run under the braking command (robot-sim health)
    max_missed_pct: float = 2.0  # robot-periods whose command came late (robot-sim health, real time)
    max_dropped_pct: float = 5.0  # simulated robots' control steps with no complete step heard (the monitor)
    max_never_commanded: int = 0  # robots of the fleet no command was heard for
    allow_killed_at_shutdown: bool = False  # a service that needed SIGTERM/SIGKILL to stop fails the run


@dataclass(frozen=True)
class VerdictFigures:
    """What the launcher knows at the end of a run. ``None``: the run has no such figure (the check is
    skipped, with ``why_missing``'s word for it)."""

    robots: list[str]  # the robots held to a command: the simulated ones, and the outside ones that showed up
    commanded: set[str]  # those a valid command was heard for
    robot_periods: int | None = None  # the robot-sims' robot periods (ticks × robots), real time
    braking_periods: int | None = None  # of those, run under the braking command
    periods: int | None = None  # the robot periods that had a command to wait for
    missed_periods: int | None = None  # of those, whose command came late
    expected_steps: int | None = None  # the simulated robots' control steps the robot-sims ran
    steps: int | None = None  # of those, complete steps (odometry, command, reference) the monitor heard
    edge_steps: int = 0  # of the missing ones, those a run's start and end leave incomplete by design
    killed_at_shutdown: dict[str, str] = field(default_factory=dict)  # service -> the signal it needed
    absent: list[str] = field(default_factory=list)  # outside robots never heard from: not held to a command
    why_missing: dict[str, str] = field(default_factory=dict)  # check -> why its figure is missing


@dataclass(frozen=True)
class Verdict:
    reasons: list[str]
    skipped: dict[str, str]  # check -> why it was not made
    thresholds: Thresholds
    measured: dict[str, object] = field(default_factory=dict)  # check -> the run's figure (shares in %)

    @property
    def healthy(self) -> bool:
        return not self.reasons

    def to_json(self) -> dict[str, object]:
        """The ``verdict`` object of ``fleet launch --json-out``."""
        return {"healthy": self.healthy, "reasons": self.reasons, "skipped": self.skipped,
                "thresholds": asdict(self.thresholds), "measured": self.measured}  # fmt: skip


def _pct(part: int, whole: int) -> float:
    return 100.0 * part / whole if whole else 0.0


def _names(ids: list[str]) -> str:
    shown = ", ".join(ids[:SHOWN])
    return shown + (f" and {len(ids) - SHOWN:,} more" if len(ids) > SHOWN else "")


def _share_check(
    name: str, part: int | None, whole: int | None, limit: float, sentence: str, figures: VerdictFigures
) -> tuple[str | None, str | None]:
    """(reason, why skipped) of a share check; ``sentence`` has ``{share}`` where the figure goes."""
    if part is None or whole is None:
        return None, figures.why_missing.get(name, "no figure")
    if whole == 0:
        return None, "nothing to count"
    share = _pct(part, whole)
    if share <= limit:
        return None, None
    return sentence.format(share=f"{share:.1f} %") + f" ({part:,} of {whole:,}; threshold {limit:g} %)", None


def verdict(figures: VerdictFigures, thresholds: Thresholds) -> Verdict:
    """Every check of ``CHECKS`` made on ``figures``: the reasons the run is unhealthy (in that order), and
    the checks skipped, each with why."""
    t = thresholds
    found: dict[str, str | None] = {}
    skipped: dict[str, str] = {}
    never = [rid for rid in figures.robots if rid not in figures.commanded]
    measured: dict[str, object] = {"never_commanded": len(never), "outside_robots_never_heard": len(figures.absent)}
    if not figures.robots:
        skipped["never_commanded"] = "no simulated robot, and no outside robot showed up"
    elif len(never) > t.max_never_commanded:
        allowed = f"; threshold {t.max_never_commanded}" if t.max_never_commanded else ""
        found["never_commanded"] = (
            f"{len(never):,} of {len(figures.robots):,} robots never received a command ({_names(never)}{allowed})"
        )
    steps, expected = figures.steps, figures.expected_steps
    dropped = None if steps is None or expected is None else max(0, expected - steps - figures.edge_steps)
    shares = {
        "braking": (figures.braking_periods, figures.robot_periods, t.max_braking_pct,
                    "robots braked for missing commands {share} of robot-periods"),
        "missed_periods": (figures.missed_periods, figures.periods, t.max_missed_pct,
                           "robot-sim missed {share} of periods"),
        "dropped_steps": (dropped, expected, t.max_dropped_pct,
                          "no complete control step was heard for {share} of the simulated robots' steps"),
    }  # fmt: skip
    for name, (part, whole, limit, sentence) in shares.items():
        if part is not None and whole:
            measured[name] = round(_pct(part, whole), 3)
        reason, why = _share_check(name, part, whole, limit, sentence, figures)
        found[name] = reason
        if why is not None:
            skipped[name] = why
    killed = figures.killed_at_shutdown
    if killed and not t.allow_killed_at_shutdown:
        found["killed_at_shutdown"] = "; ".join(
            f"{name} had to be killed at shutdown (did not stop on SIGINT within the grace period; sent {sig})"
            for name, sig in sorted(killed.items())
        )
    measured["killed_at_shutdown"] = sorted(killed)
    reasons = [reason for name in CHECKS if (reason := found.get(name)) is not None]
    return Verdict(reasons, {name: skipped[name] for name in CHECKS if name in skipped}, thresholds, measured)


LOOP_ROLES = ("planner", "controller", "robot-sim")
"""The services a robot's control loop runs through: a restart of one leaves a gap in every period figure."""


def run_figures(
    *,
    robots: list[str],
    simulated: list[str],
    reporting: set[str],
    commanded: set[str],
    steps: dict[str, int],
    sims: dict[str, RobotSimHealth | None],
    lockstep: bool,
    simulated_steps: int,
    killed_at_shutdown: dict[str, str],
    restarts: dict[str, int],
) -> VerdictFigures:
    """The verdict's figures of a run: ``reporting``, the robots an odometry was heard from (an outside
    robot that never showed up was never there to command: it is counted apart, in ``absent``);
    ``steps``, each robot's complete control steps heard (the monitor's metrics); ``sims``, each robot-sim
    of the run's final health (None: it logged none); ``simulated_steps``, the control periods of the time
    simulated (lockstep's steps to expect of each robot); ``restarts``, per service.

    A restart of a service of the loop (``LOOP_ROLES``) leaves the robots braking, their periods missed and
    their steps lost for as long as it takes (seconds); and a restarted robot-sim's final health holds only
    its last process's periods. The period checks are then skipped, saying so: the restarts are in the
    summary, and whether the fleet healed is in the robots' metrics and the other checks."""
    why: dict[str, str] = {}
    restarted = {name: n for name, n in restarts.items() if n and name.startswith(LOOP_ROLES)}
    answers = [h for h in sims.values() if h is not None]
    silent = sorted(name for name, h in sims.items() if h is None)
    if restarted:
        told = ", ".join(f"{name} {n}" for name, n in sorted(restarted.items()))
        gap = f"restarted ({told}): a restart's gap is not held against the run"
        why = dict.fromkeys(("braking", "missed_periods", "dropped_steps"), gap)
    if not sims:
        why.setdefault("braking", "no robot-sim (outside robots only)")
        why.setdefault("missed_periods", "no robot-sim (outside robots only)")
    elif silent:
        for check in ("braking", "missed_periods"):
            why.setdefault(check, f"{', '.join(silent)} logged no final health")
    if lockstep:
        why.setdefault("braking", "lockstep: a robot waits for its command, it never brakes for want of one")
        why.setdefault("missed_periods", "lockstep: a step waits for its commands, there is no deadline to miss")
    if not simulated:
        why.setdefault("dropped_steps", "no simulated robot (outside robots keep their own clock)")
    elif silent and not lockstep:
        why.setdefault("dropped_steps", f"{', '.join(silent)} logged no final health")
    performance = [h.performance for h in answers]
    robot_periods = sum(p.periods + p.waiting_periods for p in performance)
    # Real time: the steps the robot-sims ran, one per robot and tick (a robot-sim that started late ran
    # fewer: its robots' paths started late, which their errors show). Lockstep: every step of the time.
    expected = len(simulated) * simulated_steps if lockstep else robot_periods
    own = set(simulated)
    outside = [rid for rid in robots if rid not in own]
    return VerdictFigures(
        robots=[rid for rid in robots if rid in own or rid in reporting],
        commanded=commanded,
        absent=[rid for rid in outside if rid not in reporting],
        robot_periods=robot_periods if "braking" not in why else None,
        braking_periods=sum(p.braking_periods for p in performance) if "braking" not in why else None,
        periods=sum(p.periods for p in performance) if "missed_periods" not in why else None,
        missed_periods=sum(p.missed_periods for p in performance) if "missed_periods" not in why else None,
        expected_steps=expected if "dropped_steps" not in why else None,
        steps=sum(steps.get(rid, 0) for rid in simulated) if "dropped_steps" not in why else None,
        edge_steps=0 if lockstep else EDGE_STEPS * len(simulated),
        killed_at_shutdown=killed_at_shutdown,
        why_missing=why,
    )
