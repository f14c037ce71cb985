"""The calibration-test study of docs/studies.md: every command, timed, and the tables and figures.

    .venv/bin/python bench/study.py mc       # the Monte Carlo sweeps (scenarios/study/*.yaml), ~20 min on 2 shared cores
    .venv/bin/python bench/study.py crb      # the Cramér–Rao bounds (`ginscal observability`), ~2 min
    .venv/bin/python bench/study.py report   # tables (out/study/tables.md) and figures (docs/studies/)

Each command's wall time is appended to out/study/walltimes.csv. The Monte Carlo batches run one after
the other with `--workers 2` (the study's CPU budget); `--no-figures` skips the per-point figures (the
sweep figures are still written).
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
OUT = ROOT / "out" / "study"
FIGS = ROOT / "docs" / "studies"
GINSCAL = str(ROOT / ".venv" / "bin" / "ginscal")
SWEEPS = ("magnitude", "schedules", "durations", "latitude")
ESTIMATORS = ("case1", "case2", "case3", "batch")
DENSE_FT_S = (100, 150, 250, 350, 500, 750, 1000, 1250, 1500, 2000, 2500, 3000, 4000, 4500, 5000, 6000, 8000)
LATITUDES_DEG = (0, 10, 20, 30, 40, 50, 60, 70)
SCHEDULES = {
    "east": "[{time: 0 s, v_east: -1500 ft/s}]",
    "north": "[{time: 0 s, v_north: -1500 ft/s}]",
    "east_then_north": "[{time: 0 s, v_east: -1500 ft/s}, {time: 2500 s, v_north: -1500 ft/s}]",
    "east_then_north_750": "[{time: 0 s, v_east: -750 ft/s}, {time: 2500 s, v_north: -750 ft/s}]",
}


def timed(label: str, command: list[str]) -> float:
    """Run ``command``, print and record its wall time [s] in out/study/walltimes.csv."""
    OUT.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    (OUT / "logs").mkdir(exist_ok=True)
    (OUT / "logs" / f"{label}.log").write_text(result.stdout + result.stderr, encoding="utf-8")
    with open(OUT / "walltimes.csv", "a", newline="", encoding="utf-8") as f:
        csv.writer(f).writerow([label, f"{wall:.1f}", result.returncode, " ".join(command[1:])])
    print(f"{label}: {wall:.1f} s (exit {result.returncode})", flush=True)
    return wall


def run_mc() -> None:
    for name in SWEEPS:
        timed(f"mc-{name}", [GINSCAL, "mc", f"scenarios/study/{name}.yaml", "--workers", "2", "--no-figures",
                             "--resume", "-o", f"out/study/{name}"])


def observability(label: str, scenario: str, *sets: str) -> None:
    command = [GINSCAL, "observability", scenario, "--no-figures", "-o", f"out/study/crb/{label}"]
    for s in sets:
        command += ["--set", s]
    timed(f"crb-{label}", command)


def run_crb() -> None:
    for v in DENSE_FT_S:
        observability(f"v{v}", "scenarios/study/magnitude.yaml", f"parameters.v0_east=-{v} ft/s")
    for name, schedule in SCHEDULES.items():
        observability(f"schedule-{name}", "scenarios/study/schedules.yaml", f"parameters.injections={schedule}")
    for lat in LATITUDES_DEG:
        observability(f"lat{lat}", "scenarios/study/magnitude.yaml", f"parameters.latitude0={lat} deg")
    for name in ("north", "east_then_north"):
        for lat in (0, 70):
            observability(f"schedule-{name}-lat{lat}", "scenarios/study/schedules.yaml",
                          f"parameters.injections={SCHEDULES[name]}", f"parameters.latitude0={lat} deg")
    observability("east_10000s", "scenarios/study/magnitude.yaml", "time.stop=10000 s")
    observability("east_then_north_10000s", "scenarios/study/schedules.yaml", "time.stop=10000 s",
                  f"parameters.injections={SCHEDULES['east_then_north']}")


def bound(label: str) -> dict:
    """The first bound of out/study/crb/<label>/observability.json."""
    return json.loads((OUT / "crb" / label / "observability.json").read_text(encoding="utf-8"))["bounds"][0]


def sweep_rows(name: str) -> list[dict]:
    with open(OUT / name / "sweep.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def g(x: float | str) -> str:
    """Two significant digits; empty for a missing value."""
    x = float(x) if x not in (None, "") else math.nan
    return "" if not math.isfinite(x) else f"{x:.2g}"


def rms_table(rows: list[dict], column: str, labels: list[str], estimators: tuple = ESTIMATORS) -> list[str]:
    """Markdown: per estimator, a row per parameter, a column per point: RMS/prior (CRB/prior in the last rows)."""
    lines = []
    params = list(dict.fromkeys(r["parameter"] for r in rows if r["parameter"] != "all"))
    points = list(dict.fromkeys(r[column] for r in rows))
    for est in estimators:
        by = {(r[column], r["parameter"]): r for r in rows if r["instance"] == est}
        lines += [f"**{est}: final RMS / prior σ**", "", "| parameter | " + " | ".join(labels) + " |",
                  "|---|" + "---:|" * len(labels)]
        for p in params:
            lines.append(f"| {p} | " + " | ".join(g(by[(pt, p)]["rms_over_prior"]) if (pt, p) in by else ""
                                                 for pt in points) + " |")
        lines.append("")
    lines += ["**CRB / prior σ** (the bound in each batch's summary, as `ginscal observability` computes it; the same for every estimator)", "",
              "| parameter | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
    first = {(r[column], r["parameter"]): r for r in rows if r["instance"] == "batch"}
    for p in params:
        lines.append(f"| {p} | " + " | ".join(g(first[(pt, p)]["crb_over_prior"]) if (pt, p) in first
                                             else "" for pt in points) + " |")
    return lines + [""]


def crb_table(labels: dict[str, str], key: str = "crb_over_prior") -> list[str]:
    """Markdown: CRB/prior (or a duration) per parameter for the bounds ``labels`` (folder → column title)."""
    bounds = {lab: {p["parameter"]: p for p in bound(lab)["parameters"]} for lab in labels}
    params = bound(next(iter(labels)))["names"]
    lines = ["| parameter | " + " | ".join(labels.values()) + " |", "|---|" + "---:|" * len(labels)]
    for p in params:
        cells = []
        for lab in labels:
            v = bounds[lab][p][key]
            cells.append(g(v) if key == "crb_over_prior" else ("> run" if v is None else f"{v:.0f}"))
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return lines + [""]


def figure_magnitude() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = sweep_rows("magnitude")
    params = list(dict.fromkeys(r["parameter"] for r in rows if r["parameter"] != "all"))
    col = "parameters.v0_east"
    dense = {v: {p["parameter"]: p["crb_over_prior"] for p in bound(f"v{v}")["parameters"]} for v in DENSE_FT_S}
    fig, axes = plt.subplots(3, 4, figsize=(16, 10), dpi=70, sharex=True)
    for ax, p in zip(axes.flat, params):
        for est, style in zip(ESTIMATORS, ("o-", "s-", "^-", "d-")):
            mine = [r for r in rows if r["instance"] == est and r["parameter"] == p]
            x = [abs(float(r[col].split()[0])) for r in mine]
            ax.plot(x, [float(r["rms_over_prior"]) for r in mine], style, ms=4, lw=1, label=est)
        ax.plot(DENSE_FT_S, [dense[v][p] for v in DENSE_FT_S], "k--", lw=1, label="CRB")
        ax.set_xscale("log"), ax.set_yscale("log"), ax.set_title(p, fontsize=10), ax.grid(True, which="both", lw=0.3)
    axes.flat[-1].axis("off")
    axes.flat[0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("|injected east velocity| [ft/s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("final RMS / prior σ")
    fig.suptitle("Injection magnitude, 50 runs per point, 5000 s: RMS / prior σ per estimator; CRB / prior σ dashed")
    fig.tight_layout()
    FIGS.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGS / "magnitude.png")


def figure_over_time() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(14, 5), dpi=70, sharey=True)
    for ax, lab, title in zip(axes, ("east_10000s", "east_then_north_10000s"),
                              ("-1500 ft/s east at 0 s", "-1500 ft/s east at 0 s, north at 2500 s")):
        b = bound(lab)
        t, sig = b["over_time"]["duration_s"], b["over_time"]["crb_sigma_si"]
        for q in b["parameters"]:
            s = sig[q["parameter"]]
            ax.plot(t, [v / s[-1] * q["crb_over_prior"] for v in s], lw=1, label=q["parameter"])
        ax.axhline(0.1, color="grey", ls=":"), ax.axhline(0.01, color="grey", ls=":")
        ax.set_yscale("log"), ax.set_xlabel("test duration [s]"), ax.set_title(title), ax.grid(True, lw=0.3)
    axes[0].set_ylabel("CRB / prior σ")
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(FIGS / "crb_over_time.png")


def figure_latitude() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 5), dpi=70)
    names = bound("lat0")["names"]
    colours = plt.get_cmap("tab20").colors
    for i, p in enumerate(names):
        y = [next(q["crb_over_prior"] for q in bound(f"lat{x}")["parameters"] if q["parameter"] == p)
             for x in LATITUDES_DEG]
        ax.plot(LATITUDES_DEG, y, "o-", ms=3, lw=1, color=colours[i], label=p)
        both = [next(q["crb_over_prior"] for q in bound(f"schedule-east_then_north-lat{x}")["parameters"]
                     if q["parameter"] == p) for x in (0, 70)]
        ax.plot((0, 70), both, "x", ms=7, color=colours[i])
    ax.set_yscale("log"), ax.set_xlabel("site latitude [deg]"), ax.set_ylabel("CRB / prior σ")
    ax.set_title("-1500 ft/s east, 5000 s (lines); east then north at 0° and 70° (crosses)")
    ax.grid(True, which="both", lw=0.3), ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(FIGS / "latitude_crb.png")


def report() -> None:
    lines = ["# Study tables (bench/study.py report)", ""]
    mag = sweep_rows("magnitude")
    labels = [r.split()[0] for r in dict.fromkeys(r["parameters.v0_east"] for r in mag)]
    lines += ["## Injection magnitude (east, ft/s)", ""] + rms_table(mag, "parameters.v0_east", labels)
    lines += ["Dense CRB / prior σ curve:", ""] + crb_table({f"v{v}": f"-{v}" for v in DENSE_FT_S})
    sch = sweep_rows("schedules")
    lines += ["## Schedules (-1500 ft/s, 5000 s)", ""] + rms_table(sch, "parameters.injections",
                                                                 ["east", "north", "east then north"])
    lines += ["CRB / prior σ:", ""] + crb_table({f"schedule-{k}": k for k in SCHEDULES})
    lines += ["## Durations: CRB time [s] to 10 % and 1 % of the prior σ", ""]
    for lab in ("east_10000s", "east_then_north_10000s"):
        lines += [f"{lab}, t(10 %):", ""] + crb_table({lab: "t(10 %)"}, "t_10pct_s")
        lines += [f"{lab}, t(1 %):", ""] + crb_table({lab: "t(1 %)"}, "t_1pct_s")
    dur = sweep_rows("durations") + [dict(r, **{"time.stop": "5000 s"}) for r in mag
                                     if r["parameters.v0_east"].startswith("-1500")]
    lines += ["Monte Carlo at 2500 s and 5000 s (east -1500 ft/s):", ""] + rms_table(dur, "time.stop",
                                                                                      ["2500 s", "5000 s"])
    lat = sweep_rows("latitude") + [dict(r, **{"parameters.latitude0": "36.4 deg"}) for r in mag
                                    if r["parameters.v0_east"].startswith("-1500")]
    lines += ["## Latitude (east -1500 ft/s, 5000 s)", ""] + rms_table(lat, "parameters.latitude0",
                                                                        ["0°", "70°", "36.4°"])
    lines += ["CRB / prior σ:", ""] + crb_table({f"lat{x}": f"{x}°" for x in LATITUDES_DEG})
    (OUT / "tables.md").write_text("\n".join(lines), encoding="utf-8")
    figure_magnitude()
    figure_over_time()
    figure_latitude()
    print(f"wrote {OUT / 'tables.md'} and {FIGS}/")


if __name__ == "__main__":
    {"mc": run_mc, "crb": run_crb, "report": report}[sys.argv[1]]()
