"""Posterior Cramér–Rao bound of a calibration test with every noise of the scenario.

docs/design.md §4b (the posterior bound and the error budget), built on §3
(the INS, its sensor white noise, bias instability and quantized outputs),
§4.1 (measurement, R), §4.2 (process noise) and the quantization-only bound
of §4b (:mod:`~ginscal.components.estimation.observability`).

Method (P. Tichavský, C. Muravchik, A. Nehorai, "Posterior Cramér–Rao bounds
for discrete-time nonlinear filtering", IEEE TSP 46(5), 1998). For a model
linear in the state with additive Gaussian noise, the PCRB information
recursion of that paper is the Kalman filter's information recursion, so the
bound is the covariance of the Kalman filter of the model linearized about the
true trajectory at θ = θ_lin (default 0). It needs no data. The model (SI),
per RK4 sub-step j of length h_s = h/m (m = ``substeps``):

    (E1)  δx_{j+1} = Φ_j δx_j + Γ_j θ + Γ_j[:, c] (b_j + w_j),        δx_0 = 0
    (E2)  b_{j+1}  = a b_j + w_b,j,  a = e^{−h_s/τ},  Var w_b = σ_b² (1 − a²),  b_0 ~ N(0, σ_b²)
    (E3)  w_j ~ N(0, diag(N_g², N_g², N_g², N_a², N_a²) / h_s)
    (E4)  θ ~ N(0, diag σ_prior²)  (constant)
    (E5)  z_k = H δx_{km} + v_k,  H = [I_4 0],  R = diag(q_p², q_p², q_v², q_v²)/12   (k = 1 … N)

with δx the 8-state INS error [δL, δl, δV_N, δV_E, δq0…δq3] (GINS − true, the
state of :mod:`~ginscal.components.physics.ins`), Φ_j = ∂y/∂x and Γ_j = ∂y/∂θ of one RK4
sub-step (:func:`~ginscal.components.physics.ins_tangent.step_tangent` with one
sub-step along the true trajectory), c = :data:`BIAS_COLUMNS` the five bias
columns of Γ (gyro x, y, z, accelerometer x, y), b the bias-instability
Gauss–Markov states (only those with σ_b > 0 are carried) and w the sensor
white noise. (E1)+(E3) is how the GINS draws its white noise
(:func:`~ginscal.components.physics.sensors.with_white_noise`: a rate N n/√h_s held
over each RK4 sub-step, added to the biases), so the noise enters exactly
through the bias columns of the sub-step Jacobian; chaining per sub-step makes
the bound exact for m > 1 too (no O(h²/m) approximation). (E2) is the bias
instability of docs/design.md §3, as the GINS draws it
(``gyro_bias_instability``, ``accel_bias_instability``: held over each RK4
sub-step, stationary at the start). Velocity injections during the run add
the same θ-free increment to the GINS and the true model, so they move the
linearization trajectory and leave (E1) as it is. Measurements exist at
the communication points t_k = k h; z_0 carries no information (δx_0 = 0).

Numerics. The information on θ grows to ~1e12 × the prior, so the recursion
runs in normalized coordinates

    u = [T δx, θ / σ_prior, b / σ_b],   T = diag(1/σ_p, 1/σ_p, 1/σ_v, 1/σ_v, k_q/σ_v × 4)

(σ_p = q_p/√12, σ_v = q_v/√12, k_q = 2g/ω_s, ω_s = √(g/R): a tilt of δq feeds
2g δq into velocity over 1/ω_s), in which the prior of θ and b is I and the
measurement noise is I, as a square-root covariance (array) filter: P = S Sᵀ
with S kept by Householder QR, never P itself,

    (E6)  time update:         [F S, L] Qᵀ = [S⁻, 0]          (QR of [(F S)ᵀ; Lᵀ])
    (E7)  measurement update:  [[I_4, H S⁻], [0, S⁻]] Qᵀ = [[R_e^{1/2}, 0], [K̄, S⁺]]

(F the augmented transition, L L ᵀ the augmented process-noise covariance).
P is positive semi-definite by construction and symmetric up to the one
product S Sᵀ (symmetrized). Householder QR is column-wise backward stable, and
each column of the transposed pre-arrays is one row of S (one state): every
state's row is perturbed relative to its own size, so a θ row that has
shrunk by 1e6 keeps its relative accuracy (a covariance-form Joseph filter
loses ~ε × 1e12 relative there). The standard square-root *information* form
needs Φ⁻¹, and Φ is singular (the renormalization of q projects onto the
tangent space of the unit sphere, rank 7), so the covariance form is used.

Pure functions over numpy arrays; :func:`posterior_bound` and
:func:`error_budget` chain them.
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from .. import compiled
from ..compiled import Array
from ..linalg import triangular_factor
from ..physics.ins import Injection, Site, apply_injections, due_injections, initial_state
from ..physics.ins_tangent import step_tangent, tangent_step
from ..physics.parameters import SENSOR_PARAMETERS
from ..physics import sensors
from ..physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ..units import DISPLAY_UNITS, si_value

N_STATE = 8
"""Size of the INS error state δx."""
N_THETA = len(SENSOR_ERROR_NAMES)
"""Number of sensor error coefficients θ (11)."""
N_MEAS = 4
"""Measured rows of δx (H = [I_4 0]): δL, δl, δV_N, δV_E."""

BIAS_NAMES = ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "accel_bias_x", "accel_bias_y")
"""The biases the white noise w and the bias instability b add to, in the order of w and b."""
BIAS_COLUMNS = np.array([SENSOR_ERROR_NAMES.index(name) for name in BIAS_NAMES])
"""Columns of Γ = ∂y/∂θ through which w and b enter δx (E1)."""


class NoiseModel(sensors.NoiseModel):
    """:class:`~ginscal.components.physics.sensors.NoiseModel` with the bound's channel order,
    :data:`BIAS_NAMES` (gyro x, y, z, accel x, y) (docs/design.md §4b)."""

    __slots__ = ()

    def white_density(self) -> Array:
        """(5,) white-noise densities N² on (gyro x, y, z, accel x, y) [rad²/s, rad²/s, rad²/s, m²/s³, m²/s³]."""
        return self.channels(BIAS_NAMES)[0] ** 2

    def instability(self) -> tuple[Array, Array]:
        """(5,) stationary σ_b and (5,) τ [s] of the bias Gauss–Markov states (gyro x, y, z, accel x, y)."""
        _, sigma, tau = self.channels(BIAS_NAMES)
        return sigma, tau


def check_noise(noise: NoiseModel) -> None:
    """Refuse a noise model the bound cannot use, naming the field (ValueError)."""
    for name in ("position_quantum", "velocity_quantum"):
        if not getattr(noise, name) > 0.0:
            raise ValueError(f"{name} must be > 0 (the measurement noise of the bound), got {getattr(noise, name)}")
    for name in ("gyro_random_walk", "accel_random_walk", "gyro_bias_instability", "accel_bias_instability"):
        value = getattr(noise, name)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name} must be finite and >= 0, got {value}")
    for name in ("gyro_bias_correlation_time", "accel_bias_correlation_time"):
        if not getattr(noise, name) > 0.0:
            raise ValueError(f"{name} must be > 0 s, got {getattr(noise, name)}")


QUANTIZATION_ONLY = NoiseModel()
"""The paper's noise: output quantization only (VELOCITY_QUANTUM, POSITION_QUANTUM)."""
NAVIGATION_GRADE = NoiseModel(gyro_random_walk=si_value("0.001", "deg/√h"),
                              accel_random_walk=si_value("10", "µg/√Hz"))
