"""The calibration Kalman filter as a co-simulation model (docs/design.md §4, §5).

One instance runs one filter case:

- case 1: Euler small-angle attitude error, linear KF about the true-model
  trajectory, 18 states;
- case 2: additive quaternion error δq, linear KF about the true-model
  trajectory, 19 states;
- case 3: δq, the extended KF of docs/design.md §4, 19 states: the predicted
  GINS − true error is the exact one-step map of the INS equations (the
  GINS's own RK4, sub-stepped to ``max_step``) from the true state plus the
  estimated error with the estimated sensor errors, minus the same map from
  the true state with none; P is propagated with the exact Jacobian of that
  map at the estimate (:func:`~ginscal.components.error_model.exact_error_step`).

Timing (Jacobi coupling, docs/design.md §5): the inputs at t are the GINS and
true-model outputs at t. ``do_step(t, h)`` updates with z(t) = GINS − true
(latitude, longitude, north and east velocity), then propagates to t + h from
the true-model inputs at t; the outputs are the prediction for t + h. Before
the first step the outputs are the prior (estimates 0, σ the prior σ,
navigation σ 0, innovations and NIS 0). The health of x̂ and P is checked at
every step (:func:`~ginscal.components.estimation.kalman.check_covariance`).

Propagation, cases 1 and 2: x⁺ = Φ x̂, P⁺ = Φ P Φᵀ + Q_d with Φ = expm(F h),
F at the true-model inputs at t (held over the step), Q_d by van Loan's
formula with that F. Case 3: x⁺ = Ψ(x_T + δx̂, θ̂) − Ψ(x_T, 0),
P⁺ = Φ P Φᵀ + Q_d, Φ = ∂Ψ/∂(x, θ) at (x_T + δx̂, θ̂), Q_d = Γ_b diag(N²/h) Γ_bᵀ
through the same exact Jacobian (:func:`~ginscal.components.error_model.exact_process_noise`).

Noise (docs/design.md §4): every noise the filter assumes exists in the
simulated GINS, from the parameters of the same names as the GinsPlatform's,
so that one scenario value sets both: R = diag(q_p², q_p², q_v², q_v²)/12
(uniform quantization of ``position_quantum`` q_p [rad] on latitude and
longitude, ``velocity_quantum`` q_v [m/s] on the velocities), Q from
``accel_random_walk`` and ``gyro_random_walk`` (zero by default, as in
Table 1), and with ``gyro_bias_instability`` or ``accel_bias_instability`` > 0 one
first-order Gauss–Markov state per enabled bias after the 18/19 states, with the
GINS's decay e^{−h/τ} and increment variance σ²(1 − e^{−2h/τ}) (none at σ = 0:
the filter is then the one without them bit for bit; docs/design.md §4.2);
``quantization_mode`` floor has its known mean −q/2 subtracted from z. Both
quanta must be > 0 (declared with the smallest positive double as minimum,
FMI ``min`` being inclusive), unlike the GINS's where 0
disables the noise: R must be positive definite. A zero quantum is not
handled as an exact measurement: S = R is singular at t = 0 (navigation P =
0), and after the first updates the Joseph-form P of the errors the exact
measurements determine goes negative by round-off (measured: −2e-36 on δL
within 4 s with velocity_quantum = 0, in every case).

Parameters are checked against their declared ranges by one function
(:func:`~ginscal.components.variables.check_declared`), so the constructor
refuses exactly what the declaration excludes.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any, Callable, Mapping

import numpy as np

from .. import compiled
from ..estimation import gain_sequence
from ..estimation.filters import (
    INPUT_NAMES,
    MEASUREMENT_NOT_FINITE,
    STATE_NOT_FINITE,
    TRANSITION_NOT_FINITE,
    FilterConfig,
    OutputSlots,
    filter_outputs_kernel,
    filter_record_kernel,
    filter_step_kernel,
    measurement,
    plain_config,
)
from ..estimation.kalman import (
    FilterHealthError,
    check_covariance,
    check_finite,
    series_terms,
    state_groups,
)
from ..physics import earth, ins
from ..physics.error_model import (
    N_SENSOR,
    NAV_NAMES_EULER,
    NAV_NAMES_QUATERNION,
    nav_names,
    state_names,
    vector_groups,
)
from ..physics.ins import Site
from ..physics.parameters import (
    INJECTION_PARAMETERS,
    NOISE_PARAMETERS,
    PAPER_LATITUDE,
    PAPER_LONGITUDE,
    PAPER_V0_EAST,
    SENSOR_PARAMETERS,
    SITE_PARAMETERS,
)
from ..physics.sensors import CORRELATION_NAMES, CORRELATION_PAIRS, SENSOR_ERROR_NAMES, TABLE1_SIGMA, NoiseModel
from ..variables import POSITIVE, Model, Variable, check_declared, input_, output, parameter, raise_if_interrupted

__all__ = ["CalibrationFilterModel", "FilterHealthError"]

_SENSOR = {v.name: v for v in SENSOR_PARAMETERS}
_MAX_STEP = {v.name: v for v in INJECTION_PARAMETERS}["max_step"]
_GINS_NOISE = {v.name: v for v in NOISE_PARAMETERS}


def _gins_noise(name: str, role: str, minimum: float | None = None) -> Variable:
    """The GINS's declaration of noise parameter ``name`` (same unit, display unit, default and, unless
    ``minimum`` is given, range), for the filter.

    One scenario value then sets the simulated noise and the filter's model of it
    (docs/design.md §4); ``role`` says what the filter derives from it.
    """
    declared = _GINS_NOISE[name]
    return dataclasses.replace(declared, description=f"{role} (same name as the GinsPlatform's)",
                               min=declared.min if minimum is None else minimum, shared=True)


GAUSS_MARKOV_CHANNELS = ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "accel_bias_x", "accel_bias_y")
"""The sensor biases a Gauss–Markov bias instability adds to, in the order of the filter's Gauss–Markov states."""


