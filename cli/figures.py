"""The paper's Figure 3 as one PNG: path, errors, velocities, accelerations.

Used by ``zentrack simulate --plot`` and by ``zentrack log report``, so a run
looks the same whether it was simulated offline or recorded from a fleet.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen on robots or CI machines

import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def plot_tracking(
    columns: Mapping[str, Array],
    *,
    a_max: float,
    beta_max: float,
    title: str,
    out: Path,
) -> Path:
    """Draw one robot's run in four panels, as in the paper's Figure 3.

    ``columns`` holds 1-D arrays named as in the simulator's trace: t, x, y, v,
    omega, a, beta, e_x, e_y, e_theta, x_ref, y_ref.
    """
    c = {name: np.asarray(value, dtype=np.float64).ravel() for name, value in columns.items()}
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    ax_path, ax_err, ax_vel, ax_acc = axes.ravel()

    ax_path.plot(c["x_ref"], c["y_ref"], ":", color="k", label="reference")
    ax_path.plot(c["x"], c["y"], "-", color="tab:blue", label="robot")
    ax_path.plot(c["x"][:1], c["y"][:1], "o", color="tab:blue", label="start")
    ax_path.set(xlabel="x (m)", ylabel="y (m)", title="A: tracking performance")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.legend(loc="best")

    ax_err.plot(c["t"], c["e_x"], "-", label="$e_x$ (m)")
    ax_err.plot(c["t"], c["e_y"], "--", label="$e_y$ (m)")
    ax_err.plot(c["t"], c["e_theta"], "-.", label=r"$e_\theta$ (rad)")
    ax_err.axhline(0.0, color="grey", lw=0.5)
    ax_err.set(xlabel="t (s)", title="B: tracking errors")
    ax_err.legend(loc="best")

    ax_vel.plot(c["t"], c["v"], "-", label="$v_c$ (m/s)")
    ax_vel.plot(c["t"], c["omega"], "--", label=r"$\omega_c$ (rad/s)")
    ax_vel.set(xlabel="t (s)", title="C: velocities")
    ax_vel.legend(loc="best")

    ax_acc.plot(c["t"], c["a"], "-", label="$a_c$ (m/s²)")
    ax_acc.plot(c["t"], c["beta"], "--", label=r"$\beta_c$ (rad/s²)")
    for bound, style in ((a_max, "tab:blue"), (beta_max, "tab:orange")):
        ax_acc.axhline(bound, color=style, lw=0.8, ls=":")
        ax_acc.axhline(-bound, color=style, lw=0.8, ls=":")
    ax_acc.set(xlabel="t (s)", title="D: accelerations (bounds dotted)")
    ax_acc.legend(loc="best")

    fig.suptitle(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


FLEET_POINTS = 2000
"""Points per line of the fleet figure, at most."""


def _thinned(values: Array) -> Array:
    step = -(-len(values) // FLEET_POINTS)
    if step <= 1:
        return values
    return np.append(values[::step], values[-1:])


def plot_fleet_paths(robots: Sequence[tuple[str, Mapping[str, Array]]], *, title: str, out: Path) -> Path:
    """Every robot's path against its reference, on one set of axes.

    Each line is drawn from at most ``FLEET_POINTS`` of its points (evenly
    spaced, the last kept): on a figure 9 inches wide a thousand robots'
    30,000 steps each would cost matplotlib most of a minute and look the same.
    """
    fig, ax = plt.subplots(figsize=(9, 8), constrained_layout=True)
    for robot_id, c in robots:
        x, y, x_ref, y_ref = (_thinned(np.ravel(c[k])) for k in ("x", "y", "x_ref", "y_ref"))
        (line,) = ax.plot(x, y, "-", lw=1.2, label=robot_id)
        ax.plot(x_ref, y_ref, ":", color=line.get_color(), lw=0.8)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title)
    ax.set_aspect("equal", adjustable="datalim")
    if len(robots) <= 20:
        ax.legend(loc="best", fontsize="small")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