"""Quantization + navigation-grade white noise: ARW 0.001 deg/√h, VRW 10 µg/√Hz (docs/design.md §4b)."""
NAVIGATION_GRADE_BIAS_INSTABILITY = NAVIGATION_GRADE._replace(
    gyro_bias_instability=si_value("0.003", "deg/h"), accel_bias_instability=si_value("10", "µg"),
    gyro_bias_correlation_time=3600.0, accel_bias_correlation_time=3600.0)
""":data:`NAVIGATION_GRADE` + bias instability 0.003 deg/h (gyros), 10 µg (accelerometers), τ = 1 h."""


class Linearization(NamedTuple):
    """The model (E1) along the true trajectory: per-sub-step Jacobians of the INS step.

    Attributes
    ----------
    site : the test site; h : communication step [s]; substeps : m, RK4 sub-steps per h.
    x : (N+1, 8) linearization trajectory at the communication points (the true model at θ_lin).
    phi : (N, m, 8, 8) Φ = ∂y/∂x of each sub-step [SI ratios].
    gamma : (N, m, 8, 11) Γ = ∂y/∂θ of each sub-step [state unit per θ unit].
    """

    site: Site
    h: float
    substeps: int
    x: Array
    phi: Array
    gamma: Array


def linearize(site: Site, x0: Array, h: float, steps: int, substeps: int = 1, theta: ArrayLike | None = None,
              schedule: tuple[Injection, ...] = ()) -> Linearization:
    """Φ_j, Γ_j of every RK4 sub-step along the trajectory at θ (E1).

    Each communication step is ``substeps`` tangent steps of one sub-step of
    h/m (:func:`~ginscal.components.physics.ins_tangent.step_tangent`, or its
    compiled :func:`~ginscal.components.physics.ins_tangent.tangent_step` when
    numba is there: the same equations), so the chained product is that of
    ``step_tangent(x, h, m)`` and the sub-step Jacobians are available for the
    white noise drawn per sub-step. The injections of ``schedule`` due at a
    communication point after t = 0 are added to the trajectory there
    (:func:`~ginscal.components.physics.ins.apply_injections`), as the GINS and
    the true model add them; those at t = 0 are the caller's x0.

    Parameters
    ----------
    site : the test site; x0 : (8,) initial state [L, l, V_N, V_E, q0..q3].
    h : communication step [s]; steps : N; substeps : m ≥ 1.
    theta : (11,) linearization point θ_lin (SI), default 0 (the true model).
    schedule : :class:`~ginscal.components.physics.ins.Injection` tuple
        (:func:`~ginscal.components.physics.ins.injection_schedule`), default none.

    Returns
    -------
    :class:`Linearization`.
    """
    m = int(substeps)
    if m < 1 or steps < 0:
        raise ValueError(f"need substeps >= 1 and steps >= 0, got {substeps}, {steps}")
    theta = np.zeros(N_THETA) if theta is None else np.asarray(theta, dtype=float)
    hs = float(h) / m
    later = tuple(i for i in schedule if due_injections((i,), 0.0, steps * h))
    x = np.empty((steps + 1, N_STATE))
    phi = np.empty((steps, m, N_STATE, N_STATE))
    gamma = np.empty((steps, m, N_STATE, N_THETA))
    x[0] = y = np.asarray(x0, dtype=float)
    site_values = site.as_array()
    for k in range(steps):
        for j in range(m):
            if compiled.AVAILABLE:
                out = np.empty(N_STATE)
                tangent_step(y, hs, 1, site_values, theta, out, phi[k, j], gamma[k, j])
                y = out
            else:
                y, phi[k, j], gamma[k, j] = step_tangent(y, hs, 1, site, theta)
        if later:
            y = apply_injections(y, later, k * h, (k + 1) * h)
        x[k + 1] = y
    return Linearization(site, float(h), m, x, phi, gamma)


