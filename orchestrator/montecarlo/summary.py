"""The aggregate of a Monte Carlo batch, computed from its run files only (DESIGN.md §6).

For every estimating instance (filter case) and every parameter it
estimates — an output pair ``est_NAME`` / ``sigma_NAME`` fed by an instance
with a parameter ``NAME``, paired by :func:`ginscal.orchestrator.results.files.estimates`
— the estimation error x̂ − x of each run over the recorded times, with x the
run's drawn (true) value read from the run file. From the final errors of
the R finished runs, :func:`~ginscal.orchestrator.montecarlo.metrics.summarize_errors`
gives the Monte Carlo mean and RMS, the mean filter σ, RMS / prior σ,
σ / prior σ (prior σ: the instance's parameter ``prior_NAME``) and the
average NEES with its two-sided 95 % χ²(R)/R interval. Values are in the
display unit of the true parameter's declaration (deg/h, deg/h/g, ug, ppm
for the sensor errors).

Files written into ``OUTDIR``: ``summary.csv`` (one row per instance and
parameter, every number as the shortest text that reads back exactly),
``summary.md`` (the same, rounded, plus an RMS / prior σ comparison of the
instances), ``fig_<parameter>.png`` for :data:`FIGURE_PARAMETERS` (the
paper's Fig. 1 and 2) and ``fig_all_parameters.png``, each also as
``*_late.png`` over the second half of the run only (on the whole run's
linear axis the final errors, orders of magnitude below the prior, are
invisible). Nothing in them
depends on the order in which the runs finished, the workers or the wall
clock: the same run files give the same summary.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...components.units import DISPLAY_UNITS
from ..cosim.master import RunResult
from ..montecarlo.figures import plot_grid, plot_parameter
from ..montecarlo.metrics import ErrorSummary, rms, summarize_errors
from ..montecarlo.runs import RUNS_DIR, BatchError, RunFile, read_run, scan_runs
from ..results.files import estimates
from ..scenario.resolve import Scenario

SUMMARY_CSV = "summary.csv"
SUMMARY_MD = "summary.md"
GRID_FIGURE = "fig_all_parameters.png"
FIGURE_PARAMETERS = ("gyro_bias_x", "accel_bias_y")
"""Parameters with a figure of their own (the paper's Fig. 1 and 2), when estimated."""


@dataclass(frozen=True)
class Pair:
    """One estimated parameter of one estimating instance."""

    instance: str
    model: str
    parameter: str
    source: str
    unit: str
    """display unit of the true parameter"""
    prior: float
    """prior 1σ [SI] (the instance's ``prior_<parameter>``), NaN when it has none"""
    description: str


@dataclass(frozen=True)
class BatchCurves:
    """Estimation errors and filter σ of every finished run, over the recorded times.

    Attributes
    ----------
    runs : (R,) indices of the finished runs, ascending.
    failed : run index → message, for the runs of the batch that failed.
    time : (T,) recorded times [s], the same for every run.
    pairs : the estimated parameters.
    errors, sigmas : (instance, parameter) → (R, T) x̂ − x and the filter's σ [SI].
    """

    runs: np.ndarray
    failed: dict[int, str]
    time: np.ndarray
    pairs: tuple[Pair, ...]
    errors: dict[tuple[str, str], np.ndarray]
    sigmas: dict[tuple[str, str], np.ndarray]


def _as_result(scenario: Scenario, run: RunFile) -> RunResult:
    """A run file as a RunResult: its signals, and the scenario's parameters with the file's draws."""
    parameters = scenario.resolved_parameters(run.run_index)
    drawn = {}
    for key, value in run.drawn.items():
        instance, _, name = key.partition(".")
        parameters[instance][name] = drawn[instance, name] = value
    s = run.signals
    return RunResult(scenario, "file", run.run_index, s.time, s.values, s.columns, s.units,
                     parameters, drawn, run.status)


def load_curves(out_dir: Path, scenario: Scenario, runs: int) -> BatchCurves:
    """Read runs 0 … ``runs`` − 1 of the batch in ``out_dir`` (BatchError if none finished)."""
    on_disk = scan_runs(Path(out_dir) / RUNS_DIR)
    indices = [k for k in sorted(on_disk.finished) if k < runs]
    failed = {k: json.loads(p.read_text(encoding="utf-8")).get("message", "")
              for k, p in sorted(on_disk.failed.items()) if k < runs}
    if not indices:
        raise BatchError(f"{out_dir}: no finished run among runs 0-{runs - 1}: nothing to summarize")
    pairs, time, errors, sigmas = None, None, {}, {}
    for k in indices:
        result = _as_result(scenario, read_run(on_disk.finished[k]))
        if pairs is None:
            pairs = _pairs(scenario, result)
            time = result.time
        elif not np.array_equal(result.time, time):
            raise BatchError(f"{on_disk.finished[k]}: its recorded times differ from those of run {indices[0]}")
        for p in pairs:
            true = float(result.parameters[p.source][p.parameter])
            errors.setdefault((p.instance, p.parameter), []).append(
                result.column(f"{p.instance}.est_{p.parameter}") - true)
            sigmas.setdefault((p.instance, p.parameter), []).append(
                result.column(f"{p.instance}.sigma_{p.parameter}"))
    return BatchCurves(np.array(indices), failed, time, pairs,
                       {k: np.array(v) for k, v in errors.items()}, {k: np.array(v) for k, v in sigmas.items()})


def _pairs(scenario: Scenario, result: RunResult) -> tuple[Pair, ...]:
    pairs = []
    for row in estimates(result):
        prior = result.parameters[row.instance].get(f"prior_{row.parameter}", math.nan)
        declared = scenario.instances[row.source].interface.by_name[row.parameter]
        pairs.append(Pair(row.instance, row.model, row.parameter, row.source, row.unit, float(prior),
                          declared.description))
    return tuple(pairs)


# --------------------------------------------------------------------------- the table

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

    @property
    def consistent(self) -> bool:
        return self.nees_bounds[0] <= self.nees <= self.nees_bounds[1]


def summary_rows(curves: BatchCurves) -> list[SummaryRow]:
    """The statistics of the final estimation errors (see the module docstring)."""
    rows = []
    for instance in dict.fromkeys(p.instance for p in curves.pairs):
        mine = [p for p in curves.pairs if p.instance == instance]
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
              "nees_lower_95", "nees_upper_95", "nees_consistent")


