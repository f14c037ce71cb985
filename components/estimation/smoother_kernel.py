"""The compiled forward–backward pass of the iterated smoother (docs/design.md §4c).

:meth:`~.smoother.IteratedSmoother.solve` is the readable numpy reference of
the linear smoother of one Gauss–Newton iteration: the square-root filter
forward (eq. S4 of :mod:`.smoother`) and the modified Bryson–Frazier pass
backward (eq. S5). :func:`smoother_pass` is the same pass compiled
(:func:`.compiled.jit`), with hand-written loops as :mod:`..linalg`'s (no
``fastmath``, no library call), where numba is available; it serves
:meth:`~.smoother.IteratedSmoother.smooth`.

The equations are the reference's; what differs is how they are computed:

- The filter keeps U = Lᵀ, the upper-triangular transpose of the reference's
  factor L (P̃ = L Lᵀ = Uᵀ U), so that every QR is of a matrix built row by
  row, and the factor is the R of that QR as it comes.
- :func:`householder_r` is LAPACK's unblocked Householder QR (dgeqr2, which
  dgeqrf runs at these sizes): the same reflections, with the same signs
  (R_jj = −sign(a_jj) ‖a_j:m,j‖, no reflection of a column already zero
  below its diagonal), so R agrees with the reference's to round-off, signs
  included. The sums are in another order than OpenBLAS's: the two differ by
  round-off, not bit for bit.
- The update (array algorithm, [[I, H̃L], [0, L]] Θ = [[S^½, 0], [K̄, L⁺]])
  is a QR of the 8 rows of the transposed array that are not already
  triangular: H̃ takes the first 4 states and L is lower triangular, so
  only the columns of the identity and the first 4 columns of L mix, and
  L⁺ differs from L in its first 4 columns only (:func:`measurement_update`).
- S^{-½} is applied by triangular substitution, not by an inverse: a = S^{-½}ν
  forward, S⁻¹ν = S^{-½ᵀ} a backward, K = K̄ S^{-½} by back substitution on
  K̄ᵀ. These are invariant under a change of sign of any column of the factor
  (Θ → Θ D, D = diag(±1): S^½ → S^½ D, K̄ → K̄ D, and K̄ S^{-½} = K̄ D D S^{-½}),
  so the sign convention of R does not matter to K and S⁻¹ν (tested).
- The prediction's QR skips the rows it knows to be zero: the bias-noise rows
  of [F̃ L, G̃]ᵀ are zero in the columns of e and θ, and stay so.

The INS runs of an iteration are compiled here too, each the bits of the step
loop it replaces: :func:`bias_path` (the bias-instability recursion),
:func:`trajectory_run` (the trajectory of a trial) and :func:`tangent_run`
(the tangent-linear pass), with the velocity injections as precomputed events.

The agreement with the reference is tested in ``tests/test_smoother_kernel.py``;
the costs are in docs/design.md §4c (``bench/smoother_cost.py model``).
"""
from __future__ import annotations

import math

import numpy as np

from .. import compiled
from ..compiled import Array
from ..physics.ins import ins_rk4
from ..physics.ins_tangent import tangent_step

N_STATE = 8
"""GINS error-state size (the navigation rows of the smoother's state)."""
N_THETA = 11
"""Number of sensor errors θ."""
N_MEAS = 4
"""Measurements per sample (δL, δl, δV_N, δV_E): the first N_MEAS states."""


