"""Posterior Cramér–Rao bound with every noise of the scenario (docs/design.md §4b).

Every tolerance is derived in the test that uses it; ε = 2.2e-16.
"""
import math

import numpy as np
import pytest
from scipy import stats

from ginscal.components.estimation import observability as ob, posterior_bound as pb
from ginscal.components.physics import ins, ins_tangent
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import TABLE1_SIGMA
from ginscal.components.units import si_value

SITE = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
X0 = ins.initial_state(SITE, 0.0, PAPER_V0_EAST)
PRIOR = TABLE1_SIGMA.as_array()
EPS = float(np.finfo(float).eps)

ARW = si_value("0.003", "deg/√h")
VRW = si_value("10", "µg/√Hz")
GYRO_BI = si_value("0.003", "deg/h")
ACCEL_BI = si_value("10", "µg")
SINGLE = {
    "ARW": pb.NoiseModel(gyro_random_walk=ARW),
    "VRW": pb.NoiseModel(accel_random_walk=VRW),
    "gyro BI": pb.NoiseModel(gyro_bias_instability=GYRO_BI, gyro_bias_correlation_time=300.0),
    "accel BI": pb.NoiseModel(accel_bias_instability=ACCEL_BI, accel_bias_correlation_time=200.0),
}
"""Quantization + one source, each large enough to dominate the 600-s bound of some parameter (checked in the
Monte Carlo test), τ short enough that b is not a constant bias over the test."""
STRONG = pb.NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW,
                       gyro_bias_instability=GYRO_BI, gyro_bias_correlation_time=300.0,
                       accel_bias_instability=ACCEL_BI, accel_bias_correlation_time=200.0)
"""Every source of :data:`SINGLE` together."""
_FIELD = {"ARW": "gyro_random_walk", "VRW": "accel_random_walk", "gyro BI": "gyro_bias_instability",
          "accel BI": "accel_bias_instability"}


def _normalized_eigenvalues(cov):
    return np.linalg.eigvalsh(cov / np.outer(PRIOR, PRIOR))


# --- 1. zero process noise: the PCRB is the Bayesian CRB of observability.py --------------------------------

@pytest.fixture(scope="module")
def paper_5000():
    steps = 5000
    lin = pb.linearize(SITE, X0, 1.0, steps, 1)
    bound = pb.bound_of_linearization(lin, pb.QUANTIZATION_ONLY, record_every=500)
    return steps, lin, bound


def test_zero_process_noise_equals_the_bayesian_crb(paper_5000):
    """At zero process noise (E1)–(E5) is z_k = H S_k θ + v_k, the model of docs/design.md §4b, so the filter's
    covariance of θ is (J + P_θ⁻¹)⁻¹ exactly; what differs is round-off.

    Tolerance: observability's SVD bound is good to ~ε √cond (its docstring). The square-root filter
    perturbs each row of S by ~n ε relative per QR (Householder column-wise backward stability, n = 23 the
    pre-array size) at each of N steps, independently, and the θ covariance amplifies a relative perturbation
    of the data by at most √cond of the whitened, prior-normalized problem: tol = √N n ε √cond
    (≈ 1.3e-9 at 5000 s of the paper's test, cond = 3.6e7). Measured: 2.5e-11, the same (2–4e-11) whatever
    the scale of δq in the normalized coordinates, i.e. round-off, not a modelling difference.
    """
    steps, lin, bound = paper_5000
    _, s = ob.sensitivities(SITE, X0, 1.0, steps, 1, np.zeros(11))
    r = ob.measurement_noise()
    crb = ob.crb_from_sensitivities(s[:, :4], r, PRIOR)
    lam = crb.eigenvalues
    cond = (lam[-1] + 1.0) / (lam[0] + 1.0)
    tol = math.sqrt(steps) * 23 * EPS * math.sqrt(cond)
    assert 1e-10 < tol < 1e-8
    err = np.max(np.abs(bound.sigma[-1] / crb.sigma_bayes - 1.0))
    assert err <= tol, f"{err:.2e} > {tol:.2e}"
    np.testing.assert_allclose(bound.covariance, crb.covariance_bayes, rtol=0,
                               atol=tol * np.outer(crb.sigma_bayes, crb.sigma_bayes).max() * 10)
    # over time: the QR-accumulated factor of observability at the same recording times
    upto = (bound.times / 1.0).astype(int)
    sigma_t = ob.bayesian_sigma(ob.information_factor(s[:, :4], r, PRIOR, upto=upto), PRIOR)
    assert np.max(np.abs(bound.sigma / sigma_t - 1.0)) <= tol
    # the information has indeed reached ~1e12 × the prior: the regime the square-root form is for
    assert np.min(bound.ratio()) < 1e-6 and np.max(bound.ratio()) < 2e-4


