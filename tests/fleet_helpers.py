"""Shared helpers of the fleet integration tests: ports, CLI processes, Zenoh sessions, /proc.

Every process a test starts is started here, in its own session (process
group), and stopped by its pid/group only. Every Zenoh session is a peer on
loopback with multicast scouting off, connected to the endpoint the test gives,
and is always closed.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh
from support import loopback_session, wait_for

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "examples" / "outside_robot.py"
PROTOCOL_DOC = REPO / "docs" / "protocol.md"


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def loopback_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "zentrack.cli", *args]


def child_env() -> dict[str, str]:
    return dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200", NO_COLOR="1")


def run_cli(*args: str, timeout: float, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``zentrack ARGS`` to completion (killed with its group after ``timeout``)."""
    with subprocess.Popen(
        cli_command(*args),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=child_env(),
        start_new_session=True,
    ) as process:
        try:
            stdout, stderr = process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            kill_group(process)
            stdout, stderr = process.communicate()
            raise AssertionError(
                f"zentrack {' '.join(args)} did not finish in {timeout} s\nstdout:\n{stdout}\nstderr:\n{stderr}"
            ) from None
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


class Started:
    """A process started by a test, its output in files (no pipe can fill up and block it)."""

    def __init__(self, command: Sequence[str], out_dir: Path, name: str, *, cwd: Path | None = None) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.stdout_path = out_dir / f"{name}.stdout"
        self.stderr_path = out_dir / f"{name}.stderr"
        with self.stdout_path.open("wb") as out, self.stderr_path.open("wb") as err:
            self.popen = subprocess.Popen(
                list(command),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                cwd=cwd,
                env=child_env(),
                start_new_session=True,
            )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.name} still running after {timeout} s\nstdout:\n{self.stdout()}\nstderr:\n{self.stderr()}"
            ) from None

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT to its group, then SIGKILL after ``grace``; its exit code."""
        if self.popen.poll() is None:
            signal_group(self.popen, signal.SIGINT)
            try:
                self.popen.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                kill_group(self.popen)
        return self.popen.returncode

    def kill(self) -> None:
        kill_group(self.popen)

    def report(self) -> str:
        return f"{self.name} (exit {self.popen.poll()})\nstdout:\n{self.stdout()}\nstderr:\n{self.stderr()}"


def start_cli(*args: str, out_dir: Path, name: str = "zentrack") -> Started:
    return Started(cli_command(*args), out_dir, name)


def start_example(
    endpoint: str, fleet: str, robot: str, errors: Sequence[float] = (), *, out_dir: Path, name: str | None = None
) -> Started:
    """docs/examples/outside_robot.py for ``robot``, starting at ``errors`` = (e_x, e_y, e_θ) to its first
    reference (the example's default, the paper's, when empty)."""
    args = [sys.executable, str(EXAMPLE), endpoint, fleet, robot, *(repr(float(e)) for e in errors)]
    return Started(args, out_dir, name or f"outside-{robot}")


def signal_group(popen: subprocess.Popen[Any], sig: int) -> None:
    if popen.poll() is not None:
        return
    try:
        os.killpg(popen.pid, sig)  # started with start_new_session=True: the group is the process's own
    except ProcessLookupError:
        pass


def kill_group(popen: subprocess.Popen[Any]) -> None:
    signal_group(popen, signal.SIGKILL)
    try:
        popen.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        pass


# -- /proc ---------------------------------------------------------------------


def _ppid_of(stat: str) -> int:
    # /proc/<pid>/stat: "pid (comm) state ppid ..."; comm may contain spaces and parentheses.
    return int(stat[stat.rindex(")") + 2 :].split()[1])


def children_of(pid: int) -> set[int]:
    """Pids whose parent is ``pid``, by scanning /proc/*/stat."""
    found = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if _ppid_of((entry / "stat").read_text()) == pid:
                found.add(int(entry.name))
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile
    return found


def pid_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def listening(port: int) -> bool:
    """True when a socket listens on 127.0.0.1:``port`` (from /proc/net/tcp, without connecting)."""
    wanted = {f"0100007F:{port:04X}", f"00000000:{port:04X}"}
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[1] in wanted and fields[3] == "0A":  # 0A: TCP_LISTEN
            return True
    return False


# -- Zenoh ---------------------------------------------------------------------


@contextmanager
def zenoh_session(endpoint: str) -> Iterator[zenoh.Session]:
    """A peer session connected to ``endpoint``, multicast scouting off; always closed."""
    with loopback_session(connect=[endpoint]) as session:
        yield session


def alive(session: zenoh.Session, fleet: str, role: str, *, timeout: float = 0.5) -> set[str]:
    """Names of the liveliness tokens zentrack/<fleet>/@alive/<role>/*."""
    names = set()
    for reply in session.liveliness().get(f"zentrack/{fleet}/@alive/{role}/*", timeout=timeout):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return names


def wait_for_alive(
    session: zenoh.Session, fleet: str, role: str, *, timeout: float, process: Started | None = None
) -> set[str]:
    """Poll until a token of ``role`` is alive; fail early if ``process`` (the launcher) exits."""
    found: set[str] = set()

    def up() -> bool:
        if process is not None and process.popen.poll() is not None:
            raise AssertionError(f"exited before any {role} came up: {process.report()}")
        found.update(alive(session, fleet, role))
        return bool(found)

    wait_for(up, timeout=timeout, what=f"zentrack/{fleet}/@alive/{role}/*")
    return found


@contextmanager
def fleet_session(launcher: Started, port: int, fleet: str, *, timeout: float = 30.0) -> Iterator[zenoh.Session]:
    """A session on the launcher's ``--listen`` port, yielded once the fleet's controller is alive."""

    def hub_up() -> bool:
        if launcher.popen.poll() is not None:
            raise AssertionError(f"the launcher exited early: {launcher.report()}")
        return listening(port)

    wait_for(hub_up, timeout=timeout, what=f"the launcher to listen on 127.0.0.1:{port}")
    with zenoh_session(f"tcp/127.0.0.1:{port}") as session:
        wait_for_alive(session, fleet, "controller", timeout=timeout, process=launcher)
        yield session


# -- fleet files and results ----------------------------------------------------


def robot_table(robot_id: str, **fields: object) -> str:
    lines = ["[[robots]]", f'id = "{robot_id}"']
    for name, value in fields.items():
        if isinstance(value, bool):
            lines.append(f"{name} = {'true' if value else 'false'}")
        elif isinstance(value, str):
            lines.append(f'{name} = "{value}"')
        else:
            lines.append(f"{name} = {value!r}")
    return "\n".join(lines) + "\n"


def write_fleet(path: Path, name: str, robots: Sequence[str], header: str = "") -> Path:
    path.write_text(f'name = "{name}"\n{header}\n' + "\n".join(robots))
    return path


def read_json(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    assert isinstance(data, dict)
    return data


def start_mission_fleet(tmp_path: Path, fleet_file: Path, fleet: str, port: int, *extra: str,
                        duration: float = 40.0) -> Started:  # fmt: skip
    """``fleet launch`` of ``fleet_file`` in real time, listening on loopback ``port``, its traces in
    ``tmp_path``/traces and its logs in ``tmp_path``/logs, returned once its planner is alive (missions can
    be sent then). ``extra``: more ``fleet launch`` options."""
    launcher = start_cli(
        "fleet", "launch", str(fleet_file), "--duration", str(duration), "--listen", f"tcp/127.0.0.1:{port}",
        "--trace-dir", str(tmp_path / "traces"), "--log-dir", str(tmp_path / "logs"), *extra,
        out_dir=tmp_path, name="launcher",
    )  # fmt: skip
    try:
        with fleet_session(launcher, port, fleet) as session:
            wait_for_alive(session, fleet, "planner", timeout=30, process=launcher)
    except BaseException:
        launcher.stop()
        raise
    return launcher
