"""Batch calibration: maximum a posteriori sensor errors from a whole test record (docs/design.md §4a).

With z_k (k = 0 … N) the GINS − true measurements [ΔL, Δl, ΔV_N, ΔV_E] at
t_k = k h, h_k(θ) = x_k(θ)[:4] − x_k(0)[:4] the outputs the INS equations of
docs/design.md §3 predict for the sensor errors θ (both runs from the same
x0; the truth x_k(0) is integrated once), R = diag(q_p², q_p², q_v², q_v²)/12
and the prior θ ~ N(0, P_θ), P_θ = diag(σ_prior²):

    θ̂ = argmin  Σ_k (z_k − h_k(θ))ᵀ R⁻¹ (z_k − h_k(θ)) + θᵀ P_θ⁻¹ θ.

Gauss–Newton with the exact sensitivities S_k = ∂h_k/∂θ of the current
iterate (:func:`~ginscal.components.observability.scheduled_sensitivities`); a step that
does not decrease the cost is retried with Levenberg–Marquardt damping
(λ diag(AᵀA) added to the normal matrix, λ = 1e-3 after the first failure,
×10 per further failure, ÷10 per success, dropped below 1e-6). The
step is solved in prior-normalized coordinates u = θ/σ_prior by QR of the
stacked whitened system

    [R^{-1/2} S_k D ; I] δu ≈ [R^{-1/2} (z_k − h_k) ; −u]      (D = diag σ_prior),

by the triangular factor T of the augmented matrix [A | b] (its last column is
Qᵀb). The normal matrix, whose condition number squares that of A (docs/design.md
§4b), is never formed; the covariance (Σ S_kᵀR⁻¹S_k + P_θ⁻¹)⁻¹ = D (TᵀT)⁻¹ D
follows from T. Iteration stops when every
|δθ_i| < 1e-3 σ_i (σ the posterior σ at the iterate).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.linalg import solve_triangular

from . import ins
from .ins import Site
from .observability import N_MEAS, measurement_noise, scheduled_sensitivities, whitened_sensitivities
from .sensors import POSITION_QUANTUM, SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM, SensorErrors
from .transform import wrapped_difference

MEASUREMENT_NAMES = ("latitude", "longitude", "v_north", "v_east")
"""The recorded INS outputs a measurement is made of, in row order."""


def output_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a − b of (…, 4) rows [L, l, V_N, V_E], the longitude wrapped to [−π, π] (docs/design.md §4).

    Parameters
    ----------
    a, b : (K, ≥4) arrays, the first four columns [rad, rad, m/s, m/s].

    Returns
    -------
    (K, 4) differences.
    """
    d = np.asarray(a, dtype=float)[..., :N_MEAS] - np.asarray(b, dtype=float)[..., :N_MEAS]
    longitude = d[..., 1]  # a view: NaN stays NaN, for the caller's check
    finite = np.isfinite(longitude)
    longitude[finite] = _wrapped(longitude[finite])
    return d


_wrapped = np.vectorize(wrapped_difference, otypes=[float])


def _columns(signals) -> np.ndarray:
    if isinstance(signals, Mapping):
        missing = [n for n in MEASUREMENT_NAMES if n not in signals]
        if missing:
            raise ValueError(f"recorded outputs lack {', '.join(missing)}")
        return np.column_stack([np.asarray(signals[n], dtype=float) for n in MEASUREMENT_NAMES])
    a = np.asarray(signals, dtype=float)
    if a.ndim != 2 or a.shape[1] < N_MEAS:
        raise ValueError(f"recorded outputs must be (K, 4) [latitude, longitude, v_north, v_east], got {a.shape}")
    return a[:, :N_MEAS]


def measurement_record(gins, truth) -> np.ndarray:
    """The measurement record z_k = GINS − true from two recorded output series (docs/design.md §4).

    Parameters
    ----------
    gins, truth : each a mapping with 1-D arrays ``latitude``, ``longitude``,
        ``v_north``, ``v_east`` (SI, one value per sample), or a (K, 4) array with
        those columns in that order.

    Returns
    -------
    (K, 4) z_k [rad, rad, m/s, m/s], longitude difference wrapped to (−π, π].

    Raises
    ------
    ValueError
        On missing columns, different lengths or non-finite values.
    """
    g, t = _columns(gins), _columns(truth)
    if g.shape != t.shape:
        raise ValueError(f"GINS and truth records differ in length: {len(g)} and {len(t)} samples")
    z = output_difference(g, t)
    if not np.all(np.isfinite(z)):
        raise ValueError("measurement record holds non-finite values")
    return z


