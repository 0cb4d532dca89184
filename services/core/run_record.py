"""One robot's run rebuilt from its messages: odometry, references and commands.

The fleet launcher and the log report both see a run as streams of messages,
not as a simulator's trace. ``robot_run`` pairs them the way the controller
does: each odometry message (one control step) with the reference brought to
its stamp along the reference's arc, and with the command that answered it
(same ``seq``). The columns and metrics are those of the offline simulator.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.services.core.angles import FloatArray
from zentrack.services.core.error_posture import error_posture
from zentrack.services.core.metrics import TrackingMetrics, tracking_metrics
from zentrack.services.core.reference_path import ReferenceArrays, advance_reference

RunColumns = dict[str, FloatArray]

UNIX_TIME_FLOOR = 1.0e8
"""Stamps above this (1973) are Unix time, below it simulated time."""


def robot_run(
    odometry: Sequence[Odometry],
    references: Sequence[ReferencePosture],
    commands: Sequence[AccelerationCommand],
    *,
    time_origin: float | None = None,
) -> RunColumns:
    """Columns t, x, y, theta, v, omega, a, beta, e_x, e_y, e_theta, x_ref, y_ref, theta_ref.

    One row per distinct odometry ``seq`` that has a reference and a command.
    A reference with the same seq is used when there is one (lockstep);
    otherwise the newest reference stamped at or before the odometry (or the
    first one after it), advanced to the odometry's stamp. ``t`` is the stamp
    minus ``time_origin`` (default: the first odometry's stamp when it is not a
    lockstep run, whose stamps are already simulated time).
    """
    odom_by_seq = {o.seq: o for o in odometry}
    cmd_by_seq = {c.seq: c for c in commands}
    ref_by_seq = {r.seq: r for r in references}
    refs = sorted(references, key=lambda r: r.stamp)
    ref_stamps = np.array([r.stamp for r in refs])
    rows = []
    for seq in sorted(odom_by_seq):
        o, c = odom_by_seq[seq], cmd_by_seq.get(seq)
        if c is None or not refs:
            continue
        r = ref_by_seq.get(seq)
        if r is None or r.stamp != o.stamp:
            i = int(np.searchsorted(ref_stamps, o.stamp, side="right")) - 1
            r = refs[max(i, 0)]
        rows.append((o, r, c))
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
        time_origin = float(o_stamp[0]) if o_stamp[0] > UNIX_TIME_FLOOR else 0.0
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
