"""The baselines' gains: the winners of the gain search (``tuning.tune``), to 4 significant digits.

Found by ``zentrack compare --tune`` with its defaults: 128 candidates per
baseline, 128 training robots from seed 1 (half on lines and circles, half on
tight circles, |e_x|, |e_y| ≤ 5 m, |e_θ| ≤ π), a_max = 0.3 m/s², β_max = 1.2 rad/s²,
dt = 0.02 s, 60 s runs, converged = inside 5 cm / 0.05 rad for the last 5 s.
Every winner converged all 128 training robots; the median settle times were
13.3 s (Kanayama), 12.3 s (pure pursuit) and 10.9 s (backstepping).
docs/comparison.md lists the runners-up.
"""

from __future__ import annotations

from .backstepping import BacksteppingGains
from .kanayama import KanayamaGains
from .pure_pursuit import PurePursuitGains

KANAYAMA = KanayamaGains(k_x=0.5657, k_y=0.3276, k_theta=0.8129)
BACKSTEPPING = BacksteppingGains(k_1=4.572, k_2=1.764, k_3=2.767, k_4=0.6362)
PURE_PURSUIT = PurePursuitGains(
    lookahead_time=2.102,
    min_lookahead=1.946,
    max_lookahead=1.946,
    k_lag=0.5913,
    rotate_min_angle=0.6826,
    scale_velocities=False,
)
