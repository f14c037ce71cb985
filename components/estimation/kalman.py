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

The per-step functions are pure functions over arrays written in the subset
of numpy that numba compiles (loops, and the products and factorizations of
:mod:`.linalg`, which compiled code runs without BLAS):
the filter's compiled step (:mod:`ginscal.components.models.warm`) is these same
functions compiled, and in numpy they are the documented reference.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from .. import compiled
from ..compiled import Array, IndexArray
from ..linalg import cholesky, cholesky_loops, cholesky_solve_loops, matmul, spd_solve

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
VARIANCE_ROUND_OFF = 1e-9
"""Most negative variance allowed, relative to the largest variance of its group (δq0 against the other δq).

The δq0 variance is the round-off of a component that gets no variance at first
order; on the paper's test at 70° latitude it reached −2.2e-25 against a group
variance of 1.3e-13 (−1.7e-12 relative) at t = 2531 s and failed case 2 when
any negative value was refused. Far inside :data:`PSD_TOLERANCE`, which the
eigenvalues of the scaled covariance may already reach.
"""
SYMMETRY_TOLERANCE = 1e-8
"""Largest asymmetry of the scaled covariance D⁻¹ P D⁻¹ before symmetrization."""


class FilterHealthError(ValueError):
    """The filter's numbers went bad; the message names the quantity."""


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


@compiled.jitable
def expm_series(m: Array, terms: int) -> Array:
    """e^M by its Taylor series to M^terms/terms! (Horner), any square M (already times h)."""
    eye = np.eye(m.shape[0])
    y = eye.copy()
    for k in range(terms, 0, -1):
        y = matmul(m, y) * (1.0 / k) + eye
    return y


def transition_top(f_top: Array, h: float, terms: int) -> Array:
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
    b = np.ascontiguousarray(y1[:, :n])
    y: Array = y1.copy()
    for k in range(terms, 1, -1):
        y = matmul(b, y) * (1.0 / k) + y1
    for i in range(n):
        y[i, i] += 1.0
    return y


def transition_top_loops(f_top: Array, h: float, terms: int) -> Array:
    """:func:`transition_top` in loops: the reference's operations in its order (B Y as
    :func:`~..linalg.matmul_mm` sums it, then ``* (1/k) + Y1``), two buffers instead of three new arrays a term."""
    n, size = f_top.shape
    y1 = np.empty((n, size))
    for i in range(n):
        for j in range(size):
            y1[i, j] = f_top[i, j] * h
    y, product = y1.copy(), np.empty((n, size))
    for k in range(terms, 1, -1):
        scale = 1.0 / k
        for i in range(n):
            for j in range(size):
                product[i, j] = 0.0
            for m in range(n):
                b = y1[i, m]
                for j in range(size):
                    product[i, j] += b * y[m, j]
        for i in range(n):
            for j in range(size):
                y[i, j] = product[i, j] * scale + y1[i, j]
    for i in range(n):
        y[i, i] += 1.0
    return y


compiled.compiled_as(transition_top, {(2, 0, 0): transition_top_loops})


@compiled.jitable
def van_loan_process_noise(a11: Array, qc: Array, h: float, terms: int) -> Array:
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
    qd = matmul(np.ascontiguousarray(e[n:, n:].T), np.ascontiguousarray(e[:n, n:]))
    return 0.5 * (qd + qd.T)


def propagate_covariance(p: Array, phi_top: Array) -> None:
    """P ← Φ P Φᵀ in place, for Φ = [[phi_top], [0 I]] (n navigation rows).

    The random-constant block P22 is left as it is; the result is symmetric up
    to round-off in the P11 block (the caller symmetrizes).
    """
    n = phi_top.shape[0]
    t = matmul(phi_top, p)
    p[:n, n:] = t[:, n:]
    p[n:, :n] = t[:, n:].T
    p[:n, :n] = matmul(t, phi_top.T)


