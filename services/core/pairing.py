"""Which reference goes with an odometry: the one pairing rule of zentrack.

The controller, the recorder's derived errors, the rebuilding of a run from
its messages and ``zentrack log check`` all pair a control step's odometry
with a reference by these functions, so they can never disagree.

* Lockstep: odometry k goes with reference k (the same ``seq``): step k is
  computed only once the planner's reference of step k is in.
* Real time: a robot's reference is the newest *by stamp* it has received
  (``replaces``): a planner restarted with another epoch counts ``seq`` from
  0 again, so ``seq`` does not order references across a restart, while
  stamps (Unix time) do. The reference is *usable* for an odometry when it is
  at most ``reference_timeout`` older than the odometry (``usable``); one
  stamped after the odometry is usable too, since it is brought to the
  odometry's stamp along its own arc (``reference_path.advance_reference``),
  exactly in either direction. The check is one-sided on purpose: only an
  old reference means the planner may be gone.
"""

from __future__ import annotations

import numpy as np

from .angles import FloatArray


def replaces(stamp: FloatArray, held_stamp: FloatArray, held: np.ndarray) -> np.ndarray:
    """Real time: True where a reference stamped ``stamp`` becomes the newest, over one stamped
    ``held_stamp`` (ignored where ``held`` is False: no reference yet). Equal stamps replace: a
    planner resending a step, or a restart at the same instant, gives the later message."""
    return np.asarray(~held | (stamp >= held_stamp), dtype=bool)


def usable(odometry_stamp: FloatArray, reference_stamp: FloatArray, reference_timeout: float) -> np.ndarray:
    """Real time: True where a reference stamped ``reference_stamp`` may steer the odometry stamped
    ``odometry_stamp``: at most ``reference_timeout`` older than it (one-sided, see the module)."""
    return np.asarray(odometry_stamp - reference_stamp <= reference_timeout)


def same_step(odometry_seq: np.ndarray, reference_seq: np.ndarray) -> np.ndarray:
    """Lockstep: True where the reference is the one of the odometry's step."""
    return np.asarray(odometry_seq == reference_seq)


def replaces_one(stamp: float, held_stamp: float | None) -> bool:
    """``replaces`` for one reference (``held_stamp`` None: none held yet)."""
    return held_stamp is None or stamp >= held_stamp


def usable_one(odometry_stamp: float, reference_stamp: float, reference_timeout: float) -> bool:
    """``usable`` for one pair."""
    return odometry_stamp - reference_stamp <= reference_timeout


def held_at(reference_stamp: FloatArray, odometry_stamp: FloatArray) -> np.ndarray:
    """Real time, references known by their stamps only: the index of each odometry's reference.

    What a run rebuilt from its message streams uses (``core.run_record``),
    which has no receive times: the reference a robot held for an odometry is
    the newest (``replaces``) of those stamped at or before it: a real-time
    planner stamps the reference of step k with the step's time and sends it
    half a period early, so those are the ones in before the odometry. Where
    there is none, the earliest (a robot's first odometry waits for its first
    reference). ``reference_stamp`` is in the order received, so
    among equal stamps the later message is the one held, as ``replaces`` says.
    -1 for every odometry when there is no reference. Whether the reference
    is fresh enough is ``usable``'s question, not this one's.
    """
    odometry = np.asarray(odometry_stamp, dtype=float)
    stamps = np.asarray(reference_stamp, dtype=float)
    if stamps.size == 0:
        return np.full(odometry.shape, -1, dtype=np.intp)
    order = np.argsort(stamps, kind="stable")  # stable: equal stamps stay in the order received
    ordered = stamps[order]
    before = np.searchsorted(ordered, odometry, side="right") - 1
    first = np.searchsorted(ordered, ordered[0], side="right") - 1  # the newest of the earliest stamp
    return np.asarray(order[np.where(before >= 0, before, first)])
