"""The calibration Kalman filter as a co-simulation model (docs/design.md §4, §5).

One instance runs one filter case:

- case 1: Euler small-angle attitude error, linear KF, 18 states;
- case 2: additive quaternion error δq, linear KF, 19 states;
- case 3: δq with the second-order terms of
  :func:`~ginscal.components.error_model.second_order_terms` (the paper's EKF).
  With ``second_order = 0`` it runs exactly the case-2 computation.

Timing (Jacobi coupling, docs/design.md §5): the inputs at t are the GINS and
true-model outputs at t. ``do_step(t, h)`` updates with z(t) = GINS − true
(latitude, longitude, north and east velocity), then propagates to t + h with
F built from the true-model inputs at t (``linearization = 0``, the default)
or from those inputs extrapolated to t + h/2 with the inputs of the previous
step (``linearization = 1``, :func:`midpoint_inputs`; the first step holds
t); the outputs are the prediction for t + h. Before the first step the
outputs are the prior (estimates 0, σ the prior σ, navigation σ 0,
innovations and NIS 0). The health of x̂ and P is checked at every step
(:func:`~ginscal.components.kalman.check_covariance`).

Propagation: linear cases x⁺ = Φ x̂, P⁺ = Φ P Φᵀ + Q_d with Φ = expm(F h).
Case 3 integrates ẋ = F x + s(x) linearized at the estimate x̂ (exponential
Euler): with A = F + ∂s/∂x(x̂), x⁺ = x̂ + Γ_A (F x̂ + s(x̂)), Γ_A = ∫₀ʰ e^{Aτ} dτ,
and P⁺ = Φ_A P Φ_Aᵀ + Q_d, Φ_A = expm(A h).

Model error: with σ_position = 1 cm the filter's σ of the sensor errors
shrinks to 1e-5 … 4e-4 of the prior in 5000 s, below what the neglected
terms allow — the hold of F at t (an O(h) time shift of the coefficients)
and the second-order products case 3 does not keep (K δf, m δf, as large as
the kept ones) — so on the paper's test the estimation errors are 5 … 80 σ
(3e-5 … 2e-2 of the prior σ). ``linearization = 1`` removes most of the
first.

Process noise: the simulated GINS has no noise in its dynamics (random-constant
sensor errors, deterministic navigation), so the densities ``q_velocity`` and
``q_attitude`` default to 0; the only mismatch between filter and simulation
is the linearization (the neglected products of errors, and the hold of F
over a step), and a non-zero Q would be tuning. They are available for
experiments.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from . import earth
from .error_model import (N_SENSOR, NAV_NAMES_EULER, NAV_NAMES_QUATERNION, add_second_order_jacobian,
                          nav_names, process_noise_density, rate_error, reference_point, second_order_terms,
                          state_names, system_matrix, vector_groups)
from .ins import Site
from .kalman import (FilterHealthError, check_covariance, check_finite, integrated_transition_apply,
                     joseph_update, propagate_covariance, series_terms, state_groups, symmetrize, transition_top,
                     van_loan_process_noise)
from .platform_models import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST, SENSOR_PARAMETERS, SITE_PARAMETERS
from .sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM
from .variables import Model, input_, output, parameter

__all__ = ["CalibrationFilterModel", "FilterHealthError"]

_SENSOR = {v.name: v for v in SENSOR_PARAMETERS}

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
                  "(19 states), 3 quaternion EKF with second-order terms (19 states)", 3, type="Integer",
                  min=1, max=3),
        parameter("second_order", "1", "Case 3 only: 1 keeps the second-order terms, 0 drops them "
                  "(then case 3 computes exactly what case 2 does)", 1, type="Integer", min=0, max=1),
        parameter("linearization", "1", "Reference of F over a step: 0 the true-model inputs at t (zero-order "
                  "hold), 1 extrapolated to t + h/2 from the inputs at t and at the previous step", 0,
                  type="Integer", min=0, max=1),
        *(parameter(f"prior_{n}", _SENSOR[n].unit, f"Prior 1 sigma of the {_meaning(n)}", getattr(TABLE1_SIGMA, n),
                    _SENSOR[n].display_unit, min=0.0) for n in SENSOR_ERROR_NAMES),
        parameter("sigma_velocity", "m/s", "Measurement noise 1 sigma of each velocity difference "
                  "(uniform quantization: quantum / sqrt(12))", VELOCITY_QUANTUM / math.sqrt(12.0), "ft/s",
                  min=0.0),
        parameter("sigma_position", "m", "Measurement noise 1 sigma of each position difference "
                  "(converted to rad with the radii)", 0.01, min=0.0),
        parameter("q_velocity", "m2/s3", "Process-noise density of each horizontal velocity error", 0.0,
                  min=0.0),
        parameter("q_attitude", "rad2/s", "Process-noise density of the platform rate about each axis", 0.0,
                  min=0.0),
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
    return (*params, *inputs, *outputs)


def _choice(value: Any, name: str, allowed: tuple[int, ...]) -> int:
    if value != int(value) or int(value) not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(str, allowed))}, got {value!r}")
    return int(value)


def _nonnegative(value: Any, name: str, unit: str, strict: bool = False) -> float:
    value = float(value)
    if not (math.isfinite(value) and (value > 0.0 if strict else value >= 0.0)):
        raise ValueError(f"{name} must be {'>' if strict else '>='} 0 {unit}, got {value!r}")
    return value


class CalibrationFilterModel(Model):
    """The calibration Kalman filter of docs/design.md §4, one case per instance."""

    name = "CalibrationFilter"
    description = ("Calibration Kalman filter of a gimballed INS: estimates navigation errors and the 11 "
                   "sensor error coefficients from GINS minus true-model position and velocity (ginscal)")
    variables = _variables()

    def __init__(self, parameters: Mapping[str, Any] | None = None):
        p = self.with_defaults(parameters)
        self.parameters = p
        self.case = _choice(p["case"], "case", (1, 2, 3))
        self.second_order = _choice(p["second_order"], "second_order", (0, 1)) == 1 and self.case == 3
        self.midpoint = _choice(p["linearization"], "linearization", (0, 1)) == 1
        self.site = Site.at(p["latitude0"], p["longitude0"], p["height0"])
        prior = [_nonnegative(p[f"prior_{n}"], f"prior_{n}", _SENSOR[n].unit) for n in SENSOR_ERROR_NAMES]
        self.sigma_velocity = _nonnegative(p["sigma_velocity"], "sigma_velocity", "m/s", strict=True)
        self.sigma_position = _nonnegative(p["sigma_position"], "sigma_position", "m", strict=True)
        self.q_velocity = _nonnegative(p["q_velocity"], "q_velocity", "m2/s3")
        self.q_attitude = _nonnegative(p["q_attitude"], "q_attitude", "rad2/s")

        self.state_names = state_names(self.case)
        self.n_nav = len(nav_names(self.case))
        size = self.n_nav + N_SENSOR
        self.x = np.zeros(size)
        # P is kept in Fortran order (the layout dgemm returns), so that a restored P takes the
        # same BLAS paths and a restored filter continues bit-identically
        self.P = np.asfortranarray(np.diag(np.concatenate([np.zeros(self.n_nav), np.square(prior)])))
        self.innovation = np.zeros(4)
        self.nis = 0.0
        self.previous: list[float] | None = None  # reference inputs and step of the last do_step
        self.inputs = {v.name: float(v.start) for v in self.of_causality("input")}
        self._F = np.zeros((size, size))
        self._r = np.diag([0.0, 0.0, self.sigma_velocity ** 2, self.sigma_velocity ** 2])
        self._groups = state_groups(vector_groups(self.case))
        self._terms: dict[float, int] = {}
        self._keys = ([f"est_{n}" for n in self.state_names] + [f"sigma_{n}" for n in self.state_names]
                      + [f"innovation_{m[0]}" for m in _MEASUREMENTS] + ["nis"])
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
            A negative step or one too long for the discretization.
        """
        if not h >= 0.0:
            raise ValueError(f"communication step must be >= 0 s, got {h!r}")
        u = self.inputs
        now = [u["ref_latitude"], u["ref_v_north"], u["ref_v_east"], u["ref_q0"], u["ref_q1"],
               u["ref_q2"], u["ref_q3"], u["ref_f_x"], u["ref_f_y"]]
        try:
            ref = reference_point(self.site, now[0], now[1], now[2], now[3:7], now[7], now[8])
            self._update(ref)
            if self.midpoint and self.previous is not None and self.previous[-1] > 0.0:
                ref = reference_point(self.site, *midpoint_inputs(now, self.previous, h))
            self._propagate(ref, h)
        except FilterHealthError as e:
            raise FilterHealthError(f"CalibrationFilter case {self.case} at t = {t:.9g} s: {e}") from None
        self.previous = now + [h]

    def _update(self, ref) -> None:
        """Joseph update with z(t) = GINS − true (latitude, longitude, V_N, V_E)."""
        u = self.inputs
        z = [u["gins_latitude"] - u["ref_latitude"],
             math.remainder(u["gins_longitude"] - u["ref_longitude"], math.tau),
             u["gins_v_north"] - u["ref_v_north"],
             u["gins_v_east"] - u["ref_v_east"]]
        if not math.isfinite(math.fsum(z)):
            check_finite(np.array(z), "measurement z = GINS − true model")
        sp = self.sigma_position
        r = self._r
        r[0, 0] = (sp / ref.rm) ** 2
        r[1, 1] = (sp / (ref.rn * ref.cos_lat)) ** 2
        self.x, self.P, self.innovation, self.nis = joseph_update(self.x, self.P, np.array(z), r)

    def _propagate(self, ref, h: float) -> None:
        """x̂, P from t to t + h with F (and, case 3, the second-order terms) at ``ref``."""
        n, x = self.n_nav, self.x
        f = system_matrix(self._F, ref, self.case)
        terms = self._series_terms(h)
        if self.second_order:
            dw = rate_error(x, ref)
            a = add_second_order_jacobian(f.copy(), x, ref, dw)
            phi_top = transition_top(a[:n], h, terms)
            rate = f[:n] @ x + second_order_terms(x, ref, dw)[:n]
            x[:n] += integrated_transition_apply(a[:n, :n], rate, h, terms)
        else:
            a = f
            phi_top = transition_top(f[:n], h, terms)
            x[:n] = phi_top @ x
        check_finite(x, "state estimate")
        p = self.P
        propagate_covariance(p, phi_top)
        if self.q_velocity > 0.0 or self.q_attitude > 0.0:
            qc = process_noise_density(ref, self.case, self.q_velocity, self.q_attitude)
            p[:n, :n] += van_loan_process_noise(a[:n, :n], qc, h, terms)
        check_covariance(p, "P", self.state_names, self._groups)
        symmetrize(p)

    def _series_terms(self, h: float) -> int:
        terms = self._terms.get(h)
        if terms is None:
            terms = self._terms[h] = series_terms(h)
        return terms

    def outputs(self) -> dict[str, float]:
        """Estimates and σ of every state (0 for states the case lacks), innovations, NIS."""
        out = dict(self._zeros)
        out.update(zip(self._keys, self.x.tolist() + np.sqrt(self.P.diagonal()).tolist()
                       + self.innovation.tolist() + [self.nis]))
        return out

    def get_state(self) -> dict:
        """x̂, P, the last innovation and NIS, the previous reference and the latest inputs (JSON-able)."""
        return {"x": self.x.tolist(), "P": self.P.tolist(), "innovation": self.innovation.tolist(),
                "nis": self.nis, "previous": self.previous, "inputs": dict(self.inputs)}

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
        self.previous = None if state["previous"] is None else [float(v) for v in state["previous"]]
        self.inputs = {k: float(v) for k, v in state["inputs"].items()}


def midpoint_inputs(now: list[float], previous: list[float], h: float) -> list:
    """Reference inputs extrapolated to the middle of the step t → t + h.

    Linear extrapolation from the inputs at t (``now``: L, V_N, V_E, q0..q3,
    f_x, f_y) and at the previous communication point (``previous``: the same
    and the step that followed them): x(t + h/2) ≈ x(t) + (h/2) (x(t) − x(t − h'))/h'.
    Holding F at the midpoint makes Φ second-order accurate in h (the
    zero-order hold at t is first order). Returns the arguments of
    :func:`~ginscal.components.error_model.reference_point` after the site.
    """
    k = 0.5 * h / previous[-1]
    m = [a + k * (a - b) for a, b in zip(now, previous)]
    return [m[0], m[1], m[2], m[3:7], m[7], m[8]]
