"""Batch MAP calibration over a whole record (docs/design.md §4a)."""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from ginscal.components.estimation import batch, observability as ob
from ginscal.components.physics import ins
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import TABLE1_SIGMA

SITE = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
X0 = ins.initial_state(SITE, 0.0, PAPER_V0_EAST)
PRIOR = TABLE1_SIGMA.as_array()
STEPS = 1000
SEEDS = 20


@pytest.fixture(scope="module")
def calibration():
    return batch.BatchCalibration(SITE, X0, 1.0, STEPS)


def test_measurement_record_wraps_longitude_and_accepts_mappings():
    gins = np.array([[0.6, math.pi - 1e-9, 1.0, -2.0], [0.6 + 1e-7, -math.pi + 3e-9, 1.5, -2.5]])
    truth = np.array([[0.6, -math.pi + 1e-9, 0.5, -2.0], [0.6, math.pi - 1e-9, 1.0, -3.0]])
    z = batch.measurement_record(gins, truth)
    np.testing.assert_allclose(z[:, 1], [-2e-9, 4e-9], rtol=1e-6)    # across the ±π cut, the short way
    np.testing.assert_allclose(z[:, [0, 2, 3]], (gins - truth)[:, [0, 2, 3]], rtol=1e-15)
    as_map = {name: col for name, col in zip(batch.MEASUREMENT_NAMES, gins.T)}
    truth_map = {name: col for name, col in zip(batch.MEASUREMENT_NAMES, truth.T)}
    np.testing.assert_array_equal(batch.measurement_record(as_map, truth_map), z)


@pytest.mark.parametrize("gins, truth, message", [
    (np.zeros((3, 4)), np.zeros((4, 4)), "length"),
    (np.full((3, 4), np.nan), np.zeros((3, 4)), "non-finite"),
    ({"latitude": [0.0], "longitude": [0.0], "v_north": [0.0]}, np.zeros((1, 4)), "v_east"),
    (np.zeros((3, 3)), np.zeros((3, 4)), "latitude, longitude"),
])
def test_measurement_record_rejects_records_that_do_not_fit(gins, truth, message):
    with pytest.raises(ValueError, match=message):
        batch.measurement_record(gins, truth)


def test_zero_record_gives_zero_and_the_cramer_rao_covariance(calibration):
    """z = 0 is the MAP's fixed point at θ = 0, where the covariance is the CRB of §4b."""
    z = batch.synthetic_record(SITE, X0, 1.0, STEPS, 1, np.zeros(11), rng=None)
    assert np.all(np.abs(z) <= 1e-15 * np.abs(calibration.truth[:, :4]).max(axis=0))
    res = calibration.estimate(np.zeros((STEPS + 1, 4)))
    assert res.converged and res.iterations == 0 and np.all(res.theta == 0.0)
    _, s = ob.sensitivities(SITE, X0, 1.0, STEPS, 1, np.zeros(11))
    bound = ob.crb_from_sensitivities(s[:, :4], ob.measurement_noise(), PRIOR)
    rtol = 2 * 11 * ob.EPS * math.sqrt(bound.condition)            # both solve the whitened stack
    np.testing.assert_allclose(res.sigma, bound.sigma_bayes, rtol=max(rtol, 1e-12))


def test_noise_free_record_is_recovered_up_to_the_prior_shrinkage(calibration):
    """Noise-free z = h(θ): the MAP satisfies (J + P⁻¹) θ̂ = J θ, i.e. θ̂ − θ = −C P⁻¹ θ."""
    theta = np.random.default_rng(21).standard_normal(11) * PRIOR
    z = batch.synthetic_record(SITE, X0, 1.0, STEPS, 1, theta, truth=calibration.truth)
    res = calibration.estimate(z)
    assert res.converged
    shrink = -res.covariance @ (theta / PRIOR**2)
    # the stopping rule leaves < 1e-3 σ per component; 1e-2 σ is ten times that
    assert np.all(np.abs(res.theta - theta - shrink) < 1e-2 * res.sigma)


