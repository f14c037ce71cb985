"""Monte Carlo figures (matplotlib, PNG).

:func:`write_figures` writes ``fig_<parameter>.png`` for the featured
parameters (:func:`featured_parameters`: for the paper's east injection its
Fig. 1 and 2) and ``fig_all_parameters.png``, each also as ``*_late.png`` over
the second half of the run only; the axes are logarithmic (the errors span
decades). A post-run analysis (the batch estimator), whose values exist at the
final time only, is drawn as markers there.

The paper's Fig. 1 and Fig. 2 plot the estimation error of the north gyro
bias and of the east accelerometer bias against time for the three filter
cases; :func:`plot_parameter` draws one such panel (Monte Carlo RMS of the
estimation error, solid, each case's mean filter σ, dashed, and the
Cramér–Rao bound of the test, dotted, when it is given; each case with its
own colour and marker, so that coinciding curves stay visible) and
:func:`plot_grid` all parameters. Nothing here knows the physics: curves,
labels and display units are passed in, and the featured parameters are the
models' declarations (:attr:`ginscal.components.variables.Model.featured`).
"""
from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import LogFormatterSciNotation, LogLocator  # noqa: E402
import numpy as np  # noqa: E402

from ..scenario import Scenario  # noqa: E402
from .curves import BatchCurves  # noqa: E402
from .drawing import draw  # noqa: E402
from .figure_data import (GRID_FIGURE, featured_parameters, figure_jobs, figure_order,  # noqa: E402,F401
                          mc_curves, parameter_title)

CASE_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")
CASE_MARKERS = ("o", "s", "^", "D", "v")
MARKS = 12
"""Markers per curve, staggered between cases so that curves lying on each other stay distinguishable."""
TITLE_WIDTH = {"panel": 60, "figure": 80}
"""Characters per title line (wrapped, never clipped)."""


PNG_COMPRESSION = 1
"""zlib level of the PNG files (1: the fastest; the files are ≈ 8 % larger than at the default 6)"""
PANEL_MARGINS = (0.75, 0.15, 0.5, 0.5, 0.0, 0.0)
"""margins of a one-panel figure (:func:`fixed_layout`) [inch]"""
GRID_MARGINS = (0.75, 0.15, 0.5, 1.05, 0.6, 0.65)
"""margins of the grid figure, room for its two-line title at the top (:func:`fixed_layout`) [inch]"""


def fixed_layout(fig, margins) -> None:
    """Place the figure's grid of axes with fixed margins [inch]: (left, right, bottom, top, column gap, row gap).

    What ``tight_layout`` would find, without its measuring every tick label (a draw of the figure each).
    """
    left, right, bottom, top, wgap, hgap = margins
    width, height = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    w = (width - left - right - (cols - 1) * wgap) / cols
    h = (height - bottom - top - (rows - 1) * hgap) / rows
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height,
                        wspace=wgap / w, hspace=hgap / h)


def save(fig: plt.Figure, path: Path, close: bool = True) -> Path:
    """Write ``fig`` as PNG (fast zlib level: the drawing's flat colours compress well anyway), close it
    unless told not to; returns ``path``."""
    fig.savefig(path, pil_kwargs={"compress_level": PNG_COMPRESSION})
    if close:
        plt.close(fig)
    return path


SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


class DecadeFormatter(LogFormatterSciNotation):
    """Log-axis labels as matplotlib's, but a decade as plain text with superscript digits (10⁻³):
    no mathtext to parse and lay out at every draw."""

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        exponent = round(math.log10(x)) if label and x > 0 and self._base == 10 else None
        return label if exponent is None or not math.isclose(x, 10.0 ** exponent) else \
            f"10{str(exponent).translate(SUPERSCRIPT)}"


def log_axis(ax) -> None:
    """A logarithmic y axis: decades labelled by :class:`DecadeFormatter`, minor ticks at 2 and 5 only
    (every tick is a costly artist)."""
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(DecadeFormatter())
    ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))


