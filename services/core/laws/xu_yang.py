"""The Xu–Yang law (``core.control``, eqs. 14-19) in the interface of ``law.TrackingLaw``.

Its memory is the shunting activities (v_s1, ω_s1) of eq. 14. The law's
commands are already in the box (the saturations of eqs. 16 and 19 are part
of the law), so what it commands is what it sends; ``compare`` counts the
commands outside the box all the same, which checks the paper's claim.

``TrackingController`` is the law for a set of robots (``FleetLaw``) stepped on
``ControlInputs`` with the whole ``ControlOutput`` (errors, landing curve):
the plain loop the simulator is checked against.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ....schemas.config import ControllerParams
from ..control import (
    ControlInputs,
    ControlOutput,
    ShuntingActivities,
    control_step,
    control_step_from_errors,
)
from .fleet_law import FleetLaw
from .law import AccelBox, LawInputs, LawOutput, Memory


class XuYang(NamedTuple):
    params: ControllerParams
    name: str = "xu-yang"

    def start(self, n: int) -> Memory:
        return ShuntingActivities.zeros(n)

    def step(self, memory: Memory, inputs: LawInputs, box: AccelBox, dt: float) -> tuple[Memory, LawOutput]:
        reference, state = inputs.reference, inputs.state
        control_inputs = ControlInputs(reference.x, reference.y, reference.theta, reference.v, reference.omega, *state)
        activities, output = control_step_from_errors(
            ShuntingActivities(*memory), control_inputs, inputs.errors, self.params
        )
        a, beta = output.linear_accel, output.angular_accel
        return activities, LawOutput(a, beta, a, beta)


class TrackingController(FleetLaw):
    """The Xu–Yang law's activities for a set of robots, indexed by robot id.

    Robots can be added and removed between steps; ``step`` takes the inputs in
    the order of ``robot_ids`` (or of ``rows``).
    """

    def __init__(self, params: ControllerParams, robot_ids: list[str] | None = None) -> None:
        super().__init__(XuYang(params), AccelBox(params.a_max, params.beta_max), params.dt, robot_ids)
        self.params = params

    def step(self, inputs: ControlInputs, rows: np.ndarray | None = None) -> ControlOutput:
        """One control step (``control_step``) for all robots, or for the subset at positions ``rows``."""
        activities, output = control_step(ShuntingActivities(*self.rows_of(rows)), inputs, self.params)
        self.store(rows, activities)
        return output