def test_the_estimate_is_a_stationary_point_of_the_map_cost_with_fewer_passes_than_steps(calibration):
    """θ̂ meets the stopping rule on sensitivities computed afresh at θ̂: the exact Gauss–Newton step
    (J + P⁻¹)⁻¹ (Σ S_kᵀR⁻¹(z_k − h_k) − P⁻¹θ̂) is below 1e-3 σ; the chord steps spared sensitivity passes."""
    rng = np.random.default_rng(77)
    theta = rng.standard_normal(11) * PRIOR
    z = batch.synthetic_record(SITE, X0, 1.0, STEPS, 1, theta, rng=rng, truth=calibration.truth)
    res = calibration.estimate(z)
    assert res.converged
    x, s = ob.sensitivities(SITE, X0, 1.0, STEPS, 1, res.theta)
    r_diag = ob.measurement_noise()
    residual = z - batch.output_difference(x, calibration.truth)
    gradient = np.einsum("kmi,km->i", s[:, :4], residual / r_diag) - res.theta / PRIOR**2
    information = np.einsum("kmi,km,kmj->ij", s[:, :4], np.broadcast_to(1.0 / r_diag, residual.shape), s[:, :4])
    step = np.linalg.solve(information + np.diag(1.0 / PRIOR**2), gradient)
    assert np.all(np.abs(step) < 1e-3 * res.sigma), np.abs(step) / res.sigma
    assert 1 <= res.passes < res.iterations


def test_non_convergence_is_reported_not_raised():
    cal = batch.BatchCalibration(SITE, X0, 1.0, 100, max_iterations=1)
    theta = 3.0 * PRIOR
    z = batch.synthetic_record(SITE, X0, 1.0, 100, 1, theta, truth=cal.truth)
    res = cal.estimate(z)
    assert not res.converged and res.iterations == 1
    assert res.cost_history[-1] < res.cost_history[0] and res.cost == res.cost_history[-1]
    assert np.all(np.isfinite(res.sigma))
    with pytest.raises(ValueError, match="record must be"):
        cal.estimate(np.zeros((50, 4)))


@pytest.fixture(scope="module")
def monte_carlo(calibration):
    """SEEDS records with θ drawn from Table 1 and uniform quantization noise on the 4 outputs."""
    errors, covariances = [], []
    for seed in range(SEEDS):
        rng = np.random.default_rng(1000 + seed)
        theta = rng.standard_normal(11) * PRIOR
        z = batch.synthetic_record(SITE, X0, 1.0, STEPS, 1, theta, rng=rng, truth=calibration.truth)
        res = calibration.estimate(z)
        assert res.converged
        errors.append(res.theta - theta)
        covariances.append(res.covariance)
    return np.array(errors), np.array(covariances)


def test_batch_is_consistent_with_its_covariance(monte_carlo):
    """θ ~ prior, so the MAP error is ~ N(0, C): Σ eᵀC⁻¹e ~ χ²(11·SEEDS), each Σ e_i²/C_ii ~ χ²(SEEDS)."""
    e, c = monte_carlo
    nees = sum(float(ei @ np.linalg.solve(ci, ei)) for ei, ci in zip(e, c))
    dof = 11 * SEEDS
    assert chi2.ppf(0.0005, dof) <= nees <= chi2.ppf(0.9995, dof), nees
    per_param = np.sum(e**2 / np.diagonal(c, axis1=1, axis2=2), axis=0)
    alpha = 0.001 / 11                                               # Bonferroni over the 11 parameters
    lo, hi = chi2.ppf(alpha / 2, SEEDS), chi2.ppf(1 - alpha / 2, SEEDS)
    assert np.all((lo <= per_param) & (per_param <= hi)), per_param / SEEDS
    print(f"NEES {nees / SEEDS:.2f} per run (11 expected); RMS/σ", np.sqrt(per_param / SEEDS).round(2))
