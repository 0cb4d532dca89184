"""The fleet command line as a user meets it: Ctrl-C stops everything, bad input is explained.

* SIGINT to ``zentrack fleet launch`` (and to it alone: its services run in
  their own sessions) stops every service it started and exits 0.
* A bad fleet file or option is one ``Error:`` line naming the problem (the
  file, line and field for a fleet file), exit code 2, never a traceback.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from fleet_helpers import (
    children_of,
    fleet_session,
    free_port,
    pid_alive,
    run_cli,
    start_cli,
)
from support import wait_for

from zentrack.schemas.fleet import decode_fleet, load_fleet
from zentrack.schemas.health import RecorderHealth
from zentrack.schemas.settings import ServiceSettings
from zentrack.services.fleet.launcher import final_health
from zentrack.services.logs.layout import METADATA_RUN
from zentrack.services.logs.reader import McapLog
from zentrack.services.runtime.service import FINAL_HEALTH

pytestmark = pytest.mark.system  # every test here runs the zentrack CLI as a process


@pytest.mark.timeout(60)
def test_sigint_stops_every_service_and_exits_0(tmp_path: Path) -> None:
    port = free_port()
    launcher = start_cli(
        "fleet", "launch", "--duration", "60", "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(tmp_path / "logs"),
        out_dir=tmp_path, name="launcher",
    )  # fmt: skip
    try:
        services = ("planner", "controller", "robot-sim")
        wait_for(lambda: len(children_of(launcher.pid)) >= len(services), timeout=30, what="the services' processes")
        children = children_of(launcher.pid)
        assert len(children) == len(services), children
        # Running, not just started: the services are up on Zenoh.
        with fleet_session(launcher, port, "demo"):
            pass
        launcher.popen.send_signal(signal.SIGINT)  # the launcher's pid only, not its group
        code = launcher.wait(timeout=20)
        assert code == 0, launcher.report()
        assert "Traceback" not in launcher.stderr(), launcher.report()
        # The launcher waited for its services before it exited: none is left behind.
        assert not [pid for pid in children if pid_alive(pid)], launcher.report()
    finally:
        launcher.stop()
    for name in services:
        log = (tmp_path / "logs" / f"{name}.log").read_text()
        assert "Traceback" not in log, f"{name}.log:\n{log}"


GOOD_ROBOT = '[[robots]]\nid = "a"\npath = "line"\n'

FLEET_ERRORS = {
    # name: (fleet file text, words the error must contain)
    "unknown field": (
        'name = "bad"\n\n[controller]\nA = 1.0\n\n' + GOOD_ROBOT + "speed = 2.0\n",
        ["fleet.toml:9", "speed"],
    ),
    "wrong type": (
        'name = "bad"\n' + GOOD_ROBOT + 'ex0 = "one"\n',
        ["fleet.toml:5", "ex0", "float"],
    ),
    "negative dt": (
        'name = "bad"\n\n[controller]\nA = 1.0\ndt = -0.02\n\n' + GOOD_ROBOT,
        ["fleet.toml:5", "dt", "-0.02"],
    ),
    "misspelt path kind": (
        'name = "bad"\n' + GOOD_ROBOT.replace('"line"', '"cirlce"'),
        [
            "fleet.toml:4",
            "'cirlce'",
            "robots[0].path",
            "expected one of 'circle', 'idle', 'line', 'route', 'trajectory'",
        ],
    ),
    "misspelt ros2 command type": (
        'name = "bad"\n' + GOOD_ROBOT + '[robots.ros2]\ncmd_vel_type = "twist"\n',
        ["fleet.toml:6", "'twist'", "expected one of 'Twist', 'TwistStamped', 'auto'"],
    ),
    "duplicate robot ids": (
        'name = "bad"\n' + GOOD_ROBOT + '\n[[robots]]\nid = "b"\n\n[[robots]]\nid = "a"\n',
        ["fleet.toml:10", "'a'", "twice"],
    ),
}


def assert_usage_error(result: object, words: list[str]) -> None:
    code, stderr = result.returncode, result.stderr  # type: ignore[attr-defined]
    assert code == 2, f"exit {code}\nstderr:\n{stderr}"
    assert "Traceback" not in stderr and "Traceback" not in result.stdout, stderr  # type: ignore[attr-defined]
    for word in words:
        assert word in stderr, f"{word!r} not in:\n{stderr}"


@pytest.mark.timeout(30)
@pytest.mark.parametrize("case", sorted(FLEET_ERRORS))
def test_bad_fleet_file_is_a_clear_error(tmp_path: Path, case: str) -> None:
    text, words = FLEET_ERRORS[case]
    fleet_file = tmp_path / "fleet.toml"
    fleet_file.write_text(text)
    result = run_cli("fleet", "launch", str(fleet_file), "--duration", "1", timeout=20)
    assert_usage_error(result, words)
    assert result.stderr.startswith(f"Error: {fleet_file}:")


@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["fleet", "launch", "{tmp}/no-such-fleet.toml"], ["no-such-fleet.toml", "No such file"]),
        (["fleet", "launch", "--duration", "0"], ["--duration", "> 0"]),
        (["fleet", "launch", "--robot-count", "0", "--duration", "1"], ["--robot-count", "greater than or equal to 1"]),
        (["fleet", "launch", "--path", "square", "--duration", "1"], ["--path", "square"]),
        (["controller", "--robots", "nosuch"], ["--robots", "nosuch"]),
        (["controller", "--odometry-from", "robot-sim,a/b"], ["--odometry-from", "a/b"]),
        (["fleet", "launch", "--wire", "carrier-pigeon", "--duration", "1"], ["--wire", "carrier-pigeon"]),
    ],
    ids=[
        "missing file",
        "duration 0",
        "robots 0",
        "path square",
        "controller unknown robot",
        "controller bad sender",
        "unknown wire",
    ],
)
def test_bad_option_is_a_clear_error(tmp_path: Path, args: list[str], words: list[str]) -> None:
    result = run_cli(*(arg.format(tmp=tmp_path) for arg in args), timeout=20)
    assert_usage_error(result, words)


@pytest.mark.timeout(30)
def test_bad_setting_flag_is_a_clear_error() -> None:
    result = run_cli("fleet", "launch", "--command-timeout", "0", "--duration", "1", timeout=20)
    assert_usage_error(result, ["--command-timeout", "> 0"])


@pytest.mark.timeout(60)
def test_launch_setting_flags_reach_every_service_in_the_fleet_file(tmp_path: Path) -> None:
    log_dir = tmp_path / "logs"
    result = run_cli(
        "fleet", "launch", "--clock", "lockstep", "--duration", "0.5", "--log-dir", str(log_dir),
        "--reference-timeout", "0.3", "--odometry-timeout", "0.7", "--command-timeout", "0.4",
        "--flush-interval", "0.25", "--record", str(tmp_path / "run.mcap"), timeout=50,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    fleet = load_fleet(log_dir / "fleet.toml")
    assert fleet.services == ServiceSettings(
        reference_timeout=0.3, odometry_timeout=0.7, command_timeout=0.4, flush_interval=0.25
    )
    # Every service was started with that file: the settings are in it, not on their command lines.
    for name in ("planner", "controller", "robot-sim", "recorder"):
        assert "Traceback" not in (log_dir / f"{name}.log").read_text(), name
    with McapLog(tmp_path / "run.mcap") as recording:
        recorded = decode_fleet(recording.metadata[METADATA_RUN]["fleet_toml"])
    assert recorded.services == fleet.services  # the recorder read them from that file


@pytest.mark.timeout(90)
@pytest.mark.parametrize(("flags", "observers"), [((), "idle"), (("--scheduling", "normal"), "normal")])
def test_in_real_time_the_observers_loops_yield_to_the_control_loop(
    tmp_path: Path, flags: tuple[str, ...], observers: str
) -> None:
    """The recorder's and the viewer's loops run in the idle class by default in real time (their final
    health says what their loop got); the planner, controller and robot-sim never leave the normal one.
    The observers are stopped after the others have exited: the recording holds every odometry and
    command the services sent, the last ones included."""
    log_dir = tmp_path / "logs"
    # The default start delay (3 s): six Python services starting at once on 2 cores can take more than 1 s,
    # and a robot-sim that starts past the epoch plus the run's 1.5 s has no step left to run.
    result = run_cli(
        "fleet", "launch", "--robot-count", "4", "--duration", "1.5", "--log-dir", str(log_dir),
        "--record", str(tmp_path / "run.mcap"), "--foxglove", "127.0.0.1:0", *flags, timeout=75,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    got, healths = {}, {}
    for name in ("planner", "controller", "robot-sim", "recorder", "viewer"):
        health = final_health(log_dir / f"{name}.log")
        assert health is not None, name
        got[name], healths[name] = health.scheduling, health
    expected = "normal" if not hasattr(os, "SCHED_IDLE") else observers
    assert got == {"planner": "normal", "controller": "normal", "robot-sim": "normal",
                   "recorder": expected, "viewer": expected}  # fmt: skip
    recorder = healths["recorder"]
    assert isinstance(recorder, RecorderHealth), recorder
    assert recorder.recording.recorded["odom"] == healths["robot-sim"].sent
    assert recorder.recording.recorded["cmd"] == healths["controller"].sent
    ended = {name: final_health_time(log_dir / f"{name}.log") for name in healths}
    assert min(ended["recorder"], ended["viewer"]) >= max(ended["planner"], ended["controller"], ended["robot-sim"])
    with McapLog(tmp_path / "run.mcap") as recording:
        assert recording.statistics.message_count > 0  # the idle recorder finished its file


def final_health_time(log_path: Path) -> str:
    """The time stamp (``YYYY-MM-DD HH:MM:SS,mmm``) of the service's final health line: when it ended."""
    line = next(line for line in log_path.read_text().splitlines() if FINAL_HEALTH in line)
    return line[:23]