def _marks(k: int, n: int, samples: int, half: bool = False) -> tuple[int, int]:
    """``markevery`` of case k of n: every ``samples // MARKS``-th sample, offset by case (and by half a step)."""
    step = max(1, samples // MARKS)
    return min(step * k // max(n, 1) + (step // 2 if half else 0), max(samples - 1, 0)), step


def series(ax, time_s: np.ndarray, y: np.ndarray, marker: str = "o", **style) -> None:
    """``y`` over time as a line (with ``marker`` where ``markevery`` is given), or — a post-run analysis,
    finite at the final time only — as ``marker`` alone."""
    finite = np.isfinite(y)
    if np.count_nonzero(finite) <= 2:
        style = {k: v for k, v in style.items() if k not in ("ls", "lw", "ms", "markevery")}
        ax.plot(time_s[finite], y[finite], ls="none", marker=marker, ms=7, **style)
    else:
        ax.plot(time_s, y, **({"marker": marker, **style} if "markevery" in style else style))


def _curves(ax, time_s: np.ndarray, curves: Mapping[str, tuple[np.ndarray, ...]], factor: float) -> None:
    """The lines of one panel: per case RMS (solid) and mean σ (dashed), the CRB (dotted)."""
    for k, (label, (rms_error, sigma, *_)) in enumerate(curves.items()):
        colour, marker = CASE_COLOURS[k % len(CASE_COLOURS)], CASE_MARKERS[k % len(CASE_MARKERS)]
        series(ax, time_s, rms_error / factor, color=colour, lw=1.4, marker=marker, ms=4,
               markevery=_marks(k, len(curves), len(time_s)), label=f"{label} RMS error")
        series(ax, time_s, sigma / factor, color=colour, lw=1.0, ls="--", marker=marker, ms=4, mfc="none",
               markevery=_marks(k, len(curves), len(time_s), half=True), label=f"{label} mean σ")
    bounds = {label: c[2] for label, c in curves.items() if len(c) > 2}
    shared = len(bounds) == len(curves) and all(np.array_equal(b, next(iter(bounds.values())))
                                                for b in bounds.values())
    for k, (label, crb) in enumerate(list(bounds.items())[:1] if shared else bounds.items()):
        ax.plot(time_s, crb / factor, color="black" if shared else CASE_COLOURS[k % len(CASE_COLOURS)], lw=1.0,
                ls=":", label="Cramér–Rao bound" if shared else f"{label} Cramér–Rao bound")


def _title(ax, title: str) -> None:
    """The panel's title, wrapped, at a fixed height (matplotlib's automatic one measures every tick label)."""
    ax.set_title(textwrap.fill(title, TITLE_WIDTH["panel"]), fontsize=9, y=1.0)


def _draw(ax, time_s: np.ndarray, curves: Mapping[str, tuple[np.ndarray, ...]],
          factor: float, unit: str, title: str) -> None:
    _curves(ax, time_s, curves, factor)
    _title(ax, title)
    ax.set_xlabel("time [s]", fontsize=8)
    ax.set_ylabel(f"[{unit}], log scale", fontsize=8)
    log_axis(ax)  # the errors span decades (docs/design.md §6)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)


def replace_curves(ax, time_s: np.ndarray, curves: Mapping[str, tuple[np.ndarray, ...]], factor: float) -> None:
    """A panel of :func:`parameter_figure` or :func:`grid_figure` with other curves (same cases): its lines
    drawn anew and its limits fitted to them; axes, ticks, labels and legend kept (cheaper than a new figure)."""
    for line in list(ax.lines):
        line.remove()
    _curves(ax, time_s, curves, factor)
    ax.relim()
    ax.autoscale_view()


def plot_parameter(path: Path, time_s: np.ndarray,
                   curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
                   factor: float, unit: str, title: str, runs: int) -> Path:
    """One parameter, all cases: ``curves[label] = (rms (T,), mean_sigma (T,))`` in SI.

    ``factor`` converts display unit to SI (value_SI = factor · value_display).
    """
    save(parameter_figure(time_s, curves, factor, unit, title, runs), path)
    return path


def parameter_figure(time_s: np.ndarray, curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
                     factor: float, unit: str, title: str, runs: int) -> plt.Figure:
    """The figure :func:`plot_parameter` saves."""
    fig, ax = plt.subplots(figsize=(7, 4.4), dpi=120)
    _draw(ax, time_s, curves, factor, unit, parameter_title(title, runs))
    ax.legend(fontsize=7, ncol=2)
    fixed_layout(fig, PANEL_MARGINS)
    return fig


def plot_grid(path: Path, time_s: np.ndarray, names: Sequence[str],
              curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
              factors: Sequence[float], units: Sequence[str], runs: int) -> Path:
    """All parameters: ``curves[name][label] = (rms, mean_sigma)``, one panel each."""
    save(grid_figure(time_s, names, curves, factors, units, runs), path)
    return path


def grid_figure(time_s: np.ndarray, names: Sequence[str],
                curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
                factors: Sequence[float], units: Sequence[str], runs: int) -> plt.Figure:
    """The figure :func:`plot_grid` saves; its first ``len(names)`` axes are the parameters' panels."""
    cols = 3
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(13, 3.0 * rows), dpi=110, squeeze=False)
    for ax, name, factor, unit in zip(axes.flat, names, factors, units):
        _draw(ax, time_s, curves[name], factor, unit, name)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower right", fontsize=8, ncol=2)
    fig.suptitle(textwrap.fill(f"Estimation error (solid: Monte Carlo RMS, dashed: mean filter σ, dotted: CRB), "
                               f"{runs} runs", TITLE_WIDTH["figure"]))
    fixed_layout(fig, GRID_MARGINS)
    return fig


def parameter_files(path: Path, late_path: Path, time_s: np.ndarray, curves, late_time_s: np.ndarray, late,
                    factor: float, unit: str, title: str, runs: int) -> tuple[Path, Path]:
    """``fig_<parameter>.png`` of ``curves`` over ``time_s`` and, on the same figure with the curves replaced
    (:func:`replace_curves`), its second half ``late`` over ``late_time_s`` (see :func:`parameter_figure`)."""
    fig = parameter_figure(time_s, curves, factor, unit, title, runs)
    save(fig, path, close=False)
    replace_curves(fig.axes[0], late_time_s, late, factor)
    _title(fig.axes[0], parameter_title(f"{title}, second half", runs))
    return path, save(fig, late_path)


def grid_files(path: Path, late_path: Path, time_s: np.ndarray, names: Sequence[str], curves, late_time_s: np.ndarray,
               late, factors: Sequence[float], units: Sequence[str], runs: int) -> tuple[Path, Path]:
    """``fig_all_parameters.png`` and, with the curves replaced, its second half (see :func:`grid_figure`)."""
    fig = grid_figure(time_s, names, curves, factors, units, runs)
    save(fig, path, close=False)
    for ax, n, factor in zip(fig.axes, names, factors):
        replace_curves(ax, late_time_s, late[n], factor)
    return path, save(fig, late_path)


def write_figures(out_dir: Path, curves: BatchCurves, scenario: Scenario, crb=None) -> list[Path]:
    """The PNG figures (see the module docstring), each also as ``*_late.png`` (second half only), drawn here.

    ``crb`` : (instance, parameter) → Cramér–Rao bound σ at ``curves.time``, drawn dotted; None: none.
    Each ``*_late.png`` is its figure with the curves of the second half (:func:`replace_curves`). The same
    jobs drawn elsewhere give the same files (:mod:`.drawing`).
    """
    paths: dict[str, Path] = {}
    for job in figure_jobs(out_dir, curves, scenario, crb):
        paths.update(draw(job))
    return [paths[k] for k in figure_order(featured_parameters(scenario, curves.pairs))]
