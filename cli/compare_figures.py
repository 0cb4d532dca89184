"""Figures of ``zentrack compare``: the paper's cases side by side, settle time against initial error."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen on robots or CI machines

import matplotlib.pyplot as plt
import numpy as np

from ..services.core.baselines.comparison import SetRun
from ..services.core.baselines.summary import RobustnessRow, converged, settle_or_end
from .tables import plural

COLOURS = {"xu-yang": "tab:blue", "kanayama": "tab:orange", "pure-pursuit": "tab:green", "backstepping": "tab:red"}


LANDING_S = 20.0
"""The paths are drawn over the first 20 s, where the robots land; errors and accelerations over the whole run."""


def plot_paper_case(runs: Sequence[SetRun], *, a_max: float, beta_max: float, title: str, out: Path) -> Path:
    """One column per controller: path, errors, accelerations commanded (before any limiter) and sent."""
    shown = [r for r in runs if r.controller in COLOURS and r.run.recorded is not None]
    fig, axes = plt.subplots(3, len(shown), figsize=(4.2 * len(shown), 10), constrained_layout=True, squeeze=False)
    for column, set_run in enumerate(shown):
        c, t = set_run.run.recorded, set_run.run.t
        assert c is not None
        ax_path, ax_err, ax_acc = axes[:, column]
        landing = t <= LANDING_S
        ax_path.plot(c["x_ref"][landing, 0], c["y_ref"][landing, 0], ":", color="k", label="reference")
        ax_path.plot(c["x"][landing, 0], c["y"][landing, 0], "-", color=COLOURS[set_run.controller], label="robot")
        ax_path.plot(c["x"][:1, 0], c["y"][:1, 0], "o", color=COLOURS[set_run.controller])
        ax_path.set(xlabel="x (m)", ylabel="y (m)", title=f"{set_run.controller}: first {LANDING_S:g} s")
        ax_path.set_aspect("equal", adjustable="datalim")
        ax_path.legend(loc="best", fontsize="small")
        ax_err.plot(t, c["e_x"][:, 0], "-", label="$e_x$ (m)")
        ax_err.plot(t, c["e_y"][:, 0], "--", label="$e_y$ (m)")
        ax_err.plot(t, c["e_theta"][:, 0], "-.", label=r"$e_\theta$ (rad)")
        ax_err.axhline(0.0, color="grey", lw=0.5)
        ax_err.set(xlabel="t (s)", title="errors (eq. 2)", ylim=(-1.6, 1.6))
        ax_err.legend(loc="best", fontsize="small")
        ax_acc.plot(t, c["commanded_a"][:, 0], "-", color="tab:blue", alpha=0.35, label="a commanded")
        ax_acc.plot(t, c["commanded_beta"][:, 0], "-", color="tab:orange", alpha=0.35, label="β commanded")
        ax_acc.plot(t, c["a"][:, 0], "-", color="tab:blue", label="a sent (m/s²)")
        ax_acc.plot(t, c["beta"][:, 0], "-", color="tab:orange", label="β sent (rad/s²)")
        for bound, colour in ((a_max, "tab:blue"), (beta_max, "tab:orange")):
            ax_acc.axhline(bound, color=colour, lw=0.8, ls=":")
            ax_acc.axhline(-bound, color=colour, lw=0.8, ls=":")
        ax_acc.set_yscale("symlog", linthresh=2.0)
        ax_acc.set(xlabel="t (s)", title="accelerations (box dotted, symlog)")
        ax_acc.legend(loc="best", fontsize="x-small")
    fig.suptitle(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_settle_scatter(sets: Sequence[Sequence[SetRun]], *, hold_s: float, out: Path) -> Path:
    """Per random set, settle time against initial position error; a cross for a robot that did not converge."""
    fig, axes = plt.subplots(1, len(sets), figsize=(7 * len(sets), 5.5), constrained_layout=True, squeeze=False)
    for ax, runs in zip(axes[0], sets, strict=True):
        specs = runs[0].scenario.specs
        initial = np.hypot([s.ex0 for s in specs], [s.ey0 for s in specs])
        for set_run in runs:
            if set_run.controller not in COLOURS:
                continue
            results = set_run.run.results
            ok = converged(results, hold_s)
            colour = COLOURS[set_run.controller]
            label = f"{set_run.controller} ({np.count_nonzero(ok)}/{ok.size})"
            settle = settle_or_end(results)  # a robot that never settled: a cross at the run's end
            ax.scatter(initial[ok], settle[ok], s=9, color=colour, alpha=0.6, label=label)
            ax.scatter(initial[~ok], settle[~ok], s=18, color=colour, marker="x")
        ax.set(
            xlabel="initial position error hypot(e_x, e_y) (m)",
            ylabel="settle time (s); × not converged (at the run's end: not settled)",
            title=f"{runs[0].scenario.name}: {plural(len(specs), 'robot')}",
        )
        ax.legend(loc="upper left", fontsize="small")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


FLOOR = 1e-5
"""The robustness figures' log scale starts here (an ideal robot's error can be 0)."""
ROBUSTNESS_STYLES = {"xu-yang-predicted": ("tab:purple", "-"), "xu-yang-A5": ("tab:blue", ":")}
"""The Xu–Yang law's other rows in the robustness figures: behind its predictor, and with A = 5."""


def plot_robustness(rows: Sequence[RobustnessRow], *, out: Path) -> Path:
    """One effect swept: the worst rms position error after settling and the worst heading peak-to-peak
    over the last 10 s against the effect's size, one line per law (the worst over the scenario sets)."""
    field = rows[0]["sweep"]
    laws = list(dict.fromkeys(row["controller"] for row in rows))
    values = sorted({row["value"] for row in rows if row["value"] is not None})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for key, label, ax in (
        ("rms_position_error_m", "rms position error after settling (m)", axes[0]),
        ("heading_peak_to_peak_rad", "heading error peak-to-peak, last 10 s (rad)", axes[1]),
    ):
        for law in laws:
            worst = []
            for value in values:
                cells = [row[key] for row in rows if row["controller"] == law and row["value"] == value]  # type: ignore[literal-required]
                worst.append(np.nan if any(c is None for c in cells) else max(max(cells), FLOOR))
            colour, style = ROBUSTNESS_STYLES.get(law, (COLOURS.get(law, "k"), "-"))
            ax.plot(values, worst, style, marker="o", color=colour, label=law)
        ax.set(xlabel=field, ylabel=label, yscale="log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    fig.suptitle(
        f"compare --sweep {field}: the worst robot of the scenario sets; not settled: no point; "
        f"below {FLOOR:g}: at {FLOOR:g}"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
