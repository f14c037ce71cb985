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

The per-parameter NEES of correlated parameters are not independent tests:
when two parameters' errors are strongly correlated their run-averaged NEES
move together, so "k of n inside their 95 % interval" is far from binomial.
:func:`inside_count_chances` gives, for the estimator's own correlation, the
probability that an exactly consistent estimator has at most k inside — the
yardstick for reading a count that falls short (docs/design.md §6).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .curves import BatchCurves
from .metrics import nees_bounds, scalar_nees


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
    shape, n = scaled.shape[:-1], scaled.shape[-1]
    u, c = scaled.reshape(-1, n), correlation.reshape(-1, n, n)
    ok = np.isfinite(u).all(axis=-1) & np.isfinite(c).all(axis=(-2, -1))
    out = np.full(len(ok), np.nan)
    if not ok.all():
        u, c = u[ok], c[ok]
    if ok.any():
        try:
            chol = np.linalg.cholesky(c)
        except np.linalg.LinAlgError:  # one is not positive definite: find which, one by one (left NaN)
            definite = np.array([_positive_definite(ci) for ci in c], dtype=bool)
            ok[ok] = definite
            u, c = u[definite], c[definite]
            chol = np.linalg.cholesky(c)
        if ok.any():
            w = np.linalg.solve(chol, u[..., None])[..., 0]
            out[ok] = np.einsum("...i,...i->...", w, w)
    return out.reshape(shape)