def state_scale(site: Site, noise: NoiseModel) -> Array:
    """(8,) T of the normalized INS error T δx: position and velocity per measurement σ, δq per k_q/σ_v.

    T = [1/σ_p, 1/σ_p, 1/σ_v, 1/σ_v, k_q/σ_v (× 4)], σ = q/√12, k_q = 2g/ω_s, ω_s = √(g/a)
    (a the WGS-84 equatorial radius is close enough for a scale). With it, H = [I_4 0] and R = I.
    """
    sp, _, sv, _ = np.sqrt(noise.measurement_variance())
    kq = 2.0 * site.gravity / math.sqrt(site.gravity / 6378137.0)
    return np.array([1.0 / sp, 1.0 / sp, 1.0 / sv, 1.0 / sv] + [kq / sv] * 4)


def initial_factor(n_bias: int) -> Array:
    """S_0 (n, n), n = 8 + 11 + n_bias, of P_0 = blockdiag(0, I, I) in normalized coordinates (δx_0 = 0 known)."""
    n = N_STATE + N_THETA + n_bias
    s = np.zeros((n, n))
    s[N_STATE:, N_STATE:] = np.eye(n - N_STATE)
    return s


def time_update(s: Array, phi_n: Array, gamma_n: Array, gamma_b: Array, decay: Array,
                noise_x: Array, noise_b: Array) -> Array:
    """One sub-step of (E1), (E2) on the factor S (E6), normalized coordinates.

    Parameters
    ----------
    s : (n, n) factor, P = S Sᵀ, rows [δx (8), θ (11), b (n_b)].
    phi_n : (8, 8) T Φ T⁻¹; gamma_n : (8, 11) T Γ D_θ; gamma_b : (8, n_b) T Γ[:, c] D_b.
    decay : (n_b,) a = e^{−h_s/τ}.
    noise_x : (8, p) factor of the white noise on δx, T Γ[:, c] √(N²/h_s); noise_b : (n_b,) √(1 − a²).

    Returns
    -------
    (n, n) S⁻, upper-triangular transposed (lower-triangular), or F S when there is no process noise.
    """
    nb = len(decay)
    fs = s.copy()
    fs[:N_STATE] = phi_n @ s[:N_STATE] + gamma_n @ s[N_STATE:N_STATE + N_THETA]
    if nb:
        fs[:N_STATE] += gamma_b @ s[N_STATE + N_THETA:]
        fs[N_STATE + N_THETA:] *= decay[:, None]
    p = noise_x.shape[1]
    if p == 0 and nb == 0:
        return fs
    n = s.shape[0]
    low = np.zeros((n, p + nb))
    low[:N_STATE, :p] = noise_x
    if nb:
        low[N_STATE + N_THETA + np.arange(nb), p + np.arange(nb)] = noise_b
    return triangular_factor(np.vstack([fs.T, low.T])).T


