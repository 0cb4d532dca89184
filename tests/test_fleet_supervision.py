"""Supervision with real processes: ``fleet launch`` restarts what is killed, or fails as it should.

* One real-time run kills (SIGKILL, by the pid the launcher lists in its log
  folder's ``pids.json``) the controller, the planner, the robot-sim and the
  recorder in turn: each is restarted, every robot keeps to its acceleration
  box while the service is down, every robot is back under 5 cm, the launcher
  exits 0 with the restarts in its JSON, and both parts of the recording pass
  ``zentrack log info`` with no gap beyond the recorder's own down-time.
* ``--restart never``: a killed controller ends the run as it always did.
* Lockstep: a killed controller fails the run, saying why it was not restarted.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from fault_helpers import DT, FLEET_TOML, Observer, assert_acceleration_box, in_order
from fleet_helpers import Started, loopback_endpoint, run_cli, start_cli, zenoh_session
from mcap.reader import make_reader
from support import wait_for

from zentrack.services.core.run_record import robot_run

FLEET = "heal"
A_MAX, BETA_MAX = 0.5, 1.2  # FLEET_TOML's box
THIRD_ROBOT = """
[[robots]]
id = "line2"
path = "line"
y0 = -10.0
v_ref = 0.3
ex0 = 0.0
ey0 = 0.0
etheta0 = 0.0
v0 = 0.3
omega0 = 0.0
"""
ROBOTS = ("line", "circle", "line2")


def fleet_file(tmp_path: Path) -> Path:
    path = tmp_path / "heal.toml"
    path.write_text(FLEET_TOML.format(name=FLEET, dt=DT) + THIRD_ROBOT)
    return path


def pids(log_dir: Path) -> dict[str, int]:
    try:
        return {name: int(pid) for name, pid in json.loads((log_dir / "pids.json").read_text()).items()}
    except (OSError, ValueError):
        return {}


def wait_restarted(log_dir: Path, service: str, old: int, launcher: Started) -> int:
    """The new pid the launcher lists for ``service`` once it has started it again."""

    def restarted() -> bool:
        assert launcher.popen.poll() is None, launcher.report()
        return pids(log_dir).get(service, old) != old

    wait_for(restarted, timeout=15.0, what=f"{service} restarted")
    return pids(log_dir)[service]


def observer_states(observer: Observer, robot_id: str, since: float) -> list[str]:
    """The robot's safety states reported after ``since`` (robot-sim's status key)."""
    return [m.state for m in observer.messages("status", robot_id, since)]


def position_errors(observer: Observer, robot_id: str, since: float) -> np.ndarray:
    columns = robot_run(
        observer.messages("odom", robot_id, since),
        observer.messages("reference", robot_id),
        observer.messages("cmd", robot_id, since),
        time_origin=0.0,
    )
    return np.asarray(np.hypot(columns["e_x"], columns["e_y"]))


def wait_converged(observer: Observer, launcher: Started, *, since: float, timeout: float = 30.0) -> float:
    """Every robot's last 10 control steps after ``since`` under 5 cm."""

    def converged() -> bool:
        assert launcher.popen.poll() is None, launcher.report()
        for rid in ROBOTS:
            errors = position_errors(observer, rid, since)
            if errors.size < 10 or not np.all(errors[-10:] < 0.05):
                return False
        return True

    return wait_for(converged, timeout=timeout, what="every robot under 5 cm", interval=0.2)


def message_span_s(part: Path) -> tuple[float, float]:
    """The first and last log times of a recording part, in seconds."""
    with part.open("rb") as handle:
        summary = make_reader(handle).get_summary()
        assert summary is not None and summary.statistics is not None, part
        return summary.statistics.message_start_time / 1e9, summary.statistics.message_end_time / 1e9


