"""Post-run analyses: models that read a whole recorded test instead of being stepped (docs/design.md §4a).

An analysis model declares its variables like a co-simulation model
(:class:`~ginscal.components.variables.Model`, ``kind = "analysis"``) and
has one method, ``analyse(time, inputs) -> outputs``: the orchestrator feeds
it, after the co-simulation, the full-rate recorded signals connected to its
inputs, and records its outputs at the final time. It is not an FMU.

:class:`BatchCalibrationModel` is the batch calibration of docs/design.md
§4a (:class:`~ginscal.components.estimation.batch.BatchCalibration`) on the record of
one run: the same site, injection, noise and prior parameters as the
CalibrationFilter (same names, same declarations), the same measurement
inputs, and as outputs the MAP estimate, its posterior σ and correlations
(the inverse of the information at the solution), the Gauss–Newton
iteration count, convergence flag and cost.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Any, Callable, Mapping, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from ..compiled import Array
from ..estimation.batch import BatchCalibration, measurement_record
from ..estimation.kalman import correlations
from ..estimation.smoother import IteratedSmoother, NoiseModel as SmootherNoise
from ..physics import ins
from ..physics.parameters import INJECTION_PARAMETERS, NOISE_PARAMETERS, SENSOR_PARAMETERS, SITE_PARAMETERS
from ..physics.sensors import CORRELATION_NAMES, CORRELATION_PAIRS, SENSOR_ERROR_NAMES, NoiseModel
from ..variables import POSITIVE, Model, Variable, check_declared, output, parameter
from .calibration_filter import CalibrationFilterModel

__all__ = ["BatchCalibrationModel", "GRID_TOLERANCE", "shared_batch", "shared_smoother"]

GRID_TOLERANCE = 1e-9
"""Relative tolerance on a uniform time grid (times t0 + k h computed, not accumulated)."""
BATCH_CACHE_SIZE = 2
"""Most :class:`~.batch.BatchCalibration` objects :func:`shared_batch` keeps (each holds the truth and its
sensitivities, 96 doubles per sample)."""
_BATCHES: collections.OrderedDict[tuple[object, ...], Any] = collections.OrderedDict()

_FILTER = {v.name: v for v in CalibrationFilterModel.variables}
_SENSOR = {v.name: v for v in SENSOR_PARAMETERS}
_QUANTA = ("velocity_quantum", "position_quantum")
"""The noise parameters that must be > 0 for the estimator (R = q²/12)."""
_MEASUREMENT_INPUTS = tuple(f"{source}_{name}" for source in ("gins", "ref")
                            for name in ("latitude", "longitude", "v_north", "v_east"))


def _noise_parameter(v: Variable) -> Variable:
    """The GINS's declaration of noise parameter ``v``, shared (one scenario value sets the GINS and the batch);
    the quanta > 0 (they are the measurement noise of the MAP)."""
    return dataclasses.replace(v, shared=True, min=POSITIVE if v.name in _QUANTA else v.min)


def _variables() -> tuple[Variable, ...]:
    injection = tuple(dataclasses.replace(v, shared=True) if v.name == "max_step" else v
                      for v in INJECTION_PARAMETERS)
    params = (
        *SITE_PARAMETERS, *injection,
        *(_noise_parameter(v) for v in NOISE_PARAMETERS),
        *(_FILTER[f"prior_{n}"] for n in SENSOR_ERROR_NAMES),
        parameter("tolerance", "1", "Gauss-Newton stops when every step component is below this fraction "
                  "of its posterior sigma", 1e-3, min=0.0),
        parameter("max_iterations", "1", "Largest number of Gauss-Newton / Levenberg-Marquardt steps", 20,
                  type="Integer", min=1, max=1000),
    )
    inputs = tuple(_FILTER[name] for name in _MEASUREMENT_INPUTS)
    outputs = []
    for n in SENSOR_ERROR_NAMES:
        v = _SENSOR[n]
        meaning = v.description[0].lower() + v.description[1:]
        outputs.append(_FILTER[f"est_{n}"])
        outputs.append(output(f"sigma_{n}", v.unit, f"Posterior 1 sigma of the {meaning} at the MAP estimate "
                              "(inverse of the information)", v.display_unit))
    outputs += [_FILTER[name] for name in CORRELATION_NAMES]
    outputs += [output("iterations", "1", "Gauss-Newton / Levenberg-Marquardt steps taken"),
                output("converged", "1", "1 when the last step was below tolerance x sigma, else 0"),
                output("cost", "1", "MAP cost at the estimate (chi-square of residuals and prior)")]
    return (*params, *inputs, *tuple(outputs))


def uniform_step(time: Array) -> float:
    """The step h [s] of a uniform time grid t_k = t0 + k h (ValueError, one line, otherwise)."""
    time = np.asarray(time, dtype=float)
    if time.ndim != 1 or len(time) < 2:
        raise ValueError(f"the record needs at least 2 samples, got {np.size(time)}")
    h = (time[-1] - time[0]) / (len(time) - 1)
    grid = time[0] + np.arange(len(time)) * h
    if not (h > 0.0 and np.max(np.abs(time - grid)) <= GRID_TOLERANCE * max(abs(time[-1]), abs(time[0]), h)):
        raise ValueError("the record's time grid is not uniform (the batch needs t_k = t0 + k h)")
    return float(h)


def _bits(values: ArrayLike) -> tuple[str, ...]:
    """``float.hex`` of each value: equal for bit-equal floats only (0.0 and −0.0 differ)."""
    return tuple(float(v).hex() for v in np.ravel(np.asarray(values, dtype=float)))


_Shared = TypeVar("_Shared")
"""The type of an object of the :func:`_shared` cache."""


def _shared(key: tuple[object, ...], build: Callable[[], _Shared]) -> _Shared:
    """The cached object of ``key`` (built by ``build()`` when absent), the :data:`BATCH_CACHE_SIZE` most
    recently used kept."""
    made: _Shared | None = _BATCHES.pop(key, None)
    if made is None:
        made = build()
    _BATCHES[key] = made
    while len(_BATCHES) > BATCH_CACHE_SIZE:
        _BATCHES.popitem(last=False)
    return made


def shared_batch(site: ins.Site, x0: Array, h: float, steps: int, substeps: int, position_quantum: float,
                 velocity_quantum: float, prior_sigma: ArrayLike, tolerance: float, max_iterations: int,
                 injections: tuple[ins.Injection, ...]) -> BatchCalibration:
    """The :class:`~.batch.BatchCalibration` of these arguments, shared by the analyses of one process.

    Its construction integrates the truth and its sensitivities at θ = 0
    (docs/design.md §4a), the same for every run of a test; its
    :meth:`~.batch.BatchCalibration.estimate` changes nothing in it, so the
    runs of a Monte Carlo worker reuse it and get the bits a new one would
    give. The last :data:`BATCH_CACHE_SIZE` estimators (of either kind) are
    kept, keyed by the exact bits of every argument.
    """
    key = ("batch", _bits(site.as_array()), _bits(x0), _bits((h, position_quantum, velocity_quantum, tolerance)),
           int(steps), int(substeps), _bits(prior_sigma), int(max_iterations),
           tuple(_bits(injection) for injection in injections))
    return _shared(key, lambda: BatchCalibration(site, x0, h, steps, substeps, position_quantum, velocity_quantum,
                                                 prior_sigma, tolerance, max_iterations, injections))


def shared_smoother(site: ins.Site, x0: Array, h: float, steps: int, substeps: int, noise: NoiseModel,
                    prior_sigma: ArrayLike, tolerance: float, max_iterations: int,
                    injections: tuple[ins.Injection, ...]) -> IteratedSmoother:
    """The :class:`~.smoother.IteratedSmoother` of these arguments, shared by the analyses of one process.

    What it holds depends on the test alone (the truth x_k(0), the noise channels
    and scales; docs/design.md §4c) and :meth:`~.smoother.IteratedSmoother.estimate`
    changes nothing in it, so it is reused as :func:`shared_batch` reuses a
    :class:`~.batch.BatchCalibration`, in the same cache.
    """
    key = ("smoother", _bits(site.as_array()), _bits(x0), _bits((h, tolerance)), _bits(noise[:-1]),
           int(noise.quantization_mode), int(steps), int(substeps), _bits(prior_sigma), int(max_iterations),
           tuple(_bits(injection) for injection in injections))
    return _shared(key, lambda: IteratedSmoother(site, x0, h, steps, substeps, SmootherNoise(*noise), prior_sigma,
                                                 injections, tolerance, max_iterations))


class BatchCalibrationModel(Model):
    """The batch calibration of docs/design.md §4a as a post-run analysis of one recorded test."""

    name = "BatchCalibration"
    kind = "analysis"
    description = ("Batch (MAP Gauss-Newton) calibration of the 11 sensor error coefficients over a whole "
                   "recorded test, from GINS minus true-model position and velocity (ginscal)")
    variables = _variables()
    sigma_meaning = ("posterior 1σ at the MAP estimate over the whole record (inverse of the information; no "
                     "process noise: the MAP over θ alone, docs/design.md §4a), a usable uncertainty: on the "
                     "paper's test (100-run Monte Carlo, docs/results.md) the errors match it, RMS/σ 0.85–1.02 "
                     "and full NEES of all 11 errors 10.9 (95 % interval [10.1, 11.9]); `ginscal mc` checks it "
                     "for any scenario")
    """The σ without process noise; :meth:`sigma_meaning_of` gives it for a scenario's parameters."""

    @classmethod
    def sigma_meaning_of(cls, parameters: Mapping[str, Any]) -> str:
        """What σ is under the noise of these parameters (``ginscal run`` prints it above the estimates)."""
        p = cls.with_defaults({k: v for k, v in parameters.items() if k in cls.default_parameters()})
        names = {"gyro_random_walk": "ARW", "accel_random_walk": "VRW", "gyro_bias_instability": "gyro bias "
                 "instability", "accel_bias_instability": "accelerometer bias instability"}
        noisy = NoiseModel.of(p).process_noise()
        present = [label for name, label in names.items() if name in noisy]
        if not present:
            return cls.sigma_meaning
        return (f"posterior 1σ of θ smoothed over the whole record at the MAP of θ jointly with the sensor noise "
                f"path ({', '.join(present)} and the output quantization, the iterated Kalman smoother of "
                "docs/design.md §4c; the covariance of θ of its last linearization), a usable uncertainty: on "
                "the navigation-grade Monte Carlo of docs/design.md §4c the full NEES of all 11 errors is within "
                "its 95 % interval; `ginscal mc` checks it for any scenario")

    def __init__(self, parameters: Mapping[str, Any] | None = None):
        self.parameters = self.with_defaults(parameters)
        p = check_declared(self.variables, self.parameters)
        if not p["max_step"] > 0.0:
            raise ValueError(f"max_step must be > 0 s, got {p['max_step']}")
        self.site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
        self.schedule = ins.injection_schedule(p)
        self.x0 = ins.apply_injections(ins.initial_state(self.site, p["v0_north"], p["v0_east"]),
                                       self.schedule, None, 0.0)
        self.p = p
        self.noise = NoiseModel.of(p)

    @property
    def process_noise(self) -> bool:
        """The scenario's GINS has process noise (a random walk or a bias instability > 0)."""
        return bool(self.noise.process_noise())

    def estimator(self, h: float, steps: int) -> BatchCalibration | IteratedSmoother:
        """The MAP estimator of this test with ``steps`` steps of ``h`` [s] (docs/design.md §4c): the iterated
        smoother with process noise, else :class:`~.batch.BatchCalibration` (the same MAP, cheaper)."""
        p = self.p
        args = (self.site, self.x0, h, steps, ins.substep_count(h, p["max_step"]))
        prior = [p[f"prior_{n}"] for n in SENSOR_ERROR_NAMES]
        if self.process_noise:
            return shared_smoother(*args, self.noise, prior, p["tolerance"], p["max_iterations"], self.schedule)
        return shared_batch(*args, p["position_quantum"], p["velocity_quantum"], prior, p["tolerance"],
                            p["max_iterations"], self.schedule)

    def analyse(self, time: Array, inputs: Mapping[str, Array]) -> dict[str, float]:
        """The outputs at the final time from the record (time (N,) [s], inputs name → (N,) SI).

        Raises
        ------
        ValueError
            A non-uniform time grid, a missing input, records of different
            lengths or non-finite values (one line).
        """
        h = uniform_step(time)
        missing = [n for n in _MEASUREMENT_INPUTS if n not in inputs]
        if missing:
            raise ValueError(f"inputs {', '.join(missing)} are missing")
        z = measurement_record({n: inputs[f"gins_{n}"] for n in ("latitude", "longitude", "v_north", "v_east")},
                               {n: inputs[f"ref_{n}"] for n in ("latitude", "longitude", "v_north", "v_east")})
        noise = self.noise
        z = z - noise.measurement_mean()          # floor quantization: its known mean −q/2 (docs/design.md §4c)
        result = self.estimator(h, len(z) - 1).estimate(z)
        out = {}
        for i, n in enumerate(SENSOR_ERROR_NAMES):
            out[f"est_{n}"] = float(result.theta[i])
            out[f"sigma_{n}"] = float(result.sigma[i])
        out.update(zip(CORRELATION_NAMES, correlations(result.covariance, CORRELATION_PAIRS)))
        out.update(iterations=float(result.iterations), converged=1.0 if result.converged else 0.0,
                   cost=float(result.cost))
        if not all(math.isfinite(v) for v in out.values()):
            raise ValueError("the batch solution is not finite")
        return out
