"""When the launcher restarts a service that died: the back-off, the cap, and what lockstep allows.

Pure decisions, no processes and no clock of its own: ``RestartPolicy`` is
told each exit with the time (monotonic seconds, passed in) and answers with
the delay before the restart, or why there is none. The launcher
(``launcher.py``) acts on the answer.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass
from typing import Literal

from ...schemas.settings import Clock

RestartMode = Literal["on-failure", "never"]

FIRST_DELAY_S = 0.5
MAX_DELAY_S = 5.0
MAX_RESTARTS = 5
WINDOW_S = 60.0
USAGE_ERROR = 2
"""A service's exit code when it refuses its command line or configuration: the same argv would be refused again."""

# A lockstep run is one deterministic computation: it must equal the offline simulator step for step.
# These services hold the run's state; restarted, they could not take it up where the dead one left it.
LOCKSTEP_STATEFUL: dict[str, str] = {
    "controller": "a restarted controller starts with fresh shunting activities, so the lockstep run "
    "could no longer equal the offline simulator",
    "robot-sim": "a restarted robot-sim knows its robots' last published odometry, not the step they took "
    "after it, so their states would no longer be the offline simulator's",
    "planner": "the lockstep run is judged against the offline simulator from one uninterrupted start; "
    "a restart is not part of it",
}


@dataclass(frozen=True)
class Restart:
    """Restart after ``delay`` s; ``attempt`` counts the restarts within the window, this one included."""

    delay: float
    attempt: int


@dataclass(frozen=True)
class GiveUp:
    """No restart, and why."""

    reason: str


def failed_exit(code: int | None) -> bool:
    """An exit the policy restarts: killed by a signal (negative code) or a non-zero exit status."""
    return code is not None and code != 0


class RestartPolicy:
    """Back-off from ``first_delay`` doubling to ``max_delay``; at most ``max_restarts`` per ``window`` s.

    The delay grows with the restarts of the same service still inside the
    window, so a service that ran quietly for a window starts again from
    ``first_delay``.
    """

    def __init__(
        self,
        mode: RestartMode = "on-failure",
        *,
        clock: Clock = "real-time",
        first_delay: float = FIRST_DELAY_S,
        max_delay: float = MAX_DELAY_S,
        max_restarts: int = MAX_RESTARTS,
        window: float = WINDOW_S,
    ) -> None:
        self.mode = mode
        self.clock = clock
        self.first_delay = first_delay
        self.max_delay = max_delay
        self.max_restarts = max_restarts
        self.window = window
        self._recent: dict[str, deque[float]] = defaultdict(deque)
        self.counts: dict[str, int] = defaultdict(int)  # restarts per service over the whole run

    def decide(self, name: str, kind: str, code: int | None, now: float) -> Restart | GiveUp:
        """The exit of service ``name`` (its command, ``kind``) with ``code`` at monotonic ``now``."""
        if self.mode == "never":
            return GiveUp("--restart never")
        if not failed_exit(code):
            return GiveUp("it exited with code 0 before the run's end")
        if code == USAGE_ERROR:
            return GiveUp("exit code 2 is a refused command line or configuration, which a restart would repeat")
        if self.clock == "lockstep" and kind in LOCKSTEP_STATEFUL:
            return GiveUp(f"not restarted under the lockstep clock: {LOCKSTEP_STATEFUL[kind]}")
        recent = self._recent[name]
        while recent and now - recent[0] > self.window:
            recent.popleft()
        if len(recent) >= self.max_restarts:
            return GiveUp(f"restarted {len(recent)} times within {self.window:g} s; not restarted again")
        recent.append(now)
        self.counts[name] += 1
        attempt = len(recent)
        return Restart(delay=min(self.max_delay, self.first_delay * 2 ** (attempt - 1)), attempt=attempt)
