"""The tables of docs/results.md from a Monte Carlo batch's summary.csv.

    .venv/bin/python bench/results_tables.py OUT/summary.csv [OTHER/summary.csv]

Prints, per parameter and estimator, RMS/prior, mean σ/prior, CRB/prior,
RMS/CRB and NEES with the 95 % χ² intervals, then the full (11-dimensional)
NEES of each estimator; with a second summary (an independent batch, e.g.
another ``random.seed``), its per-parameter and full NEES beside the first.
"""
from __future__ import annotations

import argparse
import csv
import math


def _g(value, digits=3) -> str:
    value = float(value) if value not in (None, "") else math.nan
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}g}"


def read(path: str) -> dict:
    with open(path, newline="", encoding="utf-8") as f:
        return {(r["instance"], r["parameter"]): r for r in csv.DictReader(f)}


def inside_count(rows: dict, estimator: str, parameters: list[str]) -> str:
    """"inside its interval for k of n", with the chance of as few for a consistent estimator if known."""
    inside = sum(rows[estimator, p]["nees_consistent"] == "yes" for p in parameters)
    chance = rows.get((estimator, "all"), {}).get("chance_of_as_few_inside", "")
    note = f" (an exactly consistent estimator has as few with probability {float(chance):.3g})" if chance else ""
    return f"inside its interval for {inside} of {len(parameters)}{note}"


def table(rows: dict, estimators: list[str], parameters: list[str], column: str, title: str) -> str:
    lines = [f"#### {title}", "", "| parameter | " + " | ".join(estimators) + " |",
             "|---|" + "---:|" * len(estimators)]
    for p in parameters:
        lines.append(f"| {p} | " + " | ".join(_g(rows[e, p][column]) for e in estimators) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("summary")
    parser.add_argument("other", nargs="?")
    args = parser.parse_args()
    rows = read(args.summary)
    estimators = list(dict.fromkeys(e for e, _ in rows))
    parameters = list(dict.fromkeys(p for _, p in rows if p != "all"))
    first = rows[estimators[0], parameters[0]]
    print(f"runs: {first['runs']}, final time {first['final_time_s']} s; per-parameter NEES 95 % interval "
          f"[{_g(first['nees_lower_95'], 4)}, {_g(first['nees_upper_95'], 4)}]\n")
    for column, title in (("rms_over_prior", "RMS error / prior σ"), ("sigma_over_prior", "mean σ / prior σ"),
                          ("crb_over_prior", "Cramér–Rao bound / prior σ"),
                          ("rms_over_crb", "RMS error / Cramér–Rao bound (efficiency; 1 = efficient)"),
                          ("nees", "NEES per parameter")):
        print(table(rows, estimators, parameters, column, title))
    full = [(e, rows[e, "all"]) for e in estimators if (e, "all") in rows]
    if full:
        print("#### Full NEES (all 11 parameters at once)\n\n| estimator | full NEES | 95 % interval | inside |")
        print("|---|---:|:---:|:---:|")
        for e, r in full:
            print(f"| {e} | {_g(r['nees'])} | [{_g(r['nees_lower_95'], 4)}, {_g(r['nees_upper_95'], 4)}] "
                  f"| {r['nees_consistent']} |")
        print()
    for e in estimators:
        print(f"- {e}: per-parameter NEES {inside_count(rows, e, parameters)}")
    if args.other:
        other = read(args.other)
        print("\n#### Second, independent batch: NEES per parameter\n")
        print("| parameter | " + " | ".join(estimators) + " |\n|---|" + "---:|" * len(estimators))
        for p in parameters:
            print(f"| {p} | " + " | ".join(_g(other[e, p]["nees"]) for e in estimators) + " |")
        print("| **full** | " + " | ".join(_g(other[e, "all"]["nees"]) if (e, "all") in other else "n/a"
                                        for e in estimators) + " |")
        for e in estimators:
            print(f"- {e}: {inside_count(other, e, parameters)}; full NEES "
                  f"{_g(other[e, 'all']['nees']) if (e, 'all') in other else 'n/a'}")


if __name__ == "__main__":
    main()
