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

import msgspec
import numpy as np

from ...schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from ...schemas.settings import Clock, ServiceSettings
from .angles import FloatArray
from .error_posture import error_posture
from .metrics import TrackingMetrics, tracking_metrics
from .pairing import held_at, usable
from .reference_path import ReferenceArrays, advance_reference

RunColumns = dict[str, FloatArray]

UNIX_TIME_FLOOR = 1.0e8
"""Stamps above this (1973) are Unix time, below it simulated time."""

DEFAULT_REFERENCE_TIMEOUT = ServiceSettings().reference_timeout
"""The controller's ``reference_timeout`` when the caller does not give the fleet's."""


Columns = dict[str, np.ndarray]
"""A stream of one robot's messages as columns: ``seq`` and each float field, in the order received."""

_NAMES = ("t", "x", "y", "theta", "v", "omega", "a", "beta", "e_x", "e_y", "e_theta", "x_ref", "y_ref", "theta_ref")
_POSTURE = ("seq", "stamp", "x", "y", "theta", "v", "omega")


def message_columns(messages: Sequence[msgspec.Struct], fields: Sequence[str]) -> Columns:
    """``messages`` as the columns ``robot_run_columns`` takes."""
    return {f: np.array([getattr(m, f) for m in messages], dtype=np.int64 if f == "seq" else float) for f in fields}


def _last_of_each_seq(seq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct seqs, sorted, and the index of the last message received with each."""
    if not len(seq):
        return seq, np.zeros(0, dtype=np.intp)
    reversed_seqs, first_from_end = np.unique(seq[::-1], return_index=True)
    return reversed_seqs, len(seq) - 1 - first_from_end


def robot_run(
    odometry: Sequence[Odometry],
    references: Sequence[ReferencePosture],
    commands: Sequence[AccelerationCommand],
    *,
    time_origin: float | None = None,
    clock: Clock | None = None,
    reference_timeout: float = DEFAULT_REFERENCE_TIMEOUT,
) -> RunColumns:
    """``robot_run_columns`` of these messages (see there)."""
    return robot_run_columns(
        message_columns(odometry, _POSTURE), message_columns(references, _POSTURE),
        message_columns(commands, ("seq", "linear_accel", "angular_accel")),
        time_origin=time_origin, clock=clock, reference_timeout=reference_timeout,
    )  # fmt: skip


def robot_run_columns(
    odometry: Columns,
    references: Columns,
    commands: Columns,
    *,
    time_origin: float | None = None,
    clock: Clock | None = None,
    reference_timeout: float = DEFAULT_REFERENCE_TIMEOUT,
) -> RunColumns:
    """Columns t, x, y, theta, v, omega, a, beta, e_x, e_y, e_theta, x_ref, y_ref, theta_ref.

    The streams are columns (``seq``, ``stamp``, the posture's fields; a
    command's ``linear_accel``, ``angular_accel``), each in the order received.
    One row per distinct odometry ``seq`` (the last received of a seq) that
    has a command (the last of its seq) and a reference by ``core.pairing``:
    in lockstep the reference of the same seq (``same_step``, the last
    received of it); in real time the newest by stamp of those stamped at or
    before the odometry (``held_at``), if it is ``usable`` (at most
    ``reference_timeout`` older than the odometry; a step the controller
    braked on has no tracking error), advanced to the odometry's stamp.
    ``clock`` defaults to lockstep when the stamps are simulated time (below
    ``UNIX_TIME_FLOOR``). ``t`` is the stamp minus ``time_origin`` (default:
    the first odometry's stamp in real time, 0 in lockstep, whose stamps are
    already simulated time).
    """
    odom_seqs, odom_at = _last_of_each_seq(odometry["seq"])
    cmd_seqs, cmd_at = _last_of_each_seq(commands["seq"])
    has_command = np.isin(odom_seqs, cmd_seqs)
    rows = odom_at[has_command]  # the answered odometry, by seq
    command_rows = cmd_at[np.searchsorted(cmd_seqs, odom_seqs[has_command])]
    o_stamp = odometry["stamp"][rows]
    if clock is None:
        clock = "lockstep" if len(rows) and o_stamp[0] <= UNIX_TIME_FLOOR else "real-time"
    if clock == "lockstep":
        ref_seqs, ref_at = _last_of_each_seq(references["seq"])
        place = np.minimum(np.searchsorted(ref_seqs, odometry["seq"][rows]), max(len(ref_seqs) - 1, 0))
        found = (ref_seqs[place] == odometry["seq"][rows]) if len(ref_seqs) else np.zeros(len(rows), dtype=bool)
        held = ref_at[place] if len(ref_seqs) else np.zeros(len(rows), dtype=np.intp)
    else:
        r_stamp = references["stamp"]
        held = held_at(r_stamp, o_stamp)
        found = held >= 0
        # A reference more than reference_timeout older than the odometry is not tracked: the controller braked.
        found[found] = usable(o_stamp[found], r_stamp[held[found]], reference_timeout)
    rows, command_rows, held = rows[found], command_rows[found], held[found]
    if not len(rows):
        return {name: np.zeros(0) for name in _NAMES}
    o_stamp = odometry["stamp"][rows]
    ref = ReferenceArrays(*(references[f][held] for f in ("x", "y", "theta", "v", "omega")))
    ref = advance_reference(ref, o_stamp - references["stamp"][held])
    x, y, theta = odometry["x"][rows], odometry["y"][rows], odometry["theta"][rows]
    errors = error_posture(ref.x, ref.y, ref.theta, x, y, theta)
    if time_origin is None:
        # Lockstep stamps are simulated time from 0; real-time stamps are Unix time.
        time_origin = 0.0 if clock == "lockstep" else float(o_stamp[0])
    return {
        "t": o_stamp - time_origin,
        "x": x,
        "y": y,
        "theta": theta,
        "v": odometry["v"][rows],
        "omega": odometry["omega"][rows],
        "a": commands["linear_accel"][command_rows],
        "beta": commands["angular_accel"][command_rows],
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
