"""The aggregate of a Monte Carlo batch, computed from its run files only (docs/design.md §6).

From the final errors of the R finished runs (:mod:`.curves`),
:func:`~ginscal.orchestrator.montecarlo.metrics.summarize_errors`
gives the Monte Carlo mean and RMS, the mean filter σ, RMS / prior σ,
σ / prior σ (prior σ: the instance's parameter ``prior_NAME``) and the
average NEES with its two-sided 95 % χ²(R)/R interval, and per estimator the
full NEES of all its parameters at once (:mod:`.nees`); :mod:`.bound` adds
the Cramér–Rao bound σ of the test, CRB / prior σ and the efficiency RMS / CRB
(docs/design.md §4b). Values are in the display unit of the true parameter's declaration.

Files written into ``OUTDIR``: ``summary.csv`` (one row per instance and
parameter, every number as the shortest text that reads back exactly),
``summary.md`` (the same, rounded, plus an RMS / prior σ comparison of the
instances) and the figures (:mod:`.figures`, drawn in processes of their own
beside the statistics: :mod:`.drawing`). Nothing in them depends on the
order in which the runs finished, the workers or the wall clock: the same
run files give the same summary.
"""
from __future__ import annotations

import csv
import math
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..scenario import Scenario
from ...components.units import DISPLAY_UNITS
from .bound import crb_curves, with_crb
from .curves import BatchCurves, HeldRuns, Pair, load_curves
from .drawing import start_drawing
from .figure_data import NEES_FIGURE, featured_parameters, figure_jobs, figure_order, nees_job
from .metrics import ErrorSummary, summarize_errors
from .nees import FullNees, full_nees
from .nees import csv_rows as nees_csv_rows
from .nees import markdown_lines as nees_markdown_lines

SUMMARY_CSV = "summary.csv"
SUMMARY_MD = "summary.md"


@dataclass(frozen=True)
class SummaryRow:
    """One instance and parameter; every value in ``pair.unit`` except the ratios and NEES."""

    pair: Pair
    runs: int
    final_time: float
    mean_error: float
    rms_error: float
    mean_sigma: float
    prior_sigma: float
    rms_over_prior: float
    sigma_over_prior: float
    nees: float
    nees_bounds: tuple[float, float]
    crb_sigma: float = math.nan
    """Bayesian Cramér–Rao bound σ at the final time (:mod:`.bound`), in ``pair.unit``"""
    crb_over_prior: float = math.nan
    rms_over_crb: float = math.nan

    @property
    def consistent(self) -> bool:
        return self.nees_bounds[0] <= self.nees <= self.nees_bounds[1]


def summary_rows(curves: BatchCurves) -> list[SummaryRow]:
    """The statistics of the final estimation errors (see the module docstring)."""
    rows = []
    for instance, mine in curves.by_instance().items():
        factor = np.array([DISPLAY_UNITS[p.unit].factor for p in mine])
        errors = np.column_stack([curves.errors[instance, p.parameter][:, -1] for p in mine]) / factor
        sigmas = np.column_stack([curves.sigmas[instance, p.parameter][:, -1] for p in mine]) / factor
        prior = np.array([p.prior for p in mine]) / factor
        s: ErrorSummary = summarize_errors(errors, sigmas, prior)
        rows += [SummaryRow(p, s.runs, float(curves.time[-1]), float(s.mean_error[i]), float(s.rms_error[i]),
                            float(s.mean_sigma[i]), float(prior[i]), float(s.rms_over_prior[i]),
                            float(s.sigma_over_prior[i]), float(s.nees[i]), s.nees_bounds)
                 for i, p in enumerate(mine)]
    return rows


CSV_HEADER = ("instance", "model", "parameter", "source", "unit", "runs", "final_time_s", "mean_error",
              "rms_error", "mean_sigma", "prior_sigma", "rms_over_prior", "sigma_over_prior", "nees",
              "nees_lower_95", "nees_upper_95", "nees_consistent", "crb_sigma", "crb_over_prior", "rms_over_crb",
              "parameters_inside", "chance_of_as_few_inside")


