"""The NEES-over-time figure of a batch: per parameter and all parameters at once, with their bounds.

``fig_nees.png``: one panel per estimating instance, log axis; thin lines the
Monte Carlo mean of (e/σ)² of each parameter, its 95 % χ²(R)/R interval
dotted; the full NEES eᵀP⁻¹e (:mod:`.nees`) bold, its χ²(nR)/R interval
dashed (docs/design.md §6). A post-run analysis, with a value at the final
time only, is drawn as markers there.
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .figure_data import NEES_FIGURE, nees_job  # noqa: E402,F401
from .figures import fixed_layout, log_axis, save, series  # noqa: E402
from .metrics import nees_bounds  # noqa: E402

NEES_MARGINS = (0.75, 0.15, 0.5, 0.35, 0.6, 0.65)
"""(left, right, bottom, top, between columns, between rows) [inch] (:func:`~.figures.fixed_layout`)"""


def draw_nees(path: Path, time_s: np.ndarray, runs: int, panels) -> tuple[Path]:
    """Draw ``fig_nees.png`` from :func:`~.figure_data.nees_job`'s arrays: ``panels`` = per instance
    (instance, model, [(parameter, mean (e/σ)² (T,)), ...], None or (n, full NEES (T,), (lo, hi)))."""
    cols = min(2, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(7 * cols, 4 * rows), dpi=110, squeeze=False)
    colours = plt.get_cmap("tab20").colors
    lo1, hi1 = nees_bounds(runs, 1)
    t = time_s
    for ax, (instance, model, per_parameter, full) in zip(axes.flat, panels):
        for colour, (parameter, nees) in zip(colours, per_parameter):
            series(ax, t, nees, ".", color=colour, lw=0.8, label=parameter)
        ax.axhline(lo1, color="grey", ls=":", lw=1.0, label=f"per parameter 95 % [{lo1:.2f}, {hi1:.2f}]")
        ax.axhline(hi1, color="grey", ls=":", lw=1.0)
        if full is not None:
            n, mean, bounds = full
            series(ax, t, mean, "*", color="black", lw=2.0, label=f"full NEES ({n} parameters)")
            ax.axhline(bounds[0], color="black", ls="--", lw=1.0,
                       label=f"full 95 % [{bounds[0]:.2f}, {bounds[1]:.2f}]")
            ax.axhline(bounds[1], color="black", ls="--", lw=1.0)
        log_axis(ax)
        ax.set_title(f"{instance} ({model}): NEES, {runs} runs", fontsize=9, y=1.0)
        ax.set_xlabel("time [s]", fontsize=8)
        ax.set_ylabel("mean NEES, log scale", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, ncol=3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fixed_layout(fig, NEES_MARGINS)
    save(fig, path)
    return (path,)
