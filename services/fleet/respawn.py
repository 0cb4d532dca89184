"""What a restarted service is started with: the same command line, but for the robot-sim and the recorder.

* A robot-sim resumes its robots from their last published odometry
  (``--resume FILE``): a simulator of real robots must not teleport them back
  to their initial state.
* A recorder writes the next part of the recording (``run.mcap`` →
  ``run-1.mcap``, ``run-2.mcap``, ...); the part its predecessor left without
  a summary is repaired in place with ``services.logs.recover``.

The other services restart with the very same argv (a planner keeps the
paths' epoch; a controller starts with fresh shunting activities).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable
from pathlib import Path

import msgspec

from ...schemas.messages import Odometry
from ..logs.recover import Recovery, recover
from .manager import ProcessSpec
from .service_args import RecorderArgs, RobotSimArgs


def recording_part(first: Path, part: int) -> Path:
    """The file of part ``part`` of the recording ``first`` (part 0 is ``first`` itself)."""
    return first if part == 0 else first.with_name(f"{first.stem}-{part}{first.suffix}")


def repair_part(path: Path) -> Recovery:
    """Rewrite a part cut short (its recorder was killed) as a complete, indexed file, in place.

    The repaired copy is written beside it and then renamed over it, so the
    part is at every moment either the cut original or the whole repair.
    """
    repaired = path.with_name(f".{path.name}.repair")
    try:
        result = recover(path, repaired)
        os.replace(repaired, path)
    finally:
        repaired.unlink(missing_ok=True)
    return result


def write_resume(path: Path, odometry: Iterable[Odometry]) -> Path:
    """The robots' last odometry, as the JSON list ``robot-sim --resume`` reads."""
    path.write_bytes(msgspec.json.encode(sorted(odometry, key=lambda m: m.robot_id)))
    return path


def read_resume(path: Path) -> list[Odometry]:
    """The odometry list written by ``write_resume`` (validated: the bounds of ``Odometry``)."""
    return msgspec.json.decode(path.read_bytes(), type=list[Odometry])


def respawn_spec(original: ProcessSpec, *, attempt: int, log_dir: Path, latest: dict[str, Odometry]) -> ProcessSpec:
    """What to start in place of an exited service: ``original`` is its spec in the run's process table,
    ``attempt`` counts its restarts so far (this one included), ``latest`` is the newest odometry of every
    robot the launcher heard."""
    service = original.service
    if isinstance(service, RobotSimArgs):
        mine = [m for rid, m in latest.items() if service.robots is None or rid in service.robots]
        resume = write_resume(log_dir / f"{original.name}-resume-{attempt}.json", mine)
        service = msgspec.structs.replace(service, resume=str(resume))
    elif isinstance(service, RecorderArgs):
        service = msgspec.structs.replace(service, out=str(recording_part(Path(service.out), attempt)))
    return dataclasses.replace(original, service=service)