def measurement_update(s: Array) -> Array:
    """The update (E7) by z = [I_4 0] u + v, v ~ N(0, I) (normalized coordinates).

    Parameters
    ----------
    s : (n, n) factor S⁻.

    Returns
    -------
    (n, n) lower-triangular S⁺, S⁺S⁺ᵀ = P⁻ − P⁻Hᵀ(H P⁻ Hᵀ + I)⁻¹ H P⁻.
    """
    n = s.shape[0]
    pre_t = np.zeros((N_MEAS + n, N_MEAS + n))
    pre_t[:N_MEAS, :N_MEAS] = np.eye(N_MEAS)
    pre_t[N_MEAS:, :N_MEAS] = s[:N_MEAS].T
    pre_t[N_MEAS:, N_MEAS:] = s.T
    return triangular_factor(pre_t).T[N_MEAS:, N_MEAS:]


class PosteriorBound(NamedTuple):
    """The PCRB of one test over time (docs/design.md §4b).

    Attributes
    ----------
    names : the 11 parameter names (order of SENSOR_ERROR_NAMES).
    times : (T,) recording times [s] (every ``record_every`` communication points and the last).
    prior : (11,) prior σ of θ (SI).
    sigma : (T, 11) PCRB σ of θ at each recording time (SI).
    covariances : (T, 11, 11) the PCRB of θ at each recording time (SI), symmetric.
    covariance : (11, 11) the PCRB of θ at the end (SI) (= covariances[-1]).
    nav_sigma : (T, 8) PCRB σ of δx (filtered, SI: rad, rad, m/s, m/s, 1 × 4).
    noise : the :class:`NoiseModel`.
    factor : (11, n) the θ rows of the final normalized factor S, F Fᵀ = D⁻¹ P D⁻¹ (D = diag prior σ),
        for :func:`~.observability.crb_from_posterior`.
    """

    names: tuple[str, ...]
    times: Array
    prior: Array
    sigma: Array
    covariances: Array
    covariance: Array
    nav_sigma: Array
    noise: NoiseModel
    factor: Array

    def ratio(self) -> Array:
        """(11,) final PCRB σ / prior σ."""
        return cast(Array, self.sigma[-1] / self.prior)