def test_zero_process_noise_with_substeps_equals_the_crb_of_the_substepped_integrator():
    steps, m = 800, 3
    bound = pb.posterior_bound(SITE, X0, 1.0, steps, m, pb.QUANTIZATION_ONLY, record_every=steps)
    _, s = ob.sensitivities(SITE, X0, 1.0, steps, m, np.zeros(11))
    crb = ob.crb_from_sensitivities(s[:, :4], ob.measurement_noise(), PRIOR)
    cond = (crb.eigenvalues[-1] + 1.0) / (crb.eigenvalues[0] + 1.0)
    tol = math.sqrt(steps * m) * 23 * EPS * math.sqrt(cond)
    assert np.max(np.abs(bound.sigma[-1] / crb.sigma_bayes - 1.0)) <= tol


def test_linearization_chains_to_the_communication_step():
    """The per-sub-step Jacobians multiply to step_tangent's (h, m) ones (the same RK4 stages in the same order)."""
    lin = pb.linearize(SITE, X0, 2.0, 5, 4)
    x = X0
    for k in range(5):
        y, phi, gamma = ins_tangent.step_tangent(x, 2.0, 4, SITE, np.zeros(11))
        p, g = np.eye(8), np.zeros((8, 11))
        for j in range(4):
            p, g = lin.phi[k, j] @ p, lin.phi[k, j] @ g + lin.gamma[k, j]
        np.testing.assert_array_equal(lin.x[k + 1], y)
        np.testing.assert_allclose(p, phi, rtol=0, atol=1e-13 * np.abs(phi).max())
        np.testing.assert_allclose(g, gamma, rtol=0, atol=1e-13 * np.abs(gamma).max())
        x = y


# --- 2. Monte Carlo of the linear-Gaussian model --------------------------------------------------------------

def _simulate_and_filter(steps, m, noise, runs, seed):
    """Independent of the module: draw θ, b, w, v per (E1)–(E5) in SI from step_tangent's sub-step Jacobians,
    estimate with a conventional (Joseph-form) Kalman filter on [δx, θ, b] and return θ̂ − θ at the end (runs, 11)
    and the filter's own covariance of θ. θ is constant, so the smoother's θ at the end is the filter's."""
    rng = np.random.default_rng(seed)
    hs = 1.0 / m
    cols = pb.BIAS_COLUMNS
    white = np.array([noise.gyro_random_walk] * 3 + [noise.accel_random_walk] * 2) / math.sqrt(hs)
    sb = np.array([noise.gyro_bias_instability] * 3 + [noise.accel_bias_instability] * 2)
    tau = np.array([noise.gyro_bias_correlation_time] * 3 + [noise.accel_bias_correlation_time] * 2)
    a = np.exp(-hs / tau)
    r = np.array([noise.position_quantum] * 2 + [noise.velocity_quantum] * 2) ** 2 / 12.0
    # truth
    theta = rng.standard_normal((runs, 11)) * PRIOR
    b = rng.standard_normal((runs, 5)) * sb
    dx = np.zeros((runs, 8))
    # filter: state [δx, θ, b] scaled by d (SI = d · normalized)
    db = np.where(sb > 0.0, sb, 1.0)         # b of an absent source: 0, carried with variance 0
    d = np.concatenate([np.sqrt(r), np.full(4, 1e-5), PRIOR, db])
    n = 24
    p = np.diag(np.concatenate([np.zeros(8), np.ones(11), (sb / db) ** 2]))
    est = np.zeros((runs, n))
    x = X0
    for _ in range(steps):
        for _ in range(m):
            x_next, phi, gamma = ins_tangent.step_tangent(x, hs, 1, SITE, np.zeros(11))
            w = rng.standard_normal((runs, 5)) * white
            dx = dx @ phi.T + theta @ gamma.T + (b + w) @ gamma[:, cols].T
            b = a * b + rng.standard_normal((runs, 5)) * sb * np.sqrt(1.0 - a * a)
            f = np.zeros((n, n))           # SI transition of [δx, θ, b]
            f[:8, :8], f[:8, 8:19], f[:8, 19:] = phi, gamma, gamma[:, cols]
            f[8:19, 8:19] = np.eye(11)
            f[19:, 19:] = np.diag(a)
            g = np.zeros((n, 10))
            g[:8, :5] = gamma[:, cols] * white
            g[19:, 5:] = np.diag(sb * np.sqrt(1.0 - a * a))
            fn = f * d[None, :] / d[:, None]   # normalized
            gn = g / d[:, None]
            p = fn @ p @ fn.T + gn @ gn.T
            est = est @ fn.T
            x = x_next
        z = dx[:, :4] + rng.standard_normal((runs, 4)) * np.sqrt(r)
        hn = np.zeros((4, n))
        hn[:, :4] = np.diag(d[:4])
        s = hn @ p @ hn.T + np.diag(r)
        k = np.linalg.solve(s, hn @ p).T
        est = est + (z - est @ hn.T) @ k.T
        ikh = np.eye(n) - k @ hn
        p = ikh @ p @ ikh.T + k @ np.diag(r) @ k.T
        p = 0.5 * (p + p.T)
    return est[:, 8:19] * PRIOR - theta, p[8:19, 8:19] * np.outer(PRIOR, PRIOR)


