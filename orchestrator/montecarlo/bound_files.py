"""The files of ``ginscal observability``: the bound's table, ``observability.{json,csv,md}`` and figures.

For each :class:`~.bound.SourceBound` of a scenario (docs/design.md §4b, §4c):

- per estimated parameter, in the display unit of the source's declaration:
  prior σ, the posterior CRB σ at the end with every noise of the GINS (the
  bound every ginscal estimator is compared with), CRB / prior, the test
  duration after which σ(t) ≤ 10 % and ≤ 1 % of the prior; the same without
  the prior (J⁻¹ of the information the data add);
- with :attr:`~ginscal.components.estimation.calibration_bound.CalibrationBound.budget`,
  the error budget: the bound with the quantization and each noise source
  alone, with all, and per parameter the source that limits it;
- the correlation matrix of the bound, its largest |ρ| pairs;
- the weakest directions: unit eigenvectors of D J D (D = diag prior σ, so
  the coordinates are θ_i / σ_prior,i) with the smallest eigenvalues λ, the
  σ along each being 1/√(λ + 1) prior units; the condition number of D J D.

Files: ``observability.json`` (everything, SI values next to display ones,
σ(t) at about :data:`OVER_TIME_SAMPLES` samples), ``observability.csv`` (the table, exact numbers),
``observability.md`` (the printed text), ``observability_budget.csv`` (the
error budget, SI), ``observability_crb.png`` (σ(t) / prior on log axes, one
curve per parameter), ``observability_budget.png`` (σ / prior per source and
parameter) and ``observability_correlation.png`` (the correlation matrix as
a heat map);
with several sources or prior sets, the second and later get the name of
their first estimator as suffix. Non-finite numbers (a bound not yet
resolved, a fraction never reached) are ``null`` in JSON and empty in CSV.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ...components.units import DISPLAY_UNITS
from ..results.atomic import write_atomically, write_json_atomically
from ..scenario import Scenario
from .bound import SourceBound

FRACTIONS = (0.1, 0.01)
"""Fractions of the prior σ whose first time is reported."""
CORRELATION_PAIRS = 5
"""Largest |ρ| pairs printed."""
WEAKEST = 3
"""Weakest directions printed."""
DIRECTION_TERM = 0.1
"""A direction is written with its components of magnitude ≥ this (at least one, at most four)."""

OVER_TIME_SAMPLES = 1000
"""At most about this many samples of σ(t) in ``observability.json`` (:func:`over_time_samples`)."""

JSON_NAME, CSV_NAME, MD_NAME = "observability.json", "observability.csv", "observability.md"
BUDGET_CSV_NAME = "observability_budget.csv"
CSV_HEADER = ("source", "estimators", "parameter", "unit", "prior", "crb_sigma", "crb_over_prior",
              "t_10pct_s", "t_1pct_s", "unbiased_sigma", "unbiased_over_prior", "unbiased_t_10pct_s",
              "unbiased_t_1pct_s")


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def display_unit(scenario: Scenario, source: str, parameter: str) -> str:
    """The display unit of the source's declaration of ``parameter`` (its SI unit without one)."""
    declared = scenario.instances[source].interface.by_name[parameter]
    return declared.display_unit or declared.unit


def rows(scenario: Scenario, b: SourceBound) -> list[dict]:
    """One dict per estimated parameter (report order): the table's numbers, display units and SI."""
    r, out = b.bound.report, []
    bayes, unbiased = r.sigma_t[-1], b.bound.unbiased_sigma_t[-1]
    reached = [r.time_to_fraction(f) for f in FRACTIONS]
    reached_unbiased = [b.bound.unbiased_time_to_fraction(f) for f in FRACTIONS]
    for i, name in enumerate(r.names):
        if name not in b.parameters:
            continue
        unit = display_unit(scenario, b.source, name)
        factor = DISPLAY_UNITS[unit].factor
        row = {"parameter": name, "unit": unit, "prior": r.prior[i] / factor, "crb_sigma": bayes[i] / factor,
               "crb_over_prior": bayes[i] / r.prior[i], "t_10pct_s": reached[0][i], "t_1pct_s": reached[1][i],
               "unbiased_sigma": unbiased[i] / factor, "unbiased_over_prior": unbiased[i] / r.prior[i],
               "unbiased_t_10pct_s": reached_unbiased[0][i], "unbiased_t_1pct_s": reached_unbiased[1][i],
               "prior_si": r.prior[i], "crb_sigma_si": bayes[i], "unbiased_sigma_si": unbiased[i]}
        out.append({k: v if isinstance(v, str) else float(v) for k, v in row.items()})
    return out


