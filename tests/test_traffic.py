"""Shared space, the pure logic (docs/traffic.md): the [traffic] table, the grid search against the
obvious all-pairs one, the wait-for cycles, the rate bounds, and the planner's references of a crossing
and a head-on pair (its own belief: the closed loops are tests/test_traffic_fleet.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from traffic_scenarios import crossing, fleet_of, generated_spread, head_on

from zentrack.cli.fleet import _traffic_rows, deadlocks_of
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import decode_fleet
from zentrack.schemas.health import HealthAnswer, PlannerHealth
from zentrack.services.core.paths import RobotPaths
from zentrack.services.core.traffic import (
    allowed_rate,
    covered,
    rate_interval,
    refuse_overlapping_starts,
    shared_sections,
    waiting_cycles,
)
from zentrack.services.planner.logic import PlannerLogic

pytestmark = pytest.mark.timeout(60)

DT, A_MAX, BETA_MAX = 0.02, 0.3, 1.2


def test_traffic_is_on_by_default_with_documented_defaults() -> None:
    fleet = decode_fleet('[[robots]]\nid = "r1"\n')
    assert fleet.traffic.mode == "reserve" and fleet.traffic.margin == 0.1
    assert fleet.traffic.horizon == 8.0 and fleet.traffic.check_every == 10
    assert fleet.robots[0].robot_radius == 0.3


@pytest.mark.parametrize(
    ("text", "where", "words"),
    [
        ('[traffic]\nmargin = -0.1\n[[robots]]\nid = "r1"\n', "fleet.toml:2", "traffic.margin must be 0"),
        ('[traffic]\nmargin = nan\n[[robots]]\nid = "r1"\n', "fleet.toml:2", "finite"),
        ('[traffic]\nhorizon = 0.0\n[[robots]]\nid = "r1"\n', "fleet.toml:2", "traffic.horizon"),
        ('[traffic]\ncheck_every = 0\n[[robots]]\nid = "r1"\n', "fleet.toml:2", "traffic.check_every"),
        ('[traffic]\nmode = "sometimes"\n[[robots]]\nid = "r1"\n', "fleet.toml:2", "reserve"),
        ('[traffic]\nlanes = 2\n[[robots]]\nid = "r1"\n', "fleet.toml:2", "lanes"),
        ('[[robots]]\nid = "r1"\nrobot_radius = -0.3\n', "fleet.toml:3", "robot_radius must be > 0"),
        ('[[robots]]\nid = "r1"\nrobot_radius = inf\n', "fleet.toml:3", "robot_radius must be finite"),
    ],
)
def test_bad_traffic_input_names_the_field_and_line(text: str, where: str, words: str) -> None:
    with pytest.raises(ConfigError) as caught:
        decode_fleet(text, source="fleet.toml")
    assert where in str(caught.value) and words in str(caught.value), str(caught.value)


def test_robots_that_start_overlapping_are_refused_with_both_ids() -> None:
    text = '[[robots]]\nid = "r1"\nex0 = 0.0\ney0 = 0.0\n[[robots]]\nid = "r2"\nx0 = 0.5\nex0 = 0.0\ney0 = 0.0\n'
    fleet = decode_fleet(text)
    with pytest.raises(ConfigError, match=r"robots 'r1' and 'r2' start overlapping: centres 0\.5 m apart"):
        PlannerLogic(fleet, epoch=0.0)
    refuse_overlapping_starts(decode_fleet('[traffic]\nmode = "off"\n' + text))  # off: no footprints to keep


def sections_by_all_pairs(x: np.ndarray, y: np.ndarray, reach: np.ndarray) -> dict[tuple[int, int], tuple[int, int]]:
    """The slow, obvious version: every sample of every pair of robots."""
    found = {}
    robots = x.shape[1]
    for i in range(robots):
        for k in range(i + 1, robots):
            gaps = np.hypot(x[:, i, None] - x[None, :, k], y[:, i, None] - y[None, :, k])
            close = np.argwhere(gaps < reach[i] + reach[k])
            if len(close):
                found[(i, k)] = (int(close[:, 0].min()), int(close[:, 1].min()))
    return found


@pytest.mark.parametrize("seed", range(6))
def test_the_grid_search_finds_what_all_pairs_find(seed: int) -> None:
    rng = np.random.default_rng(seed)
    robots, samples = 40, 12
    start = rng.uniform(-15, 15, size=(2, robots))
    heading = rng.uniform(-math.pi, math.pi, size=robots)
    speed = rng.choice([0.0, 0.5, 1.0], size=robots)  # resting robots: every sample in one cell
    along = np.arange(samples)[:, None] * 0.25 * speed[None, :]
    x, y = start[0] + along * np.cos(heading), start[1] + along * np.sin(heading)
    reach = rng.uniform(0.2, 0.6, size=robots)
    got = shared_sections(x, y, reach)
    found = {
        (int(i), int(k)): (int(a), int(b))
        for i, k, a, b in zip(got.first, got.second, got.entry_first, got.entry_second, strict=True)
    }
    assert found == sections_by_all_pairs(x, y, reach)
    assert found, "the case meets no section: it tests nothing"


def test_a_cycle_of_waits_is_a_deadlock_and_a_chain_is_not() -> None:
    # 0 → 1 → 2 → 0 is a cycle; 3 waits on the cycle; 4 → 5 is a chain; 6 ↔ 7 head-on.
    waiter = np.array([0, 1, 2, 3, 4, 6, 7])
    leader = np.array([1, 2, 0, 0, 5, 7, 6])
    assert waiting_cycles(waiter, leader, 8) == [[0, 1, 2], [6, 7]]
    assert waiting_cycles(np.array([0, 1]), np.array([1, 2]), 3) == []


def test_braking_from_the_allowed_rate_stays_within_the_room() -> None:
    brake = np.full(200, 0.003)
    room = np.linspace(0.0, 5.0, 200)
    rate = allowed_rate(room, brake, DT)
    assert np.all(rate >= 0) and np.all(rate <= 1)
    moving = rate > 0  # at rest, (T3)'s bound keeps its ρ/8 of slack
    assert np.all(covered(rate, brake, DT)[moving] <= room[moving] + 1e-12)
    # The braking itself, period by period: ρ per step down to 0.
    for r, b, limit in zip(rate.tolist(), brake.tolist(), room.tolist(), strict=True):
        run, here = 0.0, r
        while here > 0:
            run += here * DT
            here = max(0.0, here - b)
        assert run <= limit + 1e-9


def test_the_rate_interval_keeps_each_step_within_half_the_box() -> None:
    rng = np.random.default_rng(3)
    v_path, omega_path = rng.uniform(0, 2, 500), rng.uniform(-1, 1, 500)
    rate = rng.uniform(0, 1, 500)
    v_ref, omega_ref = v_path * rate, omega_path * rate
    accel, turn = np.full(500, 0.5 * A_MAX * DT), np.full(500, 0.5 * BETA_MAX * DT)
    lo, hi = rate_interval(v_path, omega_path, v_ref, omega_ref, accel, turn)
    assert np.all(lo <= rate) and np.all(rate <= hi)  # holding the rate is always allowed
    for r in (lo, hi):
        assert np.all(np.abs(v_path * r - v_ref) <= accel * (1 + 1e-8))
        assert np.all(np.abs(omega_path * r - omega_ref) <= turn * (1 + 1e-8))


def planned(fleet_robots: list, mode: str, steps: int) -> tuple[PlannerLogic, np.ndarray]:
    """(K, 5, N) references of the planner's steps 0 … K − 1."""
    planner = PlannerLogic(fleet_of(fleet_robots, mode), epoch=0.0)
    return planner, np.stack([np.stack(planner.step(k, wire="columns").values) for k in range(steps)])


