"""The compiled forward–backward pass of the iterated smoother against its numpy reference (docs/design.md §4c).

:func:`~ginscal.components.estimation.smoother_kernel.smoother_pass` computes the
equations of :meth:`IteratedSmoother.solve` with other sums and other factors
(U = Lᵀ, hand-written Householder QR, triangular solves instead of inverses), so
the two agree to round-off, not bit for bit. The tolerances are derived from the
computation:

- a Householder QR of an m × n array is backward stable: its R is the exact R of
  A + ΔA, ‖ΔA‖ ≤ γ_{mn} ‖A‖ (N. J. Higham, *Accuracy and Stability of Numerical
  Algorithms*, 2nd ed., Thm 19.4), and R moves by at most cond(A) times that;
- the whole pass (N + 1 QR updates and predictions) is then the exact pass of
  inputs perturbed by about √(m n) u relative per step (the typical, not the
  worst-case, growth of γ_{mn}); its response to a relative perturbation of u of
  every input is measured (Δ_u: the reference on randomly perturbed inputs — the
  condition of the problem × u, accumulated over the √(N+1) steps), so the two
  passes, each within that backward error, differ by at most 2 √(m n) Δ_u.
"""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from noisy_records import ARW, PRIOR, SITE, VRW, X0, gauss_markov_outputs

from ginscal.components import compiled
from ginscal.components.estimation import batch
from ginscal.components.estimation.smoother import (IteratedSmoother, NoiseModel, _triangular)
from ginscal.components.estimation.smoother_kernel import householder_r, measurement_update
from ginscal.components.physics import ins
from ginscal.components.physics.ins import Injection, apply_injections
from ginscal.components.physics.ins_tangent import tangent_step

U = 2.0 ** -53                                        # unit roundoff
NAV_GRADE = NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW)
WITH_BIAS = NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW,
                       gyro_bias_instability=0.003 * math.pi / 180 / 3600, gyro_bias_correlation_time=3600.0,
                       accel_bias_instability=10e-6 * 9.80665, accel_bias_correlation_time=3600.0)
needs_numba = pytest.mark.skipif(not compiled.AVAILABLE, reason="numba unavailable: smooth() is solve()")


def gamma(k: float) -> float:
    """γ_k = k u / (1 − k u)."""
    return k * U / (1.0 - k * U)


def record(noise: NoiseModel, steps: int, truth: np.ndarray, seed: int):
    """θ ~ Table 1 and z of a GINS with white noise and Gauss–Markov biases (tests/noisy_records.py)."""
    rng = np.random.default_rng(seed)
    theta = rng.standard_normal(11) * PRIOR
    return theta, batch.measurement_record(gauss_markov_outputs(theta, noise, steps, SITE, X0, rng), truth[:, :4])


def qr_r(a: np.ndarray, stop=None, split=None) -> np.ndarray:
    """:func:`householder_r` of a copy of ``a``, its first min(m, n) rows."""
    out = np.array(a, dtype=float, order="C")
    householder_r(out, out.shape[0] if stop is None else stop, out.shape[1] if split is None else split,
                  np.empty(sum(out.shape)))
    return out[:min(out.shape)]


def dgeqrf_r(a: np.ndarray) -> np.ndarray:
    """LAPACK's R (min(m, n), n)."""
    return np.triu(np.linalg.qr(a, mode="r"))


@pytest.mark.parametrize("shape", [(34, 24), (24, 19), (8, 28), (5, 5)])
def test_householder_r_is_lapacks_r_signs_included(shape):
    """R of dgeqr2's reflections: equal to dgeqrf's (which runs dgeqr2 at these sizes) to the forward error of a
    backward-stable QR, 2 γ_{mn} cond(A) ‖A‖, with the same signs on the diagonal; zero below it."""
    rng = np.random.default_rng(sum(shape))
    a = rng.standard_normal(shape) * np.logspace(0, -6, shape[1])[None, :]      # columns of unequal scale
    r, ref = qr_r(a), dgeqrf_r(a)
    m, n = shape
    k = min(m, n)
    tol = 2 * gamma(m * n) * np.linalg.cond(a[:, :k]) * np.linalg.norm(a, 2)
    assert np.max(np.abs(r - ref)) <= tol, (np.max(np.abs(r - ref)), tol)
    np.testing.assert_array_equal(np.sign(np.diag(r)), np.sign(np.diag(ref)))
    assert np.all(np.tril(r, -1) == 0.0)
    np.testing.assert_allclose(r.T @ r, a.T @ a, rtol=0, atol=4 * gamma(m * n) * np.linalg.norm(a, 2) ** 2)


