"""The newest odometry or reference of every robot of a fleet, as columns: what a viewer's frame reads.

A columnar batch goes in with a few numpy assignments (no message per
robot); a message from a robot's own key, or an item of a JSON batch, is
written into its robot's row. References keep the pairing rule's newest
(``core.pairing.replaces``: by stamp, equal stamps replacing), so a late
reference never steps a robot's errors back; odometry keeps the last
received, as the controller does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from zentrack.services.core.pairing import replaces, replaces_one

POSTURE_FIELDS = ("stamp", "x", "y", "theta", "v", "omega")
"""The columns kept: an odometry's and a reference's fields, in the order of their columnar wire."""


class Latest:
    """One row per robot of the fleet (by its index): whether a message is held, its seq and its fields."""

    __slots__ = ("batched", "by_stamp", "held", "seq", "values")

    def __init__(self, count: int, *, by_stamp: bool) -> None:
        self.by_stamp = by_stamp
        self.values = np.zeros((len(POSTURE_FIELDS), count))
        """Field-major: ``values[k]`` is field ``POSTURE_FIELDS[k]`` of every robot."""
        self.seq = np.zeros(count, dtype=np.int64)
        self.held = np.zeros(count, dtype=bool)
        self.batched = np.ones(count, dtype=bool)
        """Whether the held message came in a batch (its robot is shown on the fleet channels) or on its own key."""

    def __len__(self) -> int:
        return len(self.held)

    def column(self, name: str) -> np.ndarray:
        column: np.ndarray = self.values[POSTURE_FIELDS.index(name)]
        return column

    def put(self, at: np.ndarray, seq: np.ndarray, values: Sequence[np.ndarray], *, batched: bool,
            repeats: bool = False) -> None:  # fmt: skip
        """The robots at indices ``at`` got ``seq`` and ``values`` (in ``POSTURE_FIELDS`` order). With
        ``repeats`` (an index is there more than once), the entries are taken one by one, in order, as
        separate messages would be."""
        if repeats:
            for k in range(len(at)):
                self.put(at[k : k + 1], seq[k : k + 1], [v[k : k + 1] for v in values], batched=batched)
            return
        if self.by_stamp:
            newer = replaces(values[0], self.values[0, at], self.held[at])
            if not newer.all():
                at, seq, values = at[newer], seq[newer], [v[newer] for v in values]
        self.values[:, at] = values
        self.seq[at] = seq
        self.held[at] = True
        self.batched[at] = batched

    def put_message(self, index: int, message: Any, *, batched: bool) -> None:
        """One robot's message (an ``Odometry`` or a ``ReferencePosture``), into its row."""
        if self.by_stamp and not replaces_one(
            message.stamp, float(self.values[0, index]) if self.held[index] else None
        ):
            return
        self.values[:, index] = [getattr(message, name) for name in POSTURE_FIELDS]
        self.seq[index] = message.seq
        self.held[index] = True
        self.batched[index] = batched

    def copy(self) -> Latest:
        """A snapshot: what a frame reads while the intake goes on writing."""
        out = Latest.__new__(Latest)
        out.by_stamp = self.by_stamp
        out.values, out.seq, out.held, out.batched = (
            self.values.copy(),
            self.seq.copy(),
            self.held.copy(),
            self.batched.copy(),
        )
        return out

    def message(self, index: int, kind: type[Any], robot_id: str) -> Any:
        """Row ``index`` as a message of ``kind`` (None if nothing is held): for the health answer and tests."""
        if not self.held[index]:
            return None
        fields = dict(zip(POSTURE_FIELDS, self.values[:, index].tolist(), strict=True))
        return kind(robot_id=robot_id, seq=int(self.seq[index]), **fields)
