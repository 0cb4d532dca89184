"""The launcher's verdict (``fleet.verdict``): each check's reason, its threshold's boundary, skipped checks.

A figure at its threshold passes and one just above fails; a reason is a sentence with the run's numbers;
the reasons come in the order of ``CHECKS``; a check the run has no figure for is skipped and says why
(lockstep, outside robots only, a restart of a loop service, a robot-sim without a final health).
"""

from __future__ import annotations

import msgspec
import pytest

from zentrack.schemas.health import RobotSimHealth, RobotSimPerformance
from zentrack.services.fleet.verdict import CHECKS, Thresholds, VerdictFigures, run_figures, verdict

ROBOTS = [f"r{i}" for i in range(1000)]


def figures(**changes: object) -> VerdictFigures:
    """A healthy run of 1,000 simulated robots, 1,000 periods each, with ``changes``."""
    healthy: dict[str, object] = {
        "robots": ROBOTS, "commanded": set(ROBOTS), "robot_periods": 1_000_000, "braking_periods": 0,
        "periods": 1_000_000, "missed_periods": 0, "expected_steps": 1_000_000, "steps": 1_000_000,
    }  # fmt: skip
    return VerdictFigures(**(healthy | changes))  # type: ignore[arg-type]


def test_a_healthy_run_has_no_reason_and_skips_nothing() -> None:
    judged = verdict(figures(), Thresholds())
    assert judged.healthy and judged.reasons == [] and judged.skipped == {}
    out = judged.to_json()
    assert out["healthy"] is True and out["thresholds"] == {
        "max_braking_pct": 2.0, "max_missed_pct": 2.0, "max_dropped_pct": 5.0, "max_never_commanded": 0,
        "allow_killed_at_shutdown": False,
    }  # fmt: skip
    assert out["measured"] == {"never_commanded": 0, "outside_robots_never_heard": 0, "braking": 0.0,
                               "missed_periods": 0.0, "dropped_steps": 0.0, "killed_at_shutdown": []}  # fmt: skip


def test_robots_that_never_received_a_command_are_counted_and_named() -> None:
    never = {"r3", "r17"} | {f"r{i}" for i in range(100, 110)}
    judged = verdict(figures(commanded=set(ROBOTS) - never), Thresholds())
    assert judged.reasons == [
        "12 of 1,000 robots never received a command (r3, r17, r100, r101, r102, r103, r104, r105, r106, r107 "
        "and 2 more)"
    ]
    allowed = verdict(figures(commanded=set(ROBOTS) - never), Thresholds(max_never_commanded=12))
    assert allowed.healthy
    one_over = verdict(figures(commanded=set(ROBOTS) - never), Thresholds(max_never_commanded=11))
    assert one_over.reasons[0].endswith("and 2 more; threshold 11)")


@pytest.mark.parametrize(
    ("check", "changes", "sentence"),
    [
        ("braking", {"braking_periods": 82_000}, "robots braked for missing commands 8.2 % of robot-periods "
         "(82,000 of 1,000,000; threshold 2 %)"),
        ("missed_periods", {"missed_periods": 31_000}, "robot-sim missed 3.1 % of periods "
         "(31,000 of 1,000,000; threshold 2 %)"),
        ("dropped_steps", {"steps": 900_000}, "no complete control step was heard for 10.0 % of the simulated "
         "robots' steps (100,000 of 1,000,000; threshold 5 %)"),
    ],
)  # fmt: skip
def test_each_share_gives_its_sentence_with_the_numbers(check: str, changes: dict[str, int], sentence: str) -> None:
    judged = verdict(figures(**changes), Thresholds())
    assert judged.reasons == [sentence]
    assert not judged.healthy


