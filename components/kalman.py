"""Kalman filter numerics: discretization, Joseph update, covariance health (docs/design.md §4).

The error model's F has the block form ``[[A11, A12], [0, 0]]``: ``n``
navigation states with dynamics, then random-constant states. Everything
here uses that structure: only the first ``n`` rows of Φ = expm(F h) differ
from the identity, Φ_top = [e^{A11 h}, ∫₀ʰ e^{A11 τ} dτ A12], and only the
navigation rows and columns of P change in a propagation.

Truncated Taylor series instead of a general expm: in the natural scaling of
the error states (δV in m/s, δL in 1/(R ω_s), δq in ω_s/(2g), ε in ω_s/g) every
row of A11 sums to at most ω_s plus Coriolis and platform rates — 1.6e-3 rad/s
along the paper's test, below :data:`RATE_BOUND` — so the remainder after N
terms is below (RATE_BOUND h)^{N+1}/(N+1)! · e^{RATE_BOUND h} of the scaled
entries. :func:`series_terms` picks N for :data:`SERIES_TOLERANCE` (h = 1 s:
N = 4, 3e-16) and refuses steps longer than MAX_SERIES_ARGUMENT / RATE_BOUND.

The per-step functions call BLAS/LAPACK directly (``scipy.linalg.blas``,
``scipy.linalg.lapack``): for 19 × 19 matrices the cost is the call
overhead, and one ``dgemm`` does a Horner step that numpy needs three calls for.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.linalg.blas import dgemm, dgemv
from scipy.linalg.lapack import dposv, dpotrf, dpotrs

RATE_BOUND = 2e-3
"""Bound on the scaled ∞-norm of A11 [rad/s] (tests check it along the paper's test)."""
SERIES_TOLERANCE = 1e-15
"""Largest remainder of the truncated series, relative to the scaled entries."""
MAX_SERIES_ARGUMENT = 0.5
"""Largest RATE_BOUND·h handled by the truncated series."""
PSD_TOLERANCE = 1e-3
"""Most negative eigenvalue allowed for the scaled covariance D⁻¹ P D⁻¹ (see :func:`check_covariance`).

P is singular by construction, so round-off makes some of its eigenvalues
slightly negative: on the paper's test (5000 s, cases 1–3, four Table 1
draws and each sensor error alone, measured before case 3 became the exact
EKF) the smallest is −3e-7. A filter gone wrong gives O(0.1 … 1).
"""
SYMMETRY_TOLERANCE = 1e-8
"""Largest asymmetry of the scaled covariance D⁻¹ P D⁻¹ before symmetrization."""


class FilterHealthError(ValueError):
    """The filter's numbers went bad; the message names the quantity."""


@lru_cache(maxsize=None)
def _shift(n: int, tolerance: float) -> np.ndarray:
    """tolerance · I (n × n), read-only."""
    shift = tolerance * np.eye(n)
    shift.flags.writeable = False
    return shift


@lru_cache(maxsize=None)
def _eye(n: int) -> np.ndarray:
    """A read-only n × n identity (cached: np.eye costs as much as a small matmul)."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def series_terms(h: float, rate: float = RATE_BOUND, tolerance: float = SERIES_TOLERANCE) -> int:
    """The number N of Taylor terms with (rate h)^{N+1}/(N+1)! e^{rate h} ≤ tolerance.

    Returns 0 for h = 0 (Φ = I).

    Raises
    ------
    ValueError
        If rate·h exceeds :data:`MAX_SERIES_ARGUMENT` (h > 250 s at RATE_BOUND).
    """
    a = rate * h
    if a > MAX_SERIES_ARGUMENT:
        raise ValueError(f"step {h:g} s is too long for the truncated-series discretization "
                         f"(at most {MAX_SERIES_ARGUMENT / rate:g} s)")
    n, term = 0, math.exp(a)
    while term * a / (n + 1) > tolerance:
        n += 1
        term *= a / n
    return n


def expm_series(m: np.ndarray, terms: int) -> np.ndarray:
    """e^M by its Taylor series to M^terms/terms! (Horner), any square M (already times h)."""
    eye = _eye(m.shape[0])
    y = eye
    for k in range(terms, 0, -1):
        y = dgemm(1.0 / k, m, y, 1.0, eye)
    return y


def transition_top(f_top: np.ndarray, h: float, terms: int) -> np.ndarray:
    """Φ_top, the first n rows of expm(F h) for F = [[f_top], [0]] (docs/design.md §4).

    Parameters
    ----------
    f_top : (n, N) first n rows of F (its remaining rows are zero).
    h : step [s]; terms : Taylor terms (:func:`series_terms`).

    Returns
    -------
    (n, N) = [I 0] + Σ_{k=1..terms} h^k/k! A11^{k−1} f_top, by Horner.
    """
    n = f_top.shape[0]
    y1 = f_top * h
    b = y1[:, :n]
    y = y1
    for k in range(terms, 1, -1):
        y = dgemm(1.0 / k, b, y, 1.0, y1)
    if y is y1:
        y = y1.copy()
    y[:, :n] += _eye(n)
    return y


def van_loan_process_noise(a11: np.ndarray, qc: np.ndarray, h: float, terms: int) -> np.ndarray:
    """Q_d = ∫₀ʰ e^{A11 τ} Qc e^{A11ᵀ τ} dτ by Van Loan's method, shape (n, n).

    expm([[−A11, Qc], [0, A11ᵀ]] h) = [[·, e^{−A11 h} Q_d], [0, e^{A11ᵀ h}]]
    (C. F. Van Loan, IEEE TAC 23(3), 1978), the exponential by
    :func:`expm_series` (the same scaled norm as A11; one more term for the
    coupling block). Only the navigation block of Q_d is non-zero, the
    sensor states being noise-free random constants.
    """
    n = a11.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a11
    m[:n, n:] = qc
    m[n:, n:] = a11.T
    e = expm_series(m * h, terms + 1)
    qd = e[n:, n:].T @ e[:n, n:]
    return 0.5 * (qd + qd.T)


def propagate_covariance(p: np.ndarray, phi_top: np.ndarray) -> None:
    """P ← Φ P Φᵀ in place, for Φ = [[phi_top], [0 I]] (n navigation rows).

    The random-constant block P22 is left as it is; the result is symmetric up
    to round-off in the P11 block (the caller symmetrizes).
    """
    n = phi_top.shape[0]
    t = phi_top @ p
    p[:n, n:] = t[:, n:]
    p[n:, :n] = t[:, n:].T
    p[:n, :n] = t @ phi_top.T


def joseph_update(x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray):
    """Measurement update for z = H x + v, H = [I_m 0], R diagonal, Joseph form.

    P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ, K = P Hᵀ S⁻¹, S = H P Hᵀ + R (Cholesky).
    (I − K H) is formed first: with R ≪ H P Hᵀ the entries 1 − K_ii are small,
    and forming them before multiplying keeps P⁺ accurate relative to itself.
    P⁺ is symmetric up to round-off.

    Parameters
    ----------
    x : (N,) prior state; p : (N, N) prior covariance; z : (m,) measurement;
    r : (m, m) diagonal measurement noise covariance R.

    Returns
    -------
    x⁺ (N,), P⁺ (N, N), innovation ν = z − x[:m] (m,), NIS νᵀ S⁻¹ ν.

    Raises
    ------
    FilterHealthError
        If S is not positive definite.
    """
    m, size = z.shape[0], x.shape[0]
    nu = z - x[:m]
    chol, kt, info = dposv(p[:m, :m] + r, p[:m], lower=1)
    if info != 0:
        raise FilterHealthError(f"innovation covariance S is not positive definite (LAPACK dposv info {info})")
    k = kt.T
    i_kh = _eye(size).copy()
    i_kh[:, :m] -= k
    p_new = dgemm(1.0, i_kh @ p, i_kh, 1.0, k @ (r @ kt), trans_b=True)
    return x + k @ nu, p_new, nu, float(nu @ dpotrs(chol, nu, lower=1)[0])


def check_finite(a: np.ndarray, name: str) -> None:
    """Raise :class:`FilterHealthError` naming ``name`` if ``a`` has a NaN or infinite entry.

    A sum is finite exactly when every term is (an overflowing sum of finite
    terms is caught as well, which is as bad).
    """
    if not math.isfinite(a.sum()):
        flat = np.ravel(a)
        bad = np.flatnonzero(~np.isfinite(flat))
        what = f"entry {int(bad[0])} of {flat.size} is {flat[bad[0]]}" if bad.size else "it overflows"
        raise FilterHealthError(f"{name} is not finite ({what})")


class StateGroups(NamedTuple):
    """Groups of consecutive states that form one vector quantity (see :func:`state_groups`)."""

    starts: np.ndarray
    """First state of each group."""
    index: np.ndarray
    """Group of each state."""


def state_groups(index) -> StateGroups:
    """The :class:`StateGroups` of a per-state group number (non-decreasing, consecutive groups)."""
    index = np.asarray(index)
    return StateGroups(np.flatnonzero(np.diff(index, prepend=index[0] - 1)), np.searchsorted(np.unique(index), index))


def covariance_scale(p: np.ndarray, groups: StateGroups | None = None) -> np.ndarray:
    """The variances that P is measured against in :func:`check_covariance`, shape (N,).

    diag(P), except that the states of a group (one vector quantity, e.g. the
    four δq components) all get the largest variance of their group
    (``groups`` None: each state alone).
    """
    d = p.diagonal()
    if groups is None:
        return d.copy()
    return np.maximum.reduceat(d, groups.starts)[groups.index]


def check_covariance(p: np.ndarray, name: str = "P", names=None, groups: StateGroups | None = None) -> None:
    """Check that P is finite, symmetric and positive semi-definite to round-off.

    Works on C = D⁻¹ P D⁻¹, D² = :func:`covariance_scale` (P's entries span many
    decades in SI units): |C − Cᵀ| ≤ :data:`SYMMETRY_TOLERANCE` (the caller
    symmetrizes P afterwards), no variance is negative, and
    C + :data:`PSD_TOLERANCE`·I has a Cholesky factor.

    Semi-definite, not definite: P is singular by construction — the
    navigation errors start known (P0 = 0 there) and are driven only by the
    noise-free constant sensor errors, and in cases 2/3 the component of δq
    along q_T never gets variance at first order. That component is mostly
    δq0, whose own variance is tiny while the platform is near level, so the
    δq states are scaled together (``groups``); scaled by its own variance,
    round-off in it reaches −1e-2. A NaN fails the symmetry test (the message
    then says "not finite").

    Raises
    ------
    FilterHealthError
        Naming the quantity (``name``, and the state from ``names`` where one is at fault).
    """
    label = (lambda i: names[i]) if names is not None else (lambda i: f"state {i}")
    d = p.diagonal()
    if d.min() < 0.0:
        i = int(d.argmin())
        raise FilterHealthError(f"covariance {name} has a negative variance {d[i]:.3g} of {label(i)}")
    inv_s = (covariance_scale(p, groups) + 1e-300) ** -0.5
    c = p * inv_s
    c *= inv_s[:, None]
    asym = np.abs(c - c.T)
    worst = asym.max()
    if not worst <= SYMMETRY_TOLERANCE:
        check_finite(p, f"covariance {name}")
        i, j = np.unravel_index(int(asym.argmax()), asym.shape)
        raise FilterHealthError(f"covariance {name} is not symmetric: scaled asymmetry "
                                f"{worst:.3g} between {label(i)} and {label(j)}")
    c += _shift(c.shape[0], PSD_TOLERANCE)
    if dpotrf(c, lower=1, clean=0, overwrite_a=1)[1] != 0:
        w, v = np.linalg.eigh(0.5 * (p + p.T) * inv_s * inv_s[:, None])
        i = int(np.abs(v[:, 0]).argmax())
        raise FilterHealthError(f"covariance {name} is not positive semi-definite: its scaled matrix "
                                f"has eigenvalue {w[0]:.3g} (direction mostly {label(i)})")


def symmetrize(p: np.ndarray) -> None:
    """P ← ½ (P + Pᵀ) in place."""
    p += p.T
    p *= 0.5


def correlations(p: np.ndarray, pairs) -> list[float]:
    """Correlation coefficients P_ij / √(P_ii P_jj) of the index ``pairs`` of a covariance P (n, n).

    A pair with a zero variance has correlation 0.
    """
    d = np.sqrt(np.diagonal(p))
    return [float(p[i, j] / (d[i] * d[j])) if d[i] > 0.0 and d[j] > 0.0 else 0.0 for i, j in pairs]