def propagate_covariance_loops(p: Array, phi_top: Array) -> None:
    """:func:`propagate_covariance` in loops: T = Φ_top P by :func:`~..linalg.matmul_mm`, then T Φ_topᵀ summed
    as it sums, without the transposed copy."""
    n, size = phi_top.shape
    t = matmul(phi_top, p)
    for i in range(n):
        for j in range(n, size):
            p[i, j] = t[i, j]
            p[j, i] = t[i, j]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(size):
                s += t[i, k] * phi_top[j, k]
            p[i, j] = s


compiled.compiled_as(propagate_covariance, {(2, 2): propagate_covariance_loops})


@compiled.jitable
def gauss_markov_covariance(p: Array, decay: Array, variance: Array) -> None:
    """The Gauss–Markov rows of a covariance propagation, in place: P ← M P M + Q_b (docs/design.md §4.2).

    The last B = ``decay.size`` states are first-order Gauss–Markov biases held over the step,
    b⁺ = a b + w, Var w = σ²(1 − a²). With Φ = diag(I, D)·Φ_I, D = diag(a), the caller has already
    made P ← Φ_I P Φ_Iᵀ (:func:`propagate_covariance`); this applies M = diag(1 … 1, a) — the b rows and
    columns of P times a, so the b–b block gets a_i a_j — then adds Q_b = diag(``variance``) on the b–b
    diagonal. Entry by entry in a fixed order: compiled and numpy give the same bits.

    Parameters
    ----------
    p : (N, N) covariance; decay : (B,) a = e^{−h/τ}; variance : (B,) σ²(1 − a²).
    """
    size = p.shape[0]
    m = size - decay.shape[0]
    for j in range(decay.shape[0]):
        a, b = decay[j], m + j
        for i in range(size):
            p[b, i] = a * p[b, i]
        for i in range(size):
            p[i, b] = a * p[i, b]
    for j in range(decay.shape[0]):
        p[m + j, m + j] += variance[j]