def direction(names, vector: np.ndarray) -> str:
    """A unit vector as ``0.84 accel_scale_x + 0.53 mass_unbalance_sy`` (largest component positive)."""
    v = vector * np.sign(vector[np.argmax(np.abs(vector))])
    order = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) >= DIRECTION_TERM][:4] or [int(np.argmax(np.abs(v)))]
    text = " ".join(f"{'-' if v[i] < 0 else '+'} {abs(v[i]):.2f} {names[i]}" for i in order)
    return text.removeprefix("+ ")


def correlation_pairs(names, correlation: np.ndarray, count: int = CORRELATION_PAIRS) -> list[tuple[str, str, float]]:
    """The ``count`` pairs (i < j) with the largest |ρ|, largest first."""
    i, j = np.triu_indices(len(names), 1)
    order = np.argsort(-np.abs(correlation[i, j]), kind="stable")[:count]
    return [(names[i[k]], names[j[k]], float(correlation[i[k], j[k]])) for k in order]


def _t(value: float) -> str:
    return "never" if not math.isfinite(value) else f"{value:.0f}"


def _g(value: float) -> str:
    return "inf" if math.isinf(value) else f"{value:.4g}"


def _quantity(scenario: Scenario, source: str, name: str, value: float) -> str:
    """``value`` [SI] of the source's parameter ``name`` in its display unit, e.g. ``0.001 deg/sqrt(h)``."""
    unit = display_unit(scenario, source, name)
    return f"{value / DISPLAY_UNITS[unit].factor:.4g} {unit}"


def noise_text(scenario: Scenario, b: SourceBound) -> str:
    """The noises of the bound in words: the quanta, then each process noise > 0 (display units)."""
    noise = b.bound.noise
    parts = [f"q_position = {_quantity(scenario, b.source, 'position_quantum', noise.position_quantum)}",
             f"q_velocity = {_quantity(scenario, b.source, 'velocity_quantum', noise.velocity_quantum)} (R = q²/12)"]
    declared = scenario.instances[b.source].interface.by_name
    for kind in ("gyro", "accel"):
        walk, instability, tau = (f"{kind}_random_walk", f"{kind}_bias_instability",
                                  f"{kind}_bias_correlation_time")
        if getattr(noise, walk) > 0.0 and walk in declared:
            parts.append(f"{walk} = {_quantity(scenario, b.source, walk, getattr(noise, walk))}")
        if getattr(noise, instability) > 0.0 and instability in declared:
            parts.append(f"{instability} = {_quantity(scenario, b.source, instability, getattr(noise, instability))}"
                         f" (τ = {_quantity(scenario, b.source, tau, getattr(noise, tau))})")
    return ", ".join(parts)


def budget_rows(scenario: Scenario, b: SourceBound) -> list[dict]:
    """One dict per estimated parameter of the error budget: display-unit σ per source ('' absent), all,
    all/prior, the limiting source, and the SI values."""
    budget = b.bound.budget
    if budget is None:
        return []
    out = []
    for i, name in enumerate(budget.names):
        if name not in b.parameters:
            continue
        unit = display_unit(scenario, b.source, name)
        factor = DISPLAY_UNITS[unit].factor
        row = {"parameter": name, "unit": unit, "prior": float(budget.prior[i] / factor)}
        for k, source in enumerate(budget.sources):
            row[source] = float(budget.sigma[k, i] / factor)
        row.update({"all": float(budget.total[i] / factor), "all_over_prior": float(budget.total[i] / budget.prior[i]),
                    "limiting": budget.limiting[i]})
        out.append(row)
    return out


