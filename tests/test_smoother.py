"""MAP calibration with process noise: the iterated Kalman smoother (docs/design.md §4c).

Sizes (runtime ≈ 30–40 s on 2 cores): the zero-noise comparison with the batch
MAP on one 1500-s record of the paper's test; the navigation-grade Monte Carlo
on RUNS = 25 records of a 1200-s test made by the project's own GinsPlatform
and TrueModel (ARW 0.001 deg/√h, VRW 10 µg/√Hz, one draw per 1-s step); the
Gauss–Newton checks on one 600-s record with white noise and bias instability.
"""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from noisy_records import ARW, PRIOR, SITE, VRW, X0, gauss_markov_outputs

from ginscal.components.estimation import batch
from ginscal.components.physics import ins
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES
from ginscal.components.estimation.smoother import IteratedSmoother, NoiseModel

EPS = np.finfo(float).eps
NAV_GRADE = NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW)
MC_STEPS, RUNS = 1200, 25


def test_zero_process_noise_reaches_the_batch_fixed_point():
    """Without process noise J is §4a's cost: the smoother's fixed point is BatchCalibration's.

    The batch runs to a 1e-5 σ tolerance (its chord steps stop short of that within 50 steps at
    most by round-off), the smoother to its default 1e-3 σ after which it takes its last step, so
    |θ̂_s − θ̂_b| < 1e-3 σ. Both σ are square-root factors of the same information at points less
    than 1e-3 σ apart: S depends on θ by ±5 % per prior σ (docs/design.md §4b), so the σ differ
    by at most 2 · 0.05 · 1e-3 · max σ_i/σ_prior,i relative, plus the round-off of a QR factor,
    a few ε √(cond of the normalized information) per sample accumulated over √K samples.
    """
    steps = 1500
    rng = np.random.default_rng(314)
    theta = rng.standard_normal(11) * PRIOR
    cal = batch.BatchCalibration(SITE, X0, 1.0, steps, tolerance=1e-5, max_iterations=50)
    z = batch.synthetic_record(SITE, X0, 1.0, steps, 1, theta, rng=rng, truth=cal.truth)
    ref = cal.estimate(z)
    res = IteratedSmoother(SITE, X0, 1.0, steps).estimate(z)
    assert res.converged and res.iterations <= 5
    assert np.all(np.abs(res.theta - ref.theta) < 1e-3 * ref.sigma), (res.theta - ref.theta) / ref.sigma
    normalized = ref.covariance / np.outer(PRIOR, PRIOR)
    cond = np.linalg.cond(normalized)
    rtol = 2 * 0.05 * 1e-3 * np.max(ref.sigma / PRIOR) + 10 * EPS * math.sqrt(cond) * math.sqrt(steps + 1)
    np.testing.assert_allclose(res.sigma, ref.sigma, rtol=rtol)
    assert res.dof == 4 * (steps + 1) and abs(res.cost - ref.cost) <= 1e-3 * ref.cost
    print(f"max |Δθ|/σ {np.max(np.abs(res.theta - ref.theta) / ref.sigma):.1e}; "
          f"max |Δσ|/σ {np.max(np.abs(res.sigma / ref.sigma - 1)):.1e} (rtol {rtol:.1e})")


def _gins_record(theta, seed, steps, truth, walks=(ARW, VRW)):
    """z = GINS − true of a GinsPlatform run with sensor errors θ and white noise (seeded), quanta as default."""
    params = {**dict(zip(SENSOR_ERROR_NAMES, theta.tolist())), "seed": seed,
              "gyro_random_walk": walks[0], "accel_random_walk": walks[1]}
    gins = GinsPlatformModel(params).simulate(0.0, 1.0, steps, np.empty((steps, 0)))
    return batch.measurement_record(gins[:, :4], truth[:, :4])


@pytest.fixture(scope="module")
def navigation_grade():
    """RUNS records of a 1200-s test with navigation-grade sensor noise, θ ~ Table 1; both estimators on each."""
    truth = TrueModelModel().simulate(0.0, 1.0, MC_STEPS, np.empty((MC_STEPS, 0)))
    smoother = IteratedSmoother(SITE, X0, 1.0, MC_STEPS, noise=NAV_GRADE)
    cal = batch.BatchCalibration(SITE, X0, 1.0, MC_STEPS)
    np.testing.assert_allclose(smoother.truth[:, :4], truth[:, :4], rtol=0, atol=1e-12)
    rng = np.random.default_rng(4242)
    out = {"e": [], "c": [], "e_b": [], "c_b": [], "iterations": [], "cost": []}
    for run in range(RUNS):
        theta = rng.standard_normal(11) * PRIOR
        z = _gins_record(theta, 5000 + run, MC_STEPS, truth)
        res, ref = smoother.estimate(z), cal.estimate(z)
        assert res.converged
        out["e"].append(res.theta - theta)
        out["c"].append(res.covariance)
        out["e_b"].append(ref.theta - theta)
        out["c_b"].append(ref.covariance)
        out["iterations"].append(res.iterations)
        out["cost"].append(res.cost / res.dof)
    return {k: np.array(v) for k, v in out.items()}