def bound_of_linearization(lin: Linearization, noise: NoiseModel, prior_sigma: ArrayLike | None = None,
                           record_every: int = 1) -> PosteriorBound:
    """The PCRB recursion (E1)–(E7) on a given :class:`Linearization`.

    Parameters
    ----------
    lin : from :func:`linearize`; noise : :class:`NoiseModel`.
    prior_sigma : (11,) prior σ of θ (SI), default Table 1.
    record_every : record σ and the covariance every this many communication points (≥ 1); t = 0 and
        the last point are always recorded.

    Returns
    -------
    :class:`PosteriorBound`.
    """
    check_noise(noise)
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, got {record_every}")
    prior = TABLE1_SIGMA.as_array() if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
    if prior.shape != (N_THETA,) or not np.all(prior > 0.0):
        raise ValueError("prior_sigma must be 11 values > 0")
    steps, m = lin.phi.shape[0], lin.substeps
    hs = lin.h / m
    t = state_scale(lin.site, noise)
    density = noise.white_density()
    w_on = density > 0.0
    w_cols = BIAS_COLUMNS[w_on]
    w_scale = np.sqrt(density[w_on] / hs)
    sigma_b, tau = noise.instability()
    b_on = sigma_b > 0.0
    b_cols, b_sigma = BIAS_COLUMNS[b_on], sigma_b[b_on]
    decay = np.exp(-hs / tau[b_on])
    noise_b = np.sqrt(-np.expm1(-2.0 * hs / tau[b_on]))     # √(1 − a²) without cancellation
    s = initial_factor(int(b_on.sum()))
    th = slice(N_STATE, N_STATE + N_THETA)

    record = sorted(set(range(0, steps + 1, record_every)) | {steps})
    times = lin.h * np.array(record, dtype=float)
    sig = np.empty((len(record), N_THETA))
    cov = np.empty((len(record), N_THETA, N_THETA))
    nav = np.empty((len(record), N_STATE))

    def store(i: int) -> None:
        st = s[th]
        c = (st @ st.T) * np.outer(prior, prior)
        cov[i] = 0.5 * (c + c.T)                    # exactly symmetric (a + b = b + a in IEEE arithmetic)
        sig[i] = prior * np.sqrt(np.einsum("ij,ij->i", st, st))
        nav[i] = np.sqrt(np.einsum("ij,ij->i", s[:N_STATE], s[:N_STATE])) / t

    store(0)
    slot = 1
    for k in range(steps):
        for j in range(m):
            phi, gamma = lin.phi[k, j], lin.gamma[k, j]
            tg = t[:, None] * gamma
            s = time_update(s, t[:, None] * phi / t[None, :], tg * prior[None, :], tg[:, b_cols] * b_sigma[None, :],
                            decay, tg[:, w_cols] * w_scale[None, :], noise_b)
        s = measurement_update(s)
        if slot < len(record) and record[slot] == k + 1:
            store(slot)
            slot += 1
    return PosteriorBound(SENSOR_ERROR_NAMES, times, prior, sig, cov, cov[-1].copy(), nav, noise, s[th].copy())


def posterior_bound(site: Site, x0: Array, h: float, steps: int, substeps: int, noise: NoiseModel,
                    prior_sigma: ArrayLike | None = None, theta: ArrayLike | None = None,
                    record_every: int = 1) -> PosteriorBound:
    """PCRB of θ for one test with every noise of ``noise`` (docs/design.md §4b; (E1)–(E7)).

    Parameters
    ----------
    site : the test site; x0 : (8,) initial state (the injected velocity error: ins.initial_state).
    h : communication step [s]; steps : N communication steps; substeps : m RK4 sub-steps per step.
    noise : :class:`NoiseModel` (SI).
    prior_sigma : (11,) prior σ of θ (SI), default Table 1.
    theta : (11,) linearization point (SI), default 0 (the true model's trajectory).
    record_every : recording decimation (see :func:`bound_of_linearization`).

    Returns
    -------
    :class:`PosteriorBound`: σ (T, 11) over time and the final 11 × 11 covariance.
    """
    return bound_of_linearization(linearize(site, x0, h, steps, substeps, theta), noise, prior_sigma, record_every)


