"""The calibration-test study with sensor noise (docs/studies.md): every command, timed, tables and figures.

    .venv/bin/python bench/noise_study.py crb      # posterior bounds (`ginscal observability`), ~10 min on 2 cores
    .venv/bin/python bench/noise_study.py mc       # the Monte Carlo checks of the bound (`ginscal mc`), ~30 min
    .venv/bin/python bench/noise_study.py report   # out/noise_study/tables.md and docs/studies/noise_*.png

The sweeps of docs/studies.md (injection magnitude, schedule, duration, latitude) are made with the
posterior Cramér–Rao bound (docs/design.md §4b) at navigation grade, which costs seconds per point; the
Monte Carlo runs check, at the paper's point and at the recommended test, that the batch estimator
(the iterated smoother of §4c) reaches it. A sweep of the noise level itself goes from the paper's
none to tactical grade. Each command's wall time is appended to out/noise_study/walltimes.csv.
"""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "noise_study"
FIGS = ROOT / "docs" / "studies"
GINSCAL = str(ROOT / ".venv" / "bin" / "ginscal")

HOUR = "1 h"
LEVELS: dict[str, dict[str, str]] = {
    # label → the GINS noise (IEEE Std 952-1997 terms; typical values of docs/design.md §4c)
    "none": {},
    "navigation/3": {"gyro_random_walk": "0.0003 deg/sqrt(h)", "accel_random_walk": "3 ug/sqrt(Hz)"},
    "navigation": {"gyro_random_walk": "0.001 deg/sqrt(h)", "accel_random_walk": "10 ug/sqrt(Hz)"},
    "navigation+BI": {"gyro_random_walk": "0.001 deg/sqrt(h)", "accel_random_walk": "10 ug/sqrt(Hz)",
                      "gyro_bias_instability": "0.003 deg/h", "gyro_bias_correlation_time": HOUR,
                      "accel_bias_instability": "10 ug", "accel_bias_correlation_time": HOUR},
    "intermediate+BI": {"gyro_random_walk": "0.01 deg/sqrt(h)", "accel_random_walk": "30 ug/sqrt(Hz)",
                        "gyro_bias_instability": "0.05 deg/h", "gyro_bias_correlation_time": HOUR,
                        "accel_bias_instability": "20 ug", "accel_bias_correlation_time": HOUR},
    "tactical+BI": {"gyro_random_walk": "0.1 deg/sqrt(h)", "accel_random_walk": "100 ug/sqrt(Hz)",
                    "gyro_bias_instability": "1 deg/h", "gyro_bias_correlation_time": HOUR,
                    "accel_bias_instability": "50 ug", "accel_bias_correlation_time": HOUR},
}
"""Noise levels of the noise sweep; ``navigation`` is the level of the other sweeps."""
STUDY_LEVEL = "navigation"
MAGNITUDES_FT_S = (250, 500, 1000, 1500, 2000, 3000, 4500, 6000)
LATITUDES_DEG = (0, 20, 36.4, 50, 70)
SCHEDULES = {
    "east": "[{time: 0 s, v_east: -1500 ft/s}]",
    "north": "[{time: 0 s, v_north: -1500 ft/s}]",
    "east_then_north": "[{time: 0 s, v_east: -1500 ft/s}, {time: 2500 s, v_north: -1500 ft/s}]",
    "east_then_north_750": "[{time: 0 s, v_east: -750 ft/s}, {time: 2500 s, v_north: -750 ft/s}]",
    "east_then_north_3000": "[{time: 0 s, v_east: -3000 ft/s}, {time: 2500 s, v_north: -3000 ft/s}]",
}
PAPER = "scenarios/study/magnitude.yaml"
SCHEDULED = "scenarios/study/schedules.yaml"
MC_POINTS = {
    # label → (scenario, --set values, runs): the Monte Carlo checks of the bound
    "east_navigation": ("scenarios/noise_navigation_grade.yaml", (), 100),
    "east_navigation_bi": ("scenarios/noise_navigation_grade_bi.yaml", (), 100),
    "east_none": ("scenarios/noise_none.yaml", (), 100),
    "east_then_north_navigation": ("scenarios/noise_navigation_grade.yaml",
                                   (f"parameters.injections={SCHEDULES['east_then_north']}",), 50),
    "east_then_north_navigation_bi": ("scenarios/noise_navigation_grade_bi.yaml",
                                      (f"parameters.injections={SCHEDULES['east_then_north']}",), 50),
    "recommended_navigation": ("scenarios/noise_navigation_grade.yaml",
                               (f"parameters.injections={SCHEDULES['east_then_north_3000']}", "time.stop=15000 s"), 50),
}


