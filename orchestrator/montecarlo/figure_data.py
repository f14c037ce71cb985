"""What the Monte Carlo figures show, as plain arrays: the curves of each figure and the files they go to.

:func:`figure_jobs` turns a batch's curves (:mod:`.curves`) into one
:class:`~.drawing.FigureJob` per figure file pair (``fig_<parameter>.png``
with its ``*_late.png``, ``fig_all_parameters.png`` with its late one) and
:func:`nees_job` into that of ``fig_nees.png``: the Monte Carlo RMS, mean
filter σ and Cramér–Rao bound per estimator, (T,) each, the labels and the
display units — what the drawing functions of :mod:`.figures` and
:mod:`.nees_figure` need, small enough to send to another process. No
matplotlib here: the summary's process needs none when the figures are
drawn elsewhere (:mod:`.drawing`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...components import MODELS
from ...components.units import DISPLAY_UNITS
from ..scenario import Scenario
from .curves import BatchCurves
from .drawing import FigureJob
from .metrics import rms, scalar_nees
from .nees import FullNees

GRID_FIGURE = "fig_all_parameters.png"
NEES_FIGURE = "fig_nees.png"


def featured_parameters(scenario: Scenario, pairs) -> list[str]:
    """The estimated parameters that get a figure of their own, in first-declared order.

    Those that the feeding instances' models feature for the parameters that
    are non-zero in ``scenario`` (:attr:`~ginscal.components.variables.Model.featured`,
    e.g. an east injection features the north gyro and east accelerometer
    biases), among the parameters of ``pairs``.
    """
    estimated = {p.parameter for p in pairs}
    featured: list[str] = []
    for source in dict.fromkeys(p.source for p in pairs):
        spec = scenario.instances[source]
        model = MODELS.get(spec.interface.identifier)
        for trigger, names in (model.featured if model is not None else {}).items():
            if spec.parameters.get(trigger, spec.interface.by_name[trigger].start) != 0.0:
                featured += [n for n in names if n in estimated and n not in featured]
    return featured


def mc_curves(curves: BatchCurves, pairs, crb=None) -> dict[str, tuple[np.ndarray, ...]]:
    """instance → (Monte Carlo RMS of the error (T,), mean filter σ (T,)[, CRB σ (T,)]) [SI], for ``pairs``.

    ``crb`` : (instance, parameter) → CRB σ at ``curves.time`` (:func:`~.bound.crb_curves`), or None.
    """
    crb = crb or {}
    return {p.instance: (rms(curves.errors[p.instance, p.parameter]),
                         curves.sigmas[p.instance, p.parameter].mean(axis=0),
                         *((crb[p.instance, p.parameter],) if (p.instance, p.parameter) in crb else ()))
            for p in pairs}


def late_curves(curves: BatchCurves) -> BatchCurves:
    """The second half of the recorded times (where the cases differ on a linear axis); without the
    correlations, which no figure draws."""
    keep = curves.time >= curves.time[0] + 0.5 * (curves.time[-1] - curves.time[0])
    return BatchCurves(curves.runs, curves.failed, curves.time[keep], curves.pairs,
                       {k: v[:, keep] for k, v in curves.errors.items()},
                       {k: v[:, keep] for k, v in curves.sigmas.items()})


def parameter_title(title: str, runs: int) -> str:
    """The title of a one-parameter figure."""
    return f"{title} — {runs} Monte Carlo runs"


def figure_jobs(out_dir: Path, curves: BatchCurves, scenario: Scenario, crb=None) -> list[FigureJob]:
    """The figures of :func:`~.figures.write_figures`: one job per featured parameter, then the grid's.

    ``crb`` : (instance, parameter) → Cramér–Rao bound σ at ``curves.time``, drawn dotted; None: none.
    Each job writes its figure and the same figure over the second half (``*_late.png``).
    """
    parameters = list(dict.fromkeys(p.parameter for p in curves.pairs))
    featured = featured_parameters(scenario, curves.pairs)
    of = {name: [p for p in curves.pairs if p.parameter == name] for name in parameters}
    runs, out_dir, crb = len(curves.runs), Path(out_dir), crb or {}
    late = late_curves(curves)
    late_crb = {k: v[np.isin(curves.time, late.time)] for k, v in crb.items()}
    jobs = []
    for name in featured:
        first = of[name][0]
        factor, title = DISPLAY_UNITS[first.unit].factor, f"{first.description} ({name}): estimation error"
        jobs.append(FigureJob("figures", "parameter_files", (name, f"{name}_late"), (
            out_dir / f"fig_{name}.png", out_dir / f"fig_{name}_late.png", curves.time,
            mc_curves(curves, of[name], crb), late.time, mc_curves(late, of[name], late_crb), factor, first.unit,
            title, runs)))
    jobs.append(FigureJob("figures", "grid_files", ("grid", "grid_late"), (
        out_dir / GRID_FIGURE, out_dir / GRID_FIGURE.replace(".png", "_late.png"), curves.time, parameters,
        {n: mc_curves(curves, of[n], crb) for n in parameters}, late.time,
        {n: mc_curves(late, of[n], late_crb) for n in parameters},
        [DISPLAY_UNITS[of[n][0].unit].factor for n in parameters], [of[n][0].unit for n in parameters], runs)))
    return jobs


def figure_order(featured: list[str]) -> list[str]:
    """The keys of :func:`figure_jobs`'s files in the order :func:`~.figures.write_figures` lists them."""
    return [*featured, "grid", *(f"{n}_late" for n in featured), "grid_late"]


def nees_job(path: Path, curves: BatchCurves, full: list[FullNees]) -> FigureJob:
    """The job of ``fig_nees.png`` (:func:`~.nees_figure.draw_nees`): per estimating instance its title,
    the per-parameter NEES (T,) each, and its full NEES (T,) with its bounds when it has one."""
    by_instance = {f.instance: f for f in full}
    panels = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for instance, mine in curves.by_instance().items():
            f = by_instance.get(instance)
            panels.append((instance, mine[0].model,
                           [(p.parameter, scalar_nees(curves.errors[instance, p.parameter],
                                                      curves.sigmas[instance, p.parameter])) for p in mine],
                           None if f is None else (len(f.parameters), f.mean, f.bounds)))
    return FigureJob("nees_figure", "draw_nees", ("nees",), (Path(path), curves.time, len(curves.runs), panels))
