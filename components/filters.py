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
every step (:func:`~ginscal.components.kalman.check_covariance`).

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
Table 1). Both quanta must be > 0 (declared with the smallest positive
double as minimum, FMI ``min`` being inclusive), unlike the GINS's where 0
disables the noise: R must be positive definite. A zero quantum is not
handled as an exact measurement: S = R is singular at t = 0 (navigation P =
0), and after the first updates the Joseph-form P of the errors the exact
measurements determine goes negative by round-off (measured: −2e-36 on δL
within 4 s with velocity_quantum = 0, in every case).

Parameters are checked against their declared ranges by one function
(:func:`check_declared`), so the constructor refuses exactly what the
declaration excludes; the only further rule is ``max_step`` > 0.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from . import earth, ins
from .error_model import (N_SENSOR, NAV_NAMES_EULER, NAV_NAMES_QUATERNION, exact_error_step, exact_process_noise,
                          nav_names, process_noise_density, reference_point, state_names,
                          system_matrix, vector_groups)
from .ins import Site
from .kalman import (FilterHealthError, check_covariance, check_finite, correlations, joseph_update, propagate_covariance,
                     series_terms, state_groups, symmetrize, transition_top, van_loan_process_noise)
from .platform_models import (INJECTION_PARAMETERS, NOISE_PARAMETERS, PAPER_LATITUDE, PAPER_LONGITUDE,
                              PAPER_V0_EAST, SENSOR_PARAMETERS, SITE_PARAMETERS)
from .sensors import CORRELATION_NAMES, CORRELATION_PAIRS, SENSOR_ERROR_NAMES, TABLE1_SIGMA
from .variables import Model, Variable, input_, output, parameter

__all__ = ["CalibrationFilterModel", "FilterHealthError", "check_declared"]

_SENSOR = {v.name: v for v in SENSOR_PARAMETERS}
_POSITIVE = math.ulp(0.0)
"""The smallest positive double: the declared minimum of a parameter that must be > 0."""
_MAX_STEP = {v.name: v for v in INJECTION_PARAMETERS}["max_step"]
_GINS_NOISE = {v.name: v for v in NOISE_PARAMETERS}


def _gins_noise(name: str, role: str, minimum: float = 0.0) -> Variable:
    """The GINS's declaration of noise parameter ``name`` (same unit, display unit and default), for the filter.

    One scenario value then sets the simulated noise and the filter's model of it
    (docs/design.md §4); ``role`` says what the filter derives from it.
    """
    return dataclasses.replace(_GINS_NOISE[name], description=f"{role} (same name as the GinsPlatform's)",
                               min=minimum, shared=True)