def _positive_definite(c: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(c)
        return True
    except np.linalg.LinAlgError:
        return False


def inside_count_chances(correlation: np.ndarray, runs: int, bounds: tuple[float, float],
                         draws: int = 4000, seed: int = 0) -> np.ndarray:
    """P(at most k of the n per-parameter NEES inside ``bounds``) for an exactly consistent estimator.

    Each of ``draws`` simulated batches has ``runs`` independent errors
    e ~ N(0, C) (C the estimator's correlation, unit variances, so e_i is e/σ);
    its per-parameter NEES is the mean over runs of e_i², inside when
    lo ≤ NEES_i ≤ hi. Seeded: the same inputs give the same chances.

    Parameters
    ----------
    correlation : (..., n, n) correlation matrices C (positive semi-definite, unit diagonal); the
        same draws serve every C of a stack.
    runs : R, runs per batch; bounds : (lo, hi) the per-parameter interval.
    draws : simulated batches; seed : their generator's seed.

    Returns
    -------
    (..., n + 1) cumulative probabilities, entry k = P(count ≤ k); the last is 1.
    """
    c = np.asarray(correlation, dtype=float)
    n = c.shape[-1]
    roots = []
    for ci in c.reshape(-1, n, n):
        w, v = np.linalg.eigh(0.5 * (ci + ci.T))
        roots.append(v * np.sqrt(np.clip(w, 0.0, None)))     # C = root rootᵀ, also for a singular C
    rng = np.random.default_rng(seed)
    counts = np.empty((len(roots), draws), dtype=int)
    for start in range(0, draws, 500):                          # 500 batches at a time: bounded memory
        k = min(500, draws - start)
        z = rng.standard_normal((k, runs, n))
        for m, root in enumerate(roots):
            e = z @ root.T
            nees = np.mean(e * e, axis=1)
            counts[m, start:start + k] = np.count_nonzero((nees >= bounds[0]) & (nees <= bounds[1]), axis=1)
    chances = [np.cumsum(np.bincount(row, minlength=n + 1)) / draws for row in counts]
    return np.array(chances).reshape(*c.shape[:-2], n + 1)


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
    inside : how many of the n per-parameter NEES at the final time are inside their own
        95 % interval (``per_parameter_bounds``, 1 degree of freedom per run).
    count_chances : (n + 1,) :func:`inside_count_chances` for the mean final correlation.
    """

    instance: str
    model: str
    parameters: tuple[str, ...]
    runs: int
    time: np.ndarray
    per_run: np.ndarray
    mean: np.ndarray
    bounds: tuple[float, float]
    per_parameter_bounds: tuple[float, float] = (math.nan, math.nan)
    inside: int = 0
    count_chances: np.ndarray = field(default_factory=lambda: np.ones(1))

    @property
    def chance_of_as_few_inside(self) -> float:
        """P(an exactly consistent estimator has at most :attr:`inside` per-parameter NEES inside)."""
        return float(self.count_chances[self.inside])

    @property
    def final(self) -> float:
        return float(self.mean[-1])

    @property
    def consistent(self) -> bool:
        return self.bounds[0] <= self.final <= self.bounds[1]


BLOCK = 64
"""Recorded times per stack of correlation matrices: (R, BLOCK, n, n) stays a few MB, not the whole (R, T, n, n)."""


def correlation_matrices(pairs: dict[tuple[int, int], np.ndarray], n: int, times: slice) -> np.ndarray:
    """(R, t, n, n) correlation matrices C at ``times`` from (i, j) → (R, T) the correlations of
    parameters i and j, for every pair i ≠ j (unit diagonal)."""
    values = np.stack([c[:, times] for c in pairs.values()], axis=-1)
    i, j = np.array(list(pairs)).T
    out = np.empty(values.shape[:-1] + (n, n))
    out[..., np.arange(n), np.arange(n)] = 1.0
    out[..., i, j] = out[..., j, i] = values
    return out


def _pair_correlations(curves: BatchCurves, instance: str, names: list[str]
                       ) -> dict[tuple[int, int], np.ndarray] | None:
    """(i, j) → (R, T) the instance's correlation of parameters i < j; None unless all are recorded (n > 1)."""
    found = {}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            c = curves.correlations.get((instance, names[i], names[j]),
                                        curves.correlations.get((instance, names[j], names[i])))
            if c is None:
                return None
            found[i, j] = c
    return found or None


STACK = 100 * BLOCK
"""Correlation matrices per stack for :func:`per_run_nees` (R · times ≤ STACK, ≈ 6 MB for n = 11): few runs, long stacks."""


def _per_run(errors: np.ndarray, sigmas: np.ndarray, pairs: dict, n: int, block: int = BLOCK) -> np.ndarray:
    """(R, T) ε_r(t) from (R, T, n) errors and σ and the pair correlations, ``block`` times at a time
    (each matrix's numbers do not depend on the stack it is in)."""
    runs, steps = errors.shape[:2]
    per_run = np.empty((runs, steps))
    for start in range(0, steps, block):
        times = slice(start, start + block)
        per_run[:, times] = covariance_nees(errors[:, times], sigmas[:, times], correlation_matrices(pairs, n, times))
    return per_run


def _stacked(curves: BatchCurves, instance: str, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(R, T, n) errors and σ of the instance's parameters ``names``."""
    return (np.stack([curves.errors[instance, a] for a in names], axis=-1),
            np.stack([curves.sigmas[instance, a] for a in names], axis=-1))


def per_run_nees(curves: BatchCurves) -> dict[str, np.ndarray]:
    """instance → (R, T) ε_r(t) of every instance whose correlations of all its parameter pairs were
    recorded. Each run's row depends on that run only (the same numbers as in :func:`full_nees`)."""
    out = {}
    for instance, mine in curves.by_instance().items():
        names = [p.parameter for p in mine]
        pairs = _pair_correlations(curves, instance, names)
        if pairs is not None:
            out[instance] = _per_run(*_stacked(curves, instance, names), pairs, len(names),
                                     max(BLOCK, STACK // max(len(curves.runs), 1)))
    return out


def full_nees(curves: BatchCurves, rows: dict[int, dict[str, np.ndarray]] | None = None) -> list[FullNees]:
    """The full NEES of every instance whose correlations of all its parameter pairs were recorded.

    ``rows``: run index → instance → (T,) ε(t) of that run computed ahead (:func:`per_run_nees` of the
    run alone); an instance with a row for every run of ``curves`` takes them instead of computing them.
    """
    out, final_corr = [], []
    rows = rows or {}
    for instance, mine in curves.by_instance().items():
        names = [p.parameter for p in mine]
        pairs = _pair_correlations(curves, instance, names)
        if pairs is None:
            continue
        n = len(names)
        errors, sigmas = _stacked(curves, instance, names)
        runs, steps = errors.shape[:2]
        ahead = [rows.get(int(k), {}).get(instance) for k in curves.runs]
        if all(row is not None and row.shape == (steps,) for row in ahead):
            per_run = np.stack(ahead)
        else:
            per_run = _per_run(errors, sigmas, pairs, n)
        with np.errstate(invalid="ignore"):
            mean = per_run.mean(axis=0)
            final = scalar_nees(errors[:, -1], sigmas[:, -1])   # per parameter, at the end
        one = nees_bounds(runs)
        inside = int(np.count_nonzero((final >= one[0]) & (final <= one[1])))
        last = correlation_matrices(pairs, n, slice(steps - 1, steps))[:, 0]
        usable = np.isfinite(last).all(axis=(-2, -1))
        final_corr.append(last[usable].mean(axis=0) if usable.any() else None)
        out.append(FullNees(instance, mine[0].model, tuple(names), runs, curves.time, per_run, mean,
                            nees_bounds(runs, n), one, inside, np.full(n + 1, math.nan)))
    return _with_count_chances(out, final_corr)


def _with_count_chances(full: list[FullNees], final_corr: list[np.ndarray | None]) -> list[FullNees]:
    """``full`` with :func:`inside_count_chances` of each mean final correlation (one simulation per n)."""
    out = list(full)
    for n in dict.fromkeys(len(f.parameters) for f in full):
        mine = [k for k, f in enumerate(full) if len(f.parameters) == n and final_corr[k] is not None]
        if mine:
            f = full[mine[0]]
            chances = inside_count_chances(np.array([final_corr[k] for k in mine]), f.runs, f.per_parameter_bounds)
            for k, c in zip(mine, chances):
                out[k] = dataclasses.replace(full[k], count_chances=c)
    return out


def csv_rows(full: list[FullNees], final_time: float, header) -> list[list[str]]:
    """One ``summary.csv`` row per estimator, in the columns of ``header``: parameter ``all``, the full
    NEES and its interval (``nees``, ``nees_lower_95``, ``nees_upper_95``, ``nees_consistent``), how many
    per-parameter NEES are inside theirs and the chance of as few if consistent (``parameters_inside``,
    ``chance_of_as_few_inside``); other cells empty."""
    rows = []
    for f in full:
        cells = {"instance": f.instance, "model": f.model, "parameter": "all", "unit": "1", "runs": f.runs,
                 "final_time_s": repr(final_time), "nees": repr(f.final), "nees_lower_95": repr(f.bounds[0]),
                 "nees_upper_95": repr(f.bounds[1]), "nees_consistent": "yes" if f.consistent else "no",
                 "parameters_inside": str(f.inside), "chance_of_as_few_inside": repr(f.chance_of_as_few_inside)}
        rows.append([cells.get(name, "") for name in header])
    return rows


def markdown_lines(full: list[FullNees]) -> list[str]:
    """The ``summary.md`` section: per estimator, the full NEES at the final time and its 95 % interval."""
    if not full:
        return []
    lines = ["", "## Full NEES: all estimated parameters at once (mean over runs of eᵀP⁻¹e; χ²(n) per run "
             "if consistent, n parameters)", "",
             "The last two columns read the per-parameter NEES table above: how many parameters are inside "
             "their interval, and the probability that an exactly consistent estimator with this "
             "estimator's correlations has as few inside (correlated parameters pass or miss together).", "",
             "| instance | model | parameters | runs | full NEES | 95 % interval | in 95 % "
             "| per-parameter inside | chance of as few if consistent |",
             "|---|---|---:|---:|---:|---|:---:|---:|---:|"]
    lines += [f"| {f.instance} | {f.model} | {len(f.parameters)} | {f.runs} | {f.final:.4g} "
              f"| [{f.bounds[0]:.3f}, {f.bounds[1]:.3f}] | {'yes' if f.consistent else 'no'} "
              f"| {f.inside} of {len(f.parameters)} | {_percent(f.chance_of_as_few_inside)} |" for f in full]
    return lines


def _percent(p: float) -> str:
    return "n/a" if not math.isfinite(p) else f"{100 * p:.3g} %"
