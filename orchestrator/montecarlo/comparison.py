"""The comparison of several batches, and the results of a sweep, read from their ``summary.csv`` files.

:func:`comparison_rows` reads the ``summary.csv`` of each batch that has
one: per batch, estimator (instance) and parameter the final RMS / prior σ,
mean σ / prior σ, CRB / prior σ (when the summary has a CRB column, else
empty) and the NEES with its 95 % verdict. :func:`write_comparison` writes
them as ``comparison.csv`` (numbers exact) and ``comparison.md``, with one
figure of RMS / prior σ per estimator; :func:`write_sweep` the same for
the points of a sweep as ``sweep.csv``/``sweep.md`` with the swept values as
columns, and figures of RMS / prior σ (solid) and CRB / prior σ (dashed)
per parameter against the first swept value (:func:`sweep_axis`), on log
axes when the values span a decade or more.
"""
from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ...components.units import si_value
from ..scenario.quantities import QuantityError, parse_number_with_unit
from .summary import SUMMARY_CSV

COMPARISON_CSV, COMPARISON_MD = "comparison.csv", "comparison.md"
SWEEP_CSV, SWEEP_MD = "sweep.csv", "sweep.md"
RATIOS = ("rms_over_prior", "sigma_over_prior", "crb_over_prior", "nees")
"""The columns compared (CRB / prior σ is empty when a summary has none)."""
CRB_COLUMN = re.compile(r"crb\w*over_prior")


@dataclass(frozen=True)
class ComparisonRow:
    """One batch, estimator and parameter: its ratios at the final time (nan when absent)."""

    label: str
    values: dict[str, Any]
    instance: str
    model: str
    parameter: str
    runs: int
    rms_over_prior: float
    sigma_over_prior: float
    crb_over_prior: float
    nees: float
    nees_consistent: str


def csv_number(text: str | None) -> float:
    """A number cell of a summary CSV; NaN when empty or not a number."""
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def read_summary(label: str, path: Path, values: dict[str, Any] | None = None) -> list[ComparisonRow]:
    """The rows of one batch's ``summary.csv`` (its CRB column: the first named ``crb…over_prior``)."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        crb = next((name for name in reader.fieldnames or () if CRB_COLUMN.fullmatch(name)), None)
        return [ComparisonRow(label, dict(values or {}), r["instance"], r["model"], r["parameter"],
                              int(r["runs"]), csv_number(r["rms_over_prior"]), csv_number(r["sigma_over_prior"]),
                              csv_number(r.get(crb) if crb else None), csv_number(r["nees"]),
                              r.get("nees_consistent", ""))
                for r in reader]


def comparison_rows(batches: Sequence[tuple[str, Path, dict[str, Any]]]) -> list[ComparisonRow]:
    """Rows of every (label, folder, swept values) whose folder has a ``summary.csv``, in order."""
    rows: list[ComparisonRow] = []
    for label, folder, values in batches:
        if (Path(folder) / SUMMARY_CSV).is_file():
            rows += read_summary(label, Path(folder) / SUMMARY_CSV, values)
    return rows


def _text(value: Any) -> str:
    return value if isinstance(value, str) else " ".join(str(value).split())


def _g(value: float) -> str:
    return "" if not math.isfinite(value) else f"{value:.3g}"


def write_csv(path: Path, rows: list[ComparisonRow], paths: Sequence[str] = ()) -> Path:
    """``label, <swept paths>, instance, model, parameter, runs, ratios…, nees_consistent`` (numbers exact)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["label", *paths, "instance", "model", "parameter", "runs", *RATIOS, "nees_consistent"])
        for r in rows:
            writer.writerow([r.label, *(_text(r.values.get(p, "")) for p in paths), r.instance, r.model,
                             r.parameter, r.runs,
                             *("" if not math.isfinite(getattr(r, k)) else repr(getattr(r, k)) for k in RATIOS),
                             r.nees_consistent])
    return path