@pytest.fixture(scope="module")
def lin_600():
    return pb.linearize(SITE, X0, 1.0, 600, 2)


@pytest.mark.parametrize("case", list(SINGLE) + ["all"])
def test_monte_carlo_of_the_linear_gaussian_model_matches_the_bound(lin_600, case):
    """200 runs of 600 s with 2 sub-steps per second, quantization + one source (or all: STRONG).

    The estimator is the optimal linear (Kalman) estimator of the linear-Gaussian model, so its error
    e = θ̂ − θ is N(0, P) with P the PCRB if the module's bound is right. Then, per parameter,
    Σ_runs e_i²/P_ii ~ χ²(200) and, for all 11 together, Σ_runs eᵀP⁻¹e ~ χ²(2200). Each statistic is tested
    against its two-sided interval at α = 1e-3/12 (Bonferroni over the 12 tests: family-wise false alarm
    ≤ 1e-3 per case; seeded, so the outcome is fixed). The per-parameter interval is the empirical σ²
    within [0.654, 1.443] × the bound (σ within −19 %/+20 %), the NEES per run within [9.74, 12.35].
    Resolution: in each single-source case, doubling (halving) the source's variance moves the bound of
    some parameter's σ² beyond hi (below lo) (checked: ×1.75 and ×0.53–0.56 at these levels), so a
    factor-2 error in how a source enters (e.g. N² h instead of N²/h at h = 0.5 s) fails that case.
    """
    steps, m, runs = 600, 2, 200
    alpha = 1e-3 / 12
    lo, hi = stats.chi2.ppf(alpha / 2, runs) / runs, stats.chi2.ppf(1 - alpha / 2, runs) / runs
    noise = STRONG if case == "all" else SINGLE[case]
    bound = pb.bound_of_linearization(lin_600, noise, record_every=steps)
    q_only = pb.bound_of_linearization(lin_600, pb.NoiseModel(), record_every=steps).sigma[-1]
    assert np.sum(bound.sigma[-1] > 5.0 * q_only) >= 3                 # the source dominates some parameters
    if case != "all":      # (together the sources mask one another; each is resolved in its own case)
        for factor, outside in ((2.0, lambda v: np.max(v) > hi), (0.5, lambda v: np.min(v) < lo)):
            other = noise._replace(**{_FIELD[case]: math.sqrt(factor) * getattr(noise, _FIELD[case])})
            s = pb.bound_of_linearization(lin_600, other, record_every=steps).sigma[-1]
            assert outside((s / bound.sigma[-1]) ** 2), factor

    err, p_kf = _simulate_and_filter(steps, m, noise, runs, seed=20261224 + len(case))
    # the test's own conventional filter agrees with the module's square-root one (same model, other algebra)
    np.testing.assert_allclose(np.sqrt(np.diag(p_kf)), bound.sigma[-1], rtol=1e-6)
    per_param = np.sum(err ** 2, axis=0) / np.diag(bound.covariance) / runs
    assert np.all((per_param > lo) & (per_param < hi)), (per_param, lo, hi)
    nees = np.sum(err * np.linalg.solve(bound.covariance, err.T).T)
    lo, hi = stats.chi2.ppf(alpha / 2, runs * 11), stats.chi2.ppf(1 - alpha / 2, runs * 11)
    assert lo < nees < hi, (nees / runs, lo / runs, hi / runs)