_EULER_ONLY = " (case 1 only; 0 in cases 2 and 3)"
_QUATERNION_ONLY = " (cases 2 and 3 only; 0 in case 1)"
_NAV_DOC = {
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


def _variables() -> tuple:
    params = (
        parameter("case", "1", "Filter model: 1 Euler-angle linear KF (18 states), 2 quaternion linear KF "
                  "(19 states), 3 quaternion EKF with the exact nonlinear INS step (19 states)", 3, type="Integer",
                  min=1, max=3),
        *(parameter(f"prior_{n}", _SENSOR[n].unit, f"Prior 1 sigma of the {_meaning(n)}", getattr(TABLE1_SIGMA, n),
                    _SENSOR[n].display_unit, min=0.0) for n in SENSOR_ERROR_NAMES),
        _gins_noise("velocity_quantum", "Velocity output quantum of the GINS: R = quantum^2/12 on each velocity "
                    "difference (> 0)", _POSITIVE),
        _gins_noise("position_quantum", "Latitude and longitude output quantum of the GINS: R = quantum^2/12 on "
                    "each position difference (> 0)", _POSITIVE),
        _gins_noise("gyro_random_walk", "Gyro white noise (angle random walk) of the GINS: process noise on the "
                    "attitude error"),
        _gins_noise("accel_random_walk", "Accelerometer white noise (velocity random walk) of the GINS: process "
                    "noise on the velocity errors"),
        dataclasses.replace(_MAX_STEP, description="Largest RK4 step of the case-3 prediction (same name and "
                            "rule as the GinsPlatform's: a longer communication step is sub-stepped)", shared=True),
        *SITE_PARAMETERS,
    )
    inputs = []
    for source, what in (("gins", "GINS output"), ("ref", "true-model output")):
        for name, unit, display, meaning in _MEASUREMENTS:
            value = {"latitude": PAPER_LATITUDE, "longitude": PAPER_LONGITUDE, "v_north": 0.0,
                     "v_east": PAPER_V0_EAST}[name]
            inputs.append(input_(f"{source}_{name}", unit, f"{what}: {meaning}", value, display))
    inputs += [input_(f"ref_q{i}", "1", f"true-model platform attitude quaternion q_p^n, component {i}",
                      1.0 if i == 0 else 0.0) for i in range(4)]
    inputs += [input_(f"ref_f_{a}", "m/s2", f"true-model specific force in platform axes, {a} component"
                      + (" (not used: the vertical channel is not mechanized)" if a == "z" else ""),
                      -_G0 if a == "z" else 0.0, "g" if a == "z" else "ug") for a in "xyz"]
    outputs = []
    for n in SENSOR_ERROR_NAMES:
        v = _SENSOR[n]
        outputs.append(output(f"est_{n}", v.unit, f"Estimate of the {_meaning(n)}", v.display_unit))
        outputs.append(output(f"sigma_{n}", v.unit, f"Filter 1 sigma of the {_meaning(n)}", v.display_unit))
    for n in _NAV_ALL:
        unit, display, meaning, note = _NAV_DOC[n]
        outputs.append(output(f"est_{n}", unit, f"Predicted {meaning} (GINS minus true) at the next "
                              f"communication point{note}", display))
        outputs.append(output(f"sigma_{n}", unit, f"Filter 1 sigma of the predicted {meaning}{note}", display))
    outputs += [output(f"innovation_{name}", unit, f"Innovation of the {meaning} difference at the last update",
                       "arcsec" if unit == "rad" else display) for name, unit, display, meaning in _MEASUREMENTS]
    outputs.append(output("nis", "1", "Normalized innovation squared of the last update (chi-square, 4 dof)"))
    outputs += [output(name, "1", f"Filter correlation of the {SENSOR_ERROR_NAMES[i].replace('_', ' ')} and "
                       f"{SENSOR_ERROR_NAMES[j].replace('_', ' ')} estimates")
                for name, (i, j) in zip(CORRELATION_NAMES, CORRELATION_PAIRS)]
    return (*params, *inputs, *outputs)


def check_declared(variables: tuple[Variable, ...], values: Mapping[str, Any]) -> dict[str, Any]:
    """The parameter values, checked against their declarations: finite, integral where Integer, in [min, max].

    The one place where a model's constructor reads its ranges, so that it
    refuses exactly the values the declaration excludes.

    Returns
    -------
    name → value as float (Real) or int (Integer), for every declared parameter.

    Raises
    ------
    ValueError
        Naming the parameter, its range and the value.
    """
    out = {}
    for v in variables:
        if v.causality != "parameter":
            continue
        raw = values[v.name]
        value = float(raw)
        unit = "" if v.unit == "1" else f" {v.unit}"
        if v.type == "Integer":
            if not (math.isfinite(value) and value == int(value)) or (v.min is not None and value < v.min) \
                    or (v.max is not None and value > v.max):
                allowed = (", ".join(str(i) for i in range(int(v.min), int(v.max) + 1))
                           if v.min is not None and v.max is not None and v.max - v.min < 10 else None)
                rule = f"one of {allowed}" if allowed else f"an integer in [{v.min}, {v.max}]"
                raise ValueError(f"{v.name} must be {rule}, got {raw!r}")
            out[v.name] = int(value)
            continue
        low = "" if v.min is None else f" > 0{unit}" if v.min == _POSITIVE else f" >= {v.min:g}{unit}"
        high = f" <= {v.max:g}{unit}" if v.max is not None else ""
        if not math.isfinite(value) or (v.min is not None and value < v.min) \
                or (v.max is not None and value > v.max):
            rule = " and".join(filter(None, (low, high))) or " finite"
            raise ValueError(f"{v.name} must be{rule}, got {raw!r}")
        out[v.name] = value
    return out


class CalibrationFilterModel(Model):
    """The calibration Kalman filter of docs/design.md §4, one case per instance."""

    name = "CalibrationFilter"
    description = ("Calibration Kalman filter of a gimballed INS: estimates navigation errors and the 11 "
                   "sensor error coefficients from GINS minus true-model position and velocity (ginscal)")
    variables = _variables()
    sigma_meaning = ("the filter's own 1σ, √diag P of a linearized model (cases 1, 2: linear KF about the true "
                     "trajectory; case 3: EKF about the estimate), not a measured accuracy; how far the actual "
                     "errors exceed it is the Monte Carlo NEES of docs/results.md")

    def __init__(self, parameters: Mapping[str, Any] | None = None):
        self.parameters = self.with_defaults(parameters)
        p = check_declared(self.variables, self.parameters)
        self.case = p["case"]
        self.max_step = p["max_step"]
        if not self.max_step > 0.0:
            raise ValueError(f"max_step must be > 0 s, got {self.max_step}")
        qv, qp = p["velocity_quantum"], p["position_quantum"]
        self.accel_random_walk = p["accel_random_walk"]
        self.gyro_random_walk = p["gyro_random_walk"]
        self.site = Site.at(p["latitude0"], p["longitude0"], p["height0"])
        prior = [p[f"prior_{n}"] for n in SENSOR_ERROR_NAMES]

        self.state_names = state_names(self.case)
        self.n_nav = len(nav_names(self.case))
        size = self.n_nav + N_SENSOR
        self.x = np.zeros(size)
        # P is kept in Fortran order (the layout dgemm returns), so that a restored P takes the
        # same BLAS paths and a restored filter continues bit-identically
        self.P = np.asfortranarray(np.diag(np.concatenate([np.zeros(self.n_nav), np.square(prior)])))
        self.innovation = np.zeros(4)
        self.nis = 0.0
        self.inputs = {v.name: float(v.start) for v in self.of_causality("input")}
        self._F = np.zeros((size, size))
        self._r_diag = np.array([qp * qp, qp * qp, qv * qv, qv * qv]) / 12.0
        self._r = np.diag(self._r_diag)
        self._noise = self.accel_random_walk > 0.0 or self.gyro_random_walk > 0.0
        self._groups = state_groups(vector_groups(self.case))
        self._terms: dict[float, int] = {}
        self._keys = ([f"est_{n}" for n in self.state_names] + [f"sigma_{n}" for n in self.state_names]
                      + [f"innovation_{m[0]}" for m in _MEASUREMENTS] + ["nis"] + list(CORRELATION_NAMES))
        self._pairs = [(self.n_nav + i, self.n_nav + j) for i, j in CORRELATION_PAIRS]
        self._zeros = {v.name: 0.0 for v in self.of_causality("output")}

    # --- co-simulation ---------------------------------------------------

    def do_step(self, t: float, h: float) -> None:
        """Update with the measurement at t, then propagate to t + h (docs/design.md §5).

        Raises
        ------
        FilterHealthError
            A non-finite quantity or a covariance that is not symmetric positive
            semi-definite; the message names the case, the time [s] and the quantity.
        ValueError
            A negative step, or (cases 1, 2) one too long for the discretization.
        """
        if not h >= 0.0:
            raise ValueError(f"communication step must be >= 0 s, got {h!r}")
        try:
            self._update()
            if self.case == 3:
                self._propagate_exact(h)
            else:
                self._propagate_linear(h)
        except FilterHealthError as e:
            raise FilterHealthError(f"CalibrationFilter case {self.case} at t = {t:.9g} s: {e}") from None

    def _update(self) -> None:
        """Joseph update with z(t) = GINS − true (latitude, longitude, V_N, V_E)."""
        u = self.inputs
        z = np.array([u["gins_latitude"] - u["ref_latitude"],
                      math.remainder(u["gins_longitude"] - u["ref_longitude"], math.tau),
                      u["gins_v_north"] - u["ref_v_north"],
                      u["gins_v_east"] - u["ref_v_east"]])
        if not math.isfinite(z.sum()):
            check_finite(z, "measurement z = GINS − true model")
        self.x, self.P, self.innovation, self.nis = joseph_update(self.x, self.P, z, self._r)

    def _propagate_linear(self, h: float) -> None:
        """Cases 1, 2: x̂, P from t to t + h with F at the true-model inputs at t."""
        u = self.inputs
        ref = reference_point(self.site, u["ref_latitude"], u["ref_v_north"], u["ref_v_east"],
                              (u["ref_q0"], u["ref_q1"], u["ref_q2"], u["ref_q3"]), u["ref_f_x"], u["ref_f_y"])
        n, x = self.n_nav, self.x
        f = system_matrix(self._F, ref, self.case)
        terms = self._series_terms(h)
        phi_top = transition_top(f[:n], h, terms)
        x[:n] = phi_top @ x
        check_finite(x, "state estimate")
        p = self.P
        propagate_covariance(p, phi_top)
        if self._noise:
            qc = process_noise_density(ref, self.case, self.accel_random_walk, self.gyro_random_walk)
            p[:n, :n] += van_loan_process_noise(f[:n, :n], qc, h, terms)
        self._check_and_symmetrize()

    def _propagate_exact(self, h: float) -> None:
        """Case 3: the exact nonlinear step and its exact Jacobian (docs/design.md §4)."""
        u = self.inputs
        x_true = np.array([u["ref_latitude"], u["ref_longitude"], u["ref_v_north"], u["ref_v_east"],
                           u["ref_q0"], u["ref_q1"], u["ref_q2"], u["ref_q3"]])
        n, x = self.n_nav, self.x
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # checked below
                dx, phi_top, gamma = exact_error_step(x_true, x[:n], x[n:], h, ins.substep_count(h, self.max_step),
                                                      self.site)
        except (ValueError, OverflowError, ZeroDivisionError) as e:  # math.* on an absurd estimate
            raise FilterHealthError(f"the INS step from the estimate failed ({e}): estimate "
                                    f"{np.array2string(x, precision=3, max_line_width=10**6)}") from None
        check_finite(phi_top, "transition matrix Φ")
        x[:n] = dx
        check_finite(x, "state estimate")
        p = self.P
        propagate_covariance(p, phi_top)
        if self._noise and h > 0.0:
            p[:n, :n] += exact_process_noise(gamma, h, self.accel_random_walk, self.gyro_random_walk)
        self._check_and_symmetrize()

    def _check_and_symmetrize(self) -> None:
        check_covariance(self.P, "P", self.state_names, self._groups)
        symmetrize(self.P)

    def _series_terms(self, h: float) -> int:
        terms = self._terms.get(h)
        if terms is None:
            terms = self._terms[h] = series_terms(h)
        return terms

    def outputs(self) -> dict[str, float]:
        """Estimates and σ of every state (0 for states the case lacks), innovations, NIS, sensor-error correlations."""
        out = dict(self._zeros)
        out.update(zip(self._keys, self.x.tolist() + np.sqrt(self.P.diagonal()).tolist()
                       + self.innovation.tolist() + [self.nis] + correlations(self.P, self._pairs)))
        return out

    def get_state(self) -> dict:
        """x̂, P, the last innovation and NIS and the latest inputs (JSON-able)."""
        return {"x": self.x.tolist(), "P": self.P.tolist(), "innovation": self.innovation.tolist(),
                "nis": self.nis, "inputs": dict(self.inputs)}

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`get_state` snapshot (of an instance with the same case)."""
        x = np.array(state["x"], dtype=float)
        p = np.array(state["P"], dtype=float, order="F")
        if x.shape != self.x.shape or p.shape != self.P.shape:
            raise ValueError(f"CalibrationFilter case {self.case} state needs {self.x.size} states, "
                             f"got x of shape {x.shape} and P of shape {p.shape}")
        self.x, self.P = x, p
        self.innovation = np.array(state["innovation"], dtype=float)
        self.nis = float(state["nis"])
        self.inputs = {k: float(v) for k, v in state["inputs"].items()}
