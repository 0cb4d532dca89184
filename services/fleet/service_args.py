"""The command line of each service process the launcher starts, as a typed Struct.

Each field is the parameter of the same name of the service's ``zentrack``
command (``robots`` is ``--robots``, ``odometry_from`` is ``--odometry-from``);
``to_args`` spells the Struct out as that command's argv, and
``tests/test_service_args.py`` parses the argv back through the real CLI to the
same values. A field left None is left to the command's default.
"""

from __future__ import annotations

from typing import ClassVar

import msgspec

from ...schemas.settings import Clock, Wire
from ..runtime.epoch import DEFAULT_START_DELAY_S
from ..runtime.scheduling import Scheduling
from ..runtime.transport import ZenohOptions
from ..viewer.address import DEFAULT_ADDRESS
from ..viewer.logic import DEFAULT_VIEW_RATE


def _flag_value(value: object) -> str:
    if isinstance(value, tuple):
        return ",".join(value)  # --robots a,b: the commands take comma-separated lists
    if isinstance(value, float):
        return repr(value)  # every digit: an epoch read back is the same float
    return str(value)


class ServiceArgs(msgspec.Struct, frozen=True, kw_only=True):
    """What every service is told: its fleet file, clock, instance name and Zenoh connection."""

    command: ClassVar[str]
    """The ``zentrack`` sub-command that runs this service."""

    fleet: str | None = None
    clock: Clock = "real-time"
    name: str | None = None
    connection: ZenohOptions = ZenohOptions()

    def to_args(self) -> list[str]:
        """``zentrack`` arguments: the command, then ``--field value`` for each field that is set."""
        args = [self.command]
        for field in self.__struct_fields__:
            value = getattr(self, field)
            if field == "connection" or value is None or value is False:
                continue
            if value is True:
                args.append("--" + field.replace("_", "-"))  # a switch: given, or left out
                continue
            args += ["--" + field.replace("_", "-"), _flag_value(value)]
        return [*args, *self.connection.to_args()]


class PlannerArgs(ServiceArgs, frozen=True, kw_only=True):
    command: ClassVar[str] = "planner"

    robots: tuple[str, ...] | None = None
    epoch: float | None = None
    start_delay: float = DEFAULT_START_DELAY_S
    wire: Wire = "columns"
    odometry_from: tuple[str, ...] | None = None
    mission_journal: str | None = None  # the accepted missions, kept for a restart (planner/journal.py)


class ControllerArgs(ServiceArgs, frozen=True, kw_only=True):
    command: ClassVar[str] = "controller"

    robots: tuple[str, ...] | None = None
    odometry_from: tuple[str, ...] | None = None
    references_from: tuple[str, ...] | None = None


class RobotSimArgs(ServiceArgs, frozen=True, kw_only=True):
    command: ClassVar[str] = "robot-sim"

    robots: tuple[str, ...] | None = None
    epoch: float | None = None
    duration: float | None = None
    wire: Wire = "columns"
    resume: str | None = None  # a restart: the robots' last odometry (JSON), to go on from
    commands_from: tuple[str, ...] | None = None


class RecorderArgs(ServiceArgs, frozen=True, kw_only=True):
    command: ClassVar[str] = "recorder"

    out: str
    epoch: float | None = None
    derived_rate: float | None = None  # None: the recorder's own, by the fleet's size
    scheduling: Scheduling | None = None


class Ros2AdapterArgs(ServiceArgs, frozen=True, kw_only=True):
    command: ClassVar[str] = "ros2-adapter"

    robots: tuple[str, ...] | None = None
    ros2_connect: tuple[str, ...] | None = None

    def to_args(self) -> list[str]:
        """As every service's, but ``--ros2-connect`` once per endpoint (the command takes it repeated)."""
        plain = msgspec.structs.replace(self, ros2_connect=None).to_args() if self.ros2_connect else super().to_args()
        return [*plain, *(arg for endpoint in self.ros2_connect or () for arg in ("--ros2-connect", endpoint))]


class ViewerArgs(ServiceArgs, frozen=True, kw_only=True):
    command: ClassVar[str] = "viewer"

    view_rate: float = DEFAULT_VIEW_RATE
    foxglove: str = DEFAULT_ADDRESS
    scheduling: Scheduling | None = None
    foxglove_publish: bool = False
    foxglove_publish_any: bool = False