_EULER_ONLY = " (case 1 only; 0 in cases 2 and 3)"
_QUATERNION_ONLY = " (cases 2 and 3 only; 0 in case 1)"
_NAV_DOC: dict[str, tuple[str, str | None, str, str]] = {
    "d_latitude": ("rad", "arcsec", "latitude error δL", ""),
    "d_longitude": ("rad", "arcsec", "longitude error δl", ""),
    "d_v_north": ("m/s", "ft/s", "north velocity error δV_N", ""),
    "d_v_east": ("m/s", "ft/s", "east velocity error δV_E", ""),
    "d_phi": ("rad", "arcsec", "platform attitude error δφ about north", _EULER_ONLY),
    "d_theta": ("rad", "arcsec", "platform attitude error δθ about east", _EULER_ONLY),
    "d_psi": ("rad", "arcsec", "platform attitude error δψ about down", _EULER_ONLY),
    **{f"d_q{i}": ("1", None, f"attitude quaternion error δq{i}", _QUATERNION_ONLY) for i in range(4)},
}
"""SI unit, display unit, meaning and case note of every navigation error state of any case."""

_NAV_ALL = NAV_NAMES_EULER + NAV_NAMES_QUATERNION[4:]

_MEASUREMENTS = (("latitude", "rad", "deg", "latitude"), ("longitude", "rad", "deg", "longitude"),
                 ("v_north", "m/s", "ft/s", "north velocity"), ("v_east", "m/s", "ft/s", "east velocity"))

_G0 = earth.normal_gravity(PAPER_LATITUDE)


def _meaning(sensor_error: str) -> str:
    """The GinsPlatform description of a sensor error, starting in lower case."""
    d = _SENSOR[sensor_error].description
    return d[0].lower() + d[1:]


