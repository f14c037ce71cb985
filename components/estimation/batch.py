"""Batch calibration: maximum a posteriori sensor errors from a whole test record (docs/design.md §4a).

With z_k (k = 0 … N) the GINS − true measurements [ΔL, Δl, ΔV_N, ΔV_E] at
t_k = k h, h_k(θ) = x_k(θ)[:4] − x_k(0)[:4] the outputs the INS equations of
docs/design.md §3 predict for the sensor errors θ (both runs from the same
x0; the truth x_k(0) is integrated once), R = diag(q_p², q_p², q_v², q_v²)/12
and the prior θ ~ N(0, P_θ), P_θ = diag(σ_prior²):

    θ̂ = argmin  Σ_k (z_k − h_k(θ))ᵀ R⁻¹ (z_k − h_k(θ)) + θᵀ P_θ⁻¹ θ.

Gauss–Newton with the exact sensitivities S_k = ∂h_k/∂θ
(:func:`~ginscal.components.estimation.observability.scheduled_sensitivities`, a
*pass*), the Jacobian of a pass kept for chord steps while it serves
(docs/design.md §4a): a Gauss–Newton step's new iterate is evaluated by its
trajectory alone (:func:`~ginscal.components.estimation.observability.scheduled_trajectory`,
the INS without the tangent-linear model), and the next step is the chord
step, the same least-squares problem with the kept Jacobian and the new
residual. A chord step larger than :data:`CHORD_CONTRACTION` × the step
before it, or one that does not decrease the cost, sends the iterate to a
pass instead; so does a chord step below the tolerance, or one predicted
(by that ratio) to leave the next below it. The stopping rule is tested
only on the exact Gauss–Newton step of a pass — the fixed point of chord
steps alone is not the MAP, their gradient being that of the kept
Jacobian — so the last pass is at θ̂. A Gauss–Newton step that does not
decrease the cost is retried with Levenberg–Marquardt damping (λ diag(AᵀA)
added to the normal matrix, λ = 1e-3 after the first failure, ×10 per
further failure, ÷10 per success, dropped below 1e-6), each damped trial
evaluated by a pass. The
step is solved in prior-normalized coordinates u = θ/σ_prior by QR of the
stacked whitened system

    [R^{-1/2} S_k D ; I] δu ≈ [R^{-1/2} (z_k − h_k) ; −u]      (D = diag σ_prior),

by the triangular factor T of the augmented matrix [A | b] (its last column is
Qᵀb). The normal matrix, whose condition number squares that of A (docs/design.md
§4b), is never formed; the covariance (Σ S_kᵀR⁻¹S_k + P_θ⁻¹)⁻¹ = D (TᵀT)⁻¹ D
follows from T. A chord step solves TᵀT δu = Aᵀr − u with the kept T
(its accuracy only decides how fast the iteration goes). Iteration stops when every
|δθ_i| < 1e-3 σ_i of the exact step (σ the posterior σ at the iterate).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dgeqrf

from ..compiled import Array
from ..linalg import triangular_factor
from ..physics import ins
from ..physics.ins import Injection, Site
from ..physics.sensors import POSITION_QUANTUM, SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM, SensorErrors
from ..physics.transform import wrapped_difference
from .observability import (
    N_MEAS,
    measurement_noise,
    scheduled_sensitivities,
    scheduled_trajectory,
    whitened_sensitivities,
)

MEASUREMENT_NAMES = ("latitude", "longitude", "v_north", "v_east")
"""The recorded INS outputs a measurement is made of, in row order."""
CHORD_CONTRACTION = 1e-3
"""A chord step is taken only while it is at most this fraction of the step before it (docs/design.md §4a)."""


def output_difference(a: Array, b: Array) -> Array:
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
    # wrapped_difference is d itself for |d| < π: only the differences across the cut are computed
    across = np.isfinite(longitude) & (np.abs(longitude) >= math.pi)
    longitude[across] = [wrapped_difference(v) for v in longitude[across]]
    return cast(Array, d)


def _columns(signals: Mapping[str, ArrayLike] | ArrayLike) -> Array:
    if isinstance(signals, Mapping):
        missing = [n for n in MEASUREMENT_NAMES if n not in signals]
        if missing:
            raise ValueError(f"recorded outputs lack {', '.join(missing)}")
        return np.column_stack([np.asarray(signals[n], dtype=float) for n in MEASUREMENT_NAMES])
    a = np.asarray(signals, dtype=float)
    if a.ndim != 2 or a.shape[1] < N_MEAS:
        raise ValueError(f"recorded outputs must be (K, 4) [latitude, longitude, v_north, v_east], got {a.shape}")
    return a[:, :N_MEAS]


def measurement_record(gins: Mapping[str, ArrayLike] | ArrayLike, truth: Mapping[str, ArrayLike] | ArrayLike) -> Array:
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
class CalibrationResult:
    """Outcome of one :meth:`BatchCalibration.estimate` (docs/design.md §4a).

    Attributes
    ----------
    theta : (11,) θ̂ (SI, order of SENSOR_ERROR_NAMES).
    covariance : (11, 11) (J + P_θ⁻¹)⁻¹ at θ̂.
    sigma : (11,) √diag covariance.
    iterations : steps taken, Gauss–Newton and chord (accepted or damped retries).
    cost : the MAP cost at θ̂ (dimensionless, the χ² of residuals and prior).
    converged : every component of the last step was below the tolerance × σ.
    cost_history : cost at every accepted iterate, the start first.
    passes : sensitivity passes made (the one at θ = 0 made at construction not counted).
    """

    theta: Array
    covariance: Array
    sigma: Array
    iterations: int
    cost: float
    converged: bool
    cost_history: tuple[float, ...] = field(default_factory=tuple)
    passes: int = 0

    def errors(self) -> SensorErrors:
        """θ̂ as :class:`~ginscal.components.physics.sensors.SensorErrors`."""
        return SensorErrors.from_array(self.theta)


class BatchCalibration:
    """MAP Gauss–Newton / Levenberg–Marquardt calibration over a whole record (docs/design.md §4a).

    Construction integrates the true model x_k(0) once (and its sensitivities,
    the first Gauss–Newton linearization from θ = 0); :meth:`estimate` then
    serves any number of records of the same test.

    Parameters
    ----------
    site : the test site; x0 : (8,) injection, the initial state of GINS and truth
        (:func:`ginscal.components.physics.ins.initial_state`).
    h : communication step [s]; steps : N (the record has N + 1 samples); substeps : RK4 steps per h.
    position_quantum [rad], velocity_quantum [m/s] : the GINS output quanta, R = q²/12.
    prior_sigma : (11,) prior σ (default Table 1); prior mean 0.
    tolerance : stop when every |δθ_i| < tolerance · σ_i; max_iterations : step limit.
    injections : the velocity injections after t = 0 (:func:`ginscal.components.physics.ins.injection_schedule`).
    """

    def __init__(self, site: Site, x0: Array, h: float, steps: int, substeps: int = 1,
                 position_quantum: float = POSITION_QUANTUM, velocity_quantum: float = VELOCITY_QUANTUM,
                 prior_sigma: ArrayLike | None = None, tolerance: float = 1e-3, max_iterations: int = 20,
                 injections: tuple[Injection, ...] = ()) -> None:
        self.site, self.h, self.steps, self.substeps = site, float(h), int(steps), int(substeps)
        self.x0 = np.asarray(x0, dtype=float)
        self.prior = TABLE1_SIGMA.as_array() if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
        self.r_diag = measurement_noise(position_quantum, velocity_quantum)
        self.whiten = 1.0 / np.sqrt(self.r_diag)
        self.tolerance, self.max_iterations = float(tolerance), int(max_iterations)
        self.injections = tuple(injections)
        self.truth, s0 = scheduled_sensitivities(site, self.x0, self.h, self.steps, self.substeps,
                                       np.zeros(len(SENSOR_ERROR_NAMES)), self.injections)
        self._at_zero = (np.zeros(len(SENSOR_ERROR_NAMES)), self.truth, self._whitened(s0))

    def predicted(self, x: Array) -> Array:
        """h_k(θ) = x_k(θ)[:4] − x_k(0)[:4] for a trajectory x (N+1, 8) → (N+1, 4)."""
        return output_difference(x, self.truth)

    def _whitened(self, s: Array) -> Array:
        """The whitened Jacobian in u, R^{-1/2} S_k D stacked (4(N+1), 11), of sensitivities (N+1, 8, 11)."""
        return whitened_sensitivities(s[:, :N_MEAS], self.r_diag, self.prior).reshape(-1, len(self.prior))

    def _residual(self, theta: Array, z: Array, x: Array) -> tuple[Array, float]:
        """Whitened residual (4(N+1),) and cost at θ, of the trajectory x (N+1, 8) of θ."""
        r = ((z - self.predicted(x)) * self.whiten).ravel()
        u = theta / self.prior
        return r, float(r @ r + u @ u)

    def _evaluate(self, theta: Array, z: Array) -> tuple[Array, float]:
        """Whitened residual and cost at θ from the trajectory alone (no sensitivities)."""
        x = scheduled_trajectory(self.site, self.x0, self.h, self.steps, self.substeps, theta, self.injections)
        return self._residual(theta, z, x)

    def _linearize(self, theta: Array, z: Array) -> tuple[Array, float, Array, bool]:
        """Whitened residual (4(N+1),), whitened Jacobian in u (4(N+1), 11), cost at θ; whether a pass was made."""
        if np.array_equal(theta, self._at_zero[0]):
            x, a = self._at_zero[1:]
            return *self._residual(theta, z, x), a, False
        x, s = scheduled_sensitivities(self.site, self.x0, self.h, self.steps, self.substeps, theta, self.injections)
        return *self._residual(theta, z, x), self._whitened(s), True

    def estimate(self, z: Array, theta0: ArrayLike | None = None) -> CalibrationResult:
        """θ̂ and its covariance from a measurement record z (N+1, 4) (docs/design.md §4a).

        Parameters
        ----------
        z : (N+1, 4) GINS − true [rad, rad, m/s, m/s] at t = 0, h, …, N h
            (:func:`measurement_record`).
        theta0 : (11,) start (SI), default 0.

        Returns
        -------
        :class:`CalibrationResult`; non-convergence within ``max_iterations`` is
        reported by ``converged = False``, not raised.
        """
        z = np.asarray(z, dtype=float)
        if z.shape != (self.steps + 1, N_MEAS):
            raise ValueError(f"record must be ({self.steps + 1}, {N_MEAS}), got {z.shape}")
        n = len(self.prior)
        theta = np.zeros(n) if theta0 is None else np.asarray(theta0, dtype=float).copy()
        r, cost, a, made = self._linearize(theta, z)
        passes = int(made)
        history = [cost]
        damping, iterations, converged = 0.0, 0, False
        fresh, previous = True, math.inf       # a from a pass at θ; size of the step that led to θ
        while True:
            u = theta / self.prior
            if fresh:
                tri, rhs = _factor(a, r, u)
                tri_inv = solve_triangular(tri, np.eye(n))
                sigma_u = np.sqrt(np.einsum("ij,ij->i", tri_inv, tri_inv))     # √diag (TᵀT)⁻¹
                du = solve_triangular(tri, rhs)                                 # the Gauss–Newton step
            else:                                                               # the chord step, kept T and A
                du = solve_triangular(tri, solve_triangular(tri, a.T @ r - u, trans="T"))
            size = float(np.max(np.abs(du) / sigma_u))
            if fresh and size < self.tolerance:
                converged = True
                break
            if not fresh and (size < self.tolerance or size > CHORD_CONTRACTION * previous):
                r, cost, a, made = self._linearize(theta, z)
                passes, fresh, history[-1] = passes + made, True, cost
                continue
            if iterations == self.max_iterations:
                break
            if damping > 0.0:     # Marquardt: rows √λ diag(‖A e_i‖) appended, zero right-hand side
                marquardt = math.sqrt(damping) * np.diag(np.linalg.norm(tri, axis=0))
                tri2 = triangular_factor(np.column_stack([np.vstack([tri, marquardt]),
                                                   np.concatenate([rhs, np.zeros(n)])]))
                du = solve_triangular(tri2[:n, :n], tri2[:n, n])
            iterations += 1
            trial = theta + du * self.prior
            # a pass where the trial is damped, or where the next chord step is predicted below the tolerance
            if damping > 0.0 or (not fresh and size * size / previous < self.tolerance):
                r_t, cost_t, a_t, made = self._linearize(trial, z)
                passes, fresh_t = passes + made, True
            else:
                (r_t, cost_t), a_t, fresh_t = self._evaluate(trial, z), a, False
            if cost_t < cost:
                theta, r, a, cost, fresh, previous = trial, r_t, a_t, cost_t, fresh_t, size
                history.append(cost)
                damping = 0.0 if damping <= 1e-6 else damping / 10.0
            elif not fresh:       # a chord step that does not decrease the cost: a pass at θ instead
                r, cost, a, made = self._linearize(theta, z)
                passes, fresh, history[-1] = passes + made, True, cost
            else:
                damping = 1e-3 if damping == 0.0 else 10.0 * damping
        if not fresh:             # stopped by max_iterations after a chord step: the covariance at θ
            r, cost, a, made = self._linearize(theta, z)
            passes, history[-1] = passes + made, cost
            tri_inv = solve_triangular(_factor(a, r, theta / self.prior)[0], np.eye(n))
        cov = self.prior[:, None] * (tri_inv @ tri_inv.T) * self.prior[None, :]
        return CalibrationResult(theta, cov, np.sqrt(np.diag(cov)), iterations, cost, converged, tuple(history), passes)


def _factor(a: Array, r: Array, u: Array) -> tuple[Array, Array]:
    """T (n, n) and the first n entries of Qᵀb of the QR of [A | b], A = [a; I], b = [r; −u] (docs/design.md §4a).

    Householder QR by LAPACK ``dgeqrf`` (what ``numpy.linalg.qr`` calls) of
    [A | b] written once in Fortran order; Q is never formed.

    Parameters
    ----------
    a : (m, n) whitened Jacobian; r : (m,) whitened residual; u : (n,) the iterate in prior units.
    """
    m, n = a.shape
    stacked = np.empty((m + n, n + 1), order="F")
    stacked[:m, :n], stacked[m:, :n], stacked[:m, n], stacked[m:, n] = a, np.eye(n), r, -u
    qr, _, _, info = dgeqrf(stacked, overwrite_a=True)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqrf failed (info = {info})")
    return np.triu(qr[:n, :n]), qr[:n, n].copy()


def synthetic_record(site: Site, x0: Array, h: float, steps: int, substeps: int, theta: Array,
                     quanta: tuple[float, float] = (POSITION_QUANTUM, VELOCITY_QUANTUM),
                     rng: np.random.Generator | None = None, truth: Array | None = None) -> Array:
    """A measurement record of a simulated test: GINS with θ plus quantization noise, minus truth.

    The GINS run is :func:`ginscal.components.physics.ins.integrate` with sensor errors θ;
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