# --- 3. monotonic in every noise ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def lin_1200():
    return pb.linearize(SITE, X0, 1.0, 1200, 1)


def test_more_noise_never_lowers_the_bound(lin_1200):
    """Adding independent noise (a larger source) can only lose information: the bound is non-decreasing in
    each σ, at every time. Round-off allowance 1e-9 relative (the filter is good to ~1e-11, test 1)."""
    base = pb.NAVIGATION_GRADE_BIAS_INSTABILITY
    ref = pb.bound_of_linearization(lin_1200, base, record_every=100)
    for field in ("position_quantum", "velocity_quantum", "gyro_random_walk", "accel_random_walk",
                  "gyro_bias_instability", "accel_bias_instability"):
        more = pb.bound_of_linearization(lin_1200, base._replace(**{field: 2.0 * getattr(base, field)}),
                                         record_every=100)
        assert np.all(more.sigma >= ref.sigma * (1.0 - 1e-9)), field
        assert np.any(more.sigma[-1] > ref.sigma[-1] * (1.0 + 1e-6)), field  # and each matters beyond round-off
        less = pb.bound_of_linearization(lin_1200, base._replace(**{field: 0.5 * getattr(base, field)}),
                                         record_every=100)
        assert np.all(less.sigma <= ref.sigma * (1.0 + 1e-9)), field


def test_error_budget_single_sources_are_below_the_total():
    budget = pb.error_budget(SITE, X0, 1.0, 1200, 1, pb.NAVIGATION_GRADE_BIAS_INSTABILITY)
    assert budget.sigma.shape == (5, 11) and not np.any(np.isnan(budget.sigma))
    assert np.all(budget.sigma <= budget.total[None, :] * (1.0 + 1e-9))
    assert np.all(budget.sigma[0] <= budget.sigma[1:] * (1.0 + 1e-9))     # quantization is in every column
    # limiting = closest to the total = the largest single-source bound
    assert budget.limiting == tuple(pb.SOURCES[i] for i in np.argmax(budget.sigma, axis=0))
    table = budget.table()
    assert "deg/h/g" in table and "µg" in table and "ppm" in table and table.count("\n") == 11 + 3
    # a source absent from the noise is not computed and not a candidate
    nav = pb.error_budget(SITE, X0, 1.0, 200, 1, pb.NAVIGATION_GRADE)
    assert np.all(np.isnan(nav.sigma[3:])) and set(nav.limiting) <= {"quantization", "ARW", "VRW"}


# --- 4. brute-force batch information on a tiny problem --------------------------------------------------------