SOURCES = ("quantization", *sensors.PROCESS_NOISE_SOURCES)
"""The noise sources of the error budget: output quantization, angle random walk, velocity random walk,
gyro bias instability, accelerometer bias instability."""


def source_noise(noise: NoiseModel, source: str) -> NoiseModel | None:
    """``noise`` with only quantization and ``source`` kept ("quantization + source"); None if it is absent.

    Without measurement noise the bound is degenerate (the measured states are known exactly), so every
    single-source bound keeps the quantization; "quantization" alone is the bound of docs/design.md §4b.
    """
    base = NoiseModel(noise.position_quantum, noise.velocity_quantum, 0.0, 0.0, 0.0,
                      noise.gyro_bias_correlation_time, 0.0, noise.accel_bias_correlation_time)
    if source == "quantization":
        return base
    field = sensors.PROCESS_NOISE_SOURCES[source]
    value = getattr(noise, field)
    return base._replace(**{field: value}) if value > 0.0 else None


class ErrorBudget(NamedTuple):
    """The PCRB with each noise source alone (quantization + source) and all together (docs/design.md §4b).

    Attributes
    ----------
    names : the 11 parameter names; sources : :data:`SOURCES`.
    prior : (11,) prior σ (SI); duration : test length [s].
    sigma : (5, 11) final σ with quantization + each source (SI); NaN rows for a source absent from the noise.
    total : (11,) final σ with every source (SI).
    limiting : (11,) per parameter the source whose bound alone is closest to the total (|log σ_s/σ_total|
        smallest; sources absent from the noise are not candidates).
    noise : the full :class:`NoiseModel`.
    """

    names: tuple[str, ...]
    sources: tuple[str, ...]
    prior: Array
    duration: float
    sigma: Array
    total: Array
    limiting: tuple[str, ...]
    noise: NoiseModel

    def table(self) -> str:
        """Markdown table in display units (deg/h, deg/h/g, µg, ppm): prior, each source, all, all/prior, limit."""
        return budget_table(self)


def error_budget(site: Site, x0: Array, h: float, steps: int, substeps: int, noise: NoiseModel,
                 prior_sigma: ArrayLike | None = None, theta: ArrayLike | None = None,
                 schedule: tuple[Injection, ...] = ()) -> ErrorBudget:
    """The error budget: the PCRB per noise source (quantization + source) and with all (docs/design.md §4b).

    Parameters
    ----------
    as for :func:`posterior_bound`.

    Returns
    -------
    :class:`ErrorBudget` (:func:`budget_of_linearization` on one :func:`linearize`).
    """
    return budget_of_linearization(linearize(site, x0, h, steps, substeps, theta, schedule), noise, prior_sigma)


def budget_of_linearization(lin: Linearization, noise: NoiseModel, prior_sigma: ArrayLike | None = None,
                            total: Array | None = None) -> ErrorBudget:
    """:func:`error_budget` on a given :class:`Linearization` (the linearization does not depend on the noise).

    ``total``: the final σ (11,) with every source when the caller has it already (the last row of a
    :func:`bound_of_linearization` of ``noise``), else computed.
    """
    steps = lin.phi.shape[0]
    prior = TABLE1_SIGMA.as_array() if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
    sigma = np.full((len(SOURCES), N_THETA), np.nan)
    for i, source in enumerate(SOURCES):
        alone = source_noise(noise, source)
        if alone is not None:
            sigma[i] = bound_of_linearization(lin, alone, prior, record_every=max(steps, 1)).sigma[-1]
    if total is None:
        total = bound_of_linearization(lin, noise, prior, record_every=max(steps, 1)).sigma[-1]
    distance = np.where(np.isnan(sigma), np.inf, np.abs(np.log(sigma / total[None, :])))
    limiting = tuple(SOURCES[i] for i in np.argmin(distance, axis=0))
    return ErrorBudget(SENSOR_ERROR_NAMES, SOURCES, prior, lin.h * steps, sigma, np.asarray(total, dtype=float),
                       limiting, noise)