def test_householder_r_leaves_a_column_zero_below_its_diagonal_and_skips_known_zero_rows():
    """A column already zero below the diagonal is not reflected (τ = 0, its sign kept, as dlarfg); the
    ``stop``/``split`` short cut gives the dense result bit for bit when the rows it skips are zero."""
    rng = np.random.default_rng(5)
    a = rng.standard_normal((10, 6))
    a[1:, 0] = 0.0
    a[0, 0] = -2.0
    r = qr_r(a)
    assert r[0, 0] == -2.0 and np.all(r[0] == a[0])
    b = rng.standard_normal((12, 6))
    b[9:, :4] = 0.0                                   # the bias-noise rows of the prediction: zero left of split
    np.testing.assert_array_equal(qr_r(b, stop=9, split=4), qr_r(b))


def _update_reference(low: np.ndarray, s: np.ndarray, z: np.ndarray, flip: np.ndarray | None = None):
    """The reference's update of IteratedSmoother.solve (LAPACK QR, inverse of S^½), with the columns of the
    factor optionally multiplied by ``flip`` (±1): another orthogonal Θ of the array algorithm."""
    n = low.shape[0]
    pre = np.zeros((4 + n, 4 + n))
    pre[:4, :4] = np.eye(4)
    pre[:4, 4:] = low[:4]
    pre[4:, 4:] = low
    post = _triangular(pre.T).T
    if flip is not None:
        post = post * flip[None, :]
    root, kbar = post[:4, :4], post[4:, :4]
    inv_root = np.linalg.inv(root)
    a = inv_root @ (z - s[:4])
    return kbar @ inv_root, inv_root.T @ a, s + kbar @ a, post[4:, 4:]


def test_measurement_update_gives_the_gain_and_weighted_innovation_whatever_the_signs():
    """K = K̄ S^{-½} and S⁻¹ν are invariant under Θ → Θ D (D = diag(±1)): the reference with flipped signs
    gives the same; the kernel (its own signs, triangular solves) gives them too, and they are the closed
    forms K = P Hᵀ S⁻¹, S = H P Hᵀ + I (normalized R = I) to the error of forming P, S (γ_n ‖P‖ cond(S))."""
    rng = np.random.default_rng(8)
    n = 24
    low = np.tril(rng.standard_normal((n, n))) * np.logspace(0, -5, n)[None, :]
    low[np.diag_indices(n)] *= np.sign(rng.standard_normal(n))          # factor with mixed signs
    s, z = rng.standard_normal(n), rng.standard_normal(4)
    gain, weighted, s_new, low_new = _update_reference(low, s, z)
    for seed in range(3):
        flip = np.where(np.random.default_rng(seed).random(4 + n) < 0.5, -1.0, 1.0)
        g2, w2, s2, l2 = _update_reference(low, s, z, flip)
        np.testing.assert_allclose(g2, gain, rtol=0, atol=8 * gamma(n) * np.max(np.abs(gain)))
        np.testing.assert_allclose(w2, weighted, rtol=0, atol=8 * gamma(n) * np.max(np.abs(weighted)))
        np.testing.assert_allclose(l2 @ l2.T, low_new @ low_new.T, rtol=0, atol=8 * gamma(n) * np.max(np.abs(low)) ** 2)
    upper, s_k = np.ascontiguousarray(low.T), s.copy()
    gain_t, weighted_k = np.empty((4, n)), np.empty(4)
    measurement_update(upper, s_k, z, np.empty((8, 4 + n)), np.empty(3 * n), gain_t, weighted_k)
    p = low @ low.T
    big_s = p[:4, :4] + np.eye(4)
    cond = np.linalg.cond(big_s)
    tol = 8 * gamma(n) * cond
    np.testing.assert_allclose(gain_t.T, gain, rtol=0, atol=tol * np.max(np.abs(gain)))
    np.testing.assert_allclose(weighted_k, weighted, rtol=0, atol=tol * np.max(np.abs(weighted)))
    np.testing.assert_allclose(s_k, s_new, rtol=0, atol=tol * np.max(np.abs(s_new)))
    np.testing.assert_allclose(gain_t.T, np.linalg.solve(big_s, p[:4]).T, rtol=0, atol=tol * np.max(np.abs(gain)))
    np.testing.assert_allclose(weighted_k, np.linalg.solve(big_s, z - s[:4]), rtol=0,
                               atol=tol * np.max(np.abs(weighted)))
    # the updated factor: Uᵀ U = P − K S Kᵀ, and only its first 4 rows changed
    np.testing.assert_array_equal(upper[4:], low.T[4:])
    np.testing.assert_allclose(upper.T @ upper, p - gain @ big_s @ gain.T, rtol=0, atol=tol * np.max(np.abs(p)))
    assert np.all(np.tril(upper, -1) == 0.0)