def noise_sets(level: str) -> list[str]:
    """The ``--set`` values of a noise level."""
    return [f"parameters.{k}={v}" for k, v in LEVELS[level].items()]


def timed(label: str, command: list[str]) -> float:
    """Run ``command``, print and record its wall time [s] in out/noise_study/walltimes.csv."""
    (OUT / "logs").mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    (OUT / "logs" / f"{label.replace('/', '_')}.log").write_text(result.stdout + result.stderr, encoding="utf-8")
    with open(OUT / "walltimes.csv", "a", newline="", encoding="utf-8") as f:
        csv.writer(f).writerow([label, f"{wall:.1f}", result.returncode, " ".join(command[1:])])
    print(f"{label}: {wall:.1f} s (exit {result.returncode})", flush=True)
    return wall


def folder(label: str) -> Path:
    return OUT / "crb" / label.replace("/", "_").replace("+", "_")


def observability(label: str, scenario: str, *sets: str) -> None:
    """``ginscal observability`` of one point into out/noise_study/crb/<label>/ (skipped when it exists)."""
    if (folder(label) / "observability.json").exists():
        return
    command = [GINSCAL, "observability", scenario, "--no-figures", "-o", str(folder(label))]
    for s in sets:
        command += ["--set", s]
    timed(f"crb-{label}", command)


def points() -> dict[str, tuple[str, list[str]]]:
    """Every bound of the study: label → (scenario, --set values)."""
    nav = noise_sets(STUDY_LEVEL)
    out: dict[str, tuple[str, list[str]]] = {}
    for v in MAGNITUDES_FT_S:
        for level in ("none", STUDY_LEVEL):
            out[f"v{v}-{level}"] = (PAPER, [*noise_sets(level), f"parameters.v0_east=-{v} ft/s"])
    for name, schedule in SCHEDULES.items():
        for level in ("none", STUDY_LEVEL, "navigation+BI"):
            out[f"schedule-{name}-{level}"] = (SCHEDULED, [*noise_sets(level), f"parameters.injections={schedule}"])
    for lat in LATITUDES_DEG:
        for name in ("east", "east_then_north"):
            out[f"lat{lat}-{name}"] = (SCHEDULED, [*nav, f"parameters.injections={SCHEDULES[name]}",
                                                   f"parameters.latitude0={lat} deg"])
    for name in ("east", "east_then_north", "east_then_north_3000"):
        for level in ("none", STUDY_LEVEL, "navigation+BI"):
            out[f"long-{name}-{level}"] = (SCHEDULED, [*noise_sets(level), "time.stop=15000 s",
                                                       f"parameters.injections={SCHEDULES[name]}"])
    for level in LEVELS:
        for name in ("east", "east_then_north"):
            out[f"level-{name}-{level}"] = (SCHEDULED, [*noise_sets(level), f"parameters.injections={SCHEDULES[name]}"])
    return out


def run_crb() -> None:
    for label, (scenario, sets) in points().items():
        observability(label, scenario, *sets)


def run_mc() -> None:
    for label, (scenario, sets, runs) in MC_POINTS.items():
        command = [GINSCAL, "mc", scenario, "--runs", str(runs), "--workers", "2", "--backend", "record",
                   "--no-figures", "--resume", "-o", str(OUT / "mc" / label)]
        for s in sets:
            command += ["--set", s]
        timed(f"mc-{label}", command)


# --------------------------------------------------------------------------------------------- report

def bound(label: str) -> dict:
    """The bound of out/noise_study/crb/<label>/observability.json."""
    return json.loads((folder(label) / "observability.json").read_text(encoding="utf-8"))["bounds"][0]


def ratios(label: str, key: str = "crb_over_prior") -> dict[str, float]:
    return {p["parameter"]: p[key] for p in bound(label)["parameters"]}


def g(x) -> str:
    """Two significant digits; empty for a missing value."""
    x = float(x) if x not in (None, "") else math.nan
    return "" if not math.isfinite(x) else f"{x:.2g}"


