"""Helpers of the deployment tests (test_security.py, test_netns.py): the deploy/ files, processes, logs.

Every process is started here in its own session (process group), with its
output in files, and stopped by its own group only. Zenoh configurations come
from the deploy/ files themselves, with only the endpoints (free ports, never
fixed ones) and, for in-process sessions, the certificate paths changed.
"""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Sequence
from pathlib import Path

import zenoh
from fleet_helpers import Started, cli_command
from fleet_helpers import free_port as free_port  # re-exported for the deploy tests
from support import wait_for

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
MAKE_CERTS = DEPLOY / "make-certs.sh"


cli = cli_command


class Proc(Started):
    """A process started by a test (``Started``), read as one stream of output."""

    def output(self) -> str:
        return self.stdout() + self.stderr()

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

        wait_for(seen, timeout=timeout, what=f"{pattern!r} from {self.name}")
        return found[0]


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
