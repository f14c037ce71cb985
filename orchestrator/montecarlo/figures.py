"""Monte Carlo figures (matplotlib, PNG).

:func:`write_figures` writes ``fig_<parameter>.png`` for
:data:`FIGURE_PARAMETERS` (the paper's Fig. 1 and 2) and
``fig_all_parameters.png``, each also as ``*_late.png`` over the second half
of the run only; the axes are logarithmic (the errors span decades). A
post-run analysis (the batch estimator), whose values exist at the final
time only, is drawn as markers there.

The paper's Fig. 1 and Fig. 2 plot the estimation error of the north gyro
bias and of the east accelerometer bias against time for the three filter
cases; :func:`plot_parameter` draws one such panel (Monte Carlo RMS of the
estimation error, solid, and each case's mean filter σ, dashed) and
:func:`plot_grid` all parameters. Nothing here knows the physics: curves,
labels and display units are passed in.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ...components.units import DISPLAY_UNITS  # noqa: E402
from .curves import BatchCurves  # noqa: E402
from .metrics import rms  # noqa: E402

GRID_FIGURE = "fig_all_parameters.png"
FIGURE_PARAMETERS = ("gyro_bias_x", "accel_bias_y")
"""Parameters with a figure of their own (the paper's Fig. 1 and 2), when estimated."""

CASE_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def series(ax, time_s: np.ndarray, y: np.ndarray, marker: str = "o", **style) -> None:
    """``y`` over time as a line, or — a post-run analysis, finite at the final time only — as markers."""
    finite = np.isfinite(y)
    if np.count_nonzero(finite) <= 2:
        style = {k: v for k, v in style.items() if k not in ("ls", "lw")}
        ax.plot(time_s[finite], y[finite], ls="none", marker=marker, ms=6, **style)
    else:
        ax.plot(time_s, y, **style)


def _draw(ax, time_s: np.ndarray, curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
          factor: float, unit: str, title: str) -> None:
    for colour, (label, (rms_error, sigma)) in zip(CASE_COLOURS, curves.items()):
        series(ax, time_s, rms_error / factor, "o", color=colour, lw=1.4, label=f"{label} RMS error")
        series(ax, time_s, sigma / factor, "x", color=colour, lw=1.0, ls="--", label=f"{label} mean σ")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("time [s]", fontsize=8)
    ax.set_ylabel(f"[{unit}], log scale", fontsize=8)
    ax.set_yscale("log")  # the errors span decades (docs/design.md §6)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)


def plot_parameter(path: Path, time_s: np.ndarray,
                   curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
                   factor: float, unit: str, title: str, runs: int) -> Path:
    """One parameter, all cases: ``curves[label] = (rms (T,), mean_sigma (T,))`` in SI.

    ``factor`` converts display unit to SI (value_SI = factor · value_display).
    """
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    _draw(ax, time_s, curves, factor, unit, f"{title} — {runs} Monte Carlo runs")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_grid(path: Path, time_s: np.ndarray, names: Sequence[str],
              curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
              factors: Sequence[float], units: Sequence[str], runs: int) -> Path:
    """All parameters: ``curves[name][label] = (rms, mean_sigma)``, one panel each."""
    cols = 3
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(13, 3.0 * rows), dpi=110, squeeze=False)
    for ax, name, factor, unit in zip(axes.flat, names, factors, units):
        _draw(ax, time_s, curves[name], factor, unit, name)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower right", fontsize=8, ncol=2)
    fig.suptitle(f"Estimation error (solid: Monte Carlo RMS, dashed: mean filter σ), {runs} runs")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path)
    plt.close(fig)
    return path


def mc_curves(curves: BatchCurves, pairs) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """instance → (Monte Carlo RMS of the error (T,), mean filter σ (T,)) [SI], for ``pairs``."""
    return {p.instance: (rms(curves.errors[p.instance, p.parameter]),
                         curves.sigmas[p.instance, p.parameter].mean(axis=0)) for p in pairs}


def _late(curves: BatchCurves) -> BatchCurves:
    """The second half of the recorded times (where the cases differ on a linear axis)."""
    keep = curves.time >= curves.time[0] + 0.5 * (curves.time[-1] - curves.time[0])
    return BatchCurves(curves.runs, curves.failed, curves.time[keep], curves.pairs,
                       {k: v[:, keep] for k, v in curves.errors.items()},
                       {k: v[:, keep] for k, v in curves.sigmas.items()},
                       {k: v[:, keep] for k, v in curves.correlations.items()})


def write_figures(out_dir: Path, curves: BatchCurves) -> list[Path]:
    """The PNG figures (see the module docstring), each also as ``*_late.png`` (second half only)."""
    parameters = list(dict.fromkeys(p.parameter for p in curves.pairs))
    of = {name: [p for p in curves.pairs if p.parameter == name] for name in parameters}
    runs, paths = len(curves.runs), []
    for part, suffix, what in ((curves, "", ""), (_late(curves), "_late", ", second half")):
        for name in (n for n in FIGURE_PARAMETERS if n in of):
            first = of[name][0]
            paths.append(plot_parameter(Path(out_dir) / f"fig_{name}{suffix}.png", part.time,
                                        mc_curves(part, of[name]), DISPLAY_UNITS[first.unit].factor, first.unit,
                                        f"{first.description} ({name}): estimation error{what}", runs))
        paths.append(plot_grid(Path(out_dir) / GRID_FIGURE.replace(".png", f"{suffix}.png"), part.time, parameters,
                               {n: mc_curves(part, of[n]) for n in parameters},
                               [DISPLAY_UNITS[of[n][0].unit].factor for n in parameters],
                               [of[n][0].unit for n in parameters], runs))
    return paths