@compiled.jitable
def householder_r(a: Array, stop: int, split: int, work: Array) -> None:
    """In place, the R of the Householder QR of ``a`` (m, n): LAPACK dgeqr2's reflections and signs.

    Parameters
    ----------
    a : (m, n) float64, C-contiguous; on return its first min(m, n) rows hold R (upper
        triangular or trapezoidal) and everything below the diagonal is 0. Q is not kept.
    stop, split : the reflection of a column j < ``split`` acts on rows j … stop − 1 only: the
        caller guarantees that rows ≥ stop of those columns are 0 (they stay so: no reflection
        touches them). Columns ≥ split use every row. ``stop = m`` for a dense matrix.
    work : (m + n,) float64 scratch (the Householder vector, then vᵀA).

    For column j: α = a_jj, ξ = ‖a_{j+1:,j}‖; ξ = 0 leaves the column (τ = 0, R_jj = α, its sign
    whatever it is); otherwise β = −sign(α) √(α² + ξ²), v = [1, a_{j+1:,j}/(α − β)], τ = (β − α)/β,
    R_jj = β and A_{j:,j+1:} ← (I − τ v vᵀ) A_{j:,j+1:} (dlarfg, dlarf; without dlarfg's rescaling of
    a β below the underflow threshold, ~1e-292, far from the normalized factors here).
    """
    m, n = a.shape
    v = work[:m]
    for j in range(min(m, n)):
        end = stop if j < split else m
        alpha = a[j, j]
        xnorm2 = 0.0
        for r in range(j + 1, end):
            xnorm2 += a[r, j] * a[r, j]
        if xnorm2 == 0.0:
            continue
        beta = -math.copysign(math.sqrt(alpha * alpha + xnorm2), alpha)
        tau = (beta - alpha) / beta
        scale = 1.0 / (alpha - beta)
        for r in range(j + 1, end):
            v[r] = a[r, j] * scale
            a[r, j] = 0.0
        a[j, j] = beta
        # w = vᵀ A[j:end, j+1:] (v_j = 1), then A[j:end, j+1:] −= τ v w; loops over views that start
        # at 0, which LLVM vectorizes (no negative-index wrap-around to rule out)
        w = work[m:m + n - j - 1]
        aj = a[j, j + 1:]
        for c in range(w.shape[0]):
            w[c] = aj[c]
        for r in range(j + 1, end):
            vr = v[r]
            ar = a[r, j + 1:]
            for c in range(w.shape[0]):
                w[c] += vr * ar[c]
        for c in range(w.shape[0]):
            w[c] *= tau
            aj[c] -= w[c]
        for r in range(j + 1, end):
            vr = v[r]
            ar = a[r, j + 1:]
            for c in range(w.shape[0]):
                ar[c] -= vr * w[c]


@compiled.jitable
def measurement_update(upper: Array, s: Array, z: Array, arr: Array, work: Array, gain_t: Array,
                       weighted: Array) -> None:
    """The update of one sample by the array algorithm, in place (eq. S4 of :mod:`.smoother`).

    Parameters
    ----------
    upper : (n, n) U = Lᵀ, the upper-triangular factor of the predicted P̃ = Uᵀ U; on return,
        the updated one (its first N_MEAS rows change).
    s : (n,) the predicted normalized state s̃; on return the updated s̃ + K ν.
    z : (N_MEAS,) the normalized measurement z̃_k (H̃ s̃ = s̃[:N_MEAS]).
    arr : (2 N_MEAS, N_MEAS + n) scratch: the rows of [[I, H̃L], [0, L]]ᵀ that the QR changes.
    work : (≥ 3 N_MEAS + n,) scratch of :func:`householder_r`.
    gain_t : (N_MEAS, n) written with Kᵀ = S^{-½ᵀ} K̄ᵀ.
    weighted : (N_MEAS,) written with S⁻¹ ν (ν = z − H̃ s̃).
    """
    n = upper.shape[0]
    m = N_MEAS
    arr[:, :] = 0.0
    for i in range(m):
        arr[i, i] = 1.0
    for r in range(m):                                   # rows m + r: [U[r, :m], U[r, :]]
        for c in range(r, m):
            arr[m + r, c] = upper[r, c]
        for c in range(r, n):
            arr[m + r, m + c] = upper[r, c]
    householder_r(arr, 2 * m, 2 * m, work)
    # arr = [[S^½ᵀ, K̄ᵀ], [0, U⁺[:m]]]: S^½ᵀ (m, m) upper triangular
    for r in range(m):
        for c in range(n):
            upper[r, c] = arr[m + r, m + c]
    nu = np.empty(m)
    a = np.empty(m)
    for i in range(m):
        nu[i] = z[i] - s[i]
    for i in range(m):                                   # S^½ a = ν, S^½[i, j] = arr[j, i] (j ≤ i)
        t = nu[i]
        for j in range(i):
            t -= arr[j, i] * a[j]
        a[i] = t / arr[i, i]
    for i in range(m):                                   # s += K̄ a
        ai = a[i]
        for c in range(n):
            s[c] += arr[i, m + c] * ai
    for i in range(m - 1, -1, -1):                       # S^½ᵀ y = a: S⁻¹ν = S^{-½ᵀ} S^{-½} ν
        t = a[i]
        for j in range(i + 1, m):
            t -= arr[i, j] * weighted[j]
        weighted[i] = t / arr[i, i]
    for i in range(m - 1, -1, -1):                       # S^½ᵀ Kᵀ = K̄ᵀ
        for c in range(n):
            gain_t[i, c] = arr[i, m + c]
        for j in range(i + 1, m):
            rij = arr[i, j]
            for c in range(n):
                gain_t[i, c] -= rij * gain_t[j, c]
        d = arr[i, i]
        for c in range(n):
            gain_t[i, c] /= d