def table(columns: dict[str, str], key: str = "crb_over_prior") -> list[str]:
    """Markdown: a row per parameter, a column per bound (label → title)."""
    first = bound(next(iter(columns)))
    lines = ["| parameter | " + " | ".join(columns.values()) + " |", "|---|" + "---:|" * len(columns)]
    values = {lab: ratios(lab, key) for lab in columns}
    for p in first["names"]:
        cells = [g(values[lab][p]) if key == "crb_over_prior" else
                 ("never" if values[lab][p] is None else f"{values[lab][p]:.0f}") for lab in columns]
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return lines + [""]


def budget_table(label: str) -> list[str]:
    """Markdown: the error budget of one bound (σ/prior with quantization + each source, with all; the limit)."""
    b = bound(label)
    budget, prior = b["error_budget"], [p["prior_si"] for p in b["parameters"]]
    sources = budget["sources"]
    head = ["quantization"] + [f"+ {s}" for s in sources[1:]] + ["all"]
    lines = ["| parameter | " + " | ".join(head) + " | limited by |", "|---|" + "---:|" * len(head) + "---|"]
    for i, name in enumerate(b["names"]):
        cells = [g(budget["sigma_si"][s][i] / prior[i]) for s in sources] + [g(budget["all_sigma_si"][i] / prior[i])]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {budget['limiting'][i]} |")
    return lines + [""]


def mc_summary(label: str) -> dict[tuple[str, str], dict]:
    """(instance, parameter) → the row of out/noise_study/mc/<label>/summary.csv."""
    path = OUT / "mc" / label / "summary.csv"
    with open(path, newline="", encoding="utf-8") as f:
        return {(r["instance"], r["parameter"]): r for r in csv.DictReader(f)}


def mc_digest() -> list[str]:
    """Markdown: per Monte Carlo batch and estimator, the range of RMS/PCRB, NEES inside and the full NEES."""
    lines = ["| batch | runs | estimator | RMS/PCRB (11 errors) | per-parameter NEES inside | full NEES [95 % interval] |",
             "|---|---:|---|---|---|---|"]
    for lab in MC_POINTS:
        if not (OUT / "mc" / lab / "summary.csv").exists():
            continue
        s = mc_summary(lab)
        for est in ("case1", "case2", "case3", "batch"):
            rows = [r for (i, p), r in s.items() if i == est and p != "all"]
            full = s[(est, "all")]
            ratio = [float(r["rms_over_crb"]) for r in rows]
            inside = sum(r["nees_consistent"] == "yes" for r in rows)
            lines.append(f"| {lab} | {full['runs']} | {est} | {min(ratio):.3g}–{max(ratio):.3g} | {inside} of 11 | "
                         f"{g(full['nees'])} [{g(full['nees_lower_95'])}, {g(full['nees_upper_95'])}] |")
    return lines + [""]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    FIGS.mkdir(parents=True, exist_ok=True)
    return plt


def figure_magnitude() -> None:
    plt = _plt()
    names = bound(f"v1500-{STUDY_LEVEL}")["names"]
    fig, axes = plt.subplots(3, 4, figsize=(16, 10), dpi=70, sharex=True)
    for ax, p in zip(axes.flat, names):
        for level, style in (("none", "k--"), (STUDY_LEVEL, "o-")):
            ax.plot(MAGNITUDES_FT_S, [ratios(f"v{v}-{level}")[p] for v in MAGNITUDES_FT_S], style, ms=4, lw=1,
                    label="quantization only" if level == "none" else f"{level} grade")
        ax.set_xscale("log"), ax.set_yscale("log"), ax.set_title(p, fontsize=10)
        ax.grid(True, which="both", lw=0.3)
    axes.flat[-1].axis("off")
    axes.flat[0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("|injected east velocity| [ft/s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("PCRB / prior σ")
    fig.suptitle("Injection magnitude, 5000 s, 36.4° N: posterior Cramér–Rao bound / prior σ")
    fig.tight_layout()
    fig.savefig(FIGS / "noise_magnitude.png")


def figure_schedules() -> None:
    plt = _plt()
    import numpy as np
    names = bound(f"schedule-east-{STUDY_LEVEL}")["names"]
    fig, axes = plt.subplots(1, 3, figsize=(18, 5), dpi=70, sharey=True)
    width = 0.8 / len(SCHEDULES)
    for ax, level in zip(axes, ("none", STUDY_LEVEL, "navigation+BI")):
        for i, name in enumerate(SCHEDULES):
            r = ratios(f"schedule-{name}-{level}")
            ax.bar(np.arange(len(names)) + i * width, [r[p] for p in names], width, label=name.replace("_", " "))
        ax.set_yscale("log"), ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2)
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=8)
        ax.set_title("quantization only" if level == "none" else level), ax.grid(True, axis="y", which="both", lw=0.3)
    axes[0].set_ylabel("PCRB / prior σ at 5000 s")
    axes[0].legend(fontsize=8)
    fig.suptitle("Injection schedules (1500 ft/s per channel; east then north: north at 2500 s), 36.4° N")
    fig.tight_layout()
    fig.savefig(FIGS / "noise_schedules.png")


