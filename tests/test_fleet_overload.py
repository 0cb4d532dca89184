"""Overload with real processes (docs/reliability.md, *Overload*): a fleet degrades, says so, recovers, stops.

The overload is made on purpose (``ZENTRACK_SLOW_PASS``, ``runtime/slow_pass.py``): the robot-sim's and
the controller's passes spin for 2.5 periods within a window of their uptime, which a 2-core CI machine
can afford where 10,000 robots could not.

* Through an overload window, then the load gone: the robot-sim's health says it is overloaded (its
  effective rate under its period's, periods dropped) while it lasts and not after, on its own; the
  controller does not refuse the robots' odometry as stale pass after pass, the robots do not brake
  (within the verdict's share), every robot ends on its reference; the launcher's verdict holds the
  dropped periods against the run (exit 3, the missed share said).
* Overloaded to the end and stopped with SIGINT: every service stops on SIGINT within the grace period
  (none killed), and the launcher exits as interrupted.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest
import zenoh
from fleet_helpers import Started, fleet_session, free_port, read_json, start_cli
from support import wait_for

from zentrack.schemas.health import Pacing, RobotSimHealth, decode_health
from zentrack.schemas.topics import health_key
from zentrack.services.runtime.slow_pass import SLOW_PASS_ENV

pytestmark = pytest.mark.system  # fleet launch as a process

FLEET = "fleet"  # the name of a generated fleet (--robot-count)


def robot_sim_health(session: zenoh.Session) -> RobotSimHealth | None:
    for reply in session.get(health_key(FLEET, "robot-sim", "robot-sim"), timeout=2.0):
        if reply.ok is not None:
            answer = decode_health(reply.ok.payload.to_bytes())
            assert isinstance(answer, RobotSimHealth)
            return answer
    return None


def wait_for_pace(session: zenoh.Session, holds: Callable[[Pacing], bool], *, what: str) -> Pacing:
    """The robot-sim's pacing once ``holds`` it (asked about every 0.3 s, for at most 40 s)."""
    seen: list[Pacing] = []

    def asked() -> bool:
        health = robot_sim_health(session)
        if health is None or health.pacing is None:
            return False
        seen.append(health.pacing)
        return holds(health.pacing)

    wait_for(asked, timeout=40, interval=0.3, what=what)
    return seen[-1]


def launch(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, slow: str, *, robots: int, duration: float
) -> tuple[Started, Path, int]:
    """``fleet launch`` of ``robots`` line robots whose passes ``slow`` slows (``ZENTRACK_SLOW_PASS``),
    listening on a free loopback port: the launcher, its ``--json-out`` file and the port."""
    monkeypatch.setenv(SLOW_PASS_ENV, slow)  # the launcher's environment, and so every service's
    out, port = tmp_path / "run.json", free_port()
    launcher = start_cli(
        "fleet", "launch", "--robot-count", str(robots), "--path", "line",
        "--duration", str(duration), "--start-delay", "2", "--listen", f"tcp/127.0.0.1:{port}",
        "--json-out", str(out), "--log-dir", str(tmp_path / "logs"), out_dir=tmp_path, name="launcher",
    )  # fmt: skip
    return launcher, out, port


@pytest.mark.timeout(150)
def test_an_overloaded_fleet_keeps_tracking_says_so_and_recovers_on_its_own(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    slow = "robot-sim=5-10:0.05,controller=5-10:0.05"
    launcher, out, port = launch(tmp_path, monkeypatch, slow, robots=200, duration=22.0)
    try:
        with fleet_session(launcher, port, FLEET, timeout=60) as session:
            during = wait_for_pace(session, lambda p: p.dropped_recent > 30, what="the robot-sim to be overloaded")
            assert during.overloaded and during.effective_hz < 0.8 * during.rate_hz, during
            wait_for_pace(session, lambda p: not p.overloaded, what="the robot-sim to recover on its own")
        assert launcher.wait(timeout=90) == 3, launcher.report()
    finally:
        launcher.stop()
    summary = read_json(out)
    sim = msgspec.convert(summary["services"]["robot-sim"], RobotSimHealth)
    performance = sim.performance
    assert sim.pacing is not None and sim.pacing.dropped == performance.dropped_periods > 20, sim
    # Commands kept coming in time: the braking share within the verdict's default (a collapse brakes every
    # robot for good). The machine may add a stall of its own, so a few periods are allowed.
    robot_periods = performance.periods + performance.waiting_periods
    assert performance.braking_periods <= 0.02 * robot_periods, performance
    # The collapse's cause, stale odometry refused for every robot pass after pass, is not there: at most
    # what one stall of the machine can make (two passes of the fleet).
    controller = summary["services"]["controller"]
    assert controller["rejected"].get("stale", 0) <= 2 * 200, controller
    # Tracked at a lower rate, and back on the reference: every robot under 5 cm at the end.
    finals = {rid: m["final_position_error_m"] for rid, m in summary["robots"].items()}
    assert len(finals) == 200 and max(finals.values()) < 0.05, sorted(finals.items(), key=lambda kv: -kv[1])[:5]
    # The verdict holds the dropped periods against the run: missed, the share said.
    verdict = summary["verdict"]
    assert not verdict["healthy"] and any(r.startswith("robot-sim missed") for r in verdict["reasons"]), verdict
    assert "Unhealthy: robot-sim missed" in launcher.stderr()


@pytest.mark.timeout(150)
def test_every_service_stops_on_sigint_within_the_grace_period_while_overloaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    slow = "robot-sim=3-1000:0.05,controller=3-1000:0.05,planner=3-1000:0.05"
    launcher, out, port = launch(tmp_path, monkeypatch, slow, robots=1000, duration=60.0)
    try:
        with fleet_session(launcher, port, FLEET, timeout=60) as session:
            wait_for_pace(session, lambda p: p.dropped_recent > 20, what="the robot-sim to be overloaded")
        os.kill(launcher.pid, signal.SIGINT)  # Ctrl-C: the launcher alone, which stops its services
        assert launcher.wait(timeout=60) == 0, launcher.report()
    finally:
        launcher.stop()
    summary = read_json(out)
    assert summary["interrupted"] is True
    assert summary["verdict"]["measured"]["killed_at_shutdown"] == [], summary["verdict"]
    assert not [w for w in summary["warnings"] if "did not stop" in w], summary["warnings"]
    assert set(summary["exit_codes"]) == {"planner", "controller", "robot-sim"}
    assert all(code in (0, 130, -signal.SIGINT) for code in summary["exit_codes"].values()), summary["exit_codes"]