@pytest.mark.parametrize(
    ("field", "threshold"),
    [("braking_periods", "max_braking_pct"), ("missed_periods", "max_missed_pct")],
)
def test_a_share_at_its_threshold_passes_and_one_period_more_fails(field: str, threshold: str) -> None:
    at = figures(**{field: 20_000})  # 2 % of 1,000,000
    assert verdict(at, Thresholds()).healthy
    assert not verdict(figures(**{field: 20_001}), Thresholds()).healthy
    assert not verdict(figures(**{field: 1}), Thresholds(**{threshold: 0.0})).healthy
    assert verdict(figures(**{field: 0}), Thresholds(**{threshold: 0.0})).healthy


def test_dropped_steps_at_the_threshold_pass_and_more_steps_than_expected_are_none_dropped() -> None:
    assert verdict(figures(steps=950_000), Thresholds()).healthy
    assert not verdict(figures(steps=949_999), Thresholds()).healthy
    judged = verdict(figures(steps=1_000_004), Thresholds(max_dropped_pct=0.0))  # the last step's odometry
    assert judged.healthy and judged.measured["dropped_steps"] == 0.0


def test_a_service_killed_at_shutdown_fails_the_run_unless_allowed() -> None:
    killed = {"controller": "SIGKILL", "planner": "SIGTERM"}
    judged = verdict(figures(killed_at_shutdown=killed), Thresholds())
    assert judged.reasons == [
        "controller had to be killed at shutdown (did not stop on SIGINT within the grace period; sent SIGKILL); "
        "planner had to be killed at shutdown (did not stop on SIGINT within the grace period; sent SIGTERM)"
    ]
    assert verdict(figures(killed_at_shutdown=killed), Thresholds(allow_killed_at_shutdown=True)).healthy


def test_reasons_come_in_the_order_of_the_checks() -> None:
    everything = figures(
        commanded=set(ROBOTS[1:]), braking_periods=500_000, missed_periods=500_000, steps=1,
        killed_at_shutdown={"controller": "SIGKILL"},
    )  # fmt: skip
    reasons = verdict(everything, Thresholds()).reasons
    starts = ["1 of 1,000 robots never", "robots braked", "robot-sim missed", "no complete control step",
              "controller had to be killed"]  # fmt: skip
    assert len(reasons) == len(CHECKS) == len(starts)
    assert all(reason.startswith(start) for reason, start in zip(reasons, starts, strict=True)), reasons


def sim_health(*, periods: int, missed: int, waiting: int, braking: int) -> RobotSimHealth:
    performance = msgspec.convert(
        {"latency_ms": {"count": 0}, "ticks": 10, "periods": periods, "missed_periods": missed,
         "missed_fraction": 0.0, "waiting_periods": waiting, "tick_overruns": 0, "braking_periods": braking},
        RobotSimPerformance,
    )  # fmt: skip
    return RobotSimHealth(name="robot-sim", fleet="f", clock="real-time", scheduling="normal", uptime_s=1.0,
                          received=0, sent=0, rejected={}, wire="columns", performance=performance)  # fmt: skip


def run(**changes: object) -> VerdictFigures:
    """``run_figures`` of a real-time run of r0, r1 (simulated) and o1 (outside), with ``changes``."""
    given: dict[str, object] = {
        "robots": ["r0", "r1", "o1"], "simulated": ["r0", "r1"], "reporting": {"r0", "r1", "o1"},
        "commanded": {"r0", "r1", "o1"},
        "steps": {"r0": 100, "r1": 98, "o1": 40},
        "sims": {"robot-sim": sim_health(periods=180, missed=3, waiting=20, braking=2)},
        "lockstep": False, "simulated_steps": 100, "killed_at_shutdown": {},
        "restarts": {"planner": 0, "controller": 0, "robot-sim": 0, "recorder": 0},
    }  # fmt: skip
    return run_figures(**(given | changes))  # type: ignore[arg-type]


