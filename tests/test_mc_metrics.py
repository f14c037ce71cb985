"""Monte Carlo statistics (orchestrator/mc_metrics.py)."""
import numpy as np
import pytest

from ginscal.orchestrator.montecarlo import metrics as mc_metrics


def test_nees_interval_covers_a_consistent_filter_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    runs, batches, sigma = 100, 4000, 2.5
    errors = rng.normal(0.0, sigma, size=(batches, runs))
    nees = np.mean((errors / sigma) ** 2, axis=1)
    lo, hi = mc_metrics.nees_bounds(runs)
    coverage = np.mean((nees >= lo) & (nees <= hi))
    # binomial standard error of a 95 % coverage over 4000 batches ≈ 0.0034
    assert abs(coverage - 0.95) < 4 * np.sqrt(0.95 * 0.05 / batches)
    assert lo < 1.0 < hi


def test_summary_of_an_overconfident_filter():
    rng = np.random.default_rng(1)
    truth_sigma = np.array([1.0, 10.0, 0.1])
    errors = rng.normal(0.0, truth_sigma, size=(400, 3))
    reported = np.broadcast_to(truth_sigma / 2, errors.shape)   # claims half the true spread
    s = mc_metrics.summarize_errors(errors, reported, prior_sigma=truth_sigma * 4)
    # NEES of a filter that halves its σ ≈ 4; the χ² standard error at 400 runs ≈ 4·sqrt(2/400)
    np.testing.assert_allclose(s.nees, 4.0, atol=4 * 4 * np.sqrt(2 / 400))
    assert not s.consistent.any()
    np.testing.assert_allclose(s.rms_error, np.sqrt(np.mean(errors ** 2, axis=0)))
    np.testing.assert_allclose(s.rms_over_prior, s.rms_error / (truth_sigma * 4))
    np.testing.assert_allclose(s.sigma_over_prior, 0.125)


def test_summary_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="shapes"):
        mc_metrics.summarize_errors(np.zeros((3, 2)), np.ones((3, 2)), np.ones(3))
    with pytest.raises(ValueError, match="at least one run"):
        mc_metrics.nees_bounds(0)


def test_inside_count_chances_of_independent_parameters_are_binomial():
    from scipy.stats import binom, chi2
    from ginscal.orchestrator.montecarlo.nees import inside_count_chances
    runs, n = 100, 5
    lo, hi = mc_metrics.nees_bounds(runs)
    p_inside = chi2.cdf(hi * runs, runs) - chi2.cdf(lo * runs, runs)          # 0.95 by construction
    chances = inside_count_chances(np.eye(n), runs, (lo, hi), draws=20000)
    np.testing.assert_allclose(chances, binom.cdf(np.arange(n + 1), n, p_inside), atol=0.01)


def test_inside_count_chances_of_identical_parameters_are_all_or_nothing():
    from ginscal.orchestrator.montecarlo.nees import inside_count_chances
    runs, n = 100, 4
    bounds = mc_metrics.nees_bounds(runs)
    chances = inside_count_chances(np.ones((n, n)), runs, bounds, draws=20000)   # singular C: one error
    assert np.allclose(chances[:n], chances[0])                 # nobody inside, or everybody
    assert abs(chances[0] - 0.05) < 0.01 and chances[n] == 1.0


def test_inside_count_chances_of_a_stack_are_those_of_each_correlation():
    from ginscal.orchestrator.montecarlo.nees import inside_count_chances
    runs, n = 50, 3
    bounds = mc_metrics.nees_bounds(runs)
    a = np.array([[1.0, 0.9, 0.0], [0.9, 1.0, 0.3], [0.0, 0.3, 1.0]])
    stack = np.stack([np.eye(n), a])
    chances = inside_count_chances(stack, runs, bounds, draws=1200)
    assert chances.shape == (2, n + 1)
    for c, mine in zip(stack, chances):
        assert np.array_equal(mine, inside_count_chances(c, runs, bounds, draws=1200))  # the same draws
