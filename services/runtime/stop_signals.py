"""SIGINT and SIGTERM as a stop Event, taken on a thread of their own.

Why not ``signal.signal``: a Python signal handler runs on the main thread,
interrupting whatever it waits in. CPython 3.11's ``queue.SimpleQueue.get``
with a timeout mishandles that interruption: when the handler returns after
the wait's deadline, the remaining time is negative, and a negative timeout
means "wait forever" to the lock underneath. A service's loop, waiting 50 ms
for its next message at the moment the launcher's SIGINT arrived on a busy
machine, then never woke again (no message comes once the fleet stops), and
neither did a SIGTERM (the same path again). ``tests/test_stop_signals.py``
shows the hang with a plain handler and its absence with this one.

Here both signals are blocked in the calling thread before any other thread
exists (threads inherit the mask, so Zenoh's threads and its Python callback
threads block them too), and one daemon thread takes them with ``sigwait``.
No other thread is ever interrupted, so no wait is cut short. A thread that
was already running (OpenBLAS starts one when numpy is imported) still has
them unblocked, and the kernel may hand it a signal: Python's C handler runs
on that thread, so the main thread's wait is not cut short either, and the
Python-level handler installed here sets the same Event.

Only for processes that start no children: a blocked mask survives exec, so
a child would start with SIGINT and SIGTERM blocked.
"""

from __future__ import annotations

import faulthandler
import signal
import sys
import threading
from types import TracebackType
from typing import Any

STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


class StopSignals:
    """Within ``with``: SIGINT or SIGTERM sets ``stop``; SIGTERM also dumps every thread's stack.

    A manager sends SIGTERM only when SIGINT did not stop a process, so the
    stacks written to stderr (the service's log) say where it was stuck.
    """

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.received: list[signal.Signals] = []
        self._closing = False
        self._thread: threading.Thread | None = None
        self._previous_mask: set[int | signal.Signals] = set()
        self._previous_handlers: dict[signal.Signals, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("StopSignals must be entered on the main thread, before other threads start")
        self._previous_handlers = {sig: signal.signal(sig, self._handle) for sig in STOP_SIGNALS}
        self._previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        self._thread = threading.Thread(target=self._take_signals, name="zentrack-stop-signals", daemon=True)
        self._thread.start()
        return self

    def _take_signals(self) -> None:
        while True:
            signum = signal.sigwait(STOP_SIGNALS)
            if self._closing:
                return
            self._deliver(signum)

    def _handle(self, signum: int, _frame: object) -> None:
        self._deliver(signum)

    def _deliver(self, signum: int) -> None:
        self.received.append(signal.Signals(signum))
        if signum == signal.SIGTERM:
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        self.stop.set()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        thread = self._thread
        if thread is not None and thread.is_alive() and thread.ident is not None:
            # Wake the signal thread with a signal aimed at it alone: it sees it is closing and ends.
            self._closing = True
            signal.pthread_kill(thread.ident, signal.SIGTERM)
            thread.join(timeout=1.0)
        blocked_before = self._previous_mask & STOP_SIGNALS
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS - blocked_before)
        for sig, handler in self._previous_handlers.items():
            signal.signal(sig, handler)