_DISPLAY = {v.name: v.display_unit or v.unit for v in SENSOR_PARAMETERS}


def display_factor(name: str) -> tuple[str, float]:
    """Display unit of sensor error ``name`` and its factor to SI (deg/h, deg/h/g, µg, ppm)."""
    unit = _DISPLAY.get(name, "1")
    return unit, DISPLAY_UNITS[unit].factor if unit in DISPLAY_UNITS else 1.0


def budget_table(budget: ErrorBudget) -> str:
    """:meth:`ErrorBudget.table`: one row per parameter, σ in display units, '—' for an absent source."""
    head = ["parameter", "unit", "prior"] + [f"q+{s}" if s != "quantization" else "quant." for s in budget.sources]
    head += ["all", "all/prior", "limiting"]
    lines = [f"PCRB σ after {budget.duration:g} s; each source column = quantization + that source alone",
             "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, name in enumerate(budget.names):
        unit, f = display_factor(name)
        cells = [name, unit, f"{budget.prior[i] / f:.4g}"]
        cells += ["—" if np.isnan(v) else f"{v / f:.4g}" for v in budget.sigma[:, i]]
        cells += [f"{budget.total[i] / f:.4g}", f"{budget.total[i] / budget.prior[i]:.3g}", budget.limiting[i]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bound_table(bounds: dict[str, PosteriorBound]) -> str:
    """Markdown table of final PCRB σ (display units) and σ/prior for several noise levels (label → bound)."""
    labels = list(bounds)
    first = bounds[labels[0]]
    head = ["parameter", "unit", "prior"] + [f"{k} σ" for k in labels] + [f"{k} σ/prior" for k in labels]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, name in enumerate(first.names):
        unit, f = display_factor(name)
        cells = [name, unit, f"{first.prior[i] / f:.4g}"]
        cells += [f"{bounds[k].sigma[-1, i] / f:.4g}" for k in labels]
        cells += [f"{bounds[k].sigma[-1, i] / bounds[k].prior[i]:.3g}" for k in labels]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paper_report(steps: int = 5000, substeps: int = 1) -> str:
    """The PCRB of the paper's test (36.4° N, 127.4° E, v0_east = −1500 ft/s, h = 1 s) at three noise levels
    (:data:`QUANTIZATION_ONLY`, :data:`NAVIGATION_GRADE`, :data:`NAVIGATION_GRADE_BIAS_INSTABILITY`), the
    error budget at navigation grade and with bias instability, with run times (``python -m
    ginscal.components.estimation.posterior_bound [steps]``)."""
    site = Site.at(si_value("36.4", "deg"), si_value("127.4", "deg"), 0.0)
    x0 = initial_state(site, 0.0, si_value("-1500", "ft/s"))
    lines = []
    start = time.perf_counter()
    lin = linearize(site, x0, 1.0, steps, substeps)
    lines.append(f"linearization ({steps} steps, {substeps} sub-step(s)): {time.perf_counter() - start:.2f} s")
    bounds = {}
    for label, noise in (("none", QUANTIZATION_ONLY), ("nav", NAVIGATION_GRADE),
                         ("nav+BI", NAVIGATION_GRADE_BIAS_INSTABILITY)):
        start = time.perf_counter()
        bounds[label] = bound_of_linearization(lin, noise, record_every=100)
        lines.append(f"recursion '{label}': {time.perf_counter() - start:.2f} s")
    lines += ["", f"PCRB σ at {steps} s (display units) and σ/prior", "", bound_table(bounds)]
    for noise in (NAVIGATION_GRADE, NAVIGATION_GRADE_BIAS_INSTABILITY):
        start = time.perf_counter()
        budget = error_budget(site, x0, 1.0, steps, substeps, noise)
        lines += ["", budget.table(), f"(error budget incl. its linearization: {time.perf_counter() - start:.2f} s)"]
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(paper_report(int(sys.argv[1]) if len(sys.argv) > 1 else 5000))
