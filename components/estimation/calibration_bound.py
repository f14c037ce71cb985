"""The Cramér–Rao bound of a calibration test given by its model parameters (docs/design.md §4b).

The orchestrator's entry point to :mod:`.observability`: it knows a scenario's
instances and their parameters, not the INS. :func:`report_for` takes the
parameters of the instance whose sensor errors are estimated (a GinsPlatform
parameter set: site, initial velocity, injection slots, ``max_step``, output
quanta) and the priors of an estimator, rebuilds the test — the initial state
and the injection schedule as :class:`~ginscal.components.models.platform.InsModel`
does (:func:`~ginscal.components.physics.ins.injection_schedule`,
:func:`~ginscal.components.physics.ins.apply_injections`), the RK4 sub-steps of
:func:`~ginscal.components.physics.ins.substep_count` — and returns the bound at
θ = 0 over time: with the prior (Bayesian, J + P_θ⁻¹, the one every ginscal
estimator is compared with) and without it (J⁻¹).

The measurement noise is the output quantization, R = q²/12 (docs/design.md
§4). Sensor white noise (``gyro_random_walk``, ``accel_random_walk``) is not
in the bound: it makes the measurement errors correlated in time and lowers
the information, so with it the bound is a lower bound that is not reached
(:attr:`CalibrationBound.ignored_noise` names it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from ..physics import ins
from ..physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from .observability import (
    N_MEAS,
    ObservabilityReport,
    crb_from_sensitivities,
    measurement_noise,
    scheduled_sensitivities,
    sigma_over_time,
    time_to_fraction,
)

REQUIRED_PARAMETERS = ("latitude0", "longitude0", "height0", "v0_north", "v0_east", "max_step",
                       "velocity_quantum", "position_quantum")
"""The parameters :func:`report_for` needs of the estimated instance (those of a GinsPlatform)."""
PROCESS_NOISE_PARAMETERS = ("gyro_random_walk", "accel_random_walk")
"""Sensor white-noise parameters, which the bound does not count."""


@dataclass(frozen=True)
class CalibrationBound:
    """The bound of one test, with and without the prior (docs/design.md §4b).

    Attributes
    ----------
    report : :class:`~ginscal.components.estimation.observability.ObservabilityReport`, its ``times``
        the durations t − t0 [s] of the samples k = 0 … N, ``sigma_t`` the Bayesian σ(t).
    unbiased_sigma_t : (N+1, 11) √(J(t)⁻¹)_ii (SI), inf while J(t) is singular.
    substeps : RK4 sub-steps per communication step.
    position_quantum [rad], velocity_quantum [m/s] : the quanta of R.
    ignored_noise : name → value of each non-zero sensor white noise (not in the bound).
    """

    report: ObservabilityReport
    unbiased_sigma_t: np.ndarray
    substeps: int
    position_quantum: float
    velocity_quantum: float
    ignored_noise: dict[str, float]

    def unbiased_time_to_fraction(self, fraction: float) -> np.ndarray:
        """(11,) test duration [s] for each σ without the prior to reach ``fraction`` of the prior (NaN: never)."""
        return time_to_fraction(self.unbiased_sigma_t, self.report.prior, fraction, self.report.times)


def prior_sigma(prior: Mapping[str, float] | None) -> np.ndarray:
    """(11,) prior σ [SI]: ``prior[name]`` where given, else Table 1; ValueError unless each is > 0 and finite."""
    table1 = dict(zip(SENSOR_ERROR_NAMES, TABLE1_SIGMA.as_array()))
    values = np.array([float((prior or {}).get(name, table1[name])) for name in SENSOR_ERROR_NAMES])
    bad = [n for n, v in zip(SENSOR_ERROR_NAMES, values) if not (math.isfinite(v) and v > 0.0)]
    if bad:
        raise ValueError(f"the prior sigma of {', '.join(bad)} must be > 0 for a bound")
    return values


def report_for(parameters: Mapping[str, float], start: float, stop: float, step: float,
               prior: Mapping[str, float] | None = None,
               progress: Callable[[float, str], None] | None = None) -> CalibrationBound:
    """The CRB of the test run by an instance with these parameters (docs/design.md §4b).

    Parameters
    ----------
    parameters : the resolved parameters [SI] of the estimated instance (a
        GinsPlatform's: :data:`REQUIRED_PARAMETERS`, the injection slots, which default to unused).
    start, stop, step : the time grid [s]; (stop − start)/step whole.
    prior : sensor error name → prior σ [SI] (an estimator's ``prior_<name>``); Table 1 where absent.
    progress : called as ``progress(fraction_done, what)`` before each stage, or None.

    Returns
    -------
    :class:`CalibrationBound`.

    Raises
    ------
    ValueError
        when the parameters are not those of a GINS, a quantum is not > 0, a
        prior σ is not > 0, or the time grid is not whole.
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
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    schedule = ins.injection_schedule(p)
    x0 = ins.apply_injections(ins.initial_state(site, p["v0_north"], p["v0_east"]), schedule, None, 0.0)
    substeps = ins.substep_count(step, p["max_step"])
    r = measurement_noise(p["position_quantum"], p["velocity_quantum"])
    if progress:
        progress(0.0, f"sensitivities of {steps} steps")
    _, s = scheduled_sensitivities(site, x0, step, steps, substeps, np.zeros(len(SENSOR_ERROR_NAMES)), schedule)
    s_meas, upto = s[:, :N_MEAS], np.arange(steps + 1)
    if progress:
        progress(0.7, "information over time")
    sigma_t, unbiased = sigma_over_time(s_meas, r, sigma0, upto)
    report = ObservabilityReport(SENSOR_ERROR_NAMES, step * upto.astype(float), sigma0, sigma_t,
                                 crb_from_sensitivities(s_meas, r, sigma0))
    ignored = {name: p[name] for name in PROCESS_NOISE_PARAMETERS if p.get(name, 0.0) > 0.0}
    return CalibrationBound(report, unbiased, substeps, p["position_quantum"], p["velocity_quantum"], ignored)