@pytest.mark.system
@pytest.mark.timeout(240)
def test_each_service_killed_in_turn_is_restarted_and_the_fleet_heals(tmp_path: Path) -> None:
    logs, record, summary = tmp_path / "logs", tmp_path / "run.mcap", tmp_path / "run.json"
    endpoint = loopback_endpoint()
    launcher = start_cli(
        "fleet", "launch", str(fleet_file(tmp_path)), "--duration", "50", "--record", str(record),
        "--json-out", str(summary), "--log-dir", str(logs), "--listen", endpoint, "--start-delay", "4",
        out_dir=tmp_path, name="launcher",
    )  # fmt: skip
    downtime: dict[str, tuple[float, float]] = {}  # service -> (killed at, back at), monotonic
    try:
        with zenoh_session(endpoint) as session:
            observer = Observer(session, FLEET)
            wait_converged(observer, launcher, since=float("-inf"), timeout=40.0)
            for service in ("controller", "planner", "robot-sim", "recorder"):
                old = pids(logs)[service]
                killed_at = time.monotonic()
                os.kill(old, signal.SIGKILL)  # the service's own pid, from the launcher's list
                wait_restarted(logs, service, old, launcher)
                back_at = wait_for(
                    lambda s=service: observer.is_alive(f"{s}/{s}"), timeout=20.0, what=f"{service} alive again"
                )
                downtime[service] = (killed_at, back_at)
                if service == "controller":  # no command meanwhile: robot-sim's watchdog braked every robot
                    wait_for(
                        lambda t=killed_at: all(
                            in_order(observer_states(observer, rid, t), "braking", "tracking") for rid in ROBOTS
                        ),
                        timeout=15.0,
                        what="every robot braking, then tracking again",
                    )
                wait_converged(observer, launcher, since=back_at)
            assert launcher.wait(timeout=90.0) == 0, launcher.report()
            odometry = {rid: observer.messages("odom", rid) for rid in ROBOTS}
    finally:
        launcher.stop()

    for rid in ROBOTS:  # the whole run, the four outages included: never outside the box
        assert assert_acceleration_box(odometry[rid], a_max=A_MAX, beta_max=BETA_MAX, dt=DT) > 1500
    result = json.loads(summary.read_text())
    assert result["restarts"] == {"recorder": 1, "planner": 1, "controller": 1, "robot-sim": 1}, result
    assert result["failures"] == [] and result["warnings"] == [], result
    for event in ("controller", "planner", "robot-sim", "recorder"):
        assert any(e.startswith(f"restarted {event} (exit -9), attempt 1") for e in result["events"]), result
    for rid in ROBOTS:
        assert result["robots"][rid]["final_position_error_m"] < 0.05, result["robots"][rid]
    parts = [record, tmp_path / "run-1.mcap"]
    assert result["recording"] == [str(p) for p in parts]
    for part in parts:
        info = run_cli("log", "info", str(part), "--json", timeout=60.0)
        assert info.returncode == 0, info.stderr
        assert json.loads(info.stdout)["messages"] > 1000
    (_, end_0), (start_1, _) = message_span_s(parts[0]), message_span_s(parts[1])
    killed_at, back_at = downtime["recorder"]
    # The gap is the recorder's down-time, plus what the killed one had not flushed yet (the flush interval).
    assert 0 < start_1 - end_0 <= back_at - killed_at + 1.0, (start_1 - end_0, back_at - killed_at)


def start_and_kill_controller(tmp_path: Path, *extra: str) -> Started:
    """A fleet launch whose controller is SIGKILLed once the robots have odometry and commands."""
    logs = tmp_path / "logs"
    endpoint = loopback_endpoint()
    launcher = start_cli(
        "fleet", "launch", str(fleet_file(tmp_path)), "--log-dir", str(logs), "--listen", endpoint, *extra,
        out_dir=tmp_path, name="launcher",
    )  # fmt: skip
    with zenoh_session(endpoint) as session:
        observer = Observer(session, FLEET)
        wait_for(
            lambda: launcher.popen.poll() is None and all(observer.count("cmd", rid) > 50 for rid in ROBOTS),
            timeout=40.0,
            what="commands for every robot",
        )
        os.kill(pids(logs)["controller"], signal.SIGKILL)
    return launcher


@pytest.mark.system
@pytest.mark.timeout(90)
def test_restart_never_ends_the_run_when_the_controller_is_killed(tmp_path: Path) -> None:
    launcher = start_and_kill_controller(tmp_path, "--restart", "never", "--duration", "40", "--start-delay", "3")
    try:
        assert launcher.wait(timeout=30.0) == 1, launcher.report()
    finally:
        launcher.stop()
    assert "Error: controller exited with code -9" in launcher.stderr(), launcher.report()
    assert "restarted" not in launcher.stdout() + launcher.stderr()


@pytest.mark.system
@pytest.mark.timeout(90)
def test_lockstep_run_fails_clearly_when_its_controller_is_killed(tmp_path: Path) -> None:
    launcher = start_and_kill_controller(tmp_path, "--clock", "lockstep", "--duration", "2000")
    try:
        assert launcher.wait(timeout=30.0) == 1, launcher.report()
    finally:
        launcher.stop()
    stderr = launcher.stderr()
    assert "Error: controller exited with code -9; not restarted under the lockstep clock" in stderr, stderr
    assert "fresh shunting activities" in stderr and "offline simulator" in stderr
