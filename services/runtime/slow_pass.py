"""Tests only: an overload made on purpose, a loop's passes made long for a while (docs/reliability.md,
*Overload*).

``ZENTRACK_SLOW_PASS="robot-sim=4-8:0.05,controller=4-8:0.05"`` makes every real-time pass of the
robot-sim and of the controller, from 4 s to 8 s after the service started, last at least 0.05 s (2.5
periods at 50 Hz). The pass is padded by spinning, not sleeping: a long pass holds the CPU and the GIL,
as real work does, so the service's Zenoh callbacks and signal thread meet what they would meet under a
real overload. Unset (every run but a test's), nothing is padded. A system test can then overload a small
fleet on any machine (``tests/test_fleet_overload.py``), where 10,000 robots would take minutes of CPU.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

SLOW_PASS_ENV = "ZENTRACK_SLOW_PASS"


@dataclass(frozen=True)
class SlowWindow:
    """From ``start`` s to ``end`` s after the service started, a pass lasts at least ``seconds``."""

    start: float
    end: float
    seconds: float


def parse_slow_pass(text: str, role: str) -> list[SlowWindow]:
    """The windows ``text`` (``ROLE=FROM-TO:SECONDS``, comma-separated) gives ``role``; a malformed entry
    raises ValueError (a test that asks for an overload must get it)."""
    windows = []
    for entry in filter(None, (part.strip() for part in text.split(","))):
        who, _, spec = entry.partition("=")
        span, _, seconds = spec.partition(":")
        start, _, end = span.partition("-")
        window = SlowWindow(float(start), float(end), float(seconds))
        if who == role:
            windows.append(window)
    return windows


class SlowPass:
    """Pads a service's passes as ``ZENTRACK_SLOW_PASS`` asks (none when it is unset)."""

    def __init__(self, role: str, *, started: float, text: str | None = None) -> None:
        self.started = started
        self.windows = parse_slow_pass(os.environ.get(SLOW_PASS_ENV, "") if text is None else text, role)

    def pad(self, began: float) -> None:
        """Spin until the pass that began at monotonic ``began`` has lasted its window's seconds."""
        if not self.windows:
            return
        age = began - self.started
        for window in self.windows:
            if window.start <= age < window.end:
                until = began + window.seconds
                while time.monotonic() < until:
                    pass
                return
