"""Kalman numerics: series discretization against scipy, Joseph update, health checks (docs/design.md §4)."""
import math

import numpy as np
import pytest
import scipy.linalg

from ginscal.components.physics import earth, error_model as em, ins
from ginscal.components.estimation import kalman as km
from rounding import gamma
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import TABLE1_SIGMA, SensorErrors

SITE = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
OMEGA_S = earth.schuler_frequency(PAPER_LATITUDE)
SIGMA = TABLE1_SIGMA.as_array()


def natural_scales(case):
    """Scales D of the error states in which every entry of D⁻¹ A11 D is a rate [rad/s].

    δV: 1 m/s; δL, δl: 1/(R ω_s) (so δL̇ = δV/R has entry ω_s); δq: ω_s/(2g)
    (δV̇ = 2g δq); ε: ω_s/g; the sensor errors: their Table 1 σ.
    """
    r = earth.A
    att = [OMEGA_S / SITE.gravity] * 3 if case == 1 else [OMEGA_S / (2.0 * SITE.gravity)] * 4
    return np.array([1.0 / (r * OMEGA_S)] * 2 + [1.0, 1.0] + att + list(SIGMA))


@pytest.fixture(scope="module")
def system_matrices():
    """(case, t, F) along the paper's test, cases 1 and 2."""
    x0 = ins.initial_state(SITE, 0.0, PAPER_V0_EAST)
    traj = ins.integrate(x0, 1.0, 5100, SITE, SensorErrors())
    out = []
    for t in range(0, 5100, 300):
        xt = traj[t]
        fx, fy, _ = ins.specific_force_platform(xt[4:], SITE.gravity)
        ref = em.reference_point(SITE, xt[0], xt[2], xt[3], xt[4:], fx, fy)
        for case in (1, 2):
            n = len(em.state_names(case))
            out.append((case, t, em.system_matrix(np.zeros((n, n)), ref, case)))
    return out


def matrix(system_matrices, case, t):
    return next(f for c, tt, f in system_matrices if c == case and tt == t)


def scaled(m, d):
    """D⁻¹ M D for the leading (n, k) block M of an (N, N) matrix."""
    return m * d[None, :m.shape[1]] / d[:m.shape[0], None]


def test_scaled_norm_of_the_dynamics_is_a_few_schuler_frequencies(system_matrices):
    """|F h| is small for h = 1 s in the natural scaling: ‖D⁻¹ A11 D‖∞ ≤ RATE_BOUND."""
    norms = [np.abs(scaled(f[:n, :n], natural_scales(min(case, 2)))).sum(axis=1).max()
             for case, _, f in system_matrices for n in [len(em.nav_names(case))]]
    assert max(norms) <= km.RATE_BOUND
    assert max(norms) > OMEGA_S  # the Schuler loop is in it


@pytest.mark.parametrize("h", [1.0, 10.0, 60.0])
def test_transition_series_equals_scipy_expm(system_matrices, h):
    """The truncated series against scipy.linalg.expm, in the natural scaling of the states.

    The remainder bound for N = series_terms(h) terms is 1e-15; scipy's own
    round-off in the same scaling is ~1e-15, hence the 1e-14 tolerance. One
    term fewer is visibly worse at h = 1 s (the order is not oversized).
    """
    terms = km.series_terms(h)
    worst = worst_short = 0.0
    for case, _, f in system_matrices:
        n = len(em.nav_names(case))
        d = natural_scales(min(case, 2))
        exact = scipy.linalg.expm(f * h)
        worst = max(worst, np.abs(scaled(km.transition_top(f[:n], h, terms) - exact[:n], d)).max())
        worst_short = max(worst_short, np.abs(scaled(km.transition_top(f[:n], h, terms - 1) - exact[:n], d)).max())
    assert worst < 1e-14
    if h == 1.0:
        assert worst_short > 10.0 * worst


def test_series_terms():
    assert km.series_terms(0.0) == 0
    assert km.series_terms(1.0) == 4
    assert km.series_terms(10.0) > km.series_terms(1.0)
    a = km.RATE_BOUND * 1.0
    assert a ** 5 / math.factorial(5) * math.exp(a) <= km.SERIES_TOLERANCE
    with pytest.raises(ValueError, match="too long"):
        km.series_terms(1000.0)


def test_expm_series_against_scipy(system_matrices):
    f = matrix(system_matrices, 2, 600)
    a11 = f[:8, :8]
    np.testing.assert_allclose(km.expm_series(a11 * 1.0, 8), scipy.linalg.expm(a11), rtol=1e-13, atol=1e-16)


