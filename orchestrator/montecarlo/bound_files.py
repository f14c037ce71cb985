"""The files of ``ginscal observability``: the bound's table, ``observability.{json,csv,md}`` and figures.

For each :class:`~.bound.SourceBound` of a scenario (docs/design.md §4b):

- per estimated parameter, in the display unit of the source's declaration:
  prior σ, Bayesian CRB σ at the end (J + P_θ⁻¹, the bound every ginscal
  estimator is compared with), CRB / prior, the test duration after which
  σ(t) ≤ 10 % and ≤ 1 % of the prior; the same without the prior (J⁻¹);
- the correlation matrix of the bound, its largest |ρ| pairs;
- the weakest directions: unit eigenvectors of D J D (D = diag prior σ, so
  the coordinates are θ_i / σ_prior,i) with the smallest eigenvalues λ, the
  σ along each being 1/√(λ + 1) prior units; the condition number of D J D.

Files: ``observability.json`` (everything, SI values next to display ones,
σ(t) at about :data:`OVER_TIME_SAMPLES` samples), ``observability.csv`` (the table, exact numbers),
``observability.md`` (the printed text), ``observability_crb.png`` (σ(t) /
prior on log axes, one curve per parameter) and
``observability_correlation.png`` (the correlation matrix as a heat map);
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


def table(scenario: Scenario, b: SourceBound) -> str:
    """The text printed (and written to ``observability.md``) for one source."""
    r, bound = b.bound.report, b.bound.report.bound
    qp, qv = (display_unit(scenario, b.source, n) for n in ("position_quantum", "velocity_quantum"))
    lines = [f"Cramér–Rao bound of {scenario.name}: instance {b.source} ({b.model}) as estimated by "
             f"{', '.join(b.estimators)}; {r.times[-1]:g} s at {scenario.step:g} s ({len(r.times)} samples, "
             f"{b.bound.substeps} RK4 sub-step{'s' if b.bound.substeps > 1 else ''}), sensitivities at θ = 0, "
             f"quantization noise q_position = {b.bound.position_quantum / DISPLAY_UNITS[qp].factor:.4g} {qp}, "
             f"q_velocity = {b.bound.velocity_quantum / DISPLAY_UNITS[qv].factor:.4g} {qv} (R = q²/12).",
             "CRB σ = √diag (J + P⁻¹)⁻¹ with the estimators' prior P; 'no prior' = √diag J⁻¹; "
             "t(f) = test duration [s] after which σ ≤ f · prior.", "",
             "| parameter | unit | prior | CRB σ | CRB/prior | t(10 %) | t(1 %) "
             "| no prior: σ/prior | t(10 %) | t(1 %) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows(scenario, b):
        lines.append(f"| {row['parameter']} | {row['unit']} | {_g(row['prior'])} | {_g(row['crb_sigma'])} "
                     f"| {row['crb_over_prior']:.3g} | {_t(row['t_10pct_s'])} | {_t(row['t_1pct_s'])} "
                     f"| {row['unbiased_over_prior']:.3g} | {_t(row['unbiased_t_10pct_s'])} "
                     f"| {_t(row['unbiased_t_1pct_s'])} |")
    lines += ["", "Largest correlations of the bound:"]
    lines += [f"  {rho:+.4f}  {a} – {c}" for a, c, rho in correlation_pairs(r.names, bound.correlation)]
    lines += ["", f"Weakest directions (eigenvectors of D J D, D = diag prior σ; coordinates θ_i/prior_i), "
                  f"condition number {bound.condition:.3g}:"]
    for k in range(min(WEAKEST, len(r.names))):
        lam = bound.eigenvalues[k]
        lines.append(f"  λ = {lam:.3g} (σ along it {1.0 / math.sqrt(lam + 1.0):.2g} prior): "
                     f"{direction(r.names, bound.eigenvectors[:, k])}")
    if b.bound.ignored_noise:
        lines += ["", "Not in the bound (it counts the output quantization only, so it is optimistic here): "
                  + ", ".join(f"{n} = {v:.3g} SI" for n, v in b.bound.ignored_noise.items()) + "."]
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
            "substeps": b.bound.substeps, "ignored_noise_si": b.bound.ignored_noise,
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
    text = "\n\n".join(f"# Cramér–Rao bound: {scenario.name}, {b.source}\n\n{table(scenario, b)}\n\n"
                       f"## Correlation matrix\n\n{correlation_markdown(b)}" for b in bounds) + "\n"
    paths.append(write_atomically(out_dir / MD_NAME, lambda p: p.write_text(text, encoding="utf-8")))
    if figures:
        for k, b in enumerate(bounds):
            what = f"{scenario.name}, {b.source} ({', '.join(b.estimators)})"
            paths.append(plot_bound(out_dir / f"observability_crb{_suffix(bounds, k)}.png", b,
                                    f"Cramér–Rao bound (with the prior) over the test: {what}"))
            paths.append(plot_correlation(out_dir / f"observability_correlation{_suffix(bounds, k)}.png", b,
                                          f"Correlations of the bound at {b.bound.report.times[-1]:g} s: {what}"))
    return paths
