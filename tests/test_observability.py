"""Sensitivities, Fisher information and the Cramér–Rao bound (docs/design.md §4b)."""
import math

import numpy as np
import pytest

from ginscal.components.physics import earth, ins
from ginscal.components.estimation import observability as ob
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM, SensorErrors

SITE = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
X0 = ins.initial_state(SITE, 0.0, PAPER_V0_EAST)
PRIOR = TABLE1_SIGMA.as_array()
STEPS = 1000
"""Long enough for the f_x-driven columns (m_ix, m_sy, K_x) to rise far above the trajectory's
round-off: f_x ≈ 0 during the first minutes (the tilt starts about the north axis), so a few
hundred seconds in, a difference quotient of their effect is round-off limited."""


@pytest.fixture(scope="module")
def theta():
    return np.random.default_rng(11).standard_normal(11) * PRIOR


@pytest.fixture(scope="module")
def tangent(theta):
    return ob.sensitivities(SITE, X0, 1.0, STEPS, 1, theta)


def _natural_scale():
    """Row scale making every state component comparable: position × R [m], velocity [m/s],
    quaternion × 2g/ω_s (a tilt ε ≈ 2δq feeds g ε into velocity over 1/ω_s)."""
    radius = math.sqrt(earth.meridian_radius(SITE.latitude) * earth.prime_vertical_radius(SITE.latitude))
    omega_s = math.sqrt(SITE.gravity / radius)
    return np.array([radius, radius, 1.0, 1.0] + [2.0 * SITE.gravity / omega_s] * 4)


def test_trajectory_is_the_ins_integrator_to_round_off(theta, tangent):
    x, s = tangent
    ref = ins.integrate(X0, 1.0, STEPS, SITE, SensorErrors.from_array(theta))
    # the tangent step sums the same stages in another order: a few ulp of each component per step
    assert np.all(np.abs(x - ref) <= 1e-15 * np.sqrt(STEPS) * np.abs(ref).max(axis=0))
    assert np.all(s[0] == 0.0)


def test_sensitivities_equal_central_differences_of_the_trajectory(theta, tangent):
    _, s = tangent
    scale = _natural_scale()[None, :]
    for j, name in enumerate(SENSOR_ERROR_NAMES):
        step = PRIOR[j]                            # the parameter's own scale
        plus, minus = theta.copy(), theta.copy()
        plus[j] += step
        minus[j] -= step
        fd = (ins.integrate(X0, 1.0, STEPS, SITE, SensorErrors.from_array(plus))
              - ins.integrate(X0, 1.0, STEPS, SITE, SensorErrors.from_array(minus))) / (2.0 * step)
        err = np.linalg.norm((fd - s[:, :, j]) * scale) / np.linalg.norm(s[:, :, j] * scale)
        assert err <= 1e-6, f"{name}: relative difference {err:.2e}"


def test_sensitivities_with_substeps_are_those_of_the_substepped_integrator(theta):
    x, s = ob.sensitivities(SITE, X0, 2.0, 20, 2, theta)
    x1, s1 = ob.sensitivities(SITE, X0, 1.0, 40, 1, theta)
    np.testing.assert_array_equal(x, x1[::2])
    np.testing.assert_allclose(s, s1[::2], rtol=1e-12, atol=1e-12 * np.abs(s1).max())


@pytest.mark.parametrize("schedule", [(), (ins.Injection(7.0, 3.0, 0.0), ins.Injection(12.0, 0.0, -2.0))])
def test_scheduled_trajectory_is_that_of_the_scheduled_sensitivities(theta, schedule):
    """The trajectory alone (the batch estimator's residual run) is the sensitivity pass's x_k, injections too."""
    x = ob.scheduled_trajectory(SITE, X0, 1.0, 300, 2, theta, schedule)
    x_s, _ = ob.scheduled_sensitivities(SITE, X0, 1.0, 300, 2, theta, schedule)
    assert np.all(np.abs(x - x_s) <= 1e-15 * np.sqrt(300) * np.abs(x_s).max(axis=0))
    assert (x[7, 2] - x[6, 2] > 2.9) == bool(schedule)  # the north injection at t = 7 s is in it


def test_measurement_noise_is_the_uniform_quantization_variance():
    r = ob.measurement_noise(2.0 * math.pi / 2**32, VELOCITY_QUANTUM)
    qp = 2.0 * math.pi / 2**32
    np.testing.assert_allclose(r, [qp**2 / 12, qp**2 / 12, 0.04572**2 / 12, 0.04572**2 / 12], rtol=1e-15)
    u = np.random.default_rng(0).uniform(-0.5, 0.5, 400_000) * VELOCITY_QUANTUM
    assert abs(u.var() / r[2] - 1.0) < 5.0 * math.sqrt(0.8 / u.size)   # var of the sample variance: 0.8 σ⁴/n
    with pytest.raises(ValueError):
        ob.measurement_noise(0.0, VELOCITY_QUANTUM)


