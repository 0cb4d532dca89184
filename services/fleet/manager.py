"""The process table and the manager that runs a fleet's services as OS processes.

Each service is its own process in its own process group, started with this
Python's ``-m zentrack.cli``. Stopping is always by the ids of the processes
started here: SIGINT to the group, a grace period, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from .service_args import ServiceArgs

log = logging.getLogger("zentrack.manager")


@dataclass(frozen=True)
class ProcessSpec:
    """One service process: a name, and the ``zentrack`` command line that starts it."""

    name: str
    service: ServiceArgs
    exits_when_done: bool = False  # a robot-sim ends the run by exiting after its duration
    critical: bool = True  # when it fails, the run stops; otherwise it is reported and the run goes on
    writes_output: bool = False  # killed at stop, its output (e.g. a recording) is left unfinished
    stops_last: bool = False  # an observer (recorder, viewer): stopped once every other process has exited

    @property
    def args(self) -> tuple[str, ...]:
        return tuple(self.service.to_args())


@dataclass
class ManagedProcess:
    spec: ProcessSpec
    popen: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes] = field(repr=False)

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def signal_group(self, sig: int) -> None:
        if self.popen.poll() is not None:
            return
        try:
            os.killpg(self.popen.pid, sig)  # its own group: start_new_session=True
        except ProcessLookupError:
            pass

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class ProcessManager:
    """Starts the processes of a table, watches them, and stops them all."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.processes: list[ManagedProcess] = []
        # The services that did not stop on SIGINT within the grace period at stop_all, with the last signal
        # they were sent (SIGTERM or SIGKILL): what the launcher's verdict calls killed at shutdown.
        self.killed_at_stop: dict[str, str] = {}

    def start(self, spec: ProcessSpec, *, append: bool = False) -> ManagedProcess:
        """Start ``spec``'s process, its output to ``<name>.log`` (after the old one's, with ``append``)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{spec.name}.log"
        log_file = log_path.open("ab" if append else "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        popen = subprocess.Popen(
            [sys.executable, "-m", "zentrack.cli", *spec.args],
            stdin=subprocess.DEVNULL,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # Ctrl-C in the terminal reaches the launcher only; it stops the rest in order
        )
        process = ManagedProcess(spec, popen, log_path, log_file)
        self.processes.append(process)
        self._write_pids()
        return process

    def restart(self, process: ManagedProcess, spec: ProcessSpec) -> ManagedProcess:
        """Replace the exited ``process`` by a new one of ``spec`` (its log goes on in the same file)."""
        process.popen.wait()
        process.log_file.write(f"\n--- exited with code {process.returncode}; restarted ---\n".encode())
        process.log_file.close()
        self.processes.remove(process)
        return self.start(spec, append=True)

    def _write_pids(self) -> None:
        """``pids.json`` in the log folder: each service's current process id (an operator's, or a test's)."""
        pids = {p.spec.name: p.popen.pid for p in self.processes}
        temporary = self.log_dir / "pids.json.tmp"
        temporary.write_text(json.dumps(pids))
        temporary.replace(self.log_dir / "pids.json")  # readers never see half a file

    def finished(self) -> bool:
        """Every process that ends the run has exited successfully."""
        enders = [p for p in self.processes if p.spec.exits_when_done]
        return bool(enders) and all(p.returncode == 0 for p in enders)

    def stop_all(self, *, grace: float = 5.0) -> dict[str, int]:
        """SIGINT every running process, then SIGTERM after ``grace``, then SIGKILL. Returns exit codes.

        The observers (``stops_last``: the recorder, the viewer) are stopped once the others have exited:
        a recording then holds everything the services sent, their last commands included.
        """
        for last in (False, True):
            self._stop([p for p in self.processes if p.spec.stops_last is last], grace=grace)
        codes = {}
        for process in self.processes:
            try:
                process.popen.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
            process.log_file.close()
            codes[process.spec.name] = process.popen.returncode
        return codes

    def _stop(self, processes: list[ManagedProcess], *, grace: float) -> None:
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            running = [p for p in processes if p.returncode is None]
            if not running:
                break
            if sig != signal.SIGINT:
                log.warning("%s still running; sending %s", ", ".join(p.spec.name for p in running), sig.name)
                self.killed_at_stop.update(dict.fromkeys((p.spec.name for p in running), sig.name))
            for process in running:
                process.signal_group(sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.returncode is None for p in running):
                time.sleep(0.02)