def joseph_update(x: Array, p: Array, z: Array, r: Array) -> tuple[Array, Array, Array, float]:
    """Measurement update for z = H x + v, H = [I_m 0], R diagonal, Joseph form.

    P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ, K = P Hᵀ S⁻¹, S = H P Hᵀ + R.
    (I − K H) is formed first: with R ≪ H P Hᵀ the entries 1 − K_ii are small,
    and forming them before multiplying keeps P⁺ accurate relative to itself.
    P⁺ is symmetric up to round-off. The equations are :func:`joseph_form`.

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
    try:
        x_new, p_new, nu, nis = joseph_form(x, p, z, r)
    except np.linalg.LinAlgError as e:
        raise FilterHealthError(f"innovation covariance S is not positive definite ({e})") from None
    return x_new, p_new, nu, float(nis)


def joseph_form(x: Array, p: Array, z: Array, r: Array) -> tuple[Array, Array, Array, float]:
    """:func:`joseph_update`; raises ``numpy.linalg.LinAlgError`` if S is not positive definite."""
    m, size = z.shape[0], x.shape[0]
    nu = z - x[:m]
    s = p[:m, :m] + r
    kt = spd_solve(s, np.ascontiguousarray(p[:m]))  # LinAlgError: S not positive definite
    k = np.ascontiguousarray(kt.T)
    i_kh = np.eye(size)
    i_kh[:, :m] -= k
    p_new = matmul(matmul(i_kh, p), np.ascontiguousarray(i_kh.T)) + matmul(k, matmul(r, kt))
    return x + matmul(k, nu), p_new, nu, float(matmul(nu, spd_solve(s, nu)))


def joseph_form_loops(x: Array, p: Array, z: Array, r: Array) -> tuple[Array, Array, Array, float]:
    """:func:`joseph_form` in loops that skip the zeros of I − K H, H = [I_m 0] (docs/design.md §4.6).

    Row i of I − K H is e_i − K_i· on its first m columns and e_i after them, so each sum of the
    reference's dense products (:func:`~..linalg.matmul_mm`, summed k = 0, 1, …) keeps its non-zero terms
    in their order: the same value, with m + 1 terms instead of N (only the sign of an exact zero may
    differ). S is factorized once for K and the NIS (the same factor :func:`~..linalg.spd_solve` computes
    twice). About a third of the reference's multiplications at N = 19.
    """
    m, size = z.shape[0], x.shape[0]
    nu = z - x[:m]
    s = p[:m, :m] + r
    lo = cholesky_loops(s)  # LinAlgError: S not positive definite
    kt = cholesky_solve_loops(lo, np.ascontiguousarray(p[:m]))
    k = np.ascontiguousarray(kt.T)
    ikh_t = np.empty((m, size))  # (I − K H)ᵀ's first m rows: ikh_t[l, j] = δ_jl − K_jl
    for l in range(m):
        for j in range(size):
            ikh_t[l, j] = (1.0 if j == l else 0.0) - kt[l, j]
    a = np.zeros((size, size))  # (I − K H) P
    for i in range(size):
        for l in range(m):
            c = ikh_t[l, i]
            for j in range(size):
                a[i, j] += c * p[l, j]
        if i >= m:
            for j in range(size):
                a[i, j] += p[i, j]
    p_new = np.zeros((size, size))  # ((I − K H) P)(I − K H)ᵀ: columns l < m, then column j ≥ m adds a[i, j]
    for i in range(size):
        for l in range(m):
            c = a[i, l]
            for j in range(size):
                p_new[i, j] += c * ikh_t[l, j]
        for j in range(m, size):
            p_new[i, j] += a[i, j]
    p_new += matmul(k, matmul(r, kt))  # K R Kᵀ, as the reference
    nis = float(matmul(nu, cholesky_solve_loops(lo, nu.reshape(m, 1))[:, 0]))
    return x + matmul(k, nu), p_new, nu, nis


compiled.compiled_as(joseph_form, {(1, 2, 1, 2): joseph_form_loops})


def check_finite(a: Array, name: str) -> None:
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

    starts: IndexArray
    """First state of each group."""
    group_of: IndexArray
    """Group of each state."""


def state_groups(index: Sequence[int] | IndexArray) -> StateGroups:
    """The :class:`StateGroups` of a per-state group number (non-decreasing, consecutive groups)."""
    index = np.asarray(index)
    return StateGroups(np.flatnonzero(np.diff(index, prepend=index[0] - 1)), np.searchsorted(np.unique(index), index))


def covariance_scale(p: Array, groups: StateGroups | None = None) -> Array:
    """The variances that P is measured against in :func:`check_covariance`, shape (N,).

    diag(P), except that the states of a group (one vector quantity, e.g. the
    four δq components) all get the largest variance of their group
    (``groups`` None: each state alone).
    """
    if groups is None:
        return p.diagonal().copy()
    return group_maxima(np.ascontiguousarray(p.diagonal()), groups.starts, groups.group_of)


@compiled.jitable
def group_maxima(d: Array, starts: IndexArray, index: IndexArray) -> Array:
    """Each d_i replaced by the largest d of its group (:class:`StateGroups` ``starts``, ``index``), shape (N,)."""
    top = np.empty(starts.size)
    for g in range(starts.size):  # scalar loops: compiled, a slice's max costs as much as the whole loop
        stop = starts[g + 1] if g + 1 < starts.size else d.size
        top[g] = d[starts[g]]
        for i in range(starts[g] + 1, stop):
            top[g] = max(top[g], d[i])
    out = np.empty(d.size)
    for i in range(d.size):
        out[i] = top[index[i]]
    return out


COVARIANCE_HEALTHY, NEGATIVE_VARIANCE, ASYMMETRIC, INDEFINITE = 0, 1, 2, 3
"""Results of :func:`covariance_health`."""


def covariance_health(p: Array, starts: IndexArray, index: IndexArray) -> int:
    """The test of :func:`check_covariance` as a code: :data:`COVARIANCE_HEALTHY` or the first defect found.

    :data:`NEGATIVE_VARIANCE` (a diagonal entry below −:data:`VARIANCE_ROUND_OFF` times the largest
    variance of its group: a round-off-sized negative δq0 variance is not one), :data:`ASYMMETRIC`
    (scaled asymmetry > :data:`SYMMETRY_TOLERANCE`, or not finite),
    :data:`INDEFINITE` (C + :data:`PSD_TOLERANCE` I has no Cholesky factor);
    ``starts``, ``index`` of :func:`state_groups`.
    """
    d = np.diag(p)
    top = group_maxima(d, starts, index)
    inv_s = np.empty(d.size)
    for i in range(d.size):  # a scalar loop: compiled, cheaper than the four array expressions
        if d[i] < -VARIANCE_ROUND_OFF * abs(top[i]) or top[i] < 0.0:
            return NEGATIVE_VARIANCE
        inv_s[i] = (top[i] + 1e-300) ** -0.5
    c = p * inv_s * np.expand_dims(inv_s, 1)
    for i in range(c.shape[0]):  # |C − Cᵀ| entry by entry (compiled: no Cᵀ copy); a NaN fails it
        for j in range(i + 1):
            if not abs(c[i, j] - c[j, i]) <= SYMMETRY_TOLERANCE:
                return ASYMMETRIC
    for i in range(c.shape[0]):
        c[i, i] += PSD_TOLERANCE
    try:
        cholesky(c)
    except Exception:  # numpy.linalg.LinAlgError (the only exception numba's cholesky raises)
        return INDEFINITE
    return COVARIANCE_HEALTHY


def covariance_health_loops(p: Array, starts: IndexArray, index: IndexArray) -> int:
    """:func:`covariance_health` in loops: C = D⁻¹ P D⁻¹ formed entry by entry as the reference's
    ``p * inv_s * inv_s[:, None]`` rounds it, no temporaries."""
    size = p.shape[0]
    d = np.empty(size)
    for i in range(size):
        d[i] = p[i, i]
    top = group_maxima(d, starts, index)
    inv_s = np.empty(size)
    for i in range(size):
        if d[i] < -VARIANCE_ROUND_OFF * abs(top[i]) or top[i] < 0.0:
            return NEGATIVE_VARIANCE
        inv_s[i] = (top[i] + 1e-300) ** -0.5
    c = np.empty((size, size))
    for i in range(size):
        for j in range(size):
            c[i, j] = p[i, j] * inv_s[j] * inv_s[i]
    for i in range(size):
        for j in range(i + 1):
            if not abs(c[i, j] - c[j, i]) <= SYMMETRY_TOLERANCE:
                return ASYMMETRIC
    for i in range(size):
        c[i, i] += PSD_TOLERANCE
    try:
        cholesky_loops(c)
    except Exception:  # numpy.linalg.LinAlgError
        return INDEFINITE
    return COVARIANCE_HEALTHY


compiled.compiled_as(covariance_health, {(2, 1, 1): covariance_health_loops})


def check_covariance(p: Array, name: str = "P", names: Sequence[str] | None = None,
                     groups: StateGroups | None = None) -> None:
    """Check that P is finite, symmetric and positive semi-definite to round-off.

    Works on C = D⁻¹ P D⁻¹, D² = :func:`covariance_scale` (P's entries span many
    decades in SI units): |C − Cᵀ| ≤ :data:`SYMMETRY_TOLERANCE` (the caller
    symmetrizes P afterwards), no variance is negative, and
    C + :data:`PSD_TOLERANCE`·I has a Cholesky factor (:func:`covariance_health`).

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
    groups = groups if groups is not None else state_groups(np.arange(p.shape[0]))
    status = covariance_health(p, groups.starts, groups.group_of)
    if status == ASYMMETRIC:
        check_finite(p, f"covariance {name}")
    if status != COVARIANCE_HEALTHY:
        raise FilterHealthError(covariance_defect(p, status, name, names, groups))