def test_traffic_off_and_traffic_that_meets_no_one_leave_the_references_bit_for_bit() -> None:
    robots = generated_spread()
    paths = RobotPaths(robots)
    _, off = planned(robots, "off", 300)
    _, reserve = planned(robots, "reserve", 300)
    assert np.array_equal(off, reserve)
    for k in (0, 1, 157, 299):
        assert np.array_equal(off[k], np.stack(paths.at(k * DT)))
    _, crossed_off = planned(crossing(), "off", 50)
    assert np.array_equal(crossed_off[49], np.stack(RobotPaths(crossing()).at(49 * DT)))


def test_a_crossing_is_passed_one_after_the_other_within_half_the_box() -> None:
    planner, ref = planned(crossing(), "reserve", 1750)
    gap = np.hypot(ref[:, 0, 0] - ref[:, 0, 1], ref[:, 1, 0] - ref[:, 1, 1])
    assert gap.min() >= 0.3 + 0.3 + 0.1, gap.min()
    steps = np.abs(np.diff(ref, axis=0))
    assert steps[:, 3].max() <= 0.5 * A_MAX * DT * (1 + 1e-8)
    assert steps[:, 4].max() <= 0.5 * BETA_MAX * DT * (1 + 1e-8)
    assert ref[-1, 0, 0] > 15.0 and ref[-1, 1, 1] > 5.0  # both through: a went first, b after
    assert planner.deadlocks() == []