def test_van_loan_process_noise_equals_the_integral(system_matrices):
    """Q_d = ∫₀ʰ e^{Aτ} Qc e^{Aᵀτ} dτ: Van Loan by series against Simpson quadrature with scipy expm."""
    f = matrix(system_matrices, 2, 600)
    a11 = f[:8, :8]
    ref = em.reference_point(SITE, SITE.latitude, 10.0, -400.0, (0.99, 0.05, 0.1, 0.05), 0.9, -1.0)
    qc = em.process_noise_density(ref, 2, 1e-3, 1e-7)
    for h in (1.0, 20.0):
        tau = np.linspace(0.0, h, 41)  # Simpson: error ~ (ω h / 40)⁴ / 180 relative, ω ~ 2e-3 rad/s
        values = [scipy.linalg.expm(a11 * s) @ qc @ scipy.linalg.expm(a11 * s).T for s in tau]
        weights = np.ones(41)
        weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
        expected = np.tensordot(weights * (h / 120.0), np.array(values), axes=1)
        got = km.van_loan_process_noise(a11, qc, h, km.series_terms(h))
        d = np.sqrt(np.maximum(np.diag(expected), 1e-300))
        np.testing.assert_array_less(np.abs(got - expected) / np.outer(d, d), 1e-9)
        np.testing.assert_array_equal(got, got.T)
    np.testing.assert_allclose(np.diag(km.van_loan_process_noise(a11, qc, 1e-3, 3))[2], 1e-9, rtol=1e-6)


def random_covariance(rng, size, rank=None):
    a = rng.normal(size=(size, rank or size)) * np.logspace(-6, 0, size)[:, None]
    return a @ a.T


