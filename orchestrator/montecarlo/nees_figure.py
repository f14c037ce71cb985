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

from .curves import BatchCurves  # noqa: E402
from .figures import fixed_layout, log_axis, save, series  # noqa: E402
from .metrics import nees_bounds, scalar_nees  # noqa: E402
from .nees import FullNees  # noqa: E402

NEES_FIGURE = "fig_nees.png"
NEES_MARGINS = (0.75, 0.15, 0.5, 0.35, 0.6, 0.65)
"""(left, right, bottom, top, between columns, between rows) [inch] (:func:`~.figures.fixed_layout`)"""


def plot_nees(path: Path, curves: BatchCurves, full: list[FullNees]) -> Path:
    """Write ``fig_nees.png`` (module docstring); returns ``path``."""
    instances = curves.by_instance()
    by_instance = {f.instance: f for f in full}
    runs = len(curves.runs)
    cols = min(2, len(instances))
    rows = math.ceil(len(instances) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(7 * cols, 4 * rows), dpi=110, squeeze=False)
    colours = plt.get_cmap("tab20").colors
    lo1, hi1 = nees_bounds(runs, 1)
    t = curves.time
    for ax, (instance, mine) in zip(axes.flat, instances.items()):
        with np.errstate(divide="ignore", invalid="ignore"):
            for colour, p in zip(colours, mine):
                series(ax, t, scalar_nees(curves.errors[instance, p.parameter], curves.sigmas[instance, p.parameter]),
                       ".", color=colour, lw=0.8, label=p.parameter)
        ax.axhline(lo1, color="grey", ls=":", lw=1.0, label=f"per parameter 95 % [{lo1:.2f}, {hi1:.2f}]")
        ax.axhline(hi1, color="grey", ls=":", lw=1.0)
        f = by_instance.get(instance)
        if f is not None:
            series(ax, t, f.mean, "*", color="black", lw=2.0, label=f"full NEES ({len(f.parameters)} parameters)")
            ax.axhline(f.bounds[0], color="black", ls="--", lw=1.0,
                       label=f"full 95 % [{f.bounds[0]:.2f}, {f.bounds[1]:.2f}]")
            ax.axhline(f.bounds[1], color="black", ls="--", lw=1.0)
        log_axis(ax)
        ax.set_title(f"{instance} ({mine[0].model}): NEES, {runs} runs", fontsize=9, y=1.0)
        ax.set_xlabel("time [s]", fontsize=8)
        ax.set_ylabel("mean NEES, log scale", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, ncol=3)
    for ax in list(axes.flat)[len(instances):]:
        ax.axis("off")
    fixed_layout(fig, NEES_MARGINS)
    save(fig, path)
    return path
