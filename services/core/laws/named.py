"""The law a ``[controller]`` names (``law = "xu-yang" | "kanayama" | "pure-pursuit" | "backstepping"``).

The baselines run with the gains ``zentrack compare`` uses (``gains``: the
winners of its gain search) and the box and period of the ``[controller]``;
the Xu–Yang law with all of its parameters, behind its state predictor when
``[controller.predictor]`` is enabled (``predictor``).
"""

from __future__ import annotations

from ....schemas.config import ControllerParams
from . import gains
from .backstepping import backstepping_law
from .kanayama import kanayama_law
from .law import AccelBox, TrackingLaw
from .predictor import Predicted, PredictorSettings
from .pure_pursuit import pure_pursuit_law
from .xu_yang import XuYang


def tracking_law(params: ControllerParams) -> TrackingLaw:
    """The law ``params.law``."""
    if params.law == "kanayama":
        return kanayama_law(gains.KANAYAMA)
    if params.law == "pure-pursuit":
        return pure_pursuit_law(gains.PURE_PURSUIT)
    if params.law == "backstepping":
        return backstepping_law(gains.BACKSTEPPING)
    if params.predictor.enabled:  # off by default: the paper's law, bit for bit
        return Predicted(XuYang(params), PredictorSettings.of(params.predictor, params.dt))
    return XuYang(params)


def box_of(params: ControllerParams) -> AccelBox:
    """The box of eq. 6 the law runs in: (a_max, β_max) of ``params``."""
    return AccelBox(params.a_max, params.beta_max)
