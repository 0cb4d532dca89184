"""One robot's run rebuilt from its messages: odometry, references and commands.

The fleet launcher and the log report both see a run as streams of messages,
not as a simulator's trace. ``robot_run`` pairs them by the pairing rule of
``core.pairing``, as the controller and the recorder do: each odometry
message (one control step) with its reference brought to its stamp along the
reference's arc (``advance_reference``), and with the command that answered
it (same ``seq``). The columns and metrics are those of the offline
simulator; the errors are the error posture of eq. 2.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.settings import Clock, ServiceSettings
from zentrack.services.core.angles import FloatArray
from zentrack.services.core.error_posture import error_posture
from zentrack.services.core.metrics import TrackingMetrics, tracking_metrics
from zentrack.services.core.pairing import held_at, usable
from zentrack.services.core.reference_path import ReferenceArrays, advance_reference

RunColumns = dict[str, FloatArray]

UNIX_TIME_FLOOR = 1.0e8
"""Stamps above this (1973) are Unix time, below it simulated time."""

DEFAULT_REFERENCE_TIMEOUT = ServiceSettings().reference_timeout
"""The controller's ``reference_timeout`` when the caller does not give the fleet's."""


def _pairs(
    odometry: list[Odometry], references: Sequence[ReferencePosture], clock: Clock, reference_timeout: float
) -> list[tuple[Odometry, ReferencePosture]]:
    """Each odometry with its reference by ``core.pairing``; an odometry without one is left out."""
    if clock == "lockstep":
        # same_step: the reference of the odometry's seq, looked up by seq.
        by_seq = {r.seq: r for r in references}
        return [(o, by_seq[o.seq]) for o in odometry if o.seq in by_seq]
    o_stamp = np.array([o.stamp for o in odometry], dtype=float)
    r_stamp = np.array([r.stamp for r in references], dtype=float)
    held = held_at(r_stamp, o_stamp)
    found = held >= 0
    # A reference more than reference_timeout older than the odometry is not tracked: the controller braked.
    found[found] = usable(o_stamp[found], r_stamp[held[found]], reference_timeout)
    return [(odometry[i], references[held[i]]) for i in np.flatnonzero(found).tolist()]


def robot_run(
    odometry: Sequence[Odometry],
    references: Sequence[ReferencePosture],
    commands: Sequence[AccelerationCommand],
    *,
    time_origin: float | None = None,
    clock: Clock | None = None,
    reference_timeout: float = DEFAULT_REFERENCE_TIMEOUT,
) -> RunColumns:
    """Columns t, x, y, theta, v, omega, a, beta, e_x, e_y, e_theta, x_ref, y_ref, theta_ref.

    One row per distinct odometry ``seq`` (the last received of a seq) that
    has a command and a reference by ``core.pairing``: in lockstep the
    reference of the same seq (``same_step``); in real time the newest by
    stamp of those stamped at or before the odometry (``held_at``), if it is
    ``usable`` (at most ``reference_timeout`` older than the odometry; a step
    the controller braked on has no tracking error), advanced to the
    odometry's stamp. ``references`` are in the order received. ``clock``
    defaults to lockstep when the stamps are simulated time (below
    ``UNIX_TIME_FLOOR``). ``t`` is the stamp minus ``time_origin`` (default:
    the first odometry's stamp in real time, 0 in lockstep, whose stamps are
    already simulated time).
    """
    odom_by_seq = {o.seq: o for o in odometry}
    cmd_by_seq = {c.seq: c for c in commands}
    answered = [odom_by_seq[seq] for seq in sorted(odom_by_seq) if seq in cmd_by_seq]
    if clock is None:
        clock = "lockstep" if answered and answered[0].stamp <= UNIX_TIME_FLOOR else "real-time"
    rows = [(o, r, cmd_by_seq[o.seq]) for o, r in _pairs(answered, references, clock, reference_timeout)]
    names = ("t", "x", "y", "theta", "v", "omega", "a", "beta", "e_x", "e_y", "e_theta", "x_ref", "y_ref", "theta_ref")
    if not rows:
        return {name: np.zeros(0) for name in names}
    o_stamp = np.array([o.stamp for o, _, _ in rows])
    ref = ReferenceArrays(
        np.array([r.x for _, r, _ in rows]),
        np.array([r.y for _, r, _ in rows]),
        np.array([r.theta for _, r, _ in rows]),
        np.array([r.v for _, r, _ in rows]),
        np.array([r.omega for _, r, _ in rows]),
    )
    ref = advance_reference(ref, o_stamp - np.array([r.stamp for _, r, _ in rows]))
    x = np.array([o.x for o, _, _ in rows])
    y = np.array([o.y for o, _, _ in rows])
    theta = np.array([o.theta for o, _, _ in rows])
    errors = error_posture(ref.x, ref.y, ref.theta, x, y, theta)
    if time_origin is None:
        # Lockstep stamps are simulated time from 0; real-time stamps are Unix time.
        time_origin = 0.0 if clock == "lockstep" else float(o_stamp[0])
    origin = time_origin
    return {
        "t": o_stamp - origin,
        "x": x,
        "y": y,
        "theta": theta,
        "v": np.array([o.v for o, _, _ in rows]),
        "omega": np.array([o.omega for o, _, _ in rows]),
        "a": np.array([c.linear_accel for _, _, c in rows]),
        "beta": np.array([c.angular_accel for _, _, c in rows]),
        "e_x": errors.e_x,
        "e_y": errors.e_y,
        "e_theta": errors.e_theta,
        "x_ref": ref.x,
        "y_ref": ref.y,
        "theta_ref": ref.theta,
    }


def run_metrics(columns: RunColumns) -> TrackingMetrics | None:
    """The simulator's metrics of a rebuilt run, or None when it has no complete step."""
    if columns["t"].size == 0:
        return None
    return tracking_metrics(
        t=columns["t"],
        e_x=columns["e_x"],
        e_y=columns["e_y"],
        e_theta=columns["e_theta"],
        linear_accel=columns["a"],
        angular_accel=columns["beta"],
        omega=columns["omega"],
    )