@pytest.mark.parametrize("m", [1, 3])
def test_recursion_equals_the_batch_posterior_of_the_joint_gaussian(m):
    """30 steps: every unknown ξ = (θ, b_0, w_j, w_b,j) standard normal after scaling, δx and z linear in ξ,
    built sub-step by sub-step from step_tangent directly (no code of the module). The posterior covariance
    of ξ is (I + AᵀA)⁻¹, A the whitened z rows; its θ block × prior is the PCRB at 30 s.

    Tolerance: the batch inverse is good to ~n ε cond(I + AᵀA) (n = the number of unknowns, ≤ 630, a
    Cholesky solve), the recursion to ~√N n ε √cond (test 1); tol = their sum."""
    steps, hs = 30, 1.0 / m
    noise = STRONG
    cols = pb.BIAS_COLUMNS
    white = np.array([noise.gyro_random_walk] * 3 + [noise.accel_random_walk] * 2) / math.sqrt(hs)
    sb, tau = noise.instability()
    a = np.exp(-hs / tau)
    r = noise.measurement_variance()
    n = 11 + 5 + steps * m * 10
    dx = np.zeros((8, n))
    beta = np.zeros((5, n))
    beta[:, 11:16] = np.eye(5)
    rows, col = [], 16
    x = X0
    for _ in range(steps):
        for _ in range(m):
            x, phi, gamma = ins_tangent.step_tangent(x, hs, 1, SITE, np.zeros(11))
            w = np.zeros((5, n))
            w[:, col:col + 5] = np.diag(white)
            dx = phi @ dx
            dx[:, :11] += gamma * PRIOR[None, :]
            dx += gamma[:, cols] @ (sb[:, None] * beta + w)
            beta = a[:, None] * beta
            beta[:, col + 5:col + 10] += np.diag(np.sqrt(1.0 - a * a))
            col += 10
        rows.append(dx[:4] / np.sqrt(r)[:, None])
    amat = np.vstack(rows)
    info = np.eye(n) + amat.T @ amat
    ev = np.linalg.eigvalsh(info)
    cond = ev[-1] / ev[0]
    post = np.linalg.inv(info)[:11, :11] * np.outer(PRIOR, PRIOR)
    bound = pb.posterior_bound(SITE, X0, 1.0, steps, m, noise, record_every=steps)
    tol = n * EPS * cond + math.sqrt(steps * m) * 23 * EPS * math.sqrt(cond)
    assert tol < 1e-6
    assert np.max(np.abs(np.sqrt(np.diag(post)) / bound.sigma[-1] - 1.0)) <= tol
    scale = np.outer(bound.sigma[-1], bound.sigma[-1])
    assert np.max(np.abs(bound.covariance - post) / scale) <= tol


# --- 5. symmetry and definiteness -----------------------------------------------------------------------------

def test_every_covariance_is_symmetric_and_positive_definite(paper_5000, lin_1200):
    """Every recorded covariance of θ: exactly symmetric, and positive definite — a Cholesky factor of the
    prior-normalized matrix exists and its smallest eigenvalue is positive, above round-off (n ε λ_max)."""
    _, _, quant = paper_5000
    cases = [quant, pb.bound_of_linearization(lin_1200, pb.NAVIGATION_GRADE_BIAS_INSTABILITY, record_every=50),
             pb.posterior_bound(SITE, X0, 1.0, 60, 2, STRONG)]
    for bound in cases:
        assert np.all(np.isfinite(bound.covariances)) and np.all(np.isfinite(bound.nav_sigma))
        for c in bound.covariances:
            np.testing.assert_array_equal(c, c.T)
            np.linalg.cholesky(c / np.outer(PRIOR, PRIOR))
            ev = _normalized_eigenvalues(c)
            assert ev[0] > 11 * EPS * ev[-1] and ev[-1] <= 1.0 + 1e-12
        np.testing.assert_allclose(np.sqrt(np.einsum("tii->ti", bound.covariances)), bound.sigma, rtol=1e-12)
        np.testing.assert_array_equal(bound.covariance, bound.covariances[-1])
        assert np.all(np.diff(bound.sigma, axis=0) <= 1e-12 * bound.prior)       # information never lost
        np.testing.assert_array_equal(bound.sigma[0], PRIOR)


def test_bad_noise_is_refused():
    with pytest.raises(ValueError, match="velocity_quantum"):
        pb.posterior_bound(SITE, X0, 1.0, 2, 1, pb.NoiseModel(velocity_quantum=0.0))
    with pytest.raises(ValueError, match="gyro_bias_correlation_time"):
        pb.posterior_bound(SITE, X0, 1.0, 2, 1, pb.NoiseModel(gyro_bias_correlation_time=0.0))
    with pytest.raises(ValueError, match="accel_random_walk"):
        pb.posterior_bound(SITE, X0, 1.0, 2, 1, pb.NoiseModel(accel_random_walk=-1.0))