def markdown(title: str, rows: list[ComparisonRow], failed: dict[str, str], paths: Sequence[str] = ()) -> str:
    """One table per estimator: a row per batch and parameter (RMS/prior, σ/prior, CRB/prior, NEES)."""
    labels = list(dict.fromkeys(r.label for r in rows))
    lines = [f"# {title}", "", f"{len(labels)} batches with a summary, {len(failed)} failed. Ratios at the "
             "final time: RMS error / prior σ (1 = nothing learnt), the estimator's mean σ / prior σ, the "
             "Cramér–Rao bound / prior σ (when the summary has it), NEES (1 when consistent; ✗ marks one outside its "
             "95 % interval).", ""]
    if paths:
        lines += ["| batch | " + " | ".join(paths) + " |", "|---|" + "---|" * len(paths)]
        first = {r.label: r for r in reversed(rows)}
        lines += [f"| {label} | " + " | ".join(_text(first[label].values.get(p, "")) for p in paths) + " |"
                  for label in labels]
        lines.append("")
    for instance in dict.fromkeys(r.instance for r in rows):
        mine = [r for r in rows if r.instance == instance]
        parameters = list(dict.fromkeys(r.parameter for r in mine))
        by = {(r.label, r.parameter): r for r in mine}
        lines += [f"## {instance} ({mine[0].model}): RMS / prior σ", "",
                  "| parameter | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
        for name in parameters:
            cells = []
            for label in labels:
                r = by.get((label, name))
                cells.append("" if r is None else _g(r.rms_over_prior)
                             + (f" (CRB {_g(r.crb_over_prior)})" if math.isfinite(r.crb_over_prior) else "")
                             + ("" if r.nees_consistent in ("yes", "") else " ✗"))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += ["", "| batch | parameter | RMS/prior | σ/prior | CRB/prior | NEES | NEES in 95 % |",
                  "|---|---|---:|---:|---:|---:|:---:|"]
        lines += [f"| {r.label} | {r.parameter} | {_g(r.rms_over_prior)} | {_g(r.sigma_over_prior)} "
                  f"| {_g(r.crb_over_prior)} | {_g(r.nees)} | {r.nees_consistent} |" for r in mine]
        lines.append("")
    if failed:
        lines += ["## Failed", ""] + [f"- {label}: {why}" for label, why in failed.items()] + [""]
    return "\n".join(lines)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FULL_NEES = "all"
"""The parameter of a summary's full-NEES row: a NEES, no RMS — not a bar or a line of the figures."""


def comparison_figure(path: Path, rows: list[ComparisonRow]) -> Path:
    """RMS / prior σ per parameter, one bar per batch, one panel per estimator (log axis)."""
    plt = _plt()
    rows = [r for r in rows if r.parameter != FULL_NEES]
    instances = list(dict.fromkeys(r.instance for r in rows))
    labels = list(dict.fromkeys(r.label for r in rows))
    fig, axes = plt.subplots(len(instances), 1, figsize=(10, 2.8 * len(instances)), dpi=110, squeeze=False)
    width = 0.8 / len(labels)
    for ax, instance in zip(axes[:, 0], instances):
        mine = [r for r in rows if r.instance == instance]
        parameters = list(dict.fromkeys(r.parameter for r in mine))
        by = {(r.label, r.parameter): r.rms_over_prior for r in mine}
        for j, label in enumerate(labels):
            heights = [by.get((label, p), math.nan) for p in parameters]
            ax.bar(np.arange(len(parameters)) + (j - (len(labels) - 1) / 2) * width, heights, width, label=label)
        ax.set_xticks(np.arange(len(parameters)), parameters, rotation=30, ha="right", fontsize=7)
        ax.set_yscale("log")
        ax.axhline(1.0, color="k", lw=0.6)
        ax.set_ylabel("RMS / prior σ", fontsize=8)
        ax.set_title(instance, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend(fontsize=7, ncol=min(len(labels), 4))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def sweep_axis(values: Sequence[Any]) -> tuple[np.ndarray, str, bool]:
    """The swept values as numbers for a plot axis: (x, unit label, log axis?).

    ``"<number> <unit>"`` strings are the numbers in that unit when all share
    it, else in SI; lists or mappings (an injection schedule) are their point
    index. The axis is the magnitude on a log scale when every value has one
    sign and the magnitudes span a factor of 10 or more.
    """
    try:
        parsed = [parse_number_with_unit(v) if isinstance(v, str) else (float(v), None) for v in values]
        if any(isinstance(v, bool) or not isinstance(v, (int, float, str)) for v in values):
            raise QuantityError("not a number")
    except (QuantityError, TypeError, ValueError):
        return np.arange(len(values), dtype=float), "point", False
    units = {unit for _, unit in parsed}
    if len(units) == 1:
        x, unit = np.array([float(n) for n, _ in parsed]), next(iter(units)) or ""
    else:
        x = np.array([float(n) if u is None else si_value(n, u) for n, u in parsed])
        unit = "SI"
    magnitude = np.abs(x)
    log = bool(len(x) > 1 and (np.all(x > 0) or np.all(x < 0)) and magnitude.max() >= 10 * magnitude.min())
    return x, unit, log


def sweep_figures(folder: Path, rows: list[ComparisonRow], paths: Sequence[str]) -> list[Path]:
    """``sweep_<instance>.png``: RMS/prior (solid) and CRB/prior (dashed) per parameter vs the first swept path.

    With several swept paths, one figure per combination of the others
    (``sweep_<instance>_<j>.png``), its values in the title.
    """
    plt = _plt()
    rows = [r for r in rows if r.parameter != FULL_NEES]
    first, others = paths[0], list(paths[1:])
    written = []
    for instance in dict.fromkeys(r.instance for r in rows):
        mine = [r for r in rows if r.instance == instance]
        groups = list(dict.fromkeys(tuple(_text(r.values.get(p)) for p in others) for r in mine))
        for j, group in enumerate(groups):
            chosen = [r for r in mine if tuple(_text(r.values.get(p)) for p in others) == group]
            labels = list(dict.fromkeys(r.label for r in chosen))
            given = [next(r.values.get(first) for r in chosen if r.label == label) for label in labels]
            x, unit, log = sweep_axis(given)
            order = np.argsort(x, kind="stable")
            fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
            for k, name in enumerate(dict.fromkeys(r.parameter for r in chosen)):
                by = {r.label: r for r in chosen if r.parameter == name}
                rms = np.array([by[label].rms_over_prior if label in by else math.nan for label in labels])
                crb = np.array([by[label].crb_over_prior if label in by else math.nan for label in labels])
                colour = plt.cm.tab20(k % 20)
                xs = np.abs(x) if log else x
                ax.plot(xs[order], rms[order], "o-", color=colour, lw=1.2, ms=3, label=name)
                if np.isfinite(crb).any():
                    ax.plot(xs[order], crb[order], "--", color=colour, lw=0.9)
            if log:
                ax.set_xscale("log")
            ax.set_yscale("log")
            ax.axhline(1.0, color="k", lw=0.6)
            what = f"|{first}|" if log and np.all(x < 0) else first
            ax.set_xlabel(f"{what} [{unit}]" if unit else what, fontsize=8)
            ax.set_ylabel("final RMS / prior σ (solid), CRB / prior σ (dashed)", fontsize=8)
            fixed = ", ".join(f"{p} = {v}" for p, v in zip(others, group))
            ax.set_title(f"{instance} ({chosen[0].model})" + (f" — {fixed}" if fixed else ""), fontsize=9)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=6, ncol=2)
            fig.tight_layout()
            name = f"sweep_{instance}.png" if len(groups) == 1 else f"sweep_{instance}_{j}.png"
            fig.savefig(folder / name)
            plt.close(fig)
            written.append(folder / name)
    return written


def write_comparison(folder: Path, rows: list[ComparisonRow], failed: dict[str, str],
                     figures: bool = True) -> list[Path]:
    """``comparison.csv``, ``comparison.md`` and ``comparison.png`` (when some batch has a summary)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [write_csv(folder / COMPARISON_CSV, rows)]
    (folder / COMPARISON_MD).write_text(markdown("Comparison of batches", rows, failed), encoding="utf-8")
    paths.append(folder / COMPARISON_MD)
    if figures and rows:
        paths.append(comparison_figure(folder / "comparison.png", rows))
    return paths


def write_sweep(folder: Path, title: str, rows: list[ComparisonRow], failed: dict[str, str],
                swept: Sequence[str], figures: bool = True) -> list[Path]:
    """``sweep.csv``, ``sweep.md`` and the sweep figures of one sweep's points."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [write_csv(folder / SWEEP_CSV, rows, swept)]
    (folder / SWEEP_MD).write_text(markdown(f"Sweep: {title}", rows, failed, swept), encoding="utf-8")
    paths.append(folder / SWEEP_MD)
    if figures and rows:
        paths += sweep_figures(folder, rows, swept)
    return paths