@compiled.jit
def smoother_pass(top: Array, g_nav: Array, offset: Array, z: Array, decay: Array,
                  bias_gain: Array) -> tuple[Array, Array, Array, Array, Array]:
    """The forward square-root filter and the backward Bryson–Frazier pass of one linearization.

    The compiled twin of :meth:`~.smoother.IteratedSmoother.solve` (eqs. S4, S5 of :mod:`.smoother`),
    on the normalized model of :class:`~.smoother.Linearization`; n = 8 + 11 + n_b states.

    Parameters
    ----------
    top : (N, 8, n) float64, the navigation rows of F̃_k.
    g_nav : (N, 8, n_w) float64, the navigation rows of G̃_k.
    offset : (N, 8) float64, d̃_k.
    z : (N+1, 4) float64, z̃_k.
    decay : (n_b,) float64, a = e^{−h/τ} of the bias-instability channels; bias_gain : (n_b,) √(1 − a²).

    Returns
    -------
    theta : (11,) θ̃, the filter's at the last sample.
    bias0 : (n_b,) b̃_{0|N}, smoothed.
    u : (N, n_w + n_b) the smoothed noise [w̃_k, w̃_b,k].
    cov_theta : (11, 11) P̃_θθ at the last sample.
    theta_smoothed : (11,) θ̃_{0|N} = P̃_0 ρ_0 of the backward pass.
    """
    steps, _, n = top.shape
    nw = g_nav.shape[2]
    nb = decay.shape[0]
    th = N_STATE
    bb = N_STATE + N_THETA
    m = n + nw + nb
    s = np.zeros(n)
    upper = np.zeros((n, n))                             # U = Lᵀ; the prior: e known, θ̃, b̃ ~ N(0, I)
    for i in range(N_STATE, n):
        upper[i, i] = 1.0
    gains_t = np.empty((steps + 1, N_MEAS, n))           # K_kᵀ
    weighted = np.empty((steps + 1, N_MEAS))             # S_k⁻¹ ν_k
    arr = np.empty((2 * N_MEAS, N_MEAS + n))
    pred = np.zeros((m, n))                              # [F̃ L, G̃]ᵀ = [U F̃ᵀ; G̃ᵀ]
    work = np.empty(m + n + 2 * N_MEAS + n)
    s_nav = np.empty(N_STATE)
    top_t = np.empty((n, N_STATE))
    for k in range(steps + 1):
        measurement_update(upper, s, z[k], arr, work, gains_t[k], weighted[k])
        if k == steps:
            break
        tk = top[k]
        for i in range(N_STATE):                         # s̃ ← F̃ s̃ + d̃
            t = offset[k, i]
            for j in range(n):
                t += tk[i, j] * s[j]
            s_nav[i] = t
        for q in range(nb):
            s[bb + q] *= decay[q]
        s[:N_STATE] = s_nav
        pred[:, :] = 0.0
        for j in range(n):                               # F̃_navᵀ, row j = column j of the navigation rows
            for i in range(N_STATE):
                top_t[j, i] = tk[i, j]
        for c in range(n):                               # (F̃ L)ᵀ = U F̃ᵀ, U upper: row c = Σ_{j ≥ c} U_cj F̃ᵀ_j
            pc = pred[c, :N_STATE]
            uc = upper[c]
            for j in range(c, n):
                ucj = uc[j]
                tj = top_t[j]
                for i in range(N_STATE):
                    pc[i] += ucj * tj[i]
            for j in range(max(c, th), bb):
                pred[c, j] = uc[j]
            for q in range(nb):
                if bb + q >= c:
                    pred[c, bb + q] = uc[bb + q] * decay[q]
        for r in range(nw):
            for i in range(N_STATE):
                pred[n + r, i] = g_nav[k, i, r]
        for q in range(nb):
            pred[n + nw + q, bb + q] = bias_gain[q]
        householder_r(pred, n + nw, bb, work)
        for r in range(n):
            for c in range(n):
                upper[r, c] = pred[r, c]
    cov_theta = np.zeros((N_THETA, N_THETA))
    for c in range(bb):                                  # P̃_θθ = Σ_c U[c, θ]ᵀ U[c, θ]
        for i in range(N_THETA):
            uci = upper[c, th + i]
            if uci != 0.0:
                for j in range(N_THETA):
                    cov_theta[i, j] += uci * upper[c, th + j]
    theta = s[th:bb].copy()
    # backward: ρ_k = H̃ᵀ S⁻¹ν_k + (I − K_k H̃)ᵀ F̃_kᵀ ρ_{k+1}; ũ_k = G̃_kᵀ ρ_{k+1}
    u = np.empty((steps, nw + nb))
    rho = np.zeros(n)
    g = np.empty(n)
    for i in range(N_MEAS):
        rho[i] = weighted[steps, i]
    for k in range(steps - 1, -1, -1):
        for r in range(nw):
            t = 0.0
            for i in range(N_STATE):
                t += g_nav[k, i, r] * rho[i]
            u[k, r] = t
        for q in range(nb):
            u[k, nw + q] = bias_gain[q] * rho[bb + q]
        for j in range(n):
            g[j] = 0.0
        tk = top[k]
        for i in range(N_STATE):                         # g = F̃_k,navᵀ ρ_nav
            ri = rho[i]
            ti = tk[i]
            for j in range(n):
                g[j] += ti[j] * ri
        for j in range(th, bb):
            g[j] += rho[j]
        for q in range(nb):
            g[bb + q] += decay[q] * rho[bb + q]
        gt = gains_t[k]
        for i in range(N_MEAS):                          # g[:4] += S⁻¹ν − Kᵀ g
            t = 0.0
            for j in range(n):
                t += gt[i, j] * g[j]
            rho[i] = weighted[k, i] - t
        for i in range(N_MEAS):
            g[i] += rho[i]
        for j in range(n):
            rho[j] = g[j]
    return theta, rho[bb:].copy(), u, cov_theta, rho[th:bb].copy()