def budget_text(scenario: Scenario, b: SourceBound) -> list[str]:
    """The error-budget lines of :func:`table` (none without a budget)."""
    budget = b.bound.budget
    if budget is None:
        return ["", "Error budget: the output quantization is the only noise of this test."] \
            if not b.bound.process_noise else []
    present = [k for k, source in enumerate(budget.sources) if np.isfinite(budget.sigma[k]).any()]
    head = ["parameter", "unit", "prior"] + [("quantization" if budget.sources[k] == "quantization"
                                              else f"+ {budget.sources[k]}") for k in present]
    lines = ["", f"Error budget: the bound at {budget.duration:g} s with the output quantization and each "
             "noise source alone ('+ source'), with all, and the source that limits each parameter "
             "(its bound alone closest to the bound with all):", "",
             "| " + " | ".join(head + ["all", "all/prior", "limited by"]) + " |",
             "|---|---|" + "---:|" * (len(present) + 3) + "---|"]
    for row in budget_rows(scenario, b):
        cells = [row["parameter"], row["unit"], _g(row["prior"])]
        cells += [_g(row[budget.sources[k]]) for k in present]
        cells += [_g(row["all"]), f"{row['all_over_prior']:.3g}", row["limiting"]]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def table(scenario: Scenario, b: SourceBound) -> str:
    """The text printed (and written to ``observability.md``) for one source."""
    r, bound = b.bound.report, b.bound.report.bound
    posterior = bool(b.bound.process_noise)
    lines = [f"{'Posterior ' if posterior else ''}Cramér–Rao bound of {scenario.name}: instance {b.source} "
             f"({b.model}) as estimated by {', '.join(b.estimators)}; {r.times[-1]:g} s at {scenario.step:g} s "
             f"({len(r.times)} samples, {b.bound.substeps} RK4 sub-step{'s' if b.bound.substeps > 1 else ''}), "
             f"linearized at θ = 0; noise: {noise_text(scenario, b)}"
             f"{'' if posterior else ', no process noise'}.",
             "CRB σ = √diag of the posterior bound P with the estimators' prior and every noise above "
             "(without process noise P = (J + P⁻¹)⁻¹); 'no prior' = √diag J⁻¹, J = P⁻¹ − P_prior⁻¹ the "
             "information the test adds; t(f) = test duration [s] after which σ ≤ f · prior.", "",
             "| parameter | unit | prior | CRB σ | CRB/prior | t(10 %) | t(1 %) "
             "| no prior: σ/prior | t(10 %) | t(1 %) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows(scenario, b):
        lines.append(f"| {row['parameter']} | {row['unit']} | {_g(row['prior'])} | {_g(row['crb_sigma'])} "
                     f"| {row['crb_over_prior']:.3g} | {_t(row['t_10pct_s'])} | {_t(row['t_1pct_s'])} "
                     f"| {row['unbiased_over_prior']:.3g} | {_t(row['unbiased_t_10pct_s'])} "
                     f"| {_t(row['unbiased_t_1pct_s'])} |")
    lines += budget_text(scenario, b)
    lines += ["", "Largest correlations of the bound:"]
    lines += [f"  {rho:+.4f}  {a} – {c}" for a, c, rho in correlation_pairs(r.names, bound.correlation)]
    lines += ["", f"Weakest directions (eigenvectors of D J D, D = diag prior σ; coordinates θ_i/prior_i), "
                  f"condition number {bound.condition:.3g}:"]
    for k in range(min(WEAKEST, len(r.names))):
        lam = bound.eigenvalues[k]
        lines.append(f"  λ = {lam:.3g} (σ along it {1.0 / math.sqrt(lam + 1.0):.2g} prior): "
                     f"{direction(r.names, bound.eigenvectors[:, k])}")
    return "\n".join(lines)


def correlation_markdown(b: SourceBound) -> str:
    """The correlation matrix of the bound as a markdown table."""
    names, c = b.bound.report.names, b.bound.report.bound.correlation
    lines = ["| | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    lines += [f"| {a} | " + " | ".join(f"{c[i, j]:+.3f}" for j in range(len(names))) + " |"
              for i, a in enumerate(names)]
    return "\n".join(lines)


def over_time_samples(samples: int, most: int = OVER_TIME_SAMPLES) -> np.ndarray:
    """Indices of the σ(t) kept in the JSON: every ⌈samples/most⌉-th sample and the last."""
    every = max(1, math.ceil(samples / most))
    return np.unique(np.append(np.arange(0, samples, every), samples - 1))


def as_json(scenario: Scenario, bounds: list[SourceBound], wall_time: float) -> dict:
    """The content of ``observability.json``."""
    entries = []
    for b in bounds:
        r, bound = b.bound.report, b.bound.report.bound
        keep = over_time_samples(len(r.times))
        entries.append({
            "source": b.source, "model": b.model, "estimators": list(b.estimators),
            "position_quantum_rad": b.bound.position_quantum, "velocity_quantum_m_s": b.bound.velocity_quantum,
            "substeps": b.bound.substeps,
            "noise_si": {name: float(value) for name, value in b.bound.noise._asdict().items()},
            "error_budget": None if b.bound.budget is None else {
                "sources": list(b.bound.budget.sources), "duration_s": b.bound.budget.duration,
                "sigma_si": {source: [_finite(v) for v in b.bound.budget.sigma[k]]
                             for k, source in enumerate(b.bound.budget.sources)},
                "all_sigma_si": b.bound.budget.total.tolist(), "limiting": list(b.bound.budget.limiting)},
            "parameters": [{k: _finite(v) if isinstance(v, float) else v for k, v in row.items()}
                           for row in rows(scenario, b)],
            "names": list(r.names),
            "condition_number": _finite(bound.condition),
            "eigenvalues": bound.eigenvalues.tolist(),
            "eigenvectors": bound.eigenvectors.tolist(),
            "weakest": [{"eigenvalue": float(bound.eigenvalues[k]),
                         "direction": direction(r.names, bound.eigenvectors[:, k])}
                        for k in range(min(WEAKEST, len(r.names)))],
            "correlation": bound.correlation.tolist(),
            "largest_correlations": [{"a": a, "b": c, "rho": rho}
                                     for a, c, rho in correlation_pairs(r.names, bound.correlation)],
            "over_time": {"duration_s": r.times[keep].tolist(),
                          "crb_sigma_si": {n: r.sigma_t[keep, i].tolist() for i, n in enumerate(r.names)}},
        })
    return {"scenario": scenario.name, "file": str(scenario.source),
            "time": {"start_s": scenario.start, "stop_s": scenario.stop, "step_s": scenario.step},
            "wall_time_s": wall_time, "bounds": entries}


def _suffix(bounds: list[SourceBound], k: int) -> str:
    return "" if k == 0 else f"_{bounds[k].estimators[0]}"


def write_csv(path: Path, scenario: Scenario, bounds: list[SourceBound]) -> Path:
    """``observability.csv``: :data:`CSV_HEADER`, one row per source and parameter, numbers as ``repr``."""
    def write(temporary: Path) -> None:
        with open(temporary, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(CSV_HEADER)
            for b in bounds:
                for row in rows(scenario, b):
                    writer.writerow([b.source, " ".join(b.estimators)]
                                    + [row[k] if isinstance(row[k], str) else (repr(row[k]) if math.isfinite(row[k])
                                                                               else "") for k in CSV_HEADER[2:]])
    return write_atomically(path, write)


def plot_bound(path: Path, b: SourceBound, title: str) -> Path:
    """σ(t) / prior of every parameter on log axes, with the 10 % and 1 % lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = b.bound.report
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    t = r.times[1:]
    colours = plt.cm.tab20(np.linspace(0, 1, 20))
    for i, name in enumerate(r.names):
        ax.loglog(t, r.sigma_t[1:, i] / r.prior[i], lw=1.3, color=colours[i % 20], label=name,
                  ls="-" if i < 10 else "--")
    for f in FRACTIONS:
        ax.axhline(f, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("test duration [s]")
    ax.set_ylabel("CRB σ / prior σ")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_budget_csv(path: Path, scenario: Scenario, bounds: list[SourceBound]) -> Path | None:
    """``observability_budget.csv``: source, parameter, unit, prior, σ per noise source, all, limiting
    (display units, numbers as ``repr``, empty for an absent source); None when no bound has a budget."""
    if not any(b.bound.budget is not None for b in bounds):
        return None
    sources = next(b.bound.budget.sources for b in bounds if b.bound.budget is not None)

    def write(temporary: Path) -> None:
        with open(temporary, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(["source", "parameter", "unit", "prior", *sources, "all", "all_over_prior", "limiting"])
            for b in bounds:
                for row in budget_rows(scenario, b):
                    numbers = [row[k] for k in ("prior", *sources, "all", "all_over_prior")]
                    writer.writerow([b.source, row["parameter"], row["unit"],
                                     *(repr(v) if math.isfinite(v) else "" for v in numbers), row["limiting"]])
    return write_atomically(path, write)


def plot_budget(path: Path, b: SourceBound, title: str) -> Path:
    """The error budget as bars: per parameter, σ / prior with the quantization and each source alone, and
    with all (log scale), the limiting source named at the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    budget = b.bound.budget
    present = [k for k in range(len(budget.sources)) if np.isfinite(budget.sigma[k]).any()]
    names = [n for n in budget.names if n in b.parameters]
    index = [budget.names.index(n) for n in names]
    fig, ax = plt.subplots(figsize=(9, 0.55 * len(names) + 1.6), dpi=120)
    bars = len(present) + 1
    width = 0.8 / bars
    colours = plt.cm.tab10(np.arange(bars))
    y = np.arange(len(names))
    for j, k in enumerate(present):
        label = budget.sources[k] if budget.sources[k] == "quantization" else f"quantization + {budget.sources[k]}"
        ax.barh(y - 0.4 + (j + 0.5) * width, budget.sigma[k, index] / budget.prior[index], width,
                color=colours[j], label=label)
    ax.barh(y - 0.4 + (bars - 0.5) * width, budget.total[index] / budget.prior[index], width, color="k",
            label="all")
    ax.set_xscale("log")
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.axvline(1.0, color="0.5", lw=0.8, ls=":")
    for i, n in zip(y, index):
        ax.annotate(budget.limiting[n], (1.0, i), xytext=(4, 0), textcoords="offset points", va="center",
                    fontsize=7, xycoords=("axes fraction", "data"))
    ax.set_xlabel(f"bound σ / prior σ at {budget.duration:g} s (log)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, axis="x", which="both")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_correlation(path: Path, b: SourceBound, title: str) -> Path:
    """The correlation matrix of the bound as a heat map (−1 … 1), values written in the cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names, c = b.bound.report.names, b.bound.report.bound.correlation
    fig, ax = plt.subplots(figsize=(8, 7), dpi=120)
    image = ax.imshow(c, cmap="RdBu_r", vmin=-1.0, vmax=1.0)
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    for i in range(len(names)):
        for j in range(len(names)):
            ax.text(j, i, f"{c[i, j]:.2f}", ha="center", va="center", fontsize=6,
                    color="white" if abs(c[i, j]) > 0.6 else "black")
    fig.colorbar(image, ax=ax, shrink=0.8, label="correlation")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_files(out_dir: Path, scenario: Scenario, bounds: list[SourceBound], wall_time: float,
                figures: bool = True) -> list[Path]:
    """Write every file of the module docstring into ``out_dir`` (created); returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [write_json_atomically(out_dir / JSON_NAME, as_json(scenario, bounds, wall_time)),
             write_csv(out_dir / CSV_NAME, scenario, bounds)]
    budget_csv = write_budget_csv(out_dir / BUDGET_CSV_NAME, scenario, bounds)
    if budget_csv is not None:
        paths.append(budget_csv)
    text = "\n\n".join(f"# Cramér–Rao bound: {scenario.name}, {b.source}\n\n{table(scenario, b)}\n\n"
                       f"## Correlation matrix\n\n{correlation_markdown(b)}" for b in bounds) + "\n"
    paths.append(write_atomically(out_dir / MD_NAME, lambda p: p.write_text(text, encoding="utf-8")))
    if figures:
        for k, b in enumerate(bounds):
            what = f"{scenario.name}, {b.source} ({', '.join(b.estimators)})"
            paths.append(plot_bound(out_dir / f"observability_crb{_suffix(bounds, k)}.png", b,
                                    f"{'Posterior ' if b.bound.process_noise else ''}Cramér–Rao bound (with the prior) over the test: {what}"))
            if b.bound.budget is not None:
                paths.append(plot_budget(out_dir / f"observability_budget{_suffix(bounds, k)}.png", b,
                                         f"Error budget: {what}"))
            paths.append(plot_correlation(out_dir / f"observability_correlation{_suffix(bounds, k)}.png", b,
                                          f"Correlations of the bound at {b.bound.report.times[-1]:g} s: {what}"))
    return paths