def write_csv(path: Path, rows: list[SummaryRow], full: list[FullNees] = ()) -> Path:
    """``summary.csv``: :data:`CSV_HEADER`, numbers as ``repr`` (exact); then one row per estimator of ``full``
    (parameter ``all``: the full NEES, :mod:`.nees`)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(CSV_HEADER)
        for r in rows:
            p = r.pair
            writer.writerow([p.instance, p.model, p.parameter, p.source, p.unit, r.runs, repr(r.final_time),
                             *(repr(v) for v in (r.mean_error, r.rms_error, r.mean_sigma, r.prior_sigma,
                                                 r.rms_over_prior, r.sigma_over_prior, r.nees,
                                                 *r.nees_bounds)),
                             "yes" if r.consistent else "no",
                             *(repr(v) for v in (r.crb_sigma, r.crb_over_prior, r.rms_over_crb)), "", ""])
        writer.writerows(nees_csv_rows(list(full), rows[0].final_time if rows else math.nan, CSV_HEADER))
    return path


def _g(value: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}g}"


def markdown(scenario: Scenario, curves: BatchCurves, rows: list[SummaryRow], full: list[FullNees] = ()) -> str:
    """The text of ``summary.md``."""
    r0 = rows[0]
    lo, hi = r0.nees_bounds
    lines = [f"# Monte Carlo summary: {scenario.name}", "",
             f"{len(curves.runs)} finished runs, {len(curves.failed)} failed; final time "
             f"t = {r0.final_time:g} s. Estimation error = estimate − true value, in the display unit "
             f"of the parameter. NEES = mean over runs of (error/σ)²; 95 % interval for "
             f"{r0.runs} runs: [{lo:.3f}, {hi:.3f}].", ""]
    instances = list(dict.fromkeys(r.pair.instance for r in rows))
    by = {(r.pair.instance, r.pair.parameter): r for r in rows}
    parameters = list(dict.fromkeys(r.pair.parameter for r in rows))
    lines += ["## RMS error / prior σ at the final time (1 = nothing learnt)", "",
              "| parameter | unit | prior σ | " + " | ".join(instances) + " |",
              "|---|---|---:|" + "---:|" * len(instances)]
    for name in parameters:
        first = next(r for r in rows if r.pair.parameter == name)
        cells = [_g(by[i, name].rms_over_prior) if (i, name) in by else "" for i in instances]
        lines.append(f"| {name} | {first.pair.unit} | {_g(first.prior_sigma)} | " + " | ".join(cells) + " |")
    for instance in instances:
        mine = [r for r in rows if r.pair.instance == instance]
        lines += ["", f"## {instance} ({mine[0].pair.model})", "",
                  "| parameter | unit | mean error | RMS error | mean σ | prior σ | RMS/prior | σ/prior "
                  "| NEES | NEES in 95 % | CRB σ | CRB/prior | RMS/CRB |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|:---:|---:|---:|---:|"]
        lines += [f"| {r.pair.parameter} | {r.pair.unit} | {_g(r.mean_error)} | {_g(r.rms_error)} "
                  f"| {_g(r.mean_sigma)} | {_g(r.prior_sigma)} | {_g(r.rms_over_prior)} "
                  f"| {_g(r.sigma_over_prior)} | {_g(r.nees)} | {'yes' if r.consistent else 'no'} "
                  f"| {_g(r.crb_sigma)} | {_g(r.crb_over_prior)} | {_g(r.rms_over_crb)} |"
                  for r in mine]
    lines += nees_markdown_lines(list(full))
    if curves.failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- run {k}: {message}" for k, message in curves.failed.items()]
    return "\n".join(lines) + "\n"


def write_summary(out_dir: Path, scenario: Scenario, runs: int, figures: bool = True, *,
                  held: HeldRuns | None = None, nees_rows: dict | None = None,
                  crb: tuple[np.ndarray, dict] | None = None,
                  pool: ProcessPoolExecutor | None = None) -> tuple[BatchCurves, list[SummaryRow], list[Path]]:
    """Read the run files of ``out_dir``, write ``summary.csv``, ``summary.md`` and the figures.

    The figures are drawn in ``pool`` (:func:`~.drawing.figure_pool`) while the statistics are computed
    here, or, with no pool, here while the full NEES (linear algebra that releases the GIL) is computed
    in a second thread; ``summary.csv`` and ``summary.md`` are written even if a figure fails. ``held``:
    the runs of this session as kept when their files were written (:func:`~.curves.load_curves`);
    ``nees_rows``: their full NEES per run computed then (:func:`~.nees.full_nees`).
    ``crb``: (recorded times (T,), :func:`~.bound.crb_curves` at them) computed ahead, used when the
    times are those of the runs. The same run files give the same files whichever is given.
    """
    out_dir = Path(out_dir)
    curves = load_curves(out_dir, scenario, runs, held)
    with ThreadPoolExecutor(1) as threads:
        pending = threads.submit(full_nees, curves, nees_rows)
        crb = crb[1] if crb is not None and np.array_equal(crb[0], curves.time) else crb_curves(scenario, curves.time)
        rows = with_crb(summary_rows(curves), crb)
        jobs = figure_jobs(out_dir, curves, scenario, crb) if figures else []
        if pool is not None:
            jobs.reverse()  # the grid's, the largest, first: the featured ones meanwhile on the other process
        drawing = [start_drawing(pool, job) for job in jobs]
        full = pending.result()
    if figures:
        drawing.append(start_drawing(pool, nees_job(out_dir / NEES_FIGURE, curves, full)))
    paths = [write_csv(out_dir / SUMMARY_CSV, rows, full)]
    (out_dir / SUMMARY_MD).write_text(markdown(scenario, curves, rows, full), encoding="utf-8")
    paths.append(out_dir / SUMMARY_MD)
    if figures:
        drawn: dict[str, Path] = {}
        for future in drawing:
            drawn.update(future.result())
        paths += [drawn[k] for k in (*figure_order(featured_parameters(scenario, curves.pairs)), "nees")]
    return curves, rows, paths