def test_joseph_update_equals_the_standard_form():
    rng = np.random.default_rng(0)
    p = random_covariance(rng, 19)
    x = rng.normal(size=19)
    z = rng.normal(size=4)
    r = np.diag([0.3, 0.2, 0.5, 0.1])
    h = np.eye(4, 19)
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    x_std = x + k @ (z - h @ x)
    p_std = (np.eye(19) - k @ h) @ p
    x_new, p_new, nu, nis = km.joseph_update(x, p, z, r)
    np.testing.assert_allclose(x_new, x_std, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(p_new, p_std, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(nu, z - x[:4])
    assert nis == pytest.approx((z - x[:4]) @ np.linalg.solve(s, z - x[:4]), rel=1e-12)


def test_joseph_update_keeps_a_singular_prior_semi_definite():
    """An informative update of a rank-deficient P stays PSD (P0 of the filter is singular)."""
    rng = np.random.default_rng(1)
    p = random_covariance(rng, 19, rank=11)
    _, p_new, _, _ = km.joseph_update(np.zeros(19), p, np.zeros(4), np.diag([1e-14] * 4))
    km.check_covariance(km_symmetric(p_new))


def km_symmetric(p):
    q = p.copy()
    km.symmetrize(q)
    np.testing.assert_array_equal(q, q.T)
    return q


def test_joseph_update_refuses_an_indefinite_innovation_covariance():
    with pytest.raises(km.FilterHealthError, match="innovation covariance S"):
        km.joseph_update(np.zeros(5), np.eye(5), np.zeros(2), np.diag([-2.0, 1.0]))


def test_propagate_covariance_equals_full_product(system_matrices):
    f = matrix(system_matrices, 2, 2400)
    rng = np.random.default_rng(2)
    p = random_covariance(rng, 19)
    phi = scipy.linalg.expm(f)
    phi[8:] = np.eye(19)[8:]  # exactly [0 I], as propagate_covariance takes it (expm leaves 1e-16 there)
    p_struct = p.copy()
    km.propagate_covariance(p_struct, phi[:8])
    full = phi @ p @ phi.T
    # Two orders of the same sums: each triple product is within 2 γ_N |Φ||P||Φᵀ| of the exact one
    # (N = 19 terms a sum, γ_N = N u / (1 − N u); Higham, Accuracy and Stability of Numerical
    # Algorithms, 2nd ed., §3.5), whatever order BLAS or the loops of linalg.matmul take.
    bound = 4.0 * gamma(19) * (np.abs(phi) @ np.abs(p) @ np.abs(phi).T)
    assert np.all(np.abs(p_struct - full) <= bound)
    np.testing.assert_array_equal(p_struct[8:, 8:], p[8:, 8:])  # random constants untouched


def test_check_covariance_accepts_what_the_filter_has():
    """Zero navigation block (P0), rank deficiency, decades of scale."""
    p0 = np.diag([0.0] * 8 + list(SIGMA ** 2))
    km.check_covariance(p0, "P0")
    km.check_covariance(random_covariance(np.random.default_rng(3), 19, rank=11) * 1e-12)


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("mutate, message", [
    (lambda p: p.__setitem__((3, 5), np.nan), "not finite"),
    (lambda p: p.__setitem__((7, 7), np.inf), "not finite"),
    (lambda p: p.__setitem__((2, 2), -1e-3 * p[2, 2]), "negative variance .* of d_v_north"),
    (lambda p: p.__setitem__((1, 4), p[1, 4] + 1e-3 * math.sqrt(p[1, 1] * p[4, 4])), "not symmetric"),
    (lambda p: (p.__setitem__((9, 12), 1.5 * math.sqrt(p[9, 9] * p[12, 12])),
                p.__setitem__((12, 9), 1.5 * math.sqrt(p[9, 9] * p[12, 12]))),
     "not positive semi-definite: its scaled matrix has eigenvalue -0.* mostly (gyro_bias_y|mass_unbalance_sx)"),
])
def test_check_covariance_rejects(mutate, message):
    p = random_covariance(np.random.default_rng(4), 19)
    mutate(p)
    with pytest.raises(km.FilterHealthError, match=f"covariance P .*{message}"):
        km.check_covariance(p, "P", em.state_names(2), km.state_groups(em.vector_groups(2)))


def test_grouped_scale_measures_a_vector_against_its_largest_component():
    p = np.diag([4.0, 1.0, 9.0, 2.0, 1e-6, 5.0])
    groups = km.state_groups([0, 0, 1, 1, 2, 3])
    np.testing.assert_array_equal(groups.starts, [0, 2, 4, 5])
    np.testing.assert_array_equal(km.covariance_scale(p, groups), [4, 4, 9, 9, 1e-6, 5])
    np.testing.assert_array_equal(km.covariance_scale(p), np.diag(p))


def test_check_finite_names_the_quantity():
    with pytest.raises(km.FilterHealthError, match=r"state estimate is not finite \(entry 2 of 4 is nan\)"):
        km.check_finite(np.array([0.0, 1.0, np.nan, 2.0]), "state estimate")
    assert issubclass(km.FilterHealthError, ValueError)


def test_a_round_off_sized_negative_variance_of_a_group_member_is_healthy():
    """δq0's variance is round-off (−1.7e-12 of its group's was seen at 70° latitude): not a defect."""
    p = random_covariance(np.random.default_rng(5), 19)
    groups = km.state_groups(em.vector_groups(2))
    q_group = p[4:8, 4:8].diagonal().max()
    p[4, :] = p[:, 4] = 0.0
    p[4, 4] = -1e-19 * q_group
    km.check_covariance(p, "P", em.state_names(2), groups)
    p[4, 4] = -1e-6 * q_group
    with pytest.raises(km.FilterHealthError, match="negative variance .* of d_q0"):
        km.check_covariance(p, "P", em.state_names(2), groups)


def test_correlation_coefficients_recover_the_correlations_a_covariance_is_made_of():
    """P = D C D with known C and σ: ρ_ij = C_ij; a zero or round-off-negative variance gives 0."""
    rng = np.random.default_rng(8)
    a = rng.standard_normal((6, 6))
    cov = a @ a.T
    c = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    sigma = np.array([3e-9, 1.0, 4e-4, 2e3, 7e-7, 5e-2])
    p = c * np.outer(sigma, sigma)
    rows, cols = np.triu_indices(6, 1)
    np.testing.assert_allclose(km.correlation_coefficients(p, rows, cols), c[rows, cols], rtol=1e-14, atol=0.0)
    p[2, :] = p[:, 2] = 0.0
    p[4, 4] = -1e-30
    got = km.correlation_coefficients(p, rows, cols)
    touched = np.isin(rows, (2, 4)) | np.isin(cols, (2, 4))
    assert np.all(got[touched] == 0.0)
    np.testing.assert_allclose(got[~touched], c[rows, cols][~touched], rtol=1e-14, atol=0.0)
    assert km.correlations(p, list(zip(rows.tolist(), cols.tolist()))) == got.tolist()
