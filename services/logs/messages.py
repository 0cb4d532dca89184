"""The zentrack messages of a recording's own channels: what the recorder derives and what it rejects.

Their JSON Schemas are made from these Structs (``layout.struct_schema``);
the Foxglove messages it derives are in ``foxglove``.
"""

from __future__ import annotations

import msgspec


class TrackingErrors(msgspec.Struct, frozen=True, gc=False):
    """The error posture (eq. 2) of one control step, derived by the recorder for plotting."""

    robot_id: str
    seq: int
    stamp: float
    e_x: float
    e_y: float
    e_theta: float
    position_error: float


class TrackingErrorsBatch(msgspec.Struct, frozen=True, gc=False):
    """The error postures (eq. 2) of the robots whose odometry came batched, at one control step."""

    items: list[TrackingErrors]


class RejectedPayload(msgspec.Struct, frozen=True, kw_only=True):
    """A payload received on a fleet key that did not validate; never written to a typed channel."""

    key: str
    reason: str
    detail: str
    size: int
    truncated: bool
    payload: bytes
