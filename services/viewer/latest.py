"""The newest odometry or reference of every robot of a fleet, as columns: what a viewer's frame reads.

A columnar batch goes in with a few numpy assignments (no message per
robot); a message from a robot's own key, or an item of a JSON batch, is
written into its robot's row. References are held by the fleet's streaming
pairer (``core.pairer.Pairer``, the controller's): the pairing rule's newest
(``core.pairing.replaces``: by stamp, equal stamps replacing), so a late
reference never steps a robot's errors back; odometry keeps the last
received, as the controller does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.pairer import Pairer

POSTURE_FIELDS = ("stamp", "x", "y", "theta", "v", "omega")
"""The columns kept: an odometry's and a reference's fields, in the order of their columnar wire."""


class Latest:
    """One row per robot of the fleet (by its index): whether a message is held, its seq and its fields."""

    __slots__ = ("batched", "by_stamp", "held", "pairer", "seq", "values")

    def __init__(self, count: int, *, by_stamp: bool) -> None:
        self.by_stamp = by_stamp
        # By stamp, the rows are the pairer's own arrays (its held references), seen field-major.
        self.pairer = Pairer(count) if by_stamp else None
        self.values = self.pairer.held_values.T if self.pairer else np.zeros((len(POSTURE_FIELDS), count))
        """Field-major: ``values[k]`` is field ``POSTURE_FIELDS[k]`` of every robot."""
        self.seq = self.pairer.held_seq if self.pairer else np.zeros(count, dtype=np.int64)
        self.held = self.pairer.has if self.pairer else np.zeros(count, dtype=bool)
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
        if self.pairer is not None:  # the pairer takes repeats in order, as separate messages
            newer = self.pairer.references(at, seq, np.column_stack(values), distinct=not repeats)
            self.batched[at[newer]] = batched
            return
        if repeats:
            for k in range(len(at)):
                self.put(at[k : k + 1], seq[k : k + 1], [v[k : k + 1] for v in values], batched=batched)
            return
        self.values[:, at] = values
        self.seq[at] = seq
        self.held[at] = True
        self.batched[at] = batched

    def put_message(self, index: int, message: Any, *, batched: bool) -> None:
        """One robot's message (an ``Odometry`` or a ``ReferencePosture``), into its row."""
        row = [getattr(message, name) for name in POSTURE_FIELDS]
        if self.pairer is not None:
            if self.pairer.reference_one(index, message.seq, row):
                self.batched[index] = batched
            return
        self.values[:, index] = row
        self.seq[index] = message.seq
        self.held[index] = True
        self.batched[index] = batched

    def copy(self) -> Latest:
        """A snapshot: what a frame reads while the intake goes on writing."""
        out = Latest.__new__(Latest)
        out.by_stamp = self.by_stamp
        out.batched = self.batched.copy()
        if self.pairer is not None:
            out.pairer = self.pairer.copy()
            out.values, out.seq, out.held = out.pairer.held_values.T, out.pairer.held_seq, out.pairer.has
        else:
            out.pairer = None
            out.values, out.seq, out.held = self.values.copy(), self.seq.copy(), self.held.copy()
        return out

    def message(self, index: int, kind: type[Any], robot_id: str) -> Any:
        """Row ``index`` as a message of ``kind`` (None if nothing is held): for the health answer and tests."""
        if not self.held[index]:
            return None
        fields = dict(zip(POSTURE_FIELDS, self.values[:, index].tolist(), strict=True))
        return kind(robot_id=robot_id, seq=int(self.seq[index]), **fields)