def covariance_defect(p: Array, status: int, name: str, names: Sequence[str] | None, groups: StateGroups) -> str:
    """The message of a :func:`covariance_health` ``status`` other than healthy, naming the state at fault."""
    label = (lambda i: names[i]) if names is not None else (lambda i: f"state {i}")
    d = p.diagonal()
    if status == NEGATIVE_VARIANCE:
        i = int(d.argmin())
        return f"covariance {name} has a negative variance {d[i]:.3g} of {label(i)}"
    inv_s = (covariance_scale(p, groups) + 1e-300) ** -0.5
    c = p * inv_s * inv_s[:, None]
    if status == ASYMMETRIC:
        asym = np.abs(c - c.T)
        i, j = (int(k) for k in np.unravel_index(int(asym.argmax()), asym.shape))
        return (f"covariance {name} is not symmetric: scaled asymmetry "
                f"{asym.max():.3g} between {label(i)} and {label(j)}")
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    i = int(np.abs(v[:, 0]).argmax())
    return (f"covariance {name} is not positive semi-definite: its scaled matrix "
            f"has eigenvalue {w[0]:.3g} (direction mostly {label(i)})")


def symmetrize(p: Array) -> None:
    """P ← ½ (P + Pᵀ) in place (through a new array: compiled code does not see that Pᵀ overlaps P)."""
    p[:] = 0.5 * (p + p.T)