def test_whitened_sensitivities_are_each_entry_over_its_noise_sigma_times_its_scale(tangent):
    _, s = tangent
    r = ob.measurement_noise()
    w = ob.whitened_sensitivities(s[:, :ob.N_MEAS], r, PRIOR)
    k, a, i = 700, 2, 5
    assert w.shape == (STEPS + 1, ob.N_MEAS, 11) and w[k, a, i] != 0.0
    assert w[k, a, i] == s[k, a, i] / math.sqrt(r[a]) * PRIOR[i]  # the same two roundings, in that order
    assert not np.shares_memory(w, s)


def test_fisher_information_is_the_explicit_sum():
    rng = np.random.default_rng(3)
    k = 2 * ob._CHUNK + 17                        # crosses the block boundaries
    s = rng.standard_normal((k, 4, 11)) * rng.uniform(0.1, 10.0, 11)
    r = rng.uniform(0.5, 2.0, 4)
    explicit = np.zeros((k, 11, 11))
    total = np.zeros((11, 11))
    for i in range(k):
        total = total + s[i].T @ np.diag(1.0 / r) @ s[i]
        explicit[i] = total
    tol = 1e-12 * np.sqrt(np.diag(total)[:, None] * np.diag(total)[None, :])   # relative to √(J_ii J_jj)
    assert np.all(np.abs(ob.fisher_information(s, r) - total) <= tol)
    upto = np.array([0, 5, ob._CHUNK - 1, ob._CHUNK, k - 1])
    assert np.all(np.abs(ob.fisher_information(s, r, upto=upto) - explicit[upto]) <= tol)
    assert np.all(np.abs(ob.fisher_information(s, r, upto=np.arange(k)) - explicit) <= tol)
    with pytest.raises(ValueError):
        ob.fisher_information(s, r, upto=np.array([3, 1]))


@pytest.fixture(scope="module")
def information(tangent):
    _, s = tangent
    return ob.fisher_information(s[:, :4], ob.measurement_noise())


def test_bayesian_bound_is_below_the_prior_and_the_unbiased_bound(information):
    b = ob.crb(information, PRIOR)
    assert np.all(b.sigma_bayes <= PRIOR)
    assert np.all(b.sigma_bayes <= b.sigma)
    j_n = PRIOR[:, None] * information * PRIOR[None, :]
    direct = np.linalg.inv(j_n + np.eye(11))                        # D⁻¹(J + P⁻¹)⁻¹D⁻¹, both from the formed J
    np.testing.assert_allclose(b.covariance_bayes / np.outer(PRIOR, PRIOR), direct, rtol=0,
                               atol=11 * ob.EPS * np.linalg.cond(j_n + np.eye(11)))
    np.testing.assert_allclose(np.diag(b.correlation), 1.0, rtol=1e-12)
    assert np.all(np.abs(b.correlation) <= 1.0 + 1e-12)


def test_eigen_analysis_of_the_normalized_information(information):
    b = ob.crb(information, PRIOR)
    djd = PRIOR[:, None] * information * PRIOR[None, :]
    for lam, v in zip(b.eigenvalues, b.eigenvectors.T):
        np.testing.assert_allclose(djd @ v, lam * v, atol=1e-13 * b.eigenvalues[-1])
    assert np.all(np.diff(b.eigenvalues) >= 0.0)


