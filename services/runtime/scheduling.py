"""The control loop first: observers take only the CPU time it leaves.

In real time a fleet has deadlines on one path only: odometry from the
robot-sim to the controller and its command back, within one period. The
recorder and the live viewer watch that traffic and
have none: a frame or a chunk may come a few milliseconds later. On two
cores their work, which wakes on the same messages as the controller,
otherwise competes with it at the moment it has to answer. Measured at 1,000
robots, 50 Hz, recorder on, 60 s windows (docs/performance.md, "Missed
periods and the scheduler"): 3 and 4 missed periods in 3,000 with every
thread in the normal class, 0 and 2 with the observers' loops in
``SCHED_IDLE``.

Only the thread that does the observer's work moves (the loop of the
recorder or viewer): Zenoh's threads, which
only queue what arrives, keep the normal class, so nothing is dropped while
the loop waits for a free core. Policies are per thread on Linux and
inherited by threads and processes started from it; an unprivileged thread
cannot move back, so a thread that starts processes (the launcher's own)
never moves. In lockstep there is no deadline, and every thread stays in
the normal class: a starved recorder would only slow the fleet's steps.

A thread in the idle class that is preempted while it holds the GIL holds
up every thread of its process until a core is free. In an observer that
costs only its own intake; in the launcher it stalled start-up and
supervision on a busy machine, so the launcher's monitor stays in the
normal class.
"""

from __future__ import annotations

import logging
import os
import threading

from ...schemas.settings import Clock
from ...schemas.settings import Scheduling as Scheduling  # stated with the other settings' choices

log = logging.getLogger("zentrack.scheduling")

SCHEDULINGS: tuple[Scheduling, ...] = ("idle", "normal")


def default_scheduling(clock: Clock) -> Scheduling:
    """An observer's scheduling when none is given: idle in real time, normal in lockstep."""
    return "idle" if clock == "real-time" else "normal"


def thread_policy(native_id: int | None = None) -> Scheduling:
    """The scheduling of thread ``native_id`` (the calling thread when None), as the names above."""
    tid = threading.get_native_id() if native_id is None else native_id
    idle = getattr(os, "SCHED_IDLE", None)
    try:
        return "idle" if idle is not None and os.sched_getscheduler(tid) == idle else "normal"
    except (AttributeError, OSError):  # no sched_getscheduler (macOS), or the thread is gone
        return "normal"


def yield_to_control_loop(scheduling: Scheduling, what: str) -> Scheduling:
    """Put the calling thread in ``scheduling``; returns what it got (``normal`` where idle is refused).

    Every thread this one starts from now on inherits it, and so would any
    process it starts: call it only on a thread that starts none.
    """
    if scheduling == "normal":
        return thread_policy()
    idle = getattr(os, "SCHED_IDLE", None)
    if idle is None or not hasattr(os, "sched_setscheduler"):
        log.info("%s: this system has no SCHED_IDLE; it runs in the normal class", what)
        return "normal"
    try:
        # pid 0 is the calling thread on Linux, not the whole process.
        os.sched_setscheduler(0, idle, os.sched_param(0))
    except OSError as exc:  # a container's seccomp policy may refuse it
        log.warning("%s: SCHED_IDLE refused (%s); it runs in the normal class", what, exc)
        return "normal"
    log.info("%s runs in SCHED_IDLE: the control loop has the CPU first", what)
    return "idle"
