"""The Cramér–Rao bound of a calibration test given by its model parameters (docs/design.md §4b, §4c).

The orchestrator's entry point to :mod:`.posterior_bound`: it knows a scenario's
instances and their parameters, not the INS. :func:`report_for` takes the
parameters of the instance whose sensor errors are estimated (a GinsPlatform
parameter set: site, initial velocity, injection slots, ``max_step``, every
noise of :data:`~ginscal.components.physics.parameters.NOISE_PARAMETERS`) and the
priors of an estimator, rebuilds the test — the initial state and the
injection schedule as :class:`~ginscal.components.models.platform.InsModel` does
(:func:`~ginscal.components.physics.ins.injection_schedule`,
:func:`~ginscal.components.physics.ins.apply_injections`), the RK4 sub-steps of
:func:`~ginscal.components.physics.ins.substep_count` — and returns the
Cramér–Rao bound at θ = 0 over time with every noise of the GINS: the output
quantization (R = q²/12, every quantization mode), angle and velocity random
walk and bias instability.

- With process noise (a random walk or a bias instability > 0) it is the
  posterior bound of §4c (:func:`~.posterior_bound.bound_of_linearization`),
  and ``unbiased_sigma_t`` the bound of the information the data add,
  J = P⁻¹ − P_θ⁻¹, without the prior
  (:func:`~.observability.unbiased_sigma_over_time`).
- Without, the test is linear-Gaussian in θ alone and the posterior bound is
  the Bayesian bound (J + P_θ⁻¹)⁻¹ of §4b, J = Σ S_kᵀ R⁻¹ S_k: that one is
  computed, from the sensitivities (:func:`~.observability.sigma_over_time`;
  half the time, and it resolves J⁻¹ from the first sample at which J has
  full rank, where the posterior form can tell a direction's information
  from none only above n ε × the prior's). The two agree to ~1e-10 relative
  (tested).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from ..compiled import Array
from ..physics import ins
from ..physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from . import posterior_bound as pcrb
from .observability import (
    N_MEAS,
    ObservabilityReport,
    crb_from_posterior,
    crb_from_sensitivities,
    measurement_noise,
    scheduled_sensitivities,
    sigma_over_time,
    time_to_fraction,
    unbiased_sigma_over_time,
)

REQUIRED_PARAMETERS = ("latitude0", "longitude0", "height0", "v0_north", "v0_east", "max_step",
                       "velocity_quantum", "position_quantum")
"""The parameters :func:`report_for` needs of the estimated instance (those of a GinsPlatform)."""


@dataclass(frozen=True)
class CalibrationBound:
    """The bound of one test, with and without the prior (docs/design.md §4b).

    Attributes
    ----------
    report : :class:`~ginscal.components.estimation.observability.ObservabilityReport`, its ``times``
        the durations t − t0 [s] of the samples k = 0 … N, ``sigma_t`` the posterior bound σ(t).
    unbiased_sigma_t : (N+1, 11) √(J(t)⁻¹)_ii (SI), inf while J(t) is singular.
    substeps : RK4 sub-steps per communication step.
    position_quantum [rad], velocity_quantum [m/s] : the quanta of R.
    noise : the :class:`~.posterior_bound.NoiseModel` of the bound (every noise of the GINS).
    budget : the :class:`~.posterior_bound.ErrorBudget` (each noise source alone and all), or None when
        not asked for or without process noise.
    """

    report: ObservabilityReport
    unbiased_sigma_t: Array
    substeps: int
    position_quantum: float
    velocity_quantum: float
    noise: pcrb.NoiseModel
    budget: pcrb.ErrorBudget | None = None

    @property
    def process_noise(self) -> dict[str, float]:
        """name → value [SI] of each non-zero process noise of the bound (empty: quantization only)."""
        return self.noise.process_noise()

    def unbiased_time_to_fraction(self, fraction: float) -> Array:
        """(11,) test duration [s] for each σ without the prior to reach ``fraction`` of the prior (NaN: never)."""
        return time_to_fraction(self.unbiased_sigma_t, self.report.prior, fraction, self.report.times)


def prior_sigma(prior: Mapping[str, float] | None) -> Array:
    """(11,) prior σ [SI]: ``prior[name]`` where given, else Table 1; ValueError unless each is > 0 and finite."""
    table1 = dict(zip(SENSOR_ERROR_NAMES, TABLE1_SIGMA.as_array()))
    values = np.array([float((prior or {}).get(name, table1[name])) for name in SENSOR_ERROR_NAMES])
    bad = [n for n, v in zip(SENSOR_ERROR_NAMES, values) if not (math.isfinite(v) and v > 0.0)]
    if bad:
        raise ValueError(f"the prior sigma of {', '.join(bad)} must be > 0 for a bound")
    return values


def report_for(parameters: Mapping[str, float], start: float, stop: float, step: float,
               prior: Mapping[str, float] | None = None,
               progress: Callable[[float, str], None] | None = None, budget: bool = False) -> CalibrationBound:
    """The posterior CRB of the test run by an instance with these parameters (docs/design.md §4b, §4c).

    Parameters
    ----------
    parameters : the resolved parameters [SI] of the estimated instance (a
        GinsPlatform's: :data:`REQUIRED_PARAMETERS`, the injection slots, which default to unused, and
        the process-noise parameters, which default to 0).
    start, stop, step : the time grid [s]; (stop − start)/step whole.
    prior : sensor error name → prior σ [SI] (an estimator's ``prior_<name>``); Table 1 where absent.
    progress : called as ``progress(fraction_done, what)`` before each stage, or None.
    budget : also the error budget (:func:`~.posterior_bound.budget_of_linearization`: one more
        recursion per noise source present); none without process noise (the quantization is then the
        only source).

    Returns
    -------
    :class:`CalibrationBound`.

    Raises
    ------
    ValueError
        when the parameters are not those of a GINS, a quantum is not > 0, a noise is negative, a
        correlation time is not > 0, a prior σ is not > 0, or the time grid is not whole.
    """
    missing = [name for name in REQUIRED_PARAMETERS if name not in parameters]
    if missing:
        raise ValueError(f"no bound for this model: its parameters lack {', '.join(missing)}")
    p = {name: float(value) for name, value in parameters.items() if isinstance(value, (int, float))}
    steps = round((stop - start) / step)
    if not (steps >= 1 and math.isclose(steps * step, stop - start, rel_tol=1e-9)):
        raise ValueError(f"(stop - start)/step = {(stop - start) / step!r} is not a whole number of steps")
    if not p["max_step"] > 0.0:
        raise ValueError(f"max_step must be > 0 s, got {p['max_step']}")
    sigma0 = prior_sigma(prior)
    noise = pcrb.NoiseModel.of(p)
    pcrb.check_noise(noise)
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    schedule = ins.injection_schedule(p)
    x0 = ins.apply_injections(ins.initial_state(site, p["v0_north"], p["v0_east"]), schedule, None, 0.0)
    substeps = ins.substep_count(step, p["max_step"])
    if not noise.process_noise():
        return _quantization_bound(site, x0, step, steps, substeps, sigma0, schedule, noise, progress)
    if progress:
        progress(0.0, f"linearization of {steps} steps")
    lin = pcrb.linearize(site, x0, step, steps, substeps, None, schedule)
    if progress:
        progress(0.2, "posterior bound over time")
    bound = pcrb.bound_of_linearization(lin, noise, sigma0)
    made = None
    if budget:
        if progress:
            progress(0.5, "error budget (each noise source alone)")
        made = pcrb.budget_of_linearization(lin, noise, sigma0, bound.sigma[-1])
    report = ObservabilityReport(SENSOR_ERROR_NAMES, bound.times, sigma0, bound.sigma,
                                 crb_from_posterior(bound.factor, sigma0))
    return CalibrationBound(report, unbiased_sigma_over_time(bound.covariances, sigma0), substeps,
                            noise.position_quantum, noise.velocity_quantum, noise, made)


def _quantization_bound(site: ins.Site, x0: Array, step: float, steps: int, substeps: int, sigma0: Array,
                        schedule: tuple[ins.Injection, ...], noise: pcrb.NoiseModel,
                        progress: Callable[[float, str], None] | None) -> CalibrationBound:
    """The bound of a test whose only noise is the output quantization: §4b's, from the sensitivities."""
    if progress:
        progress(0.0, f"sensitivities of {steps} steps")
    _, s = scheduled_sensitivities(site, x0, step, steps, substeps, np.zeros(len(SENSOR_ERROR_NAMES)), schedule)
    s_meas, upto = s[:, :N_MEAS], np.arange(steps + 1)
    r = measurement_noise(noise.position_quantum, noise.velocity_quantum)
    if progress:
        progress(0.7, "information over time")
    sigma_t, unbiased = sigma_over_time(s_meas, r, sigma0, upto)
    report = ObservabilityReport(SENSOR_ERROR_NAMES, step * upto.astype(float), sigma0, sigma_t,
                                 crb_from_sensitivities(s_meas, r, sigma0))
    return CalibrationBound(report, unbiased, substeps, noise.position_quantum, noise.velocity_quantum, noise)
