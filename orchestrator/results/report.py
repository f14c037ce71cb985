"""``report.md`` and its figures: the calibration report of one run or recorded test (docs/design.md §4a).

Per estimator: the estimates in the display units of Table 1 with σ (and the
true values and errors when known), the fit statistic against its 99.9 %
interval (:mod:`.fit`), the correlation matrix as a picture
(``report_corr_<instance>.png``) and the residuals z − h(θ̂) of latitude,
longitude, v_north and v_east over time with their ±σ bands
(``report_residuals_<instance>.png``; σ = q/√12 per channel, the
quantization noise of the model); then the weakest directions of the
Cramér–Rao bound of the test (docs/design.md §4b). What is computed elsewhere
— the residuals (a replay of the GINS model at θ̂) and the bound — is passed
in (:class:`ReportInputs`): this layer only writes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .estimates import estimates
from .fit import LEVEL
from .recording import Recording

REPORT_MD = "report.md"
CHANNELS = (("latitude", "rad", "m", 6378137.0), ("longitude", "rad", "m", None),
            ("v_north", "m/s", "m/s", 1.0), ("v_east", "m/s", "m/s", 1.0))
"""Residual channels: name, SI unit, plotted unit, factor SI → plotted (longitude: R cos L)."""


@dataclass
class ReportInputs:
    """What the report needs beyond the recording.

    residuals : estimator → (n, 4) z − h(θ̂) [rad, rad, m/s, m/s] at the recording's times.
    noise_sigma : (4,) σ of the measurement noise per channel (q/√12) [SI].
    weakest : lines describing the weakest directions of the bound (already formatted), or a note.
    latitude : the site's latitude [rad] (the longitude's metres).
    """

    residuals: dict[str, np.ndarray] = field(default_factory=dict)
    noise_sigma: np.ndarray | None = None
    weakest: list[str] = field(default_factory=list)
    latitude: float = 0.0


def _correlation(result: Recording, instance: str, names: list[str]) -> np.ndarray | None:
    final = dict(zip(result.columns, result.values[-1]))
    c = np.eye(len(names))
    found = False
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            for key in (f"{instance}.corr_{a}__{b}", f"{instance}.corr_{b}__{a}"):
                if i != j and key in final and math.isfinite(final[key]):
                    c[i, j] = final[key]
                    found = True
    return c if found else None


def _plot_correlation(path: Path, c: np.ndarray, names: list[str], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.6), dpi=80)
    image = ax.imshow(c, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    for i in range(len(names)):
        for j in range(len(names)):
            if i != j and abs(c[i, j]) >= 0.5:
                ax.text(j, i, f"{c[i, j]:.2f}", ha="center", va="center", fontsize=5)
    fig.colorbar(image, ax=ax, shrink=0.8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_residuals(path: Path, time: np.ndarray, residual: np.ndarray, sigma: np.ndarray, latitude: float,
                   title: str) -> None:
    """Four panels: the residual of each channel over time, its ±σ band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(7.0, 6.4), dpi=80, sharex=True)
    for k, (ax, (name, _, unit, factor)) in enumerate(zip(axes, CHANNELS)):
        f = 6378137.0 * math.cos(latitude) if factor is None else factor
        ax.plot(time, residual[:, k] * f, lw=0.4, color="tab:blue")
        ax.axhspan(-sigma[k] * f, sigma[k] * f, color="tab:orange", alpha=0.3, lw=0)
        ax.axhline(0.0, color="k", lw=0.5)
        rms = float(np.sqrt(np.mean(residual[:, k] ** 2)))
        ax.set_ylabel(f"{name} [{unit}]", fontsize=8)
        ax.set_title(f"{name}: RMS/σ = {rms / sigma[k]:.3f}" if sigma[k] > 0 else name, fontsize=8, loc="left")
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("t [s]", fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(result: Recording, out_dir: str | Path, inputs: ReportInputs | None = None,
                 truth=None) -> dict[str, Path]:
    """Write ``report.md`` and its PNGs into ``out_dir``; returns name → path."""
    out_dir = Path(out_dir)
    inputs = inputs or ReportInputs()
    table = estimates(result, truth)
    s = result.scenario
    fits = {f.instance: f for f in result.fits}
    paths: dict[str, Path] = {}
    lines = [f"# Calibration report: {s.name}", "",
             f"Scenario {s.source}; {s.start:g} s to {s.stop:g} s every {s.step:g} s ({len(result.time)} samples); "
             f"run index {result.run_index}; status **{result.status}**.", ""]
    if result.failure is not None and result.misfit:
        lines += [f"**{result.failure.message}**", ""]
    if fits:
        lines += [f"## Goodness of fit ({LEVEL:.1%} intervals)", "",
                  "| estimator | statistic | value | dof | normalized | interval | noise model | verdict |",
                  "|---|---|---:|---:|---:|---|---|---|"]
        for f in fits.values():
            shown = "—" if not f.tested else f"[{f.low:.4f}, {f.high:.4f}]"
            lines.append(f"| {f.instance} | {f.statistic} | {f.value:.6g} | {f.dof} | {f.normalized:.4f} | {shown} "
                         f"| {f.noise} | {f.verdict}{' (' + f.note + ')' if f.note else ''} |")
        lines += ["", "The record fits the scenario's model when one estimator's statistic is in its interval; "
                  "an estimator outside it while another is inside has a model that does not hold for this test "
                  "(its estimates and σ are not to be trusted).", ""]
    for instance in dict.fromkeys(r.instance for r in table):
        mine = [r for r in table if r.instance == instance]
        known = any(r.known for r in mine)
        lines += [f"## {instance} ({mine[0].model})", ""]
        if instance in fits:
            lines += [f"Fit: {fits[instance].line()} — {fits[instance].verdict}.", ""]
        header = "| parameter | unit | estimate | σ |" + (" true | error | error/σ |" if known else "")
        lines += [header, "|---|---|---:|---:|" + ("---:|---:|---:|" if known else "")]
        for r in mine:
            row = f"| {r.parameter} | {r.unit} | {r.estimate:.5g} | {r.sigma:.3g} |"
            if known:
                row += (f" {r.true:.5g} | {r.error:.3g} | {r.error / r.sigma:.2f} |" if r.known and r.sigma > 0
                        else " — | — | — |")
            lines.append(row)
        lines.append("")
        names = [r.parameter for r in mine]
        c = _correlation(result, instance, names)
        if c is not None:
            name = f"report_corr_{instance}.png"
            _plot_correlation(out_dir / name, c, names, f"{instance}: correlation of the estimates")
            paths[name] = out_dir / name
            lines += [f"![correlation of {instance}]({name})", ""]
        if instance in inputs.residuals and inputs.noise_sigma is not None:
            residual = inputs.residuals[instance]
            name = f"report_residuals_{instance}.png"
            plot_residuals(out_dir / name, result.time, residual, inputs.noise_sigma, inputs.latitude,
                           f"{instance}: residuals z − h(θ̂), ±σ band (σ = q/√12)")
            paths[name] = out_dir / name
            rms = np.sqrt(np.mean(residual ** 2, axis=0)) / inputs.noise_sigma
            lines += ["Residual RMS/σ: " + ", ".join(f"{ch[0]} {v:.3f}" for ch, v in zip(CHANNELS, rms)), "",
                      f"![residuals of {instance}]({name})", ""]
    if inputs.weakest:
        lines += ["## Weakest directions of the test (Cramér–Rao bound, docs/design.md §4b)", "",
                  *inputs.weakest, ""]
    (out_dir / REPORT_MD).write_text("\n".join(lines), encoding="utf-8")
    paths[REPORT_MD] = out_dir / REPORT_MD
    return paths