def _nees(e, c):
    return np.array([ei @ np.linalg.solve(ci, ei) for ei, ci in zip(e, c)])


def test_smoother_is_consistent_at_navigation_grade_and_the_batch_is_not(navigation_grade):
    """Full NEES (11 dof): if the smoother's covariance is right, Σ_runs NEES ~ χ²(11 RUNS), so the
    mean over runs lies in [χ²_0.025(11R), χ²_0.975(11R)]/R (R = 25: [9.3, 12.9]) — the brief's 95 %.
    The batch MAP of §4a on the same records ignores the noise path: its NEES is above the interval
    by orders of magnitude (docs/design.md §4c measured 2e13 on the 5000-s test)."""
    mc = navigation_grade
    dof = 11 * RUNS
    lo, hi = chi2.ppf(0.025, dof) / RUNS, chi2.ppf(0.975, dof) / RUNS
    nees = _nees(mc["e"], mc["c"]).mean()
    nees_batch = _nees(mc["e_b"], mc["c_b"]).mean()
    print(f"mean NEES smoother {nees:.2f}, batch {nees_batch:.3g}, interval [{lo:.2f}, {hi:.2f}]; "
          f"J/dof {mc['cost'].mean():.3f}; iterations {np.bincount(mc['iterations'])}")
    assert lo <= nees <= hi
    assert nees_batch > 1e3 * hi
    assert np.all(mc["iterations"] <= 5)


def test_smoother_rms_error_is_within_its_sigma(navigation_grade):
    """Per parameter, RMS error ≤ 1.2 × mean σ with the sampling error of RUNS runs accounted for.

    If the true ratio ρ_i = RMS_i/σ̄_i is at most 1.2, Σ_runs e_i²/σ̄_i² ≤ 1.2² χ²(RUNS) (σ varies
    little between runs, < 1 % here), so the statistic exceeds 1.2² χ²_{1−α}(RUNS) with probability
    ≤ α; α = 0.05/11 (Bonferroni over the 11 parameters). With RUNS = 25 the threshold on the sample
    ratio is 1.2 √(χ²_{1−α}(25)/25) ≈ 1.67: the test rejects a ratio of 1.2 only when the data
    prove it; the measured ratios are printed.
    """
    mc = navigation_grade
    sigma = np.sqrt(np.diagonal(mc["c"], axis1=1, axis2=2))
    assert np.all(sigma.std(axis=0) < 0.05 * sigma.mean(axis=0))
    ratio = np.sqrt((mc["e"] ** 2).mean(axis=0)) / sigma.mean(axis=0)
    limit = 1.2 * math.sqrt(chi2.ppf(1 - 0.05 / 11, RUNS) / RUNS)
    sigma_b = np.sqrt(np.diagonal(mc["c_b"], axis1=1, axis2=2)).mean(axis=0)
    print("RMS/σ smoother", ratio.round(2), f"(limit {limit:.2f}); batch",
          (np.sqrt((mc["e_b"] ** 2).mean(axis=0)) / sigma_b).round(0))
    assert np.all(ratio <= limit), ratio


def _gauss_markov_record(theta, noise: NoiseModel, steps, truth, rng):
    """z of a GINS with white noise and Gauss–Markov biases made independently of the GinsPlatform
    (tests/noisy_records.py)."""
    return batch.measurement_record(gauss_markov_outputs(theta, noise, steps, SITE, X0, rng), truth[:, :4])


FULL_NOISE = NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW,
                        gyro_bias_instability=0.003 * math.pi / 180 / 3600, gyro_bias_correlation_time=600.0,
                        accel_bias_instability=10e-6 * 9.80665, accel_bias_correlation_time=600.0)


@pytest.fixture(scope="module")
def full_noise_case():
    steps = 600
    smoother = IteratedSmoother(SITE, X0, 1.0, steps, noise=FULL_NOISE)
    rng = np.random.default_rng(99)
    theta = rng.standard_normal(11) * PRIOR
    z = _gauss_markov_record(theta, FULL_NOISE, steps, smoother.truth, rng)
    return smoother, z, theta, smoother.estimate(z)


def test_gauss_newton_decreases_the_cost_and_converges_in_a_few_iterations(full_noise_case):
    smoother, z, theta, res = full_noise_case
    assert smoother.nw == 5 and smoother.nb == 5 and smoother.n == 24
    assert res.converged and 1 <= res.iterations <= 5 and res.passes == res.iterations + 1
    history = np.array(res.cost_history)
    assert np.all(np.diff(history) <= 0.0) and history[-1] == res.cost
    assert history[0] > 1e3 * history[-1]                           # from θ = 0, far off
    assert 0.8 < res.cost / res.dof < 1.2                           # J at the MAP ≈ χ²(dof)
    e = res.theta - theta
    assert e @ np.linalg.solve(res.covariance, e) < chi2.ppf(0.999, 11)
    assert np.all(res.bias[:, [0, 2]] != 0.0) and np.all(np.isfinite(res.noise))


