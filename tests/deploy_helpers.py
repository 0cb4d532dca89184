"""Helpers of the deployment tests (test_security.py, test_netns.py): the deploy/ files, processes, logs.

Every process is started here in its own session (process group), with its
output in files, and stopped by its own group only. Zenoh configurations come
from the deploy/ files themselves, with only the endpoints (free ports, never
fixed ones) and, for in-process sessions, the certificate paths changed.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
MAKE_CERTS = DEPLOY / "make-certs.sh"


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def child_env() -> dict[str, str]:
    return dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200", NO_COLOR="1")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "zentrack.cli", *args]


def wait_until(condition: Callable[[], bool], *, timeout: float, what: str, interval: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


class Proc:
    """A process started by a test: own process group, output in files, stopped by its group only."""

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

    def output(self) -> str:
        return self.stdout_path.read_text(errors="replace") + self.stderr_path.read_text(errors="replace")

    def report(self) -> str:
        return f"--- {self.name} (exit {self.popen.poll()}):\n{self.output()}"

    def wait_for_output(self, pattern: str, *, timeout: float) -> re.Match[str]:
        """The first match of ``pattern`` in the output; fails early if the process exits."""
        found: list[re.Match[str]] = []

        def seen() -> bool:
            match = re.search(pattern, self.output())
            if match:
                found.append(match)
                return True
            if self.popen.poll() is not None:
                raise AssertionError(f"{self.name} exited before printing {pattern!r}\n{self.report()}")
            return False

        wait_until(seen, timeout=timeout, what=f"{pattern!r} from {self.name}")
        return found[0]

    def _signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)  # its own group (start_new_session=True)
            except ProcessLookupError:
                pass

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT to its group; SIGKILL after ``grace``. Its exit code."""
        self._signal(signal.SIGINT)
        try:
            self.popen.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            self._signal(signal.SIGKILL)
            self.popen.wait(timeout=5.0)
        return self.popen.returncode


def start_router(
    config: Path, out_dir: Path, name: str, *, listen: Sequence[str], connect: Sequence[str] = (), cwd: Path
) -> Proc:
    """``zentrack router --zenoh-config CONFIG --listen ... [--connect ...]`` in ``cwd`` (not waited for)."""
    args = ["router", "--zenoh-config", str(config)]
    for endpoint in listen:
        args += ["--listen", endpoint]
    for endpoint in connect:
        args += ["--connect", endpoint]
    return Proc(cli(*args), out_dir, name, cwd=cwd)


def wait_router_up(router: Proc, *, timeout: float = 30.0) -> str:
    """The router's Zenoh id, once it has logged that it listens."""
    return router.wait_for_output(r"router ([0-9a-f]+) up: listening", timeout=timeout).group(1)


def make_certs(out: Path, *names: str) -> None:
    """deploy/make-certs.sh OUT NAMES... (the five fleet identities when no NAME)."""
    subprocess.run(["bash", str(MAKE_CERTS), str(out), *names], check=True, capture_output=True, timeout=60)


def deploy_config(relative: str) -> zenoh.Config:
    """A deploy/ file as a zenoh.Config."""
    return zenoh.Config.from_file(str(DEPLOY / relative))


def config_json(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))
