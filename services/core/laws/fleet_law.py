"""A tracking law and its state for a set of robots, by robot id: what the fleet's controller steps.

The controller serves robots that come and go and answers any subset of them
in a pass, so it needs of a law exactly: a robot joining starts from the law's
initial state (``add``), a robot leaving is forgotten (``remove``), the
positions of robots in the state (``indices``), a step of some rows of it
(``command``), the state at rest (``reset``) and an independent copy (``fork``,
for process replay, which tries each order a recording leaves open). A law's
state is a tuple of (N,) arrays (``law.Memory``), so all of these are array
operations here, the same for every law.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..error_posture import error_posture
from ..reference_path import ReferenceArrays
from ..robot_model import RobotState
from .law import AccelBox, LawOutput, Memory, TrackingLaw, newest_reference_inputs, step_law


class FleetLaw:
    """``law`` for the robots ``robot_ids``, with the box (a_max, β_max) and period dt it runs at."""

    def __init__(self, law: TrackingLaw, box: AccelBox, dt: float, robot_ids: list[str] | None = None) -> None:
        self.law, self.box, self.dt = law, box, dt
        self._index: dict[str, int] = {}
        self.memory: Memory = tuple(law.start(0))
        for robot_id in robot_ids or []:
            self.add(robot_id)

    @property
    def robot_ids(self) -> list[str]:
        return list(self._index)

    def add(self, robot_id: str) -> None:
        """Serve a new robot, from the law's initial state (for Xu–Yang, the shunting model at rest)."""
        self.add_many([robot_id])

    def add_many(self, robot_ids: Sequence[str]) -> None:
        """Serve new robots, in order, each from the law's initial state: one copy of the state for all of
        them (10,000 robots joining one by one copied it 10,000 times)."""
        new = [rid for rid in dict.fromkeys(robot_ids) if rid not in self._index]
        if not new:
            return
        for rid in new:
            self._index[rid] = len(self._index)
        start = self.law.start(len(new))
        self.memory = tuple(np.concatenate([column, more]) for column, more in zip(self.memory, start, strict=True))

    def remove(self, robot_id: str) -> None:
        """Stop serving a robot and forget its state."""
        self.remove_many([robot_id])

    def remove_many(self, robot_ids: Sequence[str]) -> None:
        """Stop serving robots and forget their state, the others keeping their order: one pass for all of
        them (10,000 robots leaving one by one took the controller tens of seconds, past its stop's grace)."""
        gone = {rid for rid in robot_ids if rid in self._index}
        if not gone:
            return
        positions = [self._index[rid] for rid in gone]
        self._index = {rid: i for i, rid in enumerate(rid for rid in self._index if rid not in gone)}
        self.memory = tuple(np.delete(column, positions) for column in self.memory)

    def reset(self) -> None:
        """Every robot back to the law's initial state."""
        self.memory = tuple(self.law.start(len(self._index)))

    def indices(self, robot_ids: list[str]) -> np.ndarray:
        """Positions of ``robot_ids`` in the state's arrays."""
        return np.fromiter((self._index[r] for r in robot_ids), dtype=np.intp, count=len(robot_ids))

    def fork(self) -> FleetLaw:
        """An independent copy: the same law (immutable), a copy of the state."""
        other = FleetLaw(self.law, self.box, self.dt)
        other._index = dict(self._index)
        other.memory = tuple(column.copy() for column in self.memory)
        return other

    def rows_of(self, rows: np.ndarray | None) -> Memory:
        """The state of the robots at positions ``rows`` (all when None)."""
        return self.memory if rows is None else tuple(column[rows] for column in self.memory)

    def store(self, rows: np.ndarray | None, memory: Memory) -> None:
        """Put back the state of the robots at ``rows`` (all when None) after a step."""
        if rows is None:
            self.memory = tuple(memory)
            return
        for column, stepped in zip(self.memory, memory, strict=True):
            column[rows] = stepped

    def command(self, reference: ReferenceArrays, state: RobotState, rows: np.ndarray | None = None) -> LawOutput:
        """One control step of the robots at ``rows`` (all when None), in that order: eq. 2, then the law
        on what each robot's newest reference tells (``newest_reference_inputs``), its commands in the box."""
        errors = error_posture(reference.x, reference.y, reference.theta, state.x, state.y, state.theta)
        inputs = newest_reference_inputs(reference, state, errors)
        memory, output = step_law(self.law, self.rows_of(rows), inputs, self.box, self.dt)
        self.store(rows, memory)
        return output