def figure_duration() -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(18, 9), dpi=70, sharex=True, sharey=True)
    for row, name in zip(axes, ("east", "east_then_north")):
        for ax, level in zip(row, ("none", STUDY_LEVEL, "navigation+BI")):
            b = bound(f"long-{name}-{level}")
            t, sig = b["over_time"]["duration_s"], b["over_time"]["crb_sigma_si"]
            for q in b["parameters"]:
                s = sig[q["parameter"]]
                ax.plot(t, [v / q["prior_si"] for v in s], lw=1, label=q["parameter"])
            ax.axhline(0.1, color="grey", ls=":")
            ax.set_yscale("log"), ax.grid(True, which="both", lw=0.3)
            ax.set_title(f"{name.replace('_', ' ')}, {'quantization only' if level == 'none' else level}")
    for ax in axes[-1]:
        ax.set_xlabel("test duration [s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("PCRB / prior σ")
    axes[0, -1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(FIGS / "noise_duration.png")


def _east_and_east_then_north(x, ratios_at, title, path, suptitle=None, xlabel=None, xticklabels=None) -> None:
    """Two panels, east and east then north: PCRB / prior σ of every parameter (a line each) against ``x``;
    ``ratios_at(schedule, xi)`` the ratios of one point, ``title(schedule)`` a panel's title."""
    plt = _plt()
    names = list(ratios_at("east", x[0]))
    colours = plt.get_cmap("tab20").colors
    fig, axes = plt.subplots(1, 2, figsize=(15, 5), dpi=70, sharey=True)
    for ax, name in zip(axes, ("east", "east_then_north")):
        for i, p in enumerate(names):
            ax.plot(x, [ratios_at(name, v)[p] for v in x], "o-", ms=3, lw=1, color=colours[i], label=p)
        if xticklabels is not None:
            ax.set_xticks(list(x)), ax.set_xticklabels(xticklabels, rotation=20, fontsize=8)
        if xlabel is not None:
            ax.set_xlabel(xlabel)
        ax.set_yscale("log"), ax.grid(True, which="both", lw=0.3)
        ax.set_title(title(name))
    axes[0].set_ylabel("PCRB / prior σ")
    axes[1].legend(fontsize=7, ncol=2)
    if suptitle is not None:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path)


def figure_latitude() -> None:
    _east_and_east_then_north(LATITUDES_DEG, lambda name, lat: ratios(f"lat{lat}-{name}"),
                              lambda name: f"{name.replace('_', ' ')}, 1500 ft/s, 5000 s, {STUDY_LEVEL} grade",
                              FIGS / "noise_latitude.png", xlabel="site latitude [deg]")


def figure_levels() -> None:
    _east_and_east_then_north(range(len(LEVELS)), lambda name, i: ratios(f"level-{name}-{list(LEVELS)[i]}"),
                              lambda name: f"{name.replace('_', ' ')}, 1500 ft/s, 5000 s, 36.4° N",
                              FIGS / "noise_levels.png", xticklabels=list(LEVELS),
                              suptitle="The noise level, from the paper's none to tactical grade (values in "
                                       "bench/noise_study.py)")


def figure_mc() -> None:
    """RMS / PCRB per estimator and parameter at the Monte Carlo points."""
    plt = _plt()
    import numpy as np
    labels = [lab for lab in MC_POINTS if (OUT / "mc" / lab / "summary.csv").exists()]
    if not labels:
        return
    fig, axes = plt.subplots(1, len(labels), figsize=(5 * len(labels), 5), dpi=70, sharey=True, squeeze=False)
    for ax, lab in zip(axes[0], labels):
        s = mc_summary(lab)
        names = [p for (i, p) in s if i == "batch" and p != "all"]
        for k, est in enumerate(("case1", "case2", "case3", "batch")):
            y = [float(s[(est, p)]["rms_over_crb"]) for p in names if (est, p) in s]
            ax.plot(np.arange(len(y)), y, "o-" if est == "batch" else ".-", lw=1, label=est)
        ax.axhline(1.0, color="k", lw=0.8), ax.axhline(1.2, color="grey", ls=":")
        ax.set_yscale("log"), ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels(names, rotation=70, ha="right", fontsize=7), ax.set_title(lab, fontsize=9)
        ax.grid(True, which="both", lw=0.3)
    axes[0][0].set_ylabel("Monte Carlo RMS / PCRB")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGS / "noise_mc.png")


