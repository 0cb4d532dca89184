"""The ``trajectory`` mission: joined from any reference state within half the box, followed at its
samples, ended at rest; and every bad one refused with what is wrong."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fleet_helpers import free_port, robot_table, run_cli, start_mission_fleet, write_fleet
from support import wait_for
from test_fleet_lockstep import read_csv

from zentrack.cli.mission import read_trajectory_mission
from zentrack.schemas.config import ControllerParams, RobotSpec
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import load_fleet
from zentrack.schemas.missions import (
    MAX_TRAJECTORY_SAMPLES,
    Goto,
    ScriptedMission,
    Trajectory,
    decode_mission,
    speed_problem,
)
from zentrack.services.core.mission_plan import State, plan_mission
from zentrack.services.core.simulation import simulate_trace

PARAMS = ControllerParams()
Row = tuple[float, float, float, float, float, float]


def sampled(start: tuple[float, float, float], count: int, *, dt: float = 0.02, cruise: float = 0.8,
            accel: float = 0.1, turn: float = 0.3, stop_at_end: bool = True) -> list[Row]:  # fmt: skip
    """Samples every ``dt`` of a smooth drive from rest: v ramps to ``cruise`` at ``accel``, ω swings
    sinusoidally (its rate within β_max / 4), each row the exact arc of the row before (eqs. 10-11)."""
    x, y, theta = start
    v = omega = 0.0
    rows: list[Row] = []
    for k in range(count):
        t = k * dt
        rows.append((t, x, y, theta, v, omega))
        braking = stop_at_end and k >= count - int(cruise / (accel * dt)) - 2
        v_next = v + float(np.clip((0.0 if braking else cruise) - v, -accel * dt, accel * dt))
        target = turn * math.sin(0.4 * t) * v_next / cruise
        omega_next = omega + float(np.clip(target - omega, -0.25 * PARAMS.beta_max * dt, 0.25 * PARAMS.beta_max * dt))
        half = 0.5 * omega * dt
        chord = v * dt * (math.sin(half) / half if half else 1.0)
        x, y, theta = x + chord * math.cos(theta + half), y + chord * math.sin(theta + half), theta + omega * dt
        v, omega = v_next, omega_next
    return rows


def test_the_plan_joins_from_any_state_follows_the_samples_and_ends_at_rest_within_half_the_box() -> None:
    rng = np.random.default_rng(7)
    rows = sampled((4.0, -2.0, 0.8), 1200, stop_at_end=False)
    mission = Trajectory(samples=rows)
    dt = PARAMS.dt
    for _ in range(6):
        start = State(*rng.uniform(-5, 5, 2), rng.uniform(-3, 3), rng.uniform(-0.8, 1.2), rng.uniform(-0.3, 0.3))
        t_start = 100 * dt
        plan = plan_mission(mission, start, t_start, PARAMS, 1.0)
        s = plan.segments
        t = t_start + np.arange(math.ceil((plan.done_at - t_start) / dt) + 3) * dt
        ref = s.at(t)
        assert (ref.x[0], ref.y[0], ref.theta[0]) == pytest.approx((start.x, start.y, start.theta), abs=1e-12)
        # The step into the plan's first period counts too: from the state it started from.
        v, omega = np.append(start.v, ref.v), np.append(start.omega, ref.omega)
        assert np.abs(np.diff(v)).max() <= 0.5 * PARAMS.a_max * dt * (1 + 1e-6)
        assert np.abs(np.diff(omega)).max() <= 0.5 * PARAMS.beta_max * dt * (1 + 1e-6)
        # Continuous: each period's move is at most the fastest speed times dt (no jump).
        assert np.hypot(np.diff(ref.x), np.diff(ref.y)).max() <= 1.2 * dt + 1e-6
        # At its sample times, from where the join (a goto to the first sample) ends, it is at the samples.
        joined = plan_mission(Goto(x=rows[0][1], y=rows[0][2], theta=rows[0][3]), start, t_start, PARAMS, 1.0).done_at
        at = s.at(joined + np.array([r[0] for r in rows]))
        for i, column in enumerate((at.x, at.y)):
            assert np.abs(column - np.array([r[i + 1] for r in rows])).max() <= 1e-6
        end = s.at(plan.done_at + 10.0)
        assert end.v == 0.0 and end.omega == 0.0
        assert plan.length > 0.0 and plan.distance_to_go(plan.done_at) == 0.0
        assert plan.distance_to_go(t_start) == pytest.approx(plan.length)


def test_a_robot_follows_a_trajectory_mission_within_5_cm_inside_the_box() -> None:
    # An idle robot, 1 m and 0.3 rad from the trajectory's start: the join, then 10 s of samples.
    rows = sampled((1.0, 0.5, 0.3), 500, cruise=0.5, accel=0.14)
    specs = [RobotSpec(id="r", path="idle")]
    missions = [ScriptedMission(at=0.1, robot="r", trajectory=Trajectory(samples=rows))]
    trace = simulate_trace(specs, PARAMS, duration=22.0, missions=missions)
    last = rows[-1]
    assert math.hypot(trace.x[-1, 0] - last[1], trace.y[-1, 0] - last[2]) < 0.05
    assert abs(trace.v[-1, 0]) < 1e-3
    error = np.hypot(trace.x[:, 0] - trace.x_ref[:, 0], trace.y[:, 0] - trace.y_ref[:, 0])
    assert error.max() < 0.05, error.max()
    assert np.abs(trace.a).max() <= PARAMS.a_max + 1e-12 and np.abs(trace.beta).max() <= PARAMS.beta_max + 1e-12


def _payload(rows: list[list[float]], **extra: object) -> bytes:
    return msgspec.json.encode({"kind": "trajectory", "samples": rows, **extra})


@pytest.mark.parametrize(
    ("rows", "words"),
    [
        ([], "length >= 2"),
        ([[0, 0, 0, 0, 0, 0]], "length >= 2"),
        ([[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]], "t must increase"),
        ([[0, 0, 0, 0, 0, 0], [-1, 0, 0, 0, 0, 0]], "t must increase"),
        ([[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0]], "length 6"),
        ([[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 1e300, 0]], "$.samples[1][4]"),
        ([[0, 0, 0, 0, 0.5, 0], [1, 0.5, 0, 0, 0.5, 0]], "starts at rest"),
        ([[0, 0, 0, 0, 0, 0], [1, 3, 0, 0, 0, 0]], "kinematically inconsistent"),
    ],
)
def test_a_bad_trajectory_is_refused_as_malformed_with_what_is_wrong(rows: list[list[float]], words: str) -> None:
    with pytest.raises(msgspec.ValidationError) as caught:
        decode_mission(_payload(rows))
    assert words in str(caught.value), str(caught.value)
    with pytest.raises(msgspec.DecodeError):
        decode_mission(b'{"kind": "trajectory", "samples": [[0, 0, 0, 0, 0, 0], [NaN, 0, 0, 0, 0, 0]]}')


def test_a_trajectory_is_bounded_in_samples_and_its_speeds_by_the_robot() -> None:
    rest = [[0.02 * i, 0.0, 0.0, 0.0, 0.0, 0.0] for i in range(MAX_TRAJECTORY_SAMPLES + 1)]
    with pytest.raises(msgspec.ValidationError, match=f"length <= {MAX_TRAJECTORY_SAMPLES}"):
        decode_mission(_payload(rest))
    fast = Trajectory(samples=[(0, 0, 0, 0, 0, 0), (1, 0, 0, 0, 3.0, 0), (2, 3, 0, 0, 3.0, 0)])
    assert "samples[1] (t = 1): |v| = 3 m/s is above the robot's max_speed 2" == speed_problem(fast, 2.0)


@pytest.mark.parametrize(
    ("rows", "words"),
    [
        # v from 0 to 0.5 m/s in 1 s: 0.5 m/s², above a_max / 2.
        ([(0, 0, 0, 0, 0, 0), (1, 0, 0, 0, 0.5, 0), (2, 0.5, 0, 0, 0.5, 0)], "v changes at 0.5 m/s²"),
        # ω from 0 to 1 rad/s in 1 s at rest: above β_max / 2.
        ([(0, 0, 0, 0, 0, 0), (1, 0, 0, 0, 0, 1.0), (2, 0, 0, 1.0, 0, 1.0)], "omega changes at 1 rad/s²"),
        # Within the rate, but one step of 0.1 m/s at one instant: samples 1 s apart step at once.
        ([(0, 0, 0, 0, 0, 0), (1, 0, 0, 0, 0.1, 0), (2, 0.1, 0, 0, 0.1, 0)], "in one control period"),
    ],
)
def test_a_trajectory_beyond_half_the_box_is_unplannable(rows: list[Row], words: str) -> None:
    with pytest.raises(ValueError, match="trajectory samples") as caught:
        plan_mission(Trajectory(samples=rows), State(0, 0, 0, 0, 0), 0.0, PARAMS, 1.0)
    assert words in str(caught.value), str(caught.value)


def test_the_cli_reads_a_trajectory_file_with_the_line_of_a_mistake(tmp_path: Path) -> None:
    good = tmp_path / "t.csv"
    rows = sampled((0.0, 0.0, 0.0), 50)
    good.write_text("t,x,y,theta,v,omega\n" + "".join(",".join(repr(c) for c in r) + "\n" for r in rows))
    mission = read_trajectory_mission(good, 0.5, True)
    assert mission.samples[-1] == pytest.approx(rows[-1]) and mission.speed == 0.5 and mission.append
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,theta,v,omega\n0,0,0,0,0,0\n0,0,0,0,0,0\n")
    with pytest.raises(ConfigError, match=r"bad.csv:3: .*t must increase"):
        read_trajectory_mission(bad, None, False)
    bad.write_text("t,x,y,theta,v,omega\n0,0,0,0,1,0\n1,1,0,0,1,0\n")
    with pytest.raises(ConfigError, match=r"--trajectory .*bad.csv: samples\[0\]: .*starts at rest"):
        read_trajectory_mission(bad, None, False)


def test_the_fleet_file_gives_a_trajectory_mission_with_the_line_of_a_mistake(tmp_path: Path) -> None:
    head = 'name = "m"\n[[robots]]\nid = "r1"\npath = "idle"\n[[missions]]\nat = 1.0\nrobot = "r1"\n'
    fleet = tmp_path / "f.toml"
    fleet.write_text(head + "trajectory = { samples = [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0.01, 0]] }\n")
    assert load_fleet(fleet).missions[0].mission == Trajectory(samples=[(0, 0, 0, 0, 0, 0), (1, 0, 0, 0, 0.01, 0)])
    fleet.write_text(head + "trajectory = { samples = [[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]] }\n")
    with pytest.raises(ConfigError, match=r"f.toml:8.*t must increase"):
        load_fleet(fleet)
    fleet.write_text(head + "trajectory = { samples = [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 5, 0], [2, 5, 0, 0, 5, 0]] }\n")
    with pytest.raises(ConfigError, match=r"samples\[1\] .*max_speed 2"):
        load_fleet(fleet)


@pytest.mark.system
@pytest.mark.timeout(150)
def test_a_trajectory_sent_from_the_cli_drives_a_real_time_fleet_robot_to_its_end(tmp_path: Path) -> None:
    """``zentrack mission send ROBOT --trajectory FILE.csv`` to a running real-time fleet: accepted, done,
    and the robot rests within 5 cm of the last sample, inside the box."""
    rows = sampled((0.0, 0.0, 0.0), 300, cruise=0.4, accel=0.14)  # from where the idle robot is
    csv = tmp_path / "t.csv"
    csv.write_text("t,x,y,theta,v,omega\n" + "".join(",".join(repr(c) for c in r) + "\n" for r in rows))
    fleet_file = write_fleet(tmp_path / "fleet.toml", "live-trajectory", [robot_table("r", path="idle")])
    port = free_port()
    connect = ("--connect", f"tcp/127.0.0.1:{port}")
    launcher = start_mission_fleet(tmp_path, fleet_file, "live-trajectory", port, duration=20)
    try:
        sent = run_cli("mission", "send", "r", "--trajectory", str(csv), "--json", *connect, timeout=30)
        assert sent.returncode == 0, sent.stderr
        assert json.loads(sent.stdout)["kind"] == "trajectory"

        def done() -> bool:
            status = run_cli("mission", "status", "r", "--json", *connect, timeout=30)
            assert status.returncode == 0, status.stderr
            return bool(json.loads(status.stdout)[0]["state"] == "done")

        wait_for(done, timeout=40, what="the trajectory to be done", interval=1.0)
        assert launcher.wait(timeout=60) == 0, launcher.report()
    finally:
        launcher.stop()
    trace = read_csv(tmp_path / "traces" / "r.csv")
    assert np.hypot(trace["x"][-1] - rows[-1][1], trace["y"][-1] - rows[-1][2]) < 0.05
    assert np.abs(trace["a"]).max() <= 0.3 + 1e-9 and np.abs(trace["beta"]).max() <= 1.2 + 1e-9