@dataclass(frozen=True)
class BatchResult:
    """Outcome of one batch calibration (docs/design.md §4a).

    Attributes
    ----------
    theta : (11,) θ̂ (SI, order of SENSOR_ERROR_NAMES).
    covariance : (11, 11) (J + P_θ⁻¹)⁻¹ at θ̂.
    sigma : (11,) √diag covariance.
    iterations : Gauss–Newton steps taken (accepted or damped retries).
    cost : the MAP cost at θ̂ (dimensionless, the χ² of residuals and prior).
    converged : every component of the last step was below the tolerance × σ.
    cost_history : cost at every accepted iterate, the start first.
    """

    theta: np.ndarray
    covariance: np.ndarray
    sigma: np.ndarray
    iterations: int
    cost: float
    converged: bool
    cost_history: tuple[float, ...] = field(default_factory=tuple)

    def errors(self) -> SensorErrors:
        """θ̂ as :class:`~ginscal.components.sensors.SensorErrors`."""
        return SensorErrors.from_array(self.theta)


class BatchCalibration:
    """MAP Gauss–Newton / Levenberg–Marquardt calibration over a whole record (docs/design.md §4a).

    Construction integrates the true model x_k(0) once (and its sensitivities,
    the first Gauss–Newton linearization from θ = 0); :meth:`estimate` then
    serves any number of records of the same test.

    Parameters
    ----------
    site : the test site; x0 : (8,) injection, the initial state of GINS and truth
        (:func:`ginscal.components.ins.initial_state`).
    h : communication step [s]; steps : N (the record has N + 1 samples); substeps : RK4 steps per h.
    position_quantum [rad], velocity_quantum [m/s] : the GINS output quanta, R = q²/12.
    prior_sigma : (11,) prior σ (default Table 1); prior mean 0.
    tolerance : stop when every |δθ_i| < tolerance · σ_i; max_iterations : step limit.
    injections : the velocity injections after t = 0 (:func:`ginscal.components.ins.injection_schedule`).
    """

    def __init__(self, site: Site, x0: np.ndarray, h: float, steps: int, substeps: int = 1,
                 position_quantum: float = POSITION_QUANTUM, velocity_quantum: float = VELOCITY_QUANTUM,
                 prior_sigma=None, tolerance: float = 1e-3, max_iterations: int = 20, injections: tuple = ()):
        self.site, self.h, self.steps, self.substeps = site, float(h), int(steps), int(substeps)
        self.x0 = np.asarray(x0, dtype=float)
        self.prior = TABLE1_SIGMA.as_array() if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
        self.r_diag = measurement_noise(position_quantum, velocity_quantum)
        self.whiten = 1.0 / np.sqrt(self.r_diag)
        self.tolerance, self.max_iterations = float(tolerance), int(max_iterations)
        self.injections = tuple(injections)
        self.truth, s0 = scheduled_sensitivities(site, self.x0, self.h, self.steps, self.substeps,
                                       np.zeros(len(SENSOR_ERROR_NAMES)), self.injections)
        self._at_zero = (np.zeros(len(SENSOR_ERROR_NAMES)), self.truth, s0)

    def predicted(self, x: np.ndarray) -> np.ndarray:
        """h_k(θ) = x_k(θ)[:4] − x_k(0)[:4] for a trajectory x (N+1, 8) → (N+1, 4)."""
        return output_difference(x, self.truth)

    def _linearize(self, theta: np.ndarray, z: np.ndarray):
        """Whitened residual (4(N+1),), whitened Jacobian in u (4(N+1), 11), cost at θ."""
        if np.array_equal(theta, self._at_zero[0]):
            x, s = self._at_zero[1:]
        else:
            x, s = scheduled_sensitivities(self.site, self.x0, self.h, self.steps, self.substeps, theta, self.injections)
        r = ((z - self.predicted(x)) * self.whiten).ravel()
        a = whitened_sensitivities(s[:, :N_MEAS], self.r_diag, self.prior).reshape(r.size, -1)
        u = theta / self.prior
        return r, a, float(r @ r + u @ u)

    def estimate(self, z: np.ndarray, theta0=None) -> BatchResult:
        """θ̂ and its covariance from a measurement record z (N+1, 4) (docs/design.md §4a).

        Parameters
        ----------
        z : (N+1, 4) GINS − true [rad, rad, m/s, m/s] at t = 0, h, …, N h
            (:func:`measurement_record`).
        theta0 : (11,) start (SI), default 0.

        Returns
        -------
        :class:`BatchResult`; non-convergence within ``max_iterations`` is
        reported by ``converged = False``, not raised.
        """
        z = np.asarray(z, dtype=float)
        if z.shape != (self.steps + 1, N_MEAS):
            raise ValueError(f"record must be ({self.steps + 1}, {N_MEAS}), got {z.shape}")
        n = len(self.prior)
        theta = np.zeros(n) if theta0 is None else np.asarray(theta0, dtype=float).copy()
        r, a, cost = self._linearize(theta, z)
        history = [cost]
        damping, iterations, converged = 0.0, 0, False
        while True:
            u = theta / self.prior
            # T of [A | b]: its last column is Qᵀb, so Q itself is never formed
            tri = np.linalg.qr(np.column_stack([np.vstack([a, np.eye(n)]), np.concatenate([r, -u])]),
                               mode="r")
            tri, rhs = tri[:n, :n], tri[:n, n]
            tri_inv = solve_triangular(tri, np.eye(n))
            sigma_u = np.sqrt(np.einsum("ij,ij->i", tri_inv, tri_inv))     # √diag (TᵀT)⁻¹
            du = solve_triangular(tri, rhs)                                 # the Gauss–Newton step
            if np.all(np.abs(du) < self.tolerance * sigma_u):
                converged = True
                break
            if iterations == self.max_iterations:
                break
            if damping > 0.0:     # Marquardt: rows √λ diag(‖A e_i‖) appended, zero right-hand side
                marquardt = math.sqrt(damping) * np.diag(np.linalg.norm(tri, axis=0))
                tri2 = np.linalg.qr(np.column_stack([np.vstack([tri, marquardt]),
                                                     np.concatenate([rhs, np.zeros(n)])]), mode="r")
                du = solve_triangular(tri2[:n, :n], tri2[:n, n])
            iterations += 1
            trial = theta + du * self.prior
            r_t, a_t, cost_t = self._linearize(trial, z)
            if cost_t < cost:
                theta, r, a, cost = trial, r_t, a_t, cost_t
                history.append(cost)
                damping = 0.0 if damping <= 1e-6 else damping / 10.0
            else:
                damping = 1e-3 if damping == 0.0 else 10.0 * damping
        cov = self.prior[:, None] * (tri_inv @ tri_inv.T) * self.prior[None, :]
        return BatchResult(theta, cov, np.sqrt(np.diag(cov)), iterations, cost, converged, tuple(history))