def _variables() -> tuple[Variable, ...]:
    params = (
        parameter("case", "1", "Filter model: 1 Euler-angle linear KF (18 states), 2 quaternion linear KF "
                  "(19 states), 3 quaternion EKF with the exact nonlinear INS step (19 states)", 3, type="Integer",
                  min=1, max=3),
        *(parameter(f"prior_{n}", _SENSOR[n].unit, f"Prior 1 sigma of the {_meaning(n)}", getattr(TABLE1_SIGMA, n),
                    _SENSOR[n].display_unit, min=0.0) for n in SENSOR_ERROR_NAMES),
        _gins_noise("velocity_quantum", "Velocity output quantum of the GINS: R = quantum^2/12 on each velocity "
                    "difference (> 0)", POSITIVE),
        _gins_noise("position_quantum", "Latitude and longitude output quantum of the GINS: R = quantum^2/12 on "
                    "each position difference (> 0)", POSITIVE),
        _gins_noise("gyro_random_walk", "Gyro white noise (angle random walk) of the GINS: process noise on the "
                    "attitude error"),
        _gins_noise("accel_random_walk", "Accelerometer white noise (velocity random walk) of the GINS: process "
                    "noise on the velocity errors"),
        _gins_noise("gyro_bias_instability", "Gyro bias instability of the GINS: one Gauss-Markov state per gyro "
                    "axis (none if 0)"),
        _gins_noise("gyro_bias_correlation_time", "Correlation time of the GINS's gyro bias instability"),
        _gins_noise("accel_bias_instability", "Accelerometer bias instability of the GINS: one Gauss-Markov state "
                    "per horizontal accelerometer (none if 0)"),
        _gins_noise("accel_bias_correlation_time", "Correlation time of the GINS's accelerometer bias instability"),
        _gins_noise("quantization_mode", "Output quantization of the GINS: with 2 (floor) its known mean -q/2 is "
                    "removed from each measured difference (R is quantum^2/12 in every mode)"),
        dataclasses.replace(_MAX_STEP, description="Largest RK4 step of the case-3 prediction (same name and "
                            "rule as the GinsPlatform's: a longer communication step is sub-stepped)", shared=True),
        *SITE_PARAMETERS,
    )
    inputs = []
    for source, what in (("gins", "GINS output"), ("ref", "true-model output")):
        for name, unit, display, meaning in _MEASUREMENTS:
            value = {"latitude": PAPER_LATITUDE, "longitude": PAPER_LONGITUDE, "v_north": 0.0,
                     "v_east": PAPER_V0_EAST}[name]
            inputs.append(input_(f"{source}_{name}", unit, f"{what}: {meaning}", value, display, required=True))
    inputs += [input_(f"ref_q{i}", "1", f"true-model platform attitude quaternion q_p^n, component {i}",
                      1.0 if i == 0 else 0.0, required=True) for i in range(4)]
    inputs += [input_(f"ref_f_{a}", "m/s2", f"true-model specific force in platform axes, {a} component"
                      + (" (not used: the vertical channel is not mechanized)" if a == "z" else ""),
                      -_G0 if a == "z" else 0.0, "g" if a == "z" else "µg", required=a != "z") for a in "xyz"]
    outputs = []
    for n in SENSOR_ERROR_NAMES:
        v = _SENSOR[n]
        outputs.append(output(f"est_{n}", v.unit, f"Estimate of the {_meaning(n)}", v.display_unit))
        outputs.append(output(f"sigma_{n}", v.unit, f"Filter 1 sigma of the {_meaning(n)}", v.display_unit))
    for n in _NAV_ALL:
        unit, nav_display, meaning, note = _NAV_DOC[n]
        outputs.append(output(f"est_{n}", unit, f"Predicted {meaning} (GINS minus true) at the next "
                              f"communication point{note}", nav_display))
        outputs.append(output(f"sigma_{n}", unit, f"Filter 1 sigma of the predicted {meaning}{note}", nav_display))
    outputs += [output(f"innovation_{name}", unit, f"Innovation of the {meaning} difference at the last update",
                       "arcsec" if unit == "rad" else display) for name, unit, display, meaning in _MEASUREMENTS]
    outputs.append(output("nis", "1", "Normalized innovation squared of the last update (chi-square, 4 dof)"))
    outputs += [output(name, "1", f"Filter correlation of the {SENSOR_ERROR_NAMES[i].replace('_', ' ')} and "
                       f"{SENSOR_ERROR_NAMES[j].replace('_', ' ')} estimates")
                for name, (i, j) in zip(CORRELATION_NAMES, CORRELATION_PAIRS)]
    return (*params, *inputs, *outputs)