def test_run_figures_add_up_the_robot_sims_and_the_simulated_robots_steps() -> None:
    f = run(sims={"robot-sim-0": sim_health(periods=90, missed=1, waiting=10, braking=2),
                  "robot-sim-1": sim_health(periods=90, missed=2, waiting=10, braking=3)})  # fmt: skip
    assert (f.robot_periods, f.braking_periods, f.periods, f.missed_periods) == (200, 5, 180, 3)
    # The steps the robot-sims ran (one per robot and tick); the outside robot's are not counted.
    assert (f.expected_steps, f.steps) == (200, 198)
    assert f.why_missing == {}
    late = run(sims={"robot-sim": sim_health(periods=150, missed=0, waiting=10, braking=0)})
    assert late.expected_steps == 160  # a robot-sim that started late: only the steps it ran are expected


def test_lockstep_expects_every_step_of_the_time_simulated() -> None:
    f = run(lockstep=True, steps={"r0": 100, "r1": 90})
    assert (f.expected_steps, f.steps) == (200, 190)


def test_lockstep_skips_the_period_checks_and_says_why() -> None:
    judged = verdict(run(lockstep=True), Thresholds(max_braking_pct=0.0, max_missed_pct=0.0))
    assert judged.healthy
    assert list(judged.skipped) == ["braking", "missed_periods"]
    assert all(why.startswith("lockstep: ") for why in judged.skipped.values())


def test_an_outside_robot_is_held_to_a_command_once_it_showed_up() -> None:
    never_came = verdict(run(reporting={"r0", "r1"}, commanded={"r0", "r1"}), Thresholds())
    assert never_came.healthy and never_came.measured["outside_robots_never_heard"] == 1
    came = verdict(run(commanded={"r0", "r1"}), Thresholds())
    assert came.reasons == ["1 of 3 robots never received a command (o1)"]
    # A simulated robot is held to one whether or not its odometry was heard.
    silent = verdict(run(reporting={"o1"}, commanded={"r0", "o1"}), Thresholds())
    assert silent.reasons[0] == "1 of 3 robots never received a command (r1)"


def test_a_fleet_of_outside_robots_only_skips_every_robot_sim_check() -> None:
    nobody = verdict(run(robots=["o1"], simulated=[], reporting=set(), commanded=set(), sims={}), Thresholds())
    assert nobody.healthy and nobody.skipped["never_commanded"] == "no simulated robot, and no outside robot showed up"
    f = run(robots=["o1"], simulated=[], reporting={"o1"}, commanded=set(), sims={})
    judged = verdict(f, Thresholds())
    assert judged.reasons == ["1 of 1 robots never received a command (o1)"]
    assert judged.skipped == {
        "braking": "no robot-sim (outside robots only)",
        "missed_periods": "no robot-sim (outside robots only)",
        "dropped_steps": "no simulated robot (outside robots keep their own clock)",
    }
    assert "braking" not in judged.measured


def test_a_restart_of_a_loop_service_skips_the_period_checks_and_the_recorders_does_not() -> None:
    restarted = run(restarts={"planner": 0, "controller-1": 2, "robot-sim": 0, "recorder": 1})
    judged = verdict(restarted, Thresholds(max_braking_pct=0.0, max_missed_pct=0.0, max_dropped_pct=0.0))
    assert judged.healthy
    assert set(judged.skipped) == {"braking", "missed_periods", "dropped_steps"}
    assert judged.skipped["braking"] == "restarted (controller-1 2): a restart's gap is not held against the run"
    recorder_only = run(restarts={"controller": 0, "recorder": 1})
    assert verdict(recorder_only, Thresholds(max_braking_pct=0.0)).reasons[0].startswith("robots braked")


def test_a_robot_sim_without_a_final_health_skips_the_robot_sim_checks() -> None:
    f = run(sims={"robot-sim-0": sim_health(periods=90, missed=1, waiting=10, braking=2), "robot-sim-1": None})
    judged = verdict(f, Thresholds())
    assert judged.skipped == dict.fromkeys(("braking", "missed_periods", "dropped_steps"),
                                           "robot-sim-1 logged no final health")  # fmt: skip
    assert judged.reasons == []
