"""What the controller knows of each robot it serves, as columns: one array entry per robot."""

from __future__ import annotations

import numpy as np

from ..core.pairer import Pairer


class RobotTable:
    """Per robot (row = the served robots' fleet order): its state, pending odometry, held reference
    (``references``, a ``Pairer`` with the same rows) and last command."""

    def __init__(self, n: int) -> None:
        def zeros() -> np.ndarray:
            return np.zeros(n, dtype=np.float64)

        self.active = np.zeros(n, dtype=bool)
        self.via = np.zeros(n, dtype=np.int8)  # the wire its odometry comes by (FleetStep.via): so do its commands
        self.braking = np.zeros(n, dtype=bool)
        self.joined_at, self.last_odometry_at = zeros(), zeros()  # the logic's ``now``
        self.commands = np.zeros(n, dtype=np.int64)
        # The odometry waiting for an answer.
        self.pending = np.zeros(n, dtype=bool)
        self.p_seq = np.full(n, -1, dtype=np.int64)
        self.p_stamp, self.p_x, self.p_y, self.p_theta, self.p_v, self.p_omega = (zeros() for _ in range(6))
        # The reference each robot holds, and the pairing of its odometry with it: the one streaming pairer.
        self.references = Pairer(n)
        # The last command sent, for answering a resent step alike.
        self.answered = np.zeros(n, dtype=bool)
        self.last_seq = np.full(n, -1, dtype=np.int64)
        self.last_stamp, self.last_a, self.last_beta = zeros(), zeros(), zeros()

    def copy(self) -> RobotTable:
        """An independent copy (every column, and the pairer, copied)."""
        other = RobotTable.__new__(RobotTable)
        other.__dict__.update({name: column.copy() for name, column in self.__dict__.items()})
        return other

    def forget(self, rows: np.ndarray) -> None:
        """A robot that left: it starts afresh if it comes back (its held reference stays: a newer one
        replaces it, and a stale one is not tracked)."""
        self.active[rows] = self.pending[rows] = self.answered[rows] = self.braking[rows] = False
        self.last_seq[rows] = -1
