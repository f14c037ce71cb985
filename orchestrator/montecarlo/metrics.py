"""Monte Carlo statistics of estimation errors (docs/design.md §6).

Pure functions over arrays; nothing here knows what is being estimated.
Shapes: R runs, T recorded times, P estimated parameters.

References
----------
Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking and
Navigation", Wiley 2001, §5.4.2 (normalized estimation error squared and
its two-sided χ² acceptance interval for N Monte Carlo runs).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2


def nees_bounds(runs: int, dof: int = 1, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided acceptance interval of the run-averaged NEES.

    For a consistent filter, N·NEES_avg ~ χ²(N·dof), so the interval is
    χ²_{(1∓c)/2}(N·dof) / N (Bar-Shalom et al. §5.4.2).
    """
    if runs < 1:
        raise ValueError(f"need at least one run, got {runs}")
    alpha = 1.0 - confidence
    return (float(chi2.ppf(alpha / 2, runs * dof) / runs),
            float(chi2.ppf(1 - alpha / 2, runs * dof) / runs))


def scalar_nees(errors: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """Run-averaged NEES of each scalar estimate, mean over runs of (e/σ)².

    Parameters
    ----------
    errors, sigmas : (R, ...) estimation errors and the filter's 1σ.

    Returns
    -------
    (...) average NEES; 1 for a consistent filter.
    """
    return np.mean((errors / sigmas) ** 2, axis=0)


def rms(errors: np.ndarray) -> np.ndarray:
    """Root mean square over runs (axis 0)."""
    return np.sqrt(np.mean(errors ** 2, axis=0))


@dataclass(frozen=True)
class ErrorSummary:
    """Per-parameter statistics at one time (usually the end of the runs).

    All arrays have shape (P,), in the units of the errors.
    """

    runs: int
    mean_error: np.ndarray
    rms_error: np.ndarray
    mean_sigma: np.ndarray
    rms_over_prior: np.ndarray
    sigma_over_prior: np.ndarray
    nees: np.ndarray
    nees_bounds: tuple[float, float]

    @property
    def consistent(self) -> np.ndarray:
        """(P,) bool: average NEES inside its 95 % χ² interval."""
        lo, hi = self.nees_bounds
        return (self.nees >= lo) & (self.nees <= hi)


def summarize_errors(errors: np.ndarray, sigmas: np.ndarray, prior_sigma: np.ndarray,
                     confidence: float = 0.95) -> ErrorSummary:
    """Statistics of final estimation errors over R runs.

    Parameters
    ----------
    errors : (R, P) estimate − true value.
    sigmas : (R, P) the filter's 1σ.
    prior_sigma : (P,) the prior 1σ (what the estimate is compared against).
    """
    errors, sigmas = np.asarray(errors, float), np.asarray(sigmas, float)
    prior_sigma = np.asarray(prior_sigma, float)
    if errors.ndim != 2 or errors.shape != sigmas.shape or errors.shape[1:] != prior_sigma.shape:
        raise ValueError(f"shapes do not match: errors {errors.shape}, sigmas {sigmas.shape}, "
                         f"prior {prior_sigma.shape}")
    r = rms(errors)
    mean_sigma = sigmas.mean(axis=0)
    return ErrorSummary(
        runs=errors.shape[0],
        mean_error=errors.mean(axis=0),
        rms_error=r,
        mean_sigma=mean_sigma,
        rms_over_prior=r / prior_sigma,
        sigma_over_prior=mean_sigma / prior_sigma,
        nees=scalar_nees(errors, sigmas),
        nees_bounds=nees_bounds(errors.shape[0], 1, confidence),
    )