def test_unbiased_bound_of_a_constructed_information():
    rng = np.random.default_rng(5)
    v, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    lam = np.logspace(0, 6, 6)
    d = rng.uniform(0.5, 2.0, 6)
    j = (v * lam) @ v.T / np.outer(d, d)           # D J D = V Λ Vᵀ
    b = ob.crb(j, d)
    assert b.condition == pytest.approx(1e6, rel=1e-9)
    np.testing.assert_allclose(b.eigenvalues, lam, rtol=1e-9)
    np.testing.assert_allclose(np.abs(b.eigenvectors[:, 0] @ v[:, 0]), 1.0, rtol=1e-9)
    np.testing.assert_allclose(b.covariance, np.outer(d, d) * ((v / lam) @ v.T), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(b.covariance_bayes, np.outer(d, d) * ((v / (lam + 1.0)) @ v.T),
                               rtol=1e-8, atol=1e-14)


def test_singular_information_has_infinite_unbiased_bound():
    j = np.diag([4.0, 1.0, 0.0])
    b = ob.crb(j, np.ones(3))
    assert np.all(np.isinf(b.sigma)) and math.isinf(b.condition)
    np.testing.assert_allclose(b.sigma_bayes, [1 / math.sqrt(5.0), 1 / math.sqrt(2.0), 1.0])


def test_bayesian_sigma_over_time_is_the_inverse_at_each_time(tangent):
    _, s = tangent
    r = ob.measurement_noise()
    upto = np.array([0, 10, 100, 500, STEPS])
    j_t = ob.fisher_information(s[:, :4], r, upto=upto)
    factors = ob.information_factor(s[:, :4], r, PRIOR, upto=upto)
    np.testing.assert_allclose(factors[-1].T @ factors[-1], ob.information_factor(s[:, :4], r, PRIOR).T
                               @ ob.information_factor(s[:, :4], r, PRIOR), rtol=1e-12, atol=1e-12)
    sig = ob.bayesian_sigma(factors, PRIOR)
    np.testing.assert_allclose(sig[0], PRIOR, rtol=1e-15)          # S_0 = 0: the prior alone
    for j, sig_j in zip(j_t, sig):
        b = ob.crb(j, PRIOR)
        # the formed J carries ε·cond(D J D) of relative error into its inverse
        rtol = ob.EPS * (b.eigenvalues[-1] + 1.0) / (b.eigenvalues[0] + 1.0) * 11
        np.testing.assert_allclose(sig_j, b.sigma_bayes, rtol=rtol)
    assert np.all(np.diff(sig, axis=0) <= 0.0)                       # information only accumulates


def test_bound_from_sensitivities_resolves_an_ill_conditioned_test():
    """cond(D J D) = 1e20 is beyond a formed J; the whitened stack's SVD resolves it."""
    rng = np.random.default_rng(8)
    n, k = 5, 40
    u, _ = np.linalg.qr(rng.standard_normal((2 * k, n)))
    v, _ = np.linalg.qr(rng.standard_normal((n, n)))
    sv = np.logspace(0, 10, n)
    d = np.array([1.0, 2.0, 0.5, 3.0, 1.5])
    s = ((u * sv) @ v.T / d[None, :]).reshape(k, 2, n)              # whitened stack D-scaled: U Σ Vᵀ
    b = ob.crb_from_sensitivities(s, np.ones(2), d)
    rtol = 2 * n * ob.EPS * sv[-1] / sv[0]         # SVD: absolute error ~ ε σ_max in each singular value
    np.testing.assert_allclose(b.eigenvalues, sv**2, rtol=rtol)
    np.testing.assert_allclose(b.covariance, np.outer(d, d) * ((v / sv**2) @ v.T), rtol=rtol,
                               atol=rtol * np.abs(np.outer(d, d) * ((v / sv**2) @ v.T)).max())
    np.testing.assert_allclose(b.sigma_bayes, d * np.sqrt(np.diag((v / (sv**2 + 1.0)) @ v.T)), rtol=rtol)
    tri = ob.information_factor(s, np.ones(2), d)
    np.testing.assert_allclose(ob.bayesian_sigma(tri[None], d)[0], b.sigma_bayes, rtol=rtol)
    assert math.isinf(ob.crb(b.information, d).condition) and b.condition == pytest.approx(1e20, rel=2 * rtol)


def test_time_to_fraction_of_a_closed_form_sigma():
    times = np.arange(0.0, 1001.0)
    tau = np.array([1.0, 3.0, 20.0])
    prior = np.array([2.0, 5.0, 7.0])
    sigma_t = prior / np.sqrt(1.0 + times[:, None] / tau)          # σ/prior = f at t = τ(1/f² − 1)
    got = ob.time_to_fraction(sigma_t, prior, 0.1, times)
    np.testing.assert_array_equal(got[:2], np.ceil(tau[:2] * 99.0 - 1e-9))
    assert math.isnan(got[2])                                        # 1980 s > the 1000 s record


def test_report_table_in_display_units(tangent):
    rep = ob.observability_report(SITE, X0, 1.0, 50)
    assert rep.sigma_t.shape == (51, 11)
    text = rep.table()
    rows = {line.split()[0]: line.split() for line in text.splitlines()[2:13]}
    assert list(rows) == list(SENSOR_ERROR_NAMES)
    expected = {"gyro_bias_x": ("deg/h", 0.01), "gyro_bias_z": ("deg/h", 0.1),
                "mass_unbalance_sy": ("deg/h/g", 0.2), "accel_bias_y": ("µg", 100.0),
                "accel_scale_x": ("ppm", 300.0)}
    for name, (unit, prior) in expected.items():
        assert rows[name][1] == unit and float(rows[name][2]) == pytest.approx(prior, rel=1e-3)
    a, b, r = rep.largest_correlation()
    c = rep.bound.correlation
    assert abs(r) == pytest.approx(np.max(np.abs(c - np.diag(np.diag(c)))))
    assert abs(c[SENSOR_ERROR_NAMES.index(a), SENSOR_ERROR_NAMES.index(b)]) == pytest.approx(abs(r))