def _response(sm: IteratedSmoother, lin, ref, scale):
    """Δ_u of the module docstring: the largest change of the reference's outputs (in the units of ``_distance``)
    over two random relative perturbations of u of every input of the linear model."""
    out = np.zeros(5)
    for seed in range(2):
        rng = np.random.default_rng(seed)
        perturbed = lin._replace(**{f: getattr(lin, f) * (1.0 + U * rng.standard_normal(getattr(lin, f).shape))
                                    for f in ("top", "g_nav", "offset", "z")})
        out = np.maximum(out, _distance(ref, sm.solve(perturbed), scale))
    return out


def _distance(a, b, sigma):
    """(θ̃ in σ̃, P̃_θθ in σ̃_i σ̃_j, ũ, b̃_0, θ̃_{0|N} in σ̃): the largest differences of two passes."""
    (ca, cov_a, ta), (cb, cov_b, tb) = a, b
    return np.array([np.max(np.abs(ca.theta - cb.theta) / sigma), np.max(np.abs(cov_a - cov_b) / np.outer(sigma, sigma)),
                     np.max(np.abs(ca.u - cb.u), initial=0.0), np.max(np.abs(ca.bias0 - cb.bias0), initial=0.0),
                     np.max(np.abs(ta - tb) / sigma)])


@needs_numba
@pytest.mark.parametrize("noise, steps", [(NAV_GRADE, 1500), (WITH_BIAS, 600)], ids=["nav grade", "bias instability"])
def test_compiled_pass_equals_the_numpy_solve_to_its_round_off(noise, steps):
    """On real linearizations (from θ = 0 and about the MAP), every output of the compiled pass within
    2 √(m n) Δ_u of the reference's (module docstring; m × n = (n + n_w + n_b) × n, the prediction's QR)."""
    sm = IteratedSmoother(SITE, X0, 1.0, steps, noise=noise)
    _, z = record(noise, steps, sm.truth, seed=steps)
    assert sm.nb == (5 if noise is WITH_BIAS else 0)
    start = sm._zero_controls()
    mapped = sm._zero_controls(sm.estimate(z).theta)
    for c in (start, mapped):
        lin = sm.linearize(c, z)
        ref, new = sm.solve(lin), sm.smooth(lin)
        sigma = np.sqrt(np.diag(ref[1]))
        response = _response(sm, lin, ref, sigma)
        factor = 2 * math.sqrt((sm.n + sm.nw + sm.nb) * sm.n)
        distance = _distance(ref, new, sigma)
        print(f"n = {sm.n}: |compiled − numpy| {distance}, Δ_u {response}, ratio {distance / np.maximum(response, 1e-300)}")
        assert np.all(distance <= factor * response), (distance, factor * response)
        assert np.all(distance[[0, 1, 4]] < 1e-9)      # an absolute sanity bound: θ̃ and P̃ to 1e-9 σ
        np.testing.assert_array_equal(new[1], new[1].T)


@needs_numba
@pytest.mark.parametrize("noise, steps", [(NAV_GRADE, 1500), (WITH_BIAS, 600)], ids=["nav grade", "bias instability"])
def test_estimate_with_the_compiled_pass_is_the_reference_estimate(noise, steps):
    """The whole Gauss–Newton iteration with the compiled pass: same iterations, θ̂ within 1e-6 σ and σ within
    1e-9 relative of the estimate with the numpy solve (the passes differ by ~1e-11 σ, above)."""
    sm = IteratedSmoother(SITE, X0, 1.0, steps, noise=noise)
    theta, z = record(noise, steps, sm.truth, seed=steps + 1)
    res = sm.estimate(z)
    reference = IteratedSmoother(SITE, X0, 1.0, steps, noise=noise)
    reference.smooth = reference.solve                # the numpy reference path of estimate()
    ref = reference.estimate(z)
    assert res.converged and ref.converged and res.iterations == ref.iterations and res.passes == ref.passes
    assert np.all(np.abs(res.theta - ref.theta) <= 1e-6 * ref.sigma), (res.theta - ref.theta) / ref.sigma
    np.testing.assert_allclose(res.sigma, ref.sigma, rtol=1e-9)
    np.testing.assert_allclose(res.cost, ref.cost, rtol=1e-12)
    np.testing.assert_allclose(res.noise, ref.noise, rtol=0, atol=1e-6 * np.max(np.abs(ref.noise)))