def test_head_on_is_a_deadlock_at_rest_apart_and_reported() -> None:
    planner, ref = planned(head_on(), "reserve", 900)
    assert planner.deadlocks() == [["a", "b"]]
    states = planner.robot_states()
    assert {states["a"].traffic, states["b"].traffic} == {"deadlock: waiting for b", "deadlock: waiting for a"}
    assert np.all(ref[-50:, 3] == 0.0) and np.all(ref[-50:, 4] == 0.0)  # at rest, not creeping
    gap = np.hypot(*(ref[-1, :2, 0] - ref[-1, :2, 1]))
    assert gap > 0.3 + 0.3 + 0.1, gap


def planner_health(name: str, planner: PlannerLogic) -> PlannerHealth:
    return PlannerHealth(
        name=name, fleet="shared", clock="lockstep", scheduling="normal", uptime_s=1.0, received=0, sent=0,
        rejected={}, robots=planner.robot_states(), deadlocks=planner.deadlocks() or None,
    )  # fmt: skip


def test_fleet_status_shows_who_waits_and_the_deadlocks_once() -> None:
    planner, _ = planned(head_on(), "reserve", 900)
    answers: list[HealthAnswer] = [planner_health("planner-0", planner), planner_health("planner-1", planner)]
    assert deadlocks_of(answers) == [["a", "b"]]  # every shard's planner sees the whole fleet's: said once
    table = _traffic_rows(answers)
    assert table is not None and table.row_count == 4 and table.caption == "deadlocks: a, b"
    crossed, _ = planned(crossing(), "reserve", 10)
    assert _traffic_rows([planner_health("planner", crossed)]) is None  # no one held back yet


def test_a_new_mission_for_a_robot_in_a_deadlock_takes_effect_at_once_and_ends_it() -> None:
    """A mission starts where its robot's reference is in its own path time (held back by traffic), so a
    robot at rest in a deadlock given a way out goes at once; both then pass, inside half the box."""
    import msgspec

    from zentrack.schemas.missions import Waypoints

    planner = PlannerLogic(fleet_of(head_on(), "reserve"), epoch=0.0)
    refs = [np.stack(planner.step(k, wire="columns").values) for k in range(900)]
    assert planner.deadlocks() == [["a", "b"]]
    held = refs[-1][:3, 1].copy()  # b, at rest where the deadlock holds it
    assert refs[-1][3, 1] == 0.0
    # b steps aside, slowly (a tight turn, radius 0.8 m, clear of a), off the line and back past its start.
    aside = Waypoints(points=[(float(held[0]) + 1.0, 2.0), (float(held[0]) + 3.0, 2.0)], speed=0.2)
    pending, refusal = planner.missions.check("b", msgspec.json.encode(aside))
    assert pending is not None, refusal
    reply, _ = planner.missions.take(pending, 900)
    assert reply.accepted and reply.step == 900
    refs += [np.stack(planner.step(k, wire="columns").values) for k in range(900, 3000)]
    ref = np.stack(refs)
    assert np.allclose(ref[900, :3, 1], held, atol=1e-9)  # continuous where it rested
    steps = np.abs(np.diff(ref, axis=0))
    assert steps[:, 3].max() <= 0.5 * A_MAX * DT * (1 + 1e-8) and steps[:, 4].max() <= 0.5 * BETA_MAX * DT * (1 + 1e-8)
    assert planner.deadlocks() == []
    assert ref[-1, 3, 1] == 0.0 and np.hypot(ref[-1, 0, 1] - held[0] - 3.0, ref[-1, 1, 1] - 2.0) < 1e-3  # b arrived
    gap = np.hypot(ref[:, 0, 0] - ref[:, 0, 1], ref[:, 1, 0] - ref[:, 1, 1])
    assert gap.min() >= 0.3 + 0.3 + 0.1, gap.min()
    assert planner.missions.status(1, 2999).state == "done"