class CalibrationFilterModel(Model):
    """The calibration Kalman filter of docs/design.md §4, one case per instance."""

    name = "CalibrationFilter"
    description = ("Calibration Kalman filter of a gimballed INS: estimates navigation errors and the 11 "
                   "sensor error coefficients from GINS minus true-model position and velocity (ginscal)")
    variables = _variables()
    sigma_meaning = ("the filter's own 1σ, √diag P of a linearized model (cases 1, 2: linear KF about the true "
                     "trajectory; case 3: EKF about the estimate), NOT an accuracy: on the paper's test "
                     "(100-run Monte Carlo, docs/results.md) the actual errors are 2.5–24× this σ for case 3 "
                     "and 160–1500× for cases 1 and 2; `ginscal mc` measures it for any scenario")

    def __init__(self, parameters: Mapping[str, Any] | None = None):
        self.parameters = self.with_defaults(parameters)
        p = check_declared(self.variables, self.parameters)
        self.case = p["case"]
        self.max_step = p["max_step"]
        noise = NoiseModel.of(p)
        self.accel_random_walk = p["accel_random_walk"]
        self.gyro_random_walk = p["gyro_random_walk"]
        self.site = Site.at(p["latitude0"], p["longitude0"], p["height0"])
        prior = [p[f"prior_{n}"] for n in SENSOR_ERROR_NAMES]
        _, sigma, tau = noise.channels(GAUSS_MARKOV_CHANNELS)
        on = sigma > 0.0
        self.gauss_markov = tuple(np.array(GAUSS_MARKOV_CHANNELS)[on].tolist())
        """The biases with a Gauss–Markov state, in state order (after the navigation errors and θ)."""
        self._gm_slots = np.array([SENSOR_ERROR_NAMES.index(b) for b in self.gauss_markov], dtype=np.intp)
        self._gm_sigma, self._gm_tau = sigma[on], tau[on]

        self.n_nav = len(nav_names(self.case))
        self.state_names = state_names(self.case) + tuple(f"gauss_markov_{b}" for b in self.gauss_markov)
        size = len(self.state_names)
        self.x = np.zeros(size)
        # P is kept in C order (the layout of the products that update it), so that a restored P
        # takes the same BLAS paths and a restored filter continues bit-identically
        self.P = np.ascontiguousarray(np.diag(np.concatenate([np.zeros(self.n_nav), np.square(prior),
                                                              np.square(self._gm_sigma)])))
        self.innovation = np.zeros(4)
        self.nis = 0.0
        self._u = np.array([float(v.start) for v in self.of_causality("input")])
        self._input_slot = {name: i for i, name in enumerate(self.input_names())}
        self._F = np.zeros((size, size))
        self._r_diag = noise.measurement_variance()
        self._r = np.diag(self._r_diag)
        self._z_mean = noise.measurement_mean()
        groups = vector_groups(self.case)
        self._groups = state_groups(np.concatenate([groups, groups[-1] + 1 + np.arange(len(self.gauss_markov))]))
        self._configurations: dict[float, FilterConfig] = {}
        self._step_configurations: dict[float, tuple[Any, ...]] = {}
        slot = {name: i for i, name in enumerate(self.output_names())}
        names = self.state_names[:self.n_nav + N_SENSOR]
        self._slots = OutputSlots(np.array([slot[f"est_{n}"] for n in names]),
                                  np.array([slot[f"sigma_{n}"] for n in names]),
                                  np.array([slot[f"innovation_{m[0]}"] for m in _MEASUREMENTS]), slot["nis"],
                                  np.array([slot[name] for name in CORRELATION_NAMES]),
                                  np.array([self.n_nav + i for i, _ in CORRELATION_PAIRS]),
                                  np.array([self.n_nav + j for _, j in CORRELATION_PAIRS]))
        self._out = np.zeros(len(slot))
        self._slot_values = tuple(self._slots)  # as filter_outputs_kernel takes them (filters.plain_config)
        self._step, self._outputs = filter_step_kernel, filter_outputs_kernel  # the numpy reference without numba
        self._errstate: Callable[[], contextlib.AbstractContextManager[Any]]
        if compiled.AVAILABLE:
            self._errstate = contextlib.nullcontext  # compiled code sets no floating-point flags
        else:
            self._errstate = functools.partial(np.errstate, over="ignore", invalid="ignore")  # numpy on absurd estimates

    # --- co-simulation ---------------------------------------------------

    def do_step(self, t: float, h: float) -> None:
        """Update with the measurement at t, then propagate to t + h (docs/design.md §5): one call of the compiled
        :func:`~..estimation.filters.filter_step_kernel`.

        Raises
        ------
        FilterHealthError
            A non-finite quantity or a covariance that is not symmetric positive
            semi-definite; the message names the case, the time [s] and the quantity.
        ValueError
            A negative step, or (cases 1, 2) one too long for the discretization.
        """
        config = self._step_configurations.get(h)
        if config is None:
            config = self._step_configurations[h] = plain_config(self._configuration(h))
        try:
            try:
                with self._errstate():
                    status, nis = self._step(config, self._u, self.x, self.P, self._F, self.innovation)
            except np.linalg.LinAlgError as e:
                raise FilterHealthError(f"innovation covariance S is not positive definite ({e})") from None
            except (ValueError, OverflowError, ZeroDivisionError) as e:  # math.* on an absurd estimate
                raise FilterHealthError(f"the INS step from the estimate failed ({e}): estimate "
                                        f"{np.array2string(self.x, precision=3, max_line_width=10**6)}") from None
            self.nis = float(nis)
            if status != 0:
                self._raise_defect(status)
        except FilterHealthError as e:
            raise FilterHealthError(f"CalibrationFilter case {self.case} at t = {t:.9g} s: {e}") from None

    def simulate(self, t0: float, h: float, steps: int, inputs: np.ndarray,
                 memo: dict[str, Any] | None = None) -> np.ndarray:
        """:meth:`Model.simulate`; cases 1 and 2 through the gain sequence kept in ``memo``.

        Their covariance, gain and transition sequence depends on the reference
        inputs and h only: it is computed once and reused wherever those are the
        same, bit-identical to stepping (:mod:`.gain_sequence`). Case 3 steps.
        """
        if self.case == 3:
            return self._simulate_record(t0, h, steps, inputs, memo)
        return gain_sequence.simulate(self, t0, h, steps, inputs, {} if memo is None else memo)

    def _simulate_record(self, t0: float, h: float, steps: int, inputs: np.ndarray,
                         memo: dict[str, Any] | None) -> np.ndarray:
        """Case 3's whole record in one compiled call (:func:`filter_record`), bit for bit the stepped one.

        Where a step fails (a defect status or an exception in the kernel), the
        filter is put back where it started and the record is stepped instead, so
        that the failure is raised with the step, the call and the message of
        stepping (:meth:`Model.simulate`). Steps too without numba.
        """
        if not compiled.AVAILABLE or steps == 0 or not h >= 0.0:
            return super().simulate(t0, h, steps, inputs, memo)
        start = (self.x.copy(), self.P.copy(), self.innovation.copy(), self.nis, self._u.copy())
        out = np.empty((steps + 1, len(self._out)))
        out[:] = self.output_array()
        h = float(h)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                done, status, nis = filter_record_kernel(
                    self._configuration(h), np.ascontiguousarray(inputs[:steps], dtype=float), self.x, self.P,
                    self._F, self.innovation, self._slots, out)
        except Exception as error:
            raise_if_interrupted(error)
            status = -1
        if status != 0:
            (self.x, self.P, self.innovation, self.nis, self._u) = start
            return super().simulate(t0, h, steps, inputs, memo)
        self.nis = float(nis)
        self._u[:] = inputs[steps - 1]
        self._out[:] = out[steps]
        return out

    def _raise_defect(self, status: int) -> None:
        """The :class:`FilterHealthError` of a :func:`filter_step` status, naming the quantity."""
        if status == MEASUREMENT_NOT_FINITE:
            check_finite(measurement(self._u), "measurement z = GINS − true model")
        elif status == TRANSITION_NOT_FINITE:
            raise FilterHealthError(f"transition matrix Φ is not finite at the estimate "
                                    f"{np.array2string(self.x, precision=3, max_line_width=10**6)}")
        elif status == STATE_NOT_FINITE:
            check_finite(self.x, "state estimate")
        else:
            check_covariance(self.P, "P", self.state_names, self._groups)
        raise FilterHealthError(f"step status {status}")  # not reached: each check above raises

    def _discretization(self, h: float) -> tuple[int, int]:
        """(Taylor terms of cases 1–2, RK4 sub-steps of case 3) for a step h, kept per h.

        Raises ValueError for a negative step, or (cases 1, 2) one too long for the discretization.
        """
        config = self._configuration(h)
        return config.terms, config.substeps

    def _configuration(self, h: float) -> FilterConfig:
        """The :class:`~..estimation.filters.FilterConfig` of a step h, kept per h: Taylor terms (cases 1, 2),
        RK4 sub-steps (case 3), and the Gauss–Markov states' a = e^{−h/τ} and σ²(1 − a²).

        Raises ValueError for a negative step, or (cases 1, 2) one too long for the discretization.
        """
        known = self._configurations.get(h)
        if known is None:
            if not h >= 0.0:
                raise ValueError(f"communication step must be >= 0 s, got {h!r}")
            h = float(h)
            terms, substeps = (0, ins.substep_count(h, self.max_step)) if self.case == 3 else (series_terms(h), 1)
            decay = np.exp(-h / self._gm_tau)
            variance = self._gm_sigma ** 2 * -np.expm1(-2.0 * h / self._gm_tau)
            known = self._configurations[h] = FilterConfig(
                self.case, self._r, self._z_mean, h, terms, substeps, ins.site_tuple(self.site.as_array().tolist()),
                float(self.accel_random_walk), float(self.gyro_random_walk), self._gm_slots, decay, variance,
                self._groups.starts, self._groups.group_of)
        return known

    @property
    def inputs(self) -> dict[str, float]:  # type: ignore[override]  # read-only: a view of _u (set_inputs sets it)
        """The inputs at the current communication point, by name."""
        return dict(zip(self.input_names(), self._u.tolist()))

    def set_inputs(self, inputs: Mapping[str, float]) -> None:
        for key, value in inputs.items():
            self._u[self._input_slot[key]] = float(value)

    def set_input_array(self, values: np.ndarray) -> None:
        self._u[:] = values

    def output_array(self) -> np.ndarray:
        """Estimates and σ of every state (0 for states the case lacks), innovations, NIS, sensor-error
        correlations, in a buffer: one call of :func:`~..estimation.filters.filter_outputs_kernel`."""
        self._outputs(self.x, self.P, self.innovation, self.nis, self._slot_values, self._out)
        return self._out

    def outputs(self) -> dict[str, float]:
        """:meth:`output_array` by name."""
        return dict(zip(self.output_names(), self.output_array().tolist()))

    def get_state(self) -> dict[str, Any]:
        """x̂, P, the last innovation and NIS and the latest inputs (JSON-able)."""
        return {"x": self.x.tolist(), "P": self.P.tolist(), "innovation": self.innovation.tolist(),
                "nis": self.nis, "inputs": dict(self.inputs)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` snapshot (of an instance with the same case)."""
        x = np.array(state["x"], dtype=float)
        p = np.array(state["P"], dtype=float, order="C")
        if x.shape != self.x.shape or p.shape != self.P.shape:
            raise ValueError(f"CalibrationFilter case {self.case} state needs {self.x.size} states, "
                             f"got x of shape {x.shape} and P of shape {p.shape}")
        self.x, self.P = x, p
        self.innovation = np.array(state["innovation"], dtype=float)
        self.nis = float(state["nis"])
        self.set_inputs(state["inputs"])


assert CalibrationFilterModel.input_names() == INPUT_NAMES, "the inputs are declared in the slot order of filters.py"
