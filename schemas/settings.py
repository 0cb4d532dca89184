"""Service settings: every timeout and interval of the services, with its default stated once.

A fleet file sets them in its ``[services]`` table; a service's command-line
flag overrides the file; the recorder stores the fleet (this table included)
in the recording's metadata, so that ``zentrack log check`` runs the
controller's logic with the settings the run used.

    [services]
    reference_timeout = 0.2   # every field optional
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

Clock = Literal["real-time", "lockstep"]
"""real-time: services advance with the wall clock at 1/dt; lockstep: step k waits for every command of step k."""
Wire = Literal["columns", "robot"]
"""How a zentrack service sends control traffic: one put per step and kind on its ``@batch`` key, as
binary columns (``columns``, schemas/columnar.py: the wire between zentrack's own services); or one
JSON put per robot on the robot's keys (``robot``, what a robot of another make speaks)."""

Scheduling = Literal["idle", "normal"]
"""``idle``: an observer's loop runs in ``SCHED_IDLE`` (only CPU time nothing else wants); ``normal``: as
every other thread (services/runtime/scheduling.py)."""

Seconds = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0, description="seconds, > 0")]


class ServiceSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Timeouts and intervals of the planner, controller, robot-sim and recorder."""

    odometry_timeout: Seconds = 0.5
    """Controller: odometry stamped longer ago than this is ``stale``; a robot without odometry for this long
    has left (it starts afresh with zero shunting activities if it comes back)."""
    reference_timeout: Seconds = 0.5
    """Controller: a reference older than the odometry by more than this is unusable, and the robot brakes;
    also the grace a newly joined robot has to receive its first reference."""
    command_timeout: Seconds = 0.5
    """Robot-sim watchdog: a robot whose newest valid command is older than this brakes to a stop."""
    resend_after: Seconds = 0.25
    """Robot-sim, lockstep: odometry still unanswered this long after the last answer is published again."""
    startup_timeout: Seconds = 30.0
    """Robot-sim, lockstep: how long it waits for a planner and a controller to come up; robot-sim and recorder,
    real time without --epoch: how long they ask for the planner's epoch (zentrack/<fleet>/@epoch)."""
    flush_interval: Seconds = 0.5
    """Recorder: the open chunk goes to the OS at least this often (what a SIGKILL can lose)."""


SETTING_FLAGS = {name: "--" + name.replace("_", "-") for name in ServiceSettings.__struct_fields__}
"""The command-line flag that overrides each setting."""