def test_without_numba_smooth_is_solve():
    """GINSCAL_NO_NUMBA=1: the compiled pass is not used; smooth() returns solve()'s arrays bit for bit."""
    code = (
        "import numpy as np\n"
        "from ginscal.components import compiled\n"
        "from ginscal.components.models.platform import TrueModelModel\n"
        "from ginscal.components.estimation.smoother import IteratedSmoother, NoiseModel\n"
        "assert not compiled.AVAILABLE\n"
        "m = TrueModelModel()\n"
        "sm = IteratedSmoother(m.site, m.x.copy(), 1.0, 30, noise=NoiseModel(gyro_random_walk=1e-7,"
        " accel_random_walk=1e-4, gyro_bias_instability=1e-8))\n"
        "lin = sm.linearize(sm._zero_controls(), np.zeros((31, 4)))\n"
        "a, b = sm.smooth(lin), sm.solve(lin)\n"
        "assert np.array_equal(a[0].u, b[0].u) and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])\n"
        "print('ok')\n")
    env = {**os.environ, compiled.DISABLE_VARIABLE: "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_bias_path_is_the_numpy_recursion_bit_for_bit():
    """biases(): the compiled recursion gives the numpy loop's bits (same products and sum, no FMA)."""
    sm = IteratedSmoother(SITE, X0, 1.0, 400, noise=WITH_BIAS)
    rng = np.random.default_rng(12)
    c = sm._zero_controls()._replace(bias0=rng.standard_normal(sm.nb), u=rng.standard_normal((400, sm.nw + sm.nb)))
    gain = np.sqrt(1.0 - sm.decay ** 2)
    ref = np.empty((400, sm.nb))
    ref[0] = c.bias0
    for k in range(399):
        ref[k + 1] = sm.decay * ref[k] + gain * c.u[k, sm.nw:]
    np.testing.assert_array_equal(sm.biases(c), ref)


@needs_numba
def test_compiled_runs_are_the_step_by_step_runs_bit_for_bit():
    """trajectory() and linearize(): one compiled call each, the bits of ins.step / tangent_step called step by
    step with apply_injections after each, here with later injections (two due at the same point, in order,
    one between points)."""
    steps = 300
    injections = (Injection(100.0, 1.5, -2.0), Injection(100.0, 0.1, 0.3), Injection(250.5, -0.7, 0.0))
    sm = IteratedSmoother(SITE, X0, 1.0, steps, noise=WITH_BIAS, injections=injections)
    rng = np.random.default_rng(21)
    c = sm._zero_controls(rng.standard_normal(11) * PRIOR)._replace(
        bias0=rng.standard_normal(sm.nb), u=rng.standard_normal((steps, sm.nw + sm.nb)))
    v = sm.step_errors(c)
    x = np.empty((steps + 1, 8))
    xt, phi, gam = x.copy(), np.empty((steps, 8, 8)), np.empty((steps, 8, 11))
    x[0] = xt[0] = X0
    y = np.empty(8)
    for k in range(steps):
        x[k + 1] = apply_injections(ins.step(x[k].copy(), 1.0, 1, SITE.as_array(), v[k]), injections, k * 1.0, k + 1.0)
        tangent_step(xt[k], 1.0, 1, SITE.as_array(), v[k], y, phi[k], gam[k])
        xt[k + 1] = apply_injections(y, injections, k * 1.0, k + 1.0)
    np.testing.assert_array_equal(sm._events, [[100, 1.5, -2.0], [100, 0.1, 0.3], [251, -0.7, 0.0]])
    np.testing.assert_array_equal(sm.trajectory(c), x)
    lin = sm.linearize(c, np.zeros((steps + 1, 4)))
    np.testing.assert_array_equal(lin.x, xt)
    np.testing.assert_array_equal(lin.phi, phi)
    np.testing.assert_array_equal(lin.gamma, gam)