def symmetrize_loops(p: Array) -> None:
    """:func:`symmetrize` entry pair by entry pair, in place (a + b = b + a in IEEE: both get the same bits)."""
    for i in range(p.shape[0]):
        for j in range(i + 1):
            v = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = v
            p[j, i] = v


compiled.compiled_as(symmetrize, {(2,): symmetrize_loops})


def correlation_coefficients(p: Array, rows: IndexArray, cols: IndexArray) -> Array:
    """Correlation coefficients ρ_k = P_ij / (√P_ii √P_jj), (i, j) = (rows[k], cols[k]), of a covariance P.

    A pair with a variance that is not > 0 (zero, or negative by round-off)
    has correlation 0. Written in the subset of numpy that numba compiles:
    the filter's compiled outputs (:func:`ginscal.components.estimation.filters.filter_outputs_kernel`)
    are this function compiled.

    Parameters
    ----------
    p : (n, n) covariance; rows, cols : (K,) integer indices of the pairs.

    Returns
    -------
    (K,) correlations [1].
    """
    d = np.diag(p)
    var_i, var_j = d[rows], d[cols]
    ok = (var_i > 0.0) & (var_j > 0.0)
    out = np.zeros(rows.size)
    out[ok] = p.ravel()[(rows * p.shape[1] + cols)[ok]] / (np.sqrt(var_i[ok]) * np.sqrt(var_j[ok]))
    return out


def correlation_coefficients_loops(p: Array, rows: IndexArray, cols: IndexArray) -> Array:
    """:func:`correlation_coefficients` pair by pair."""
    out = np.zeros(rows.shape[0])
    for k in range(rows.shape[0]):
        i, j = rows[k], cols[k]
        if p[i, i] > 0.0 and p[j, j] > 0.0:
            out[k] = p[i, j] / (math.sqrt(p[i, i]) * math.sqrt(p[j, j]))
    return out


compiled.compiled_as(correlation_coefficients, {(2, 1, 1): correlation_coefficients_loops})


def correlations(p: Array, pairs: Sequence[tuple[int, int]]) -> list[float]:
    """:func:`correlation_coefficients` of the index ``pairs`` ((i, j), ...) of a covariance P (n, n), as floats."""
    rows, cols = np.array(pairs, dtype=np.intp).reshape(-1, 2).T
    values: list[float] = correlation_coefficients(p, rows, cols).tolist()
    return values
