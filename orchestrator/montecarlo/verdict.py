"""The lines ``ginscal mc`` prints after a batch: can each estimator's σ be read? (docs/design.md §6).

Read back from ``summary.csv`` (nothing else), one line per estimating
instance: its efficiency RMS/CRB over the parameters, how many
per-parameter NEES are inside their 95 % interval (with the chance of as
few for an exactly consistent estimator), the full NEES and its interval,
and the verdict. The full NEES decides when it exists — it tests every
direction of P at once; the count alone decides otherwise (all inside).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from .comparison import csv_number


def _range(values: list[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    return "n/a" if not finite else f"{min(finite):.3g}–{max(finite):.3g}"


def verdict_lines(summary_csv: Path) -> list[str]:
    """One line per estimator of a ``summary.csv`` (see the module docstring)."""
    with open(summary_csv, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    lines = []
    for instance in dict.fromkeys(r["instance"] for r in rows):
        mine = [r for r in rows if r["instance"] == instance and r["parameter"] != "all"]
        full = next((r for r in rows if r["instance"] == instance and r["parameter"] == "all"), None)
        if not mine:
            continue
        inside = sum(r["nees_consistent"] == "yes" for r in mine)
        lo, hi = csv_number(mine[0]["nees_lower_95"]), csv_number(mine[0]["nees_upper_95"])
        efficiency = _range([csv_number(r["rms_over_crb"]) for r in mine])
        text = (f"{instance} ({mine[0]['model']}): RMS/CRB {efficiency}; "
                f"per-parameter NEES {_range([csv_number(r['nees']) for r in mine])}, {inside} of {len(mine)} "
                f"inside [{lo:.3g}, {hi:.3g}]")
        chance = csv_number(full.get("chance_of_as_few_inside")) if full else math.nan
        if math.isfinite(chance) and inside < len(mine):
            text += (f" (a consistent estimator has as few in {100 * chance:.2g} % of batches)" if chance >= 1e-3
                     else " (a consistent estimator almost never has as few)")
        if full is not None:
            nees, flo, fhi = (csv_number(full[k]) for k in ("nees", "nees_lower_95", "nees_upper_95"))
            text += f"; full NEES {nees:.3g} (95 % interval [{flo:.3g}, {fhi:.3g}])"
            usable = full["nees_consistent"] == "yes"
        else:
            usable = inside == len(mine)
        lines.append(text + (": its σ is a valid uncertainty" if usable
                             else ": its σ is NOT a valid uncertainty of its errors"))
    return lines
