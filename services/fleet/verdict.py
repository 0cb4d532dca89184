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

    robots: list[str]  # every robot of the fleet, in the fleet's order
    commanded: set[str]  # those a valid command was heard for
    robot_periods: int | None = None  # the robot-sims' robot periods (ticks × robots), real time
    braking_periods: int | None = None  # of those, run under the braking command
    periods: int | None = None  # the robot periods that had a command to wait for
    missed_periods: int | None = None  # of those, whose command came late
    expected_steps: int | None = None  # the simulated robots' control steps in the time simulated
    steps: int | None = None  # of those, complete steps (odometry, command, reference) the monitor heard
    killed_at_shutdown: dict[str, str] = field(default_factory=dict)  # service -> the signal it needed
    why_missing: dict[str, str] = field(default_factory=dict)  # check -> why its figure is missing


@dataclass(frozen=True)
class Verdict:
    reasons: list[str]
    skipped: dict[str, str]  # check -> why it was not made
    thresholds: Thresholds

    @property
    def healthy(self) -> bool:
        return not self.reasons

    def to_json(self) -> dict[str, object]:
        """The ``verdict`` object of ``fleet launch --json-out``."""
        return {"healthy": self.healthy, "reasons": self.reasons, "skipped": self.skipped,
                "thresholds": asdict(self.thresholds)}  # fmt: skip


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
    if not figures.robots:
        skipped["never_commanded"] = "no robot"
    elif len(never) > t.max_never_commanded:
        allowed = f"; threshold {t.max_never_commanded}" if t.max_never_commanded else ""
        found["never_commanded"] = (
            f"{len(never):,} of {len(figures.robots):,} robots never received a command ({_names(never)}{allowed})"
        )
    steps, expected = figures.steps, figures.expected_steps
    dropped = None if steps is None or expected is None else max(0, expected - steps)
    shares = {
        "braking": (figures.braking_periods, figures.robot_periods, t.max_braking_pct,
                    "robots braked for missing commands {share} of robot-periods"),
        "missed_periods": (figures.missed_periods, figures.periods, t.max_missed_pct,
                           "robot-sim missed {share} of periods"),
        "dropped_steps": (dropped, expected, t.max_dropped_pct,
                          "no complete control step was heard for {share} of the simulated robots' steps"),
    }  # fmt: skip
    for name, (part, whole, limit, sentence) in shares.items():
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
    reasons = [reason for name in CHECKS if (reason := found.get(name)) is not None]
    return Verdict(reasons, {name: skipped[name] for name in CHECKS if name in skipped}, thresholds)