def synthetic_record(site: Site, x0: np.ndarray, h: float, steps: int, substeps: int, theta: np.ndarray,
                     quanta: tuple[float, float] = (POSITION_QUANTUM, VELOCITY_QUANTUM),
                     rng: np.random.Generator | None = None, truth: np.ndarray | None = None) -> np.ndarray:
    """A measurement record of a simulated test: GINS with θ plus quantization noise, minus truth.

    The GINS run is :func:`ginscal.components.ins.integrate` with sensor errors θ;
    its outputs [L, l, V_N, V_E] carry independent uniform noise of width
    (q_p, q_p, q_v, q_v) (docs/design.md §3); the truth is the same run with θ = 0.

    Parameters
    ----------
    site, x0, h, steps, substeps : the test; theta : (11,) sensor errors (SI).
    quanta : (q_p [rad], q_v [m/s]); rng : noise generator, None for a noise-free record.
    truth : (N+1, 8) precomputed truth trajectory, or None to integrate it.

    Returns
    -------
    (N+1, 4) z_k = GINS − true.
    """
    gins = ins.integrate(x0, h, steps, site, SensorErrors.from_array(theta), substeps)[:, :N_MEAS]
    if rng is not None:
        width = np.array([quanta[0], quanta[0], quanta[1], quanta[1]])
        gins = gins + rng.uniform(-0.5, 0.5, gins.shape) * width
    if truth is None:
        truth = ins.integrate(x0, h, steps, site, SensorErrors(), substeps)
    return measurement_record(gins, truth[:, :N_MEAS])