@compiled.jit
def bias_path(bias0: Array, decay: Array, gain: Array, w: Array, b: Array) -> None:
    """The bias-instability states of the controls, compiled: b̃_0 = bias0, b̃_{k+1} = a b̃_k + √(1 − a²) w̃_b,k.

    The loop of :meth:`~.smoother.IteratedSmoother.biases` (numpy, one step at a time), the same
    products and sum per element (``a * b + gain * w``, no fused multiply-add): the same bits.

    Parameters
    ----------
    bias0 : (n_b,) b̃_0; decay : (n_b,) a; gain : (n_b,) √(1 − a²); w : (N, n_b) w̃_b,k (normalized).
    b : (N, n_b) float64, written with b̃_0 … b̃_{N−1}.
    """
    steps, nb = b.shape
    if steps == 0:
        return
    for q in range(nb):
        b[0, q] = bias0[q]
    for k in range(steps - 1):
        for q in range(nb):
            b[k + 1, q] = decay[q] * b[k, q] + gain[q] * w[k, q]


@compiled.jitable
def _inject(y: Array, k: int, events: Array, e: int) -> int:
    """The injections of ``events`` (E, 3) [step, Δ_N, Δ_E] due at step ``k`` from index ``e`` on, in order:
    V_N += Δ_N, V_E += Δ_E each (as :func:`~ginscal.components.physics.ins.apply_injections`). Returns the
    next event index."""
    while e < events.shape[0] and events[e, 0] == k:
        y[2] += events[e, 1]
        y[3] += events[e, 2]
        e += 1
    return e


@compiled.jit
def trajectory_run(h: float, n_sub: int, site_values: Array, v: Array, events: Array, x: Array) -> None:
    """The INS run of :meth:`~.smoother.IteratedSmoother.trajectory` in one call: x_{k+1} = Ψ(x_k, v_k), then
    the injections due at t_{k+1} (the same :func:`~ginscal.components.physics.ins.ins_rk4` steps and sums: the
    same bits as the step-by-step loop).

    Parameters
    ----------
    h : step [s]; n_sub : RK4 sub-steps; site_values : (7,) :meth:`~ginscal.components.physics.ins.Site.as_array`.
    v : (N, 11) float64, the sensor errors over each step (SI).
    events : (E, 3) float64, the injections [step k + 1 at whose end they apply, Δ_N, Δ_E], in schedule order.
    x : (N+1, 8) float64: rows 1 … N written from row 0.
    """
    e = 0
    for k in range(v.shape[0]):
        ins_rk4(x[k], h, n_sub, site_values, v[k], x[k + 1])
        e = _inject(x[k + 1], k + 1, events, e)


@compiled.jit
def tangent_run(h: float, n_sub: int, site_values: Array, v: Array, events: Array, x: Array, phi: Array,
                gamma: Array) -> None:
    """The tangent-linear pass of :meth:`~.smoother.IteratedSmoother.linearize` in one call: x_{k+1}, Φ_k, Γ_k
    by :func:`~ginscal.components.physics.ins_tangent.tangent_step`, then the injections due at t_{k+1}
    (the same bits as the step-by-step loop).

    Parameters
    ----------
    h, n_sub, site_values, v, events : as for :func:`trajectory_run`.
    x : (N+1, 8) float64: rows 1 … N written from row 0; phi : (N, 8, 8), gamma : (N, 8, 11) float64, written.
    """
    e = 0
    for k in range(v.shape[0]):
        tangent_step(x[k], h, n_sub, site_values, v[k], x[k + 1], phi[k], gamma[k])
        e = _inject(x[k + 1], k + 1, events, e)
