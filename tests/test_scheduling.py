"""The observers' loops yield the CPU to the control loop (``runtime/scheduling.py``).

Real threads of this process are moved, and read back from the kernel; the
thread that calls keeps its own class, so does every other thread; threads
started from a moved thread inherit its class (why a thread that starts
processes must never move). A kernel that refuses the idle class leaves the
thread in the normal one, and says so.
"""

from __future__ import annotations

import logging
import os
import threading

import pytest

from zentrack.services.runtime.scheduling import default_scheduling, thread_policy, yield_to_control_loop

linux_only = pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")


def in_thread(target: object) -> dict[str, object]:
    """Run ``target(results)`` on a new thread and return what it put in ``results``."""
    results: dict[str, object] = {}
    thread = threading.Thread(target=target, args=(results,))  # type: ignore[arg-type]
    thread.start()
    thread.join(timeout=10)
    assert not thread.is_alive()
    return results


def test_idle_in_real_time_normal_in_lockstep() -> None:
    assert default_scheduling("real-time") == "idle"
    assert default_scheduling("lockstep") == "normal"


@linux_only
def test_only_the_calling_thread_moves_and_its_children_follow() -> None:
    main = thread_policy()

    def observer(results: dict[str, object]) -> None:
        results["got"] = yield_to_control_loop("idle", "a test loop")
        results["kernel"] = os.sched_getscheduler(0)
        results["main"] = thread_policy(threading.main_thread().native_id)
        results.update(child=in_thread(lambda r: r.update(policy=thread_policy()))["policy"])

    results = in_thread(observer)
    assert results["got"] == "idle"
    assert results["kernel"] == os.SCHED_IDLE
    assert results["main"] == main == "normal"  # the caller's neighbours keep their class
    assert results["child"] == "idle"  # inherited: a moved thread must not start the fleet's processes
    assert thread_policy() == "normal"


@linux_only
def test_normal_leaves_the_thread_as_it_is() -> None:
    results = in_thread(lambda r: r.update(got=yield_to_control_loop("normal", "a test loop"),
                                           kernel=os.sched_getscheduler(0)))  # fmt: skip
    assert results == {"got": "normal", "kernel": os.SCHED_OTHER}


@linux_only
def test_a_refused_idle_class_leaves_the_normal_one_and_says_why(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)  # what a container's seccomp policy answers
    with caplog.at_level(logging.WARNING, logger="zentrack.scheduling"):
        results = in_thread(lambda r: r.update(got=yield_to_control_loop("idle", "a test loop")))
    assert results["got"] == "normal"
    assert "SCHED_IDLE refused" in caplog.text and "Operation not permitted" in caplog.text
