"""The Cramér–Rao bound of a calibration test, without Monte Carlo (docs/design.md §4b).

The GINS − true measurements of docs/design.md §4 are z_k = h_k(θ) + v_k with
h_k(θ) = H (x_k(θ) − x_k(0)), H = [I_4 0] (rows L, l, V_N, V_E) and v_k the
quantization noise, R = diag(q_p², q_p², q_v², q_v²)/12. Their sensitivities to
the 11 sensor errors θ (order of
:data:`~ginscal.components.physics.sensors.SENSOR_ERROR_NAMES`) are S_k = ∂x_k/∂θ,
integrated along the trajectory with the exact tangent-linear model of the INS
step (:mod:`~ginscal.components.physics.ins_tangent`):

    S_0 = 0,   S_{k+1} = Φ_k S_k + G_k.

The Fisher information of the samples up to t is J(t) = Σ_{t_k ≤ t} S_kᵀ H ᵀ R⁻¹ H S_k;
the bound is J⁻¹ (any unbiased estimator) or (J + P_θ⁻¹)⁻¹ (Bayesian, with the
Table 1 prior P_θ). The weakest parameter combinations are the eigenvectors of
D J D, D = diag(prior σ), with the smallest eigenvalues.

Numerics: forming J squares the condition number of the whitened
sensitivities (docs/design.md §4b gives cond(D J D) of the paper's test; short
tests are far worse), so the bounds are computed from the whitened stack itself — its SVD
(:func:`crb_from_sensitivities`) and a square-root information factor
accumulated by QR (:func:`information_factor`); :func:`crb` of a given J is
kept for the information matrix as such.

Pure functions over numpy arrays; :func:`observability_report` chains them for
one test and returns an :class:`ObservabilityReport`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_triangular

from .. import compiled
from ..compiled import Array, IndexArray
from ..linalg import matmul, triangular_factor
from ..physics import ins, ins_tangent
from ..physics.ins import Injection, Site
from ..physics.parameters import SENSOR_PARAMETERS
from ..physics.sensors import POSITION_QUANTUM, SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM, SensorErrors
from ..units import DISPLAY_UNITS

N_MEAS = 4
"""Measured rows of the INS state: latitude, longitude, v_north, v_east (H = [I_4 0])."""


EPS = float(np.finfo(float).eps)
"""Machine epsilon of float64."""


def measurement_noise(position_quantum: float = POSITION_QUANTUM,
                      velocity_quantum: float = VELOCITY_QUANTUM) -> Array:
    """Diagonal of R for the rows [L, l, V_N, V_E] (docs/design.md §4).

    Uniform quantization noise of width q has variance q²/12:
    R = diag(q_p², q_p², q_v², q_v²)/12.

    Parameters
    ----------
    position_quantum : q_p [rad]; velocity_quantum : q_v [m/s].

    Returns
    -------
    (4,) variances [rad², rad², m²/s², m²/s²].
    """
    qp, qv = float(position_quantum), float(velocity_quantum)
    if not (qp > 0.0 and qv > 0.0):
        raise ValueError(f"quanta must be > 0 for a finite information, got q_p = {qp} rad, q_v = {qv} m/s")
    return cast(Array, np.array([qp * qp, qp * qp, qv * qv, qv * qv]) / 12.0)


def sensitivities(site: Site, x0: Array, h: float, steps: int, substeps: int,
                  theta: Array) -> tuple[Array, Array]:
    """Trajectory x_k(θ) and its sensitivities S_k = ∂x_k/∂θ (docs/design.md §4a, §4b).

    S_0 = 0, S_{k+1} = Φ_k S_k + G_k with (x_{k+1}, Φ_k, G_k) from
    :func:`~ginscal.components.physics.ins_tangent.step_tangent`; x_k equals
    :func:`ginscal.components.physics.ins.integrate` with the same θ to round-off.
    One compiled call (:func:`~ginscal.components.physics.ins_tangent.sensitivity_run`)
    where numba is available, else the same recursion in numpy
    (:func:`reference_sensitivities`), both by :func:`_sensitivity_steps`.

    Parameters
    ----------
    site : the test site; x0 : (8,) initial state (the same for any θ).
    h : communication step [s]; steps : number of steps N; substeps : RK4 steps per h.
    theta : (11,) sensor errors (SI).

    Returns
    -------
    x : (N+1, 8) states at t = 0, h, …, N h.
    S : (N+1, 8, 11) ∂x_k/∂θ; the measurement sensitivities are S[:, :4].
    """
    x, s = _start(x0, steps)
    _sensitivity_steps(site, h, substeps, np.asarray(theta, dtype=float), x, s, compiled.AVAILABLE)
    return x, s


def _start(x0: Array, steps: int) -> tuple[Array, Array]:
    """x (N+1, 8) with x[0] = x0 and S (N+1, 8, 11) with S[0] = 0, the rest to be written."""
    x = np.empty((steps + 1, ins_tangent.N_STATE))
    s = np.empty((steps + 1, ins_tangent.N_STATE, ins_tangent.N_THETA))
    x[0], s[0] = np.asarray(x0, dtype=float), 0.0
    return x, s


def _sensitivity_steps(site: Site, h: float, substeps: int, theta: Array, x: Array, s: Array,
                       use_kernel: bool) -> None:
    """Rows 1 … N of x and S from row 0: the compiled call, or its numpy reference step by step."""
    if use_kernel:
        ins_tangent.sensitivity_run(float(h), x.shape[0] - 1, int(substeps), site.as_array(), theta, x, s)
        return
    for k in range(x.shape[0] - 1):
        x[k + 1], phi, gamma = ins_tangent.step_tangent(x[k], h, substeps, site, theta)
        s[k + 1] = matmul(phi, s[k]) + gamma


def reference_sensitivities(site: Site, x0: Array, h: float, steps: int, substeps: int,
                            theta: Array) -> tuple[Array, Array]:
    """:func:`sensitivities` step by step in numpy (the documented reference and the fallback)."""
    compiled.warn_fallback()
    x, s = _start(x0, steps)
    _sensitivity_steps(site, h, substeps, np.asarray(theta, dtype=float), x, s, False)
    return x, s


def fisher_information(s_meas: Array, r_diag: Array, upto: ArrayLike | None = None) -> Array:
    """Fisher information J = Σ_k S_kᵀ R⁻¹ S_k of independent samples (docs/design.md §4b).

    Parameters
    ----------
    s_meas : (K, m, n) measurement sensitivities (e.g. S[:, :4]).
    r_diag : (m,) measurement noise variances (diagonal R).
    upto : None, or (T,) int sample indices, increasing: J of the samples 0 … upto[j].

    Returns
    -------
    (n, n) J of all K samples when ``upto`` is None, else (T, n, n) cumulative J.
    Memory beyond the input is O(T n²).
    """
    w = whitened_sensitivities(s_meas, r_diag, np.ones(np.shape(s_meas)[-1]))
    if upto is None:
        flat = w.reshape(-1, w.shape[-1])
        return flat.T @ flat
    upto = _check_upto(upto, len(w))
    n = w.shape[-1]
    out = np.empty((upto.size, n, n))
    carry = np.zeros((n, n))
    for start in range(0, len(w), _CHUNK):          # per-sample terms, _CHUNK at a time
        stop = min(start + _CHUNK, len(w))
        cum = np.cumsum(np.einsum("kai,kaj->kij", w[start:stop], w[start:stop]), axis=0) + carry
        pick = (upto >= start) & (upto < stop)
        out[pick] = cum[upto[pick] - start]
        carry = cum[-1]
    return out


def _check_upto(upto: ArrayLike, k: int) -> IndexArray:
    upto = np.asarray(upto, dtype=int)
    if upto.ndim != 1 or np.any(np.diff(upto) < 0) or upto.size and (upto[0] < 0 or upto[-1] >= k):
        raise ValueError("upto must be increasing sample indices within the record")
    return upto


_CHUNK = 1024
"""Samples per block in :func:`fisher_information` (bounds its working memory)."""


@dataclass(frozen=True)
class CramerRaoBound:
    """The bound of one information matrix (docs/design.md §4b).

    Attributes
    ----------
    information : (n, n) J.
    scale : (n,) D, the prior σ (or 1/√J_ii without a prior) the eigen-analysis is normalized by.
    covariance : (n, n) J⁻¹ (non-Bayesian bound); NaN when J is singular to working precision.
    sigma : (n,) √diag J⁻¹ (inf when J is singular).
    covariance_bayes, sigma_bayes : (J + P_θ⁻¹)⁻¹ and its √diag, or None without a prior.
    correlation : (n, n) correlation matrix of the Bayesian bound (of J⁻¹ without a prior).
    eigenvalues : (n,) eigenvalues of D J D, ascending (dimensionless: information per prior).
    eigenvectors : (n, n) the matching unit eigenvectors, one per column (normalized coordinates θ_i/D_i).
    condition : λ_max/λ_min of D J D (inf when singular).
    """

    information: Array
    scale: Array
    covariance: Array
    sigma: Array
    covariance_bayes: Array | None
    sigma_bayes: Array | None
    correlation: Array
    eigenvalues: Array
    eigenvectors: Array
    condition: float


def correlation_matrix(covariance: Array) -> Array:
    """C_ij / √(C_ii C_jj) of a covariance (n, n)."""
    s = np.sqrt(np.diag(covariance))
    return cast(Array, covariance / np.outer(s, s))


def _bound(information: Array, d: Array, lam: Array, vec: Array, resolved: bool,
           bayesian: bool) -> CramerRaoBound:
    """The bound from the eigen-decomposition D J D = V Λ Vᵀ (ascending Λ)."""
    cov_b: Array | None
    sigma_b: Array | None
    n = len(d)
    if resolved:
        cov = d[:, None] * ((vec / lam) @ vec.T) * d[None, :]
        sigma = np.sqrt(np.diag(cov))
        condition = float(lam[-1] / lam[0])
    else:
        cov = np.full((n, n), np.nan)
        sigma = np.full(n, np.inf)
        condition = math.inf
    if bayesian:
        cov_b = d[:, None] * ((vec / (lam + 1.0)) @ vec.T) * d[None, :]
        sigma_b = np.sqrt(np.diag(cov_b))
        corr = correlation_matrix(cov_b)
    else:
        cov_b = sigma_b = None
        corr = correlation_matrix(cov)
    return CramerRaoBound(information, d, cov, sigma, cov_b, sigma_b, corr, lam, vec, condition)


def crb(information: Array, prior_sigma: ArrayLike | None = None) -> CramerRaoBound:
    """Cramér–Rao bound of an information matrix J (docs/design.md §4b).

    Computed in the normalized coordinates u = D⁻¹θ (D = diag(prior σ), or
    diag(1/√J_ii) without a prior) from the eigen-decomposition
    D J D = V Λ Vᵀ: J⁻¹ = D V Λ⁻¹ Vᵀ D, (J + P_θ⁻¹)⁻¹ = D V (Λ + I)⁻¹ Vᵀ D.
    The eigenvalues of a formed J carry an absolute error ~ ε λ_max, so the
    bound loses ~ ε cond(D J D) relative; J⁻¹ counts as unresolved (σ = inf)
    when λ_min ≤ n ε λ_max. :func:`crb_from_sensitivities` avoids forming J.

    Parameters
    ----------
    information : (n, n) symmetric positive semi-definite J.
    prior_sigma : None or (n,) prior 1σ (P_θ = diag(prior_sigma²)).

    Returns
    -------
    :class:`CramerRaoBound`.
    """
    j = np.asarray(information, dtype=float)
    n = j.shape[0]
    d = 1.0 / np.sqrt(np.diag(j)) if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
    lam, vec = np.linalg.eigh(d[:, None] * j * d[None, :])
    return _bound(j, d, lam, vec, lam[0] > n * EPS * lam[-1], prior_sigma is not None)


def posterior_eigen(factor: Array) -> tuple[Array, Array, bool]:
    """D J D = V Λ Vᵀ from a posterior factor F, P̃ = F Fᵀ = D⁻¹ (J + P_θ⁻¹)⁻¹ D⁻¹ (docs/design.md §4b).

    P̃ = (D J D + I)⁻¹, so with F = U S Wᵀ (SVD), μ = S² and Λ = (1 − μ)/μ, V = U. The singular
    values carry an absolute error ~ ε (‖F‖ ≤ 1: the prior is I), so μ keeps ~ ε/√μ relative — the
    precision of :func:`crb_from_sensitivities` — and no covariance is inverted. Λ < 0 from
    round-off (μ a hair above 1: no information) is set to 0.

    Parameters
    ----------
    factor : (n, p) F.

    Returns
    -------
    lam : (n,) Λ ascending; vec : (n, n) V (columns); resolved : J invertible to working precision:
        λ_min > n ε (1 − μ has an absolute error ~ ε, so a direction with less data information than n ε
        × the prior's cannot be told from none) and λ_min > (n ε)² λ_max (the criterion of
        :func:`crb_from_sensitivities`, σ_min > n ε σ_max of the square-root information).
    """
    u, sv, _ = np.linalg.svd(np.asarray(factor, dtype=float), full_matrices=False)
    mu = sv ** 2
    lam = np.maximum((1.0 - mu) / mu, 0.0)
    order = np.argsort(lam, kind="stable")
    lam, vec = lam[order], u[:, order]
    tiny = len(lam) * EPS
    return lam, vec, bool(lam[0] > tiny and lam[0] > tiny * tiny * lam[-1])


def crb_from_posterior(factor: Array, prior_sigma: ArrayLike) -> CramerRaoBound:
    """:class:`CramerRaoBound` of a posterior bound given by its normalized factor (:func:`posterior_eigen`).

    The Bayesian bound (J + P_θ⁻¹)⁻¹ is D F Fᵀ D itself; J, J⁻¹ and the eigen-analysis are those
    of the information the data add to the prior, J = P⁻¹ − P_θ⁻¹ (with process noise, the
    equivalent information of the test).
    """
    d = np.asarray(prior_sigma, dtype=float)
    lam, vec, resolved = posterior_eigen(factor)
    information = ((vec * lam) @ vec.T) / np.outer(d, d)
    return _bound(information, d, lam, vec, resolved, True)


def unbiased_sigma_over_time(covariances: Array, prior_sigma: ArrayLike) -> Array:
    """(T, n) √diag J(t)⁻¹ of the information the data add, J = P(t)⁻¹ − P_θ⁻¹, from posterior covariances.

    P̃ = D⁻¹ P D⁻¹ = V diag(μ) Vᵀ (eigh, absolute error ~ ε), J⁻¹ = D V diag(μ/(1 − μ)) Vᵀ D; inf at the
    times J is singular to working precision (:func:`posterior_eigen`'s criterion). For a posterior whose
    μ stay well above ε (process noise bounds the information) this keeps ~ ε/μ_min relative.

    Parameters
    ----------
    covariances : (T, n, n) P(t) (SI); prior_sigma : (n,) D.
    """
    d = np.asarray(prior_sigma, dtype=float)
    mu, vec = np.linalg.eigh(np.asarray(covariances, dtype=float) / np.outer(d, d)[None])
    lam = np.maximum((1.0 - mu) / mu, 0.0)
    tiny = len(d) * EPS
    resolved = (lam.min(axis=1) > tiny) & (lam.min(axis=1) > tiny * tiny * lam.max(axis=1))
    with np.errstate(divide="ignore"):
        sigma = d[None, :] * np.sqrt(np.einsum("tik,tk->ti", vec ** 2, 1.0 / lam))
    sigma[~resolved] = np.inf
    return cast(Array, sigma)


def whitened_sensitivities(s_meas: Array, r_diag: Array, d: Array) -> Array:
    """R^{-1/2} S_k D, shape (K, m, n), for sensitivities (K, m, n), variances (m,), scale (n,).

    (S_k / √r) · d element by element, the product taken in place (one (K, m, n) array made, not two).
    """
    w = np.asarray(s_meas, dtype=float) / np.sqrt(np.asarray(r_diag, dtype=float))[None, :, None]
    w *= np.asarray(d, dtype=float)[None, None, :]
    return cast(Array, w)


def crb_from_sensitivities(s_meas: Array, r_diag: Array,
                           prior_sigma: ArrayLike | None = None) -> CramerRaoBound:
    """:func:`crb` of J = Σ S_kᵀR⁻¹S_k, by the SVD of the whitened stack instead of J (docs/design.md §4b).

    With A = [R^{-1/2} S_k D]_k (stacked rows) = U Σ Vᵀ, D J D = V Σ² Vᵀ; the
    singular values carry an absolute error ~ ε σ_max, so the bound loses only
    ~ ε √cond(D J D) relative. J⁻¹ counts as unresolved when σ_min ≤ n ε σ_max.

    Parameters
    ----------
    s_meas : (K, m, n) measurement sensitivities; r_diag : (m,) noise variances;
    prior_sigma : None or (n,) prior 1σ.

    Returns
    -------
    :class:`CramerRaoBound`.
    """
    w = whitened_sensitivities(s_meas, r_diag, np.ones(np.shape(s_meas)[-1])).reshape(-1, np.shape(s_meas)[-1])
    n = w.shape[1]
    d = 1.0 / np.linalg.norm(w, axis=0) if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
    _, sv, vt = np.linalg.svd(w * d[None, :], full_matrices=False)
    return _bound(w.T @ w, d, sv[::-1] ** 2, vt[::-1].T, sv[-1] > n * EPS * sv[0], prior_sigma is not None)


def information_factor(s_meas: Array, r_diag: Array, prior_sigma: Array,
                       upto: ArrayLike | None = None) -> Array:
    """Square-root information T with Tᵀ T = D J D + I, D = diag(prior σ) (docs/design.md §4b).

    Accumulated sample by sample (or segment by segment between the ``upto``
    indices) by QR of [T; R^{-1/2} S_k D], starting from T = I (the prior), so
    J is never formed and T has the square root of its condition number.

    Parameters
    ----------
    s_meas : (K, m, n); r_diag : (m,); prior_sigma : (n,).
    upto : None, or (T,) increasing sample indices.

    Returns
    -------
    (n, n) T of all samples when ``upto`` is None, else (T, n, n) T of the samples 0 … upto[j].
    """
    w = whitened_sensitivities(s_meas, r_diag, prior_sigma)
    n = w.shape[-1]
    if upto is None:
        return triangular_factor(np.vstack([np.eye(n), w.reshape(-1, n)]))
    upto = _check_upto(upto, len(w))
    out = np.empty((upto.size, n, n))
    tri, start = np.eye(n), 0
    for j, stop in enumerate(upto):
        tri = triangular_factor(np.vstack([tri, w[start:stop + 1].reshape(-1, n)]))
        out[j], start = tri, stop + 1
    return out


def bayesian_sigma(factors: Array, prior_sigma: Array) -> Array:
    """σ_i(t) = √diag (J(t) + P_θ⁻¹)⁻¹ from square-root information factors (docs/design.md §4b).

    (J + P_θ⁻¹)⁻¹ = D T⁻¹ T⁻ᵀ D, so σ_i = D_i ‖row i of T⁻¹‖.

    Parameters
    ----------
    factors : (T, n, n) upper-triangular T(t_j) of :func:`information_factor`; prior_sigma : (n,).

    Returns
    -------
    (T, n) Bayesian CRB σ.
    """
    d = np.asarray(prior_sigma, dtype=float)
    eye = np.eye(len(d))
    inv = np.stack([solve_triangular(t, eye) for t in factors])
    return cast(Array, d[None, :] * np.sqrt(np.einsum("tij,tij->ti", inv, inv)))


def time_to_fraction(sigma_t: Array, prior: Array, fraction: float, times: Array) -> Array:
    """First time at which each parameter's σ(t) is at most ``fraction`` of its prior.

    Parameters
    ----------
    sigma_t : (T, n) σ(t_j); prior : (n,) prior σ; fraction : e.g. 0.1 or 0.01;
    times : (T,) sample times [s].

    Returns
    -------
    (n,) the sample time t_j of the first j with σ_j ≤ fraction · prior (no
    interpolation between samples), NaN where it is never reached.
    """
    reached = np.asarray(sigma_t) <= fraction * np.asarray(prior)[None, :]
    first = np.argmax(reached, axis=0)
    return np.where(reached.any(axis=0), np.asarray(times, dtype=float)[first], np.nan)


_DISPLAY = {v.name: v.display_unit or v.unit for v in SENSOR_PARAMETERS}


@dataclass(frozen=True)
class ObservabilityReport:
    """The bound of one test over time (docs/design.md §4b).

    Attributes
    ----------
    names : the n parameter names.
    times : (T,) sample times [s].
    prior : (n,) prior σ (SI).
    sigma_t : (T, n) Bayesian CRB σ(t) of the samples up to t (SI).
    bound : the :class:`CramerRaoBound` of the whole record.
    """

    names: tuple[str, ...]
    times: Array
    prior: Array
    sigma_t: Array
    bound: CramerRaoBound

    def time_to_fraction(self, fraction: float) -> Array:
        """(n,) test duration [s] for each σ to reach ``fraction`` of its prior (NaN: not reached)."""
        return time_to_fraction(self.sigma_t, self.prior, fraction, self.times)

    def largest_correlation(self) -> tuple[str, str, float]:
        """The pair of parameters with the largest |correlation| of the bound, and its value."""
        c = self.bound.correlation.copy()
        np.fill_diagonal(c, 0.0)
        i, j = np.unravel_index(np.argmax(np.abs(c)), c.shape)
        return self.names[i], self.names[j], float(c[i, j])

    def direction(self, index: int = 0, terms: int = 3) -> str:
        """Eigenvector ``index`` of D J D (0 = weakest) as its ``terms`` largest components."""
        v = self.bound.eigenvectors[:, index]
        v = v * np.sign(v[np.argmax(np.abs(v))])
        order = np.argsort(-np.abs(v))[:terms]
        return " ".join(f"{v[i]:+.2f} {self.names[i]}" for i in order)

    def table(self, fractions: Sequence[float] = (0.1, 0.01)) -> str:
        """A plain-text table: prior, CRB σ (display units), σ/prior, time to each fraction."""
        b = self.bound
        sig_b = b.sigma_bayes if b.sigma_bayes is not None else b.sigma
        ttf = [self.time_to_fraction(f) for f in fractions]
        head = (f"{'parameter':<18} {'unit':>8} {'prior':>10} {'CRB σ':>10} {'σ/prior':>9} {'no prior':>9}"
                + "".join(f" {'t(' + format(f, 'g') + ')':>9}" for f in fractions))
        lines = [f"Cramér–Rao bound after {self.times[-1]:g} s ({len(self.times)} samples); "
                 "σ with the prior, 'no prior' = √(J⁻¹)_ii / prior; t(f) = first time σ ≤ f·prior [s]",
                 head]
        for i, name in enumerate(self.names):
            unit = _DISPLAY.get(name, "1")
            factor = DISPLAY_UNITS[unit].factor if unit in DISPLAY_UNITS else 1.0
            lines.append(f"{name:<18} {unit:>8} {self.prior[i] / factor:>10.4g} {sig_b[i] / factor:>10.4g} "
                         f"{sig_b[i] / self.prior[i]:>9.3g} {b.sigma[i] / self.prior[i]:>9.3g}"
                         + "".join(f" {t[i]:>9.0f}" for t in ttf))
        a, c, r = self.largest_correlation()
        lines.append(f"condition number of D J D: {b.condition:.3g}; weakest direction "
                     f"(λ = {b.eigenvalues[0]:.3g}): {self.direction(0)}")
        lines.append(f"largest correlation: {r:+.4f} ({a} with {c})")
        return "\n".join(lines)


def observability_report(site: Site, x0: Array, h: float, steps: int, substeps: int = 1,
                         position_quantum: float = POSITION_QUANTUM,
                         velocity_quantum: float = VELOCITY_QUANTUM,
                         prior_sigma: ArrayLike | None = None, theta: ArrayLike | None = None) -> ObservabilityReport:
    """The CRB of one test: sensitivities at θ (default 0), J(t), σ(t), eigen-analysis (docs/design.md §4b).

    Parameters
    ----------
    site, x0, h, steps, substeps : the test, as for :func:`sensitivities`.
    position_quantum [rad], velocity_quantum [m/s] : the GINS output quanta (R of §4).
    prior_sigma : (11,) prior σ, default Table 1; theta : (11,) linearization point, default 0.

    Returns
    -------
    :class:`ObservabilityReport` with σ(t) at every sample t = 0, h, …, N h.
    """
    prior = TABLE1_SIGMA.as_array() if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
    theta = np.zeros(ins_tangent.N_THETA) if theta is None else np.asarray(theta, dtype=float)
    _, s = sensitivities(site, x0, h, steps, substeps, theta)
    r = measurement_noise(position_quantum, velocity_quantum)
    factors = information_factor(s[:, :N_MEAS], r, prior, upto=np.arange(steps + 1))
    return ObservabilityReport(SENSOR_ERROR_NAMES, cast(Array, h * np.arange(steps + 1)), prior,
                               bayesian_sigma(factors, prior), crb_from_sensitivities(s[:, :N_MEAS], r, prior))


def scheduled_sensitivities(site: Site, x0: Array, h: float, steps: int, substeps: int, theta: Array,
                            schedule: tuple[Injection, ...] = ()) -> tuple[Array, Array]:
    """:func:`sensitivities` of a test with velocity injections during the run (docs/design.md §3, §4b).

    At each communication point the injections due there
    (:func:`~ginscal.components.physics.ins.apply_injections`, times from the start)
    are added to x_k, as the GinsPlatform and the TrueModel do; an injection
    adds the same θ-free increment to both runs, so S_k is unchanged by it.
    Injections at t = 0 are the caller's x0. Without a later injection this
    is :func:`sensitivities` itself.

    Parameters
    ----------
    site, x0, h, steps, substeps, theta : as for :func:`sensitivities`.
    schedule : :class:`~ginscal.components.physics.ins.Injection` tuple (:func:`~ginscal.components.physics.ins.injection_schedule`).

    Returns
    -------
    x : (N+1, 8) states, post-injection; S : (N+1, 8, 11) ∂x_k/∂θ.
    """
    later = _later_injections(schedule, h, steps)
    if not later:
        return sensitivities(site, x0, h, steps, substeps, theta)
    theta = np.asarray(theta, dtype=float)
    x, s = _start(x0, steps)
    start = 0
    for k in range(steps):  # the run between injections by the same steps as sensitivities(), then the jump
        if ins.due_injections(later, k * h, (k + 1) * h):
            _sensitivity_steps(site, h, substeps, theta, x[start:k + 2], s[start:k + 2], compiled.AVAILABLE)
            x[k + 1] = ins.apply_injections(x[k + 1], later, k * h, (k + 1) * h)
            start = k + 1
    _sensitivity_steps(site, h, substeps, theta, x[start:], s[start:], compiled.AVAILABLE)
    return x, s


def _later_injections(schedule: tuple[Injection, ...], h: float, steps: int) -> tuple[Injection, ...]:
    """The injections of ``schedule`` due at a communication point after t = 0 (docs/design.md §3)."""
    return tuple(i for i in schedule if ins.due_injections((i,), 0.0, steps * h))


def scheduled_trajectory(site: Site, x0: Array, h: float, steps: int, substeps: int, theta: Array,
                         schedule: tuple[Injection, ...] = ()) -> Array:
    """x_k(θ) of :func:`scheduled_sensitivities` without the sensitivities (docs/design.md §3).

    The same RK4 steps and injections, at the cost of the INS alone: one
    compiled call (:func:`~ginscal.components.physics.ins.ins_run`) without a
    later injection, else :func:`ginscal.components.physics.ins.step` per step; without
    numba :func:`ginscal.components.physics.ins.integrate`, the reference.

    Parameters
    ----------
    site, x0, h, steps, substeps, theta, schedule : as for :func:`scheduled_sensitivities`.

    Returns
    -------
    x : (N+1, 8) states at t = 0, h, …, N h, post-injection.
    """
    x0, theta = np.array(x0, dtype=float), np.array(theta, dtype=float)
    later = _later_injections(schedule, h, steps)
    if not later and not compiled.AVAILABLE:
        return ins.integrate(x0, h, steps, site, SensorErrors.from_array(theta), substeps)
    x = np.empty((steps + 1, ins_tangent.N_STATE))
    if not later:
        ins.ins_run(x0, float(h), int(steps), int(substeps), site.as_array(), theta, x)
        return x
    x[0], site_values = x0, site.as_array()
    for k in range(steps):
        y = ins.step(x[k], h, substeps, site_values, theta)
        x[k + 1] = ins.apply_injections(y, later, k * h, (k + 1) * h)
    return x


def sigma_over_time(s_meas: Array, r_diag: Array, prior_sigma: Array,
                    upto: ArrayLike) -> tuple[Array, Array]:
    """CRB σ_i(t) with and without the prior, over time, from one factor per time (docs/design.md §4b).

    The factor T(t) with Tᵀ T = D J(t) D (D = diag prior σ) is accumulated by
    QR of the whitened samples, as :func:`information_factor` without the
    prior's I; with T = U Σ Vᵀ,

        (J + P_θ⁻¹)⁻¹_ii = D_i² Σ_k V_ik² / (Σ_k² + 1),    (J⁻¹)_ii = D_i² Σ_k V_ik² / Σ_k².

    J(t) counts as singular (σ without the prior = inf) while
    Σ_min ≤ n ε Σ_max, the rule of :func:`crb_from_sensitivities`.

    Parameters
    ----------
    s_meas : (K, m, n); r_diag : (m,); prior_sigma : (n,); upto : (T,) increasing sample indices.

    Returns
    -------
    bayesian : (T, n) √diag (J(t) + P_θ⁻¹)⁻¹ of the samples 0 … upto[j] (SI).
    unbiased : (T, n) √diag J(t)⁻¹ (SI), inf where J(t) is singular.
    """
    d = np.asarray(prior_sigma, dtype=float)
    w = whitened_sensitivities(s_meas, r_diag, d)
    n = w.shape[-1]
    upto = _check_upto(upto, len(w))
    factors = np.zeros((upto.size, n, n))
    tri, start = np.zeros((0, n)), 0
    for j, stop in enumerate(upto):
        tri = triangular_factor(np.vstack([tri, w[start:stop + 1].reshape(-1, n)]))
        factors[j, :len(tri)], start = tri, stop + 1
    _, sv, vt = np.linalg.svd(factors)
    vt2 = vt ** 2
    bayesian = d * np.sqrt(np.einsum("tki,tk->ti", vt2, 1.0 / (sv ** 2 + 1.0)))
    resolved = sv[:, -1] > n * EPS * sv[:, 0]
    unbiased = np.full((upto.size, n), np.inf)
    unbiased[resolved] = d * np.sqrt(np.einsum("tki,tk->ti", vt2[resolved], 1.0 / sv[resolved] ** 2))
    return bayesian, unbiased