def test_covariance_is_symmetric_positive_definite_and_forward_equals_backward_theta(full_noise_case):
    smoother, z, _, res = full_noise_case
    np.testing.assert_array_equal(res.covariance, res.covariance.T)
    normalized = res.covariance / np.outer(PRIOR, PRIOR)
    eig = np.linalg.eigvalsh(normalized)
    assert eig[0] > 0.0 and eig[-1] <= 1.0 + 1e-12                  # PD, and no more than the prior
    np.testing.assert_allclose(res.sigma, np.sqrt(np.diag(res.covariance)), rtol=1e-15)
    # θ is constant: the forward filter's θ at the last sample = P̃_0 ρ_0 of the backward pass
    c = smoother._zero_controls(res.theta)
    controls, cov, theta_backward = smoother.solve(smoother.linearize(c, z))
    scale = np.sqrt(np.diag(cov))
    assert np.all(np.abs(controls.theta - theta_backward) < 1e-6 * scale)
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-15 * np.max(np.abs(cov)))


def test_linearization_matches_finite_differences_of_the_ins_step(full_noise_case):
    """Φ_k = ∂Ψ/∂x, Γ_k = ∂Ψ/∂θ of the tangent pass against central differences of the INS step at the
    iterate (x̄_k, θ̄ + E(b̄_k + w̄_k)), at three steps; and the normalized model (S3) predicts the change
    of the trajectory for a small change of all the controls to second order."""
    smoother, z, _, res = full_noise_case
    c = smoother._zero_controls(res.theta)
    c = c._replace(u=np.random.default_rng(3).standard_normal(c.u.shape), bias0=np.ones(smoother.nb))
    lin = smoother.linearize(c, z)
    v = smoother.step_errors(c)
    site_values = SITE.as_array()
    dx = np.array([1e-7, 1e-7, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6, 1e-6])
    for k in (0, 250, 599):
        psi = lambda x, t: ins.step(np.array(x, dtype=float), 1.0, 1, site_values, t)
        phi = np.column_stack([(psi(lin.x[k] + dx[j] * np.eye(8)[j], v[k]) - psi(lin.x[k] - dx[j] * np.eye(8)[j], v[k]))
                               / (2 * dx[j]) for j in range(8)])
        # central differences: truncation O(step²), round-off ≈ ulp(x)/step (|V| ≈ 460 m/s, L ≈ 0.64 rad)
        step = 10 * PRIOR
        gam = np.column_stack([(psi(lin.x[k], v[k] + step[j] * np.eye(11)[j])
                                - psi(lin.x[k], v[k] - step[j] * np.eye(11)[j])) / (2 * step[j]) for j in range(11)])
        ulp = np.spacing(np.abs(lin.x[k + 1]))
        np.testing.assert_allclose(lin.phi[k], phi, rtol=0, atol=1e-6 * np.max(np.abs(phi)))
        for j in range(11):
            atol = 1e-5 * np.max(np.abs(gam[:, j])) + 4 * ulp / step[j]
            assert np.all(np.abs(lin.gamma[k][:, j] - gam[:, j]) <= atol), (k, j)
    # the whole normalized linear model: δẽ_{k+1} = F̃_k,nav δs̃_k + G̃_k,nav δũ_w,k against trajectory differences
    delta = c._replace(theta=np.random.default_rng(4).standard_normal(11), bias0=np.ones(smoother.nb),
                       u=np.random.default_rng(5).standard_normal(c.u.shape))
    eps = 1e-2
    de_fd = (smoother.trajectory(c + delta.scaled(eps)) - smoother.trajectory(c + delta.scaled(-eps))) / (2 * eps)
    db = smoother.biases(delta)
    ds = np.concatenate([np.zeros(8), delta.theta, db[0]])
    lin_de = [ds[:8]]
    for k in range(smoother.steps):
        nav = lin.top[k] @ ds + lin.g_nav[k] @ delta.u[k, :smoother.nw]
        ds = np.concatenate([nav, delta.theta, db[min(k + 1, smoother.steps - 1)]])
        lin_de.append(nav)
    lin_de = np.array(lin_de) * smoother.nav_scale
    scale = np.max(np.abs(de_fd), axis=0)
    np.testing.assert_allclose(lin_de[-1], de_fd[-1], rtol=0, atol=1e-5 * scale.max())
    assert np.all(np.abs(lin_de - de_fd) <= 1e-5 * scale[None, :] + 1e-30)


def test_records_that_do_not_fit_are_refused_and_non_convergence_reported():
    smoother = IteratedSmoother(SITE, X0, 1.0, 100, noise=NAV_GRADE, max_iterations=1)
    with pytest.raises(ValueError, match="record must be"):
        smoother.estimate(np.zeros((50, 4)))
    z = batch.synthetic_record(SITE, X0, 1.0, 100, 1, 30.0 * PRIOR, truth=smoother.truth)
    res = smoother.estimate(z)
    assert not res.converged and res.iterations == 1 and res.cost < res.cost_history[0]
    with pytest.raises(ValueError, match="correlation times"):
        IteratedSmoother(SITE, X0, 1.0, 10, noise=NoiseModel(gyro_bias_instability=1e-9,
                                                             gyro_bias_correlation_time=0.0))
