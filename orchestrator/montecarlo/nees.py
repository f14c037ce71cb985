"""The full NEES of an estimator: all its estimated parameters at once (docs/design.md §6).

For an estimating instance that outputs, for every parameter it estimates,
``sigma_<a>`` and, for every pair, ``corr_<a>__<b>`` (either order), its
covariance is P = D C D (D = diag σ, C the correlations), and the
normalized estimation error squared of run r at time t is

    ε_r(t) = e_r(t)ᵀ P_r(t)⁻¹ e_r(t)           (n parameters: χ²(n) if consistent)

Its Monte Carlo mean over R runs has the two-sided 95 % interval
χ²(nR)/R (:func:`~.metrics.nees_bounds` with n degrees of freedom; Bar-Shalom,
Li, Kirubarajan 2001, §5.4.2). Nothing here knows what is estimated: the
pairs come from the output names.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .curves import BatchCurves
from .metrics import nees_bounds


def covariance_nees(errors: np.ndarray, sigmas: np.ndarray, correlation: np.ndarray) -> np.ndarray:
    """eᵀ P⁻¹ e with P = diag(σ) C diag(σ), for every leading index (docs/design.md §6).

    Parameters
    ----------
    errors, sigmas : (..., n) estimation errors and 1σ.
    correlation : (..., n, n) correlation matrices C (unit diagonal).

    Returns
    -------
    (...) the NEES; NaN where an input is not finite or C is not positive definite.
    """
    errors, sigmas, correlation = (np.asarray(a, dtype=float) for a in (errors, sigmas, correlation))
    scaled = errors / sigmas                                      # e/σ: eᵀP⁻¹e = (e/σ)ᵀ C⁻¹ (e/σ)
    out = np.full(scaled.shape[:-1], np.nan)
    ok = np.isfinite(scaled).all(axis=-1) & np.isfinite(correlation).all(axis=(-2, -1))
    if ok.any():
        c, u = correlation[ok], scaled[ok]
        try:
            chol = np.linalg.cholesky(c)
        except np.linalg.LinAlgError:  # one is not positive definite: do them one by one
            values = []
            for ci, ui in zip(c, u):
                try:
                    w = np.linalg.solve(np.linalg.cholesky(ci), ui)
                    values.append(float(w @ w))
                except np.linalg.LinAlgError:
                    values.append(math.nan)
            out[ok] = values
            return out
        w = np.linalg.solve(chol, u[..., None])[..., 0]
        out[ok] = np.einsum("...i,...i->...", w, w)
    return out


@dataclass(frozen=True)
class FullNees:
    """The full NEES of one estimating instance over the recorded times.

    Attributes
    ----------
    instance, model : the estimator.
    parameters : the n parameters, in the order of the instance's pairs.
    runs : R; time : (T,) [s].
    per_run : (R, T) ε_r(t) (NaN where the estimator gives no value, e.g. an analysis before the end).
    mean : (T,) the Monte Carlo mean; final : its value at the last time.
    bounds : 95 % interval of the mean for n·R degrees of freedom.
    """

    instance: str
    model: str
    parameters: tuple[str, ...]
    runs: int
    time: np.ndarray
    per_run: np.ndarray
    mean: np.ndarray
    bounds: tuple[float, float]

    @property
    def final(self) -> float:
        return float(self.mean[-1])

    @property
    def consistent(self) -> bool:
        return self.bounds[0] <= self.final <= self.bounds[1]


def full_nees(curves: BatchCurves) -> list[FullNees]:
    """The full NEES of every instance whose correlations of all its parameter pairs were recorded."""
    out = []
    for instance, mine in curves.by_instance().items():
        names = [p.parameter for p in mine]
        n = len(names)
        runs, steps = curves.errors[instance, names[0]].shape
        corr = np.broadcast_to(np.eye(n), (runs, steps, n, n)).copy()
        complete = n > 1
        for i in range(n):
            for j in range(i + 1, n):
                c = curves.correlations.get((instance, names[i], names[j]),
                                            curves.correlations.get((instance, names[j], names[i])))
                if c is None:
                    complete = False
                    break
                corr[..., i, j] = corr[..., j, i] = c
            if not complete:
                break
        if not complete:
            continue
        errors = np.stack([curves.errors[instance, a] for a in names], axis=-1)
        sigmas = np.stack([curves.sigmas[instance, a] for a in names], axis=-1)
        per_run = covariance_nees(errors, sigmas, corr)
        with np.errstate(invalid="ignore"):
            mean = per_run.mean(axis=0)
        out.append(FullNees(instance, mine[0].model, tuple(names), runs, curves.time, per_run, mean,
                            nees_bounds(runs, n)))
    return out


def csv_rows(full: list[FullNees], final_time: float, header) -> list[list[str]]:
    """One ``summary.csv`` row per estimator, in the columns of ``header``: parameter ``all``, the full
    NEES and its interval (``nees``, ``nees_lower_95``, ``nees_upper_95``, ``nees_consistent``); other cells empty."""
    rows = []
    for f in full:
        cells = {"instance": f.instance, "model": f.model, "parameter": "all", "unit": "1", "runs": f.runs,
                 "final_time_s": repr(final_time), "nees": repr(f.final), "nees_lower_95": repr(f.bounds[0]),
                 "nees_upper_95": repr(f.bounds[1]), "nees_consistent": "yes" if f.consistent else "no"}
        rows.append([cells.get(name, "") for name in header])
    return rows


def markdown_lines(full: list[FullNees]) -> list[str]:
    """The ``summary.md`` section: per estimator, the full NEES at the final time and its 95 % interval."""
    if not full:
        return []
    lines = ["", "## Full NEES: all estimated parameters at once (mean over runs of eᵀP⁻¹e; χ²(n) per run "
             "if consistent, n parameters)", "",
             "| instance | model | parameters | runs | full NEES | 95 % interval | in 95 % |",
             "|---|---|---:|---:|---:|---|:---:|"]
    lines += [f"| {f.instance} | {f.model} | {len(f.parameters)} | {f.runs} | {f.final:.4g} "
              f"| [{f.bounds[0]:.3f}, {f.bounds[1]:.3f}] | {'yes' if f.consistent else 'no'} |" for f in full]
    return lines