def write_csv(path: Path, rows: list[SummaryRow]) -> Path:
    """``summary.csv``: :data:`CSV_HEADER`, numbers as ``repr`` (exact)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(CSV_HEADER)
        for r in rows:
            p = r.pair
            writer.writerow([p.instance, p.model, p.parameter, p.source, p.unit, r.runs, repr(r.final_time),
                             *(repr(v) for v in (r.mean_error, r.rms_error, r.mean_sigma, r.prior_sigma,
                                                 r.rms_over_prior, r.sigma_over_prior, r.nees,
                                                 *r.nees_bounds)),
                             "yes" if r.consistent else "no"])
    return path


def _g(value: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}g}"


def markdown(scenario: Scenario, curves: BatchCurves, rows: list[SummaryRow]) -> str:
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
                  "| NEES | NEES in 95 % |", "|---|---|---:|---:|---:|---:|---:|---:|---:|:---:|"]
        lines += [f"| {r.pair.parameter} | {r.pair.unit} | {_g(r.mean_error)} | {_g(r.rms_error)} "
                  f"| {_g(r.mean_sigma)} | {_g(r.prior_sigma)} | {_g(r.rms_over_prior)} "
                  f"| {_g(r.sigma_over_prior)} | {_g(r.nees)} | {'yes' if r.consistent else 'no'} |"
                  for r in mine]
    if curves.failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- run {k}: {message}" for k, message in curves.failed.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figures

def mc_curves(curves: BatchCurves, pairs) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """instance → (Monte Carlo RMS of the error (T,), mean filter σ (T,)) [SI], for ``pairs``."""
    return {p.instance: (rms(curves.errors[p.instance, p.parameter]),
                         curves.sigmas[p.instance, p.parameter].mean(axis=0)) for p in pairs}


def _late(curves: BatchCurves) -> BatchCurves:
    """The second half of the recorded times (where the cases differ on a linear axis)."""
    keep = curves.time >= curves.time[0] + 0.5 * (curves.time[-1] - curves.time[0])
    return BatchCurves(curves.runs, curves.failed, curves.time[keep], curves.pairs,
                       {k: v[:, keep] for k, v in curves.errors.items()},
                       {k: v[:, keep] for k, v in curves.sigmas.items()})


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


def record_curves(recorder, curves: BatchCurves) -> None:
    """Send every run to a Rerun :class:`~ginscal.orchestrator.viz.mc.McRecorder`, then finish it."""
    for i, k in enumerate(curves.runs):
        errors, sigmas = {}, {}
        for (instance, parameter), e in curves.errors.items():
            errors.setdefault(instance, {})[parameter] = e[i]
            sigmas.setdefault(instance, {})[parameter] = curves.sigmas[instance, parameter][i]
        recorder.add_run(int(k), curves.time, errors, sigmas)
    recorder.finish()


def write_summary(out_dir: Path, scenario: Scenario, runs: int, figures: bool = True
                  ) -> tuple[BatchCurves, list[SummaryRow], list[Path]]:
    """Read the run files of ``out_dir``, write ``summary.csv``, ``summary.md`` and the figures."""
    out_dir = Path(out_dir)
    curves = load_curves(out_dir, scenario, runs)
    rows = summary_rows(curves)
    paths = [write_csv(out_dir / SUMMARY_CSV, rows)]
    (out_dir / SUMMARY_MD).write_text(markdown(scenario, curves, rows), encoding="utf-8")
    paths.append(out_dir / SUMMARY_MD)
    if figures:
        paths += write_figures(out_dir, curves)
    return curves, rows, paths