def report() -> None:
    lines = ["# Noise study tables (bench/noise_study.py report)", ""]
    lines += ["## Noise level (east; east then north), PCRB / prior σ", ""]
    for name in ("east", "east_then_north"):
        lines += [f"{name}:", ""] + table({f"level-{name}-{lv}": lv for lv in LEVELS})
    lines += [f"## Magnitude at {STUDY_LEVEL} grade (none in the last column), PCRB / prior σ", ""]
    lines += table({**{f"v{v}-{STUDY_LEVEL}": f"{v} ft/s" for v in MAGNITUDES_FT_S}, "v1500-none": "1500, none"})
    for level in ("none", STUDY_LEVEL, "navigation+BI"):
        lines += [f"## Schedules, {level}, PCRB / prior σ", ""]
        lines += table({f"schedule-{k}-{level}": k for k in SCHEDULES})
    lines += [f"## Latitude at {STUDY_LEVEL} grade, PCRB / prior σ", ""]
    for name in ("east", "east_then_north"):
        lines += [f"{name}:", ""] + table({f"lat{x}-{name}": f"{x}°" for x in LATITUDES_DEG})
    for key, what in (("t_10pct_s", "t(10 %) [s]"), ("t_1pct_s", "t(1 %) [s]")):
        lines += [f"## Duration: {what} (15000 s tests)", ""]
        lines += table({f"long-{n}-{lv}": f"{n}, {lv}" for n in ("east", "east_then_north")
                        for lv in ("none", STUDY_LEVEL, "navigation+BI")}, key)
    lines += ["## PCRB / prior σ at 5000 s vs 15000 s", ""]
    lines += table({f"{p}-{n}-{lv}": f"{n}, {lv}, {t}" for n in ("east", "east_then_north")
                    for lv in (STUDY_LEVEL, "navigation+BI") for p, t in (("schedule", "5000 s"), ("long", "15000 s"))
                    if not (p == "schedule" and n not in SCHEDULES)})
    for lab in ("schedule-east_then_north-navigation+BI", "schedule-east-navigation+BI"):
        lines += [f"## Error budget, {lab} (σ/prior)", ""] + budget_table(lab)
    lines += ["## Monte Carlo batches: RMS / PCRB and NEES", ""] + mc_digest()
    for lab in MC_POINTS:
        if not (OUT / "mc" / lab / "summary.csv").exists():
            continue
        s = mc_summary(lab)
        names = [p for (i, p) in s if i == "batch" and p != "all"]
        lines += [f"## Monte Carlo {lab}: RMS / PCRB (full NEES in the last row)", "",
                  "| parameter | case1 | case2 | case3 | batch |", "|---|---:|---:|---:|---:|"]
        for p in names:
            lines.append(f"| {p} | " + " | ".join(g(s[(e, p)]["rms_over_crb"]) if (e, p) in s else ""
                                                 for e in ("case1", "case2", "case3", "batch")) + " |")
        lines.append("| full NEES | " + " | ".join(g(s[(e, "all")]["nees"]) if (e, "all") in s else ""
                                                  for e in ("case1", "case2", "case3", "batch")) + " |")
        lines.append("")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "tables.md").write_text("\n".join(lines), encoding="utf-8")
    for figure in (figure_magnitude, figure_schedules, figure_duration, figure_latitude, figure_levels, figure_mc):
        figure()
    print(f"wrote {OUT / 'tables.md'} and {FIGS}/noise_*.png")


if __name__ == "__main__":
    {"crb": run_crb, "mc": run_mc, "report": report}[sys.argv[1]]()
