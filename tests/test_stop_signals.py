"""A service's loop always wakes to stop: SIGINT/SIGTERM never cut its timed waits short.

The hang this guards against (services/runtime/stop_signals.py): on CPython < 3.13 a
signal handler that returns after the deadline of the ``SimpleQueue.get``
it interrupted leaves that wait blocked for good. A busy machine makes the
handler late; here a handler that sleeps past the deadline makes it late on
purpose, so the hang comes with the first signal that lands inside a wait
without the fix, and never with it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)

READY = "ready"

LOOP = """
import queue, sys, threading, time
inbox = queue.SimpleQueue()
print("ready", flush=True)
while not stop.is_set():
    try:
        inbox.get(timeout=0.05)
    except queue.Empty:
        pass
print("stopped", flush=True)
"""

WITH_STOP_SIGNALS = (
    """
import threading, time
import numpy  # starts OpenBLAS's thread before the mask is set: signals it takes use the fallback handler
from zentrack.services.runtime.stop_signals import StopSignals

class LateStopSignals(StopSignals):
    def _deliver(self, signum):
        time.sleep(0.1)  # as late as the plain handler
        super()._deliver(signum)

stop = threading.Event()
with LateStopSignals(stop) as signals:
"""
    + textwrap.indent(LOOP, "    ")
    + """
    print("received", [s.name for s in signals.received], flush=True)
"""
)


def _start(code: str, tmp_path: Path) -> subprocess.Popen[str]:
    script = tmp_path / "loop.py"
    script.write_text(code)
    child = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    assert child.stdout is not None
    assert child.stdout.readline().strip() == READY
    time.sleep(0.2)  # well inside the loop's waits
    return child


def _stop(child: subprocess.Popen[str], sig: int, *, within: float) -> tuple[int | None, str, str]:
    child.send_signal(sig)
    try:
        out, err = child.communicate(timeout=within)
        return child.returncode, out, err
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)  # only the group this test started
        out, err = child.communicate()
        return None, out, err


TICKING = """
import queue, signal, sys, time
def late(signum, frame):
    time.sleep(0.1)  # returns after the 50 ms wait's deadline
signal.signal(signal.SIGINT, late)
inbox = queue.SimpleQueue()
print("ready", flush=True)
while True:
    try:
        inbox.get(timeout=0.05)
    except queue.Empty:
        print("tick", flush=True)
"""


@pytest.mark.system
@pytest.mark.skipif(sys.version_info >= (3, 13), reason="SimpleQueue.get was rewritten in 3.13")
def test_a_late_plain_handler_leaves_the_timed_wait_blocked(tmp_path: Path) -> None:
    """The loop ticks every 50 ms until a SIGINT lands inside a wait; then it never ticks again.

    A signal that lands between two waits (rare, on a busy machine) is handled harmlessly, so the
    test sends another, up to ten.
    """
    child = _start(TICKING, tmp_path)
    assert child.stdout is not None
    ticks: list[float] = []
    reader = threading.Thread(target=lambda: ticks.extend(time.monotonic() for _ in child.stdout), daemon=True)
    reader.start()
    try:
        for _ in range(10):
            child.send_signal(signal.SIGINT)
            time.sleep(1.0)
            if not ticks or time.monotonic() - ticks[-1] > 0.7:
                break  # no tick for 0.7 s where one comes every 50 ms: the wait is blocked for good
        else:
            pytest.fail(
                "ten SIGINTs, and the loop still ticked: the condition the fix guards against was not reproduced"
            )
        assert child.poll() is None
    finally:
        os.killpg(child.pid, signal.SIGKILL)  # only the group this test started
        child.communicate()


@pytest.mark.system
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("attempt", range(3))
def test_stop_signals_always_wake_the_loop(tmp_path: Path, sig: signal.Signals, attempt: int) -> None:
    child = _start(WITH_STOP_SIGNALS, tmp_path)
    returncode, out, err = _stop(child, sig, within=5.0)
    assert returncode == 0, f"did not stop on {sig.name}: {err[-2000:]}"
    assert "stopped" in out
    assert f"received ['{sig.name}']" in out
    if sig == signal.SIGTERM:  # every thread's stack, for a service that had to be told twice
        assert "most recent call first" in err
    else:
        assert "Traceback" not in err


def test_stop_signals_restore_the_mask_and_handlers() -> None:
    from zentrack.services.runtime.stop_signals import STOP_SIGNALS, StopSignals

    before_mask = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    before_handlers = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    stop = threading.Event()
    with StopSignals(stop):
        assert STOP_SIGNALS <= signal.pthread_sigmask(signal.SIG_BLOCK, set())
        os.kill(os.getpid(), signal.SIGINT)
        # Short waits: a signal that landed on a thread older than the mask is handled between them.
        assert any(stop.wait(0.05) for _ in range(40)), "SIGINT did not set the stop event"
    assert signal.pthread_sigmask(signal.SIG_BLOCK, set()) == before_mask
    assert {sig: signal.getsignal(sig) for sig in STOP_SIGNALS} == before_handlers
    assert not [t for t in threading.enumerate() if t.name == "zentrack-stop-signals"]


@pytest.mark.system
@pytest.mark.parametrize("delay", [0.05, 0.25, 0.6])
def test_sigint_while_a_service_starts_is_a_quiet_stop(tmp_path: Path, delay: float) -> None:
    """A launcher may stop a service it has just started: SIGINT during the imports, the command-line
    parsing or the session's opening ends it with 130 (0 once the service runs; −SIGINT if it came
    before the interpreter had installed any handler), never with a traceback."""
    child = subprocess.Popen(
        [sys.executable, "-m", "zentrack.cli", "robot-sim", "--duration", "1", "--no-multicast-scouting"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, cwd=tmp_path,
    )  # fmt: skip
    time.sleep(delay)
    returncode, _, err = _stop(child, signal.SIGINT, within=20.0)
    assert returncode in (0, 130, -signal.SIGINT), (returncode, err[-2000:])
    assert "Traceback" not in err, err[-2000:]
