"""Calibration with sensor noise: the iterated Kalman smoother as Gauss–Newton on the MAP cost.

docs/design.md §4c. With sensor noise — angle random walk N_g on each gyro,
velocity random walk N_a on each horizontal accelerometer, bias instability
(first-order Gauss–Markov b, ḃ = −b/τ + w, stationary σ_b) on the gyro and
accelerometer biases — GINS − true depends on the noise path as well as on
the 11 sensor errors θ, and the θ-only MAP of docs/design.md §4a
(:class:`~ginscal.components.estimation.batch.BatchCalibration`) is no longer the MAP.
:class:`IteratedSmoother` estimates θ jointly with the noise path.

**Unknowns and cost** (eq. S1). θ (11), a white-noise draw w_k (5: accel x,
y, gyro x, y, z, in that order, :data:`NOISE_CHANNELS`) per communication
step k = 0 … N−1 with Q_k = diag(N_a², N_a², N_g², N_g², N_g²)/h (the
GinsPlatform's draw, a rate held over the step, docs/design.md §3), and the
bias-instability states b_k (same 5 channels; b_{k+1} = a b_k + w_b,k,
a = e^{−h/τ}, Q_b = (1 − a²) σ_b², P_b = σ_b²; a channel with σ_b = 0 is
absent, as is a white-noise channel with N = 0)::

    J = Σ_{k=0}^{N} ‖z_k − H x_k‖²_{R⁻¹} + Σ_k ‖w_k‖²_{Q_k⁻¹} + Σ_k ‖b_{k+1} − a b_k‖²_{Q_b⁻¹}
        + ‖b_0‖²_{P_b⁻¹} + θᵀ P_θ⁻¹ θ                                                  (S1)

    x_0 = x0,  x_{k+1} = Ψ(x_k, θ + E (b_k + w_k))   (then the injections due at t_{k+1})   (S2)

with x_k the GINS state of docs/design.md §3 (8), Ψ its one-step map
(:func:`~ginscal.components.physics.ins_tangent.step_tangent`), E the embedding of
the 5 channels into the bias slots of θ (B_x, B_y, w_dx, w_dy, w_dz), the
truth x_k^T = x_k(θ = 0, no noise) known, z_k = GINS_k − truth_k and
H x_k = the first 4 components of x_k − x_k^T (the longitude difference
wrapped as :func:`~ginscal.components.estimation.batch.output_difference` does),
R = diag(q_p², q_p², q_v², q_v²)/12 and P_θ the Table 1 prior.

The GINS state is a deterministic function (S2) of the controls
c = (θ, b_0, w_b,0…N−1, w_0…N−1), so J is a function of c alone and the
constraint (S2) is met exactly by every iterate: an iterate's trajectory is
the INS run with its controls.

**Gauss–Newton = iterated extended Kalman smoother** (B. M. Bell, "The
iterated Kalman smoother as a Gauss–Newton method", SIAM J. Optim. 4(3),
1994). At the iterate c̄ with trajectory x̄_k, (S2) is linearized with the
affine offsets kept: for the navigation error e_k = x_k − x_k^T,

    e_{k+1} = Φ_k e_k + Γ_k (θ + E b_k + E w_k) + d_k,
    d_k = ē_{k+1} − Φ_k ē_k − Γ_k (θ̄ + E b̄_k + E w̄_k)                               (S3)

(Φ_k = ∂Ψ/∂x (8, 8), Γ_k = ∂Ψ/∂θ (8, 11) at (x̄_k, θ̄ + E(b̄_k + w̄_k)),
the injections add a constant and leave (S3) unchanged). The quadratic
problem of (S1) under (S3) is the MAP of a linear-Gaussian state-space
model with state s_k = [e_k (8), θ (11), b_k (n_b)], s_0 ~ N(0,
diag(0, P_θ, P_b)), process noise [w_k, w_b,k], measurement z_k = H e_k + v_k;
its minimizer, the Gauss–Newton point, is the smoothed estimate, computed by

- a square-root covariance Kalman filter forward (eq. S4), in prior-normalized
  coordinates s̃ = D⁻¹ s (D = diag(√R on δL, δl, δV, √R_v ω_s/(2g) on δq,
  σ_prior on θ, σ_b on b); noise normalized to unit covariance): the
  predicted factor by QR of [F̃ L, G̃]ᵀ, the update by the array algorithm —
  QR of [[I, H̃ L⁻], [0, L⁻]]ᵀ, whose lower-triangular transpose is
  [[S^{1/2}, 0], [K̄, L⁺]] — so no covariance is ever formed or differenced
  (the information reaches 1e12 × the prior);
- the modified Bryson–Frazier form of the Rauch–Tung–Striebel smoother
  backward (eq. S5; G. J. Bierman, *Factorization methods for discrete
  sequential estimation*, 1977, §X): the adjoint
  ρ_k = H̃ᵀ S_k⁻¹ ν_k + (I − K_k H̃)ᵀ F̃_kᵀ ρ_{k+1}, ρ_{N+1} = 0, gives the
  smoothed noise ũ_k = G̃_kᵀ ρ_{k+1} and s̃_{0|N} = P̃_0 ρ_0 without
  inverting a predicted covariance (singular here: e_0 is known and δq has no
  variance along q).

θ is constant, so its smoothed estimate and covariance are the forward
filter's at the last sample (the backward pass serves only the next
linearization point; the two θ agree to round-off, which is tested). The
Gauss–Newton step is c_GN − c̄; it is taken whole when it decreases J and
halved (a backtracking line search on J, eq. S6) until it does. Iteration
stops when every component of the θ step is below ``tolerance`` × its σ
(the σ of that linearization); that last step is taken too if it does not
increase J. The reported covariance of θ is the filter's at the last
linearization.

At zero process noise the controls reduce to θ and the problem is §4a's: the
fixed point is :class:`~ginscal.components.estimation.batch.BatchCalibration`'s
(tested).

Precision: e_k is formed as x_k − x_k^T of two INS states of size ≈ 0.64 rad
and ≈ 460 m/s, with the resolution of the measurement itself (docs/design.md
§4.6).

Computation (docs/design.md §4c): :meth:`IteratedSmoother.solve` is the numpy
reference of the pass (S4, S5); :meth:`IteratedSmoother.smooth`, which
:meth:`~IteratedSmoother.estimate` calls, runs its compiled twin
(:func:`~ginscal.components.estimation.smoother_kernel.smoother_pass`, equal
to round-off) where numba is available, and the INS runs are one compiled
call each (same bits as the step loops kept here as the fallback).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dgeqrf

from .batch import output_difference
from ..compiled import AVAILABLE as _COMPILED, Array
from ..physics.ins import Injection, Site, apply_injections, due_injections, step as ins_step
from ..physics.ins_tangent import step_tangent
from .observability import N_MEAS, measurement_noise, scheduled_trajectory
from .smoother_kernel import bias_path, smoother_pass, tangent_run, trajectory_run
from ..physics import sensors
from ..physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, SensorErrors

N_STATE = 8
"""GINS state size [L, l, V_N, V_E, q0…q3]."""
N_THETA = len(SENSOR_ERROR_NAMES)
"""Number of sensor errors θ (11)."""
NOISE_CHANNELS = ("accel_bias_x", "accel_bias_y", "gyro_bias_x", "gyro_bias_y", "gyro_bias_z")
"""The θ slots a white-noise draw w_k and a bias-instability state b_k act in, in channel order."""
CHANNEL_SLOTS = np.array([SENSOR_ERROR_NAMES.index(n) for n in NOISE_CHANNELS])
"""Indices of :data:`NOISE_CHANNELS` in θ (the embedding E of eq. S2)."""
MAX_HALVINGS = 30
"""Line-search halvings of a step before the iteration gives up (eq. S6)."""


class NoiseModel(sensors.NoiseModel):
    """:class:`~ginscal.components.physics.sensors.NoiseModel` with the smoother's channel order,
    :data:`NOISE_CHANNELS` (accel x, y, gyro x, y, z)."""

    __slots__ = ()

    def white_sigma(self, h: float) -> Array:
        """√diag Q_k (5,) of the draw held over a step h [s]: N/√h per channel [m/s², m/s², rad/s ×3]."""
        return self.channels(NOISE_CHANNELS)[0] / math.sqrt(h)

    def bias_sigma(self) -> Array:
        """Stationary σ_b (5,) per channel [m/s², m/s², rad/s ×3]."""
        return self.channels(NOISE_CHANNELS)[1]

    def bias_decay(self, h: float) -> Array:
        """a = e^{−h/τ} (5,) per channel over a step h [s]."""
        tau = self.channels(NOISE_CHANNELS)[2]
        if np.any(~(tau > 0.0)):
            raise ValueError(f"bias correlation times must be > 0 s, got {tau[[0, 2]]}")
        return np.exp(-h / tau)


@dataclass(frozen=True)
class SmootherResult:
    """Outcome of one smoother calibration (docs/design.md §4c); field names as :class:`~.batch.CalibrationResult`.

    Attributes
    ----------
    theta : (11,) θ̂ (SI, order of SENSOR_ERROR_NAMES).
    covariance : (11, 11) posterior covariance of θ at the last linearization (the forward
        filter's at the last sample = the smoothed one).
    sigma : (11,) √diag covariance.
    iterations : Gauss–Newton steps taken above the tolerance (line-search trials and the last,
        sub-tolerance step — taken when it does not increase J — not counted; at most max_iterations).
    cost : J of eq. (S1) at the returned iterate (dimensionless).
    converged : every component of the last θ step was below tolerance × σ.
    cost_history : J at every accepted iterate, the start first (non-increasing).
    dof : number of scalar measurements 4(N+1): J at the MAP is ≈ χ²(dof) for a consistent model.
    passes : forward–backward (linearization) passes made.
    noise : (N, 5) the estimated white-noise draws w_k [SI per channel; 0 in absent channels].
    bias : (N, 5) the estimated bias-instability states b_k (0 in absent channels).
    """

    theta: Array
    covariance: Array
    sigma: Array
    iterations: int
    cost: float
    converged: bool
    cost_history: tuple[float, ...] = field(default_factory=tuple)
    dof: int = 0
    passes: int = 0
    noise: Array | None = None
    bias: Array | None = None

    def errors(self) -> SensorErrors:
        """θ̂ as :class:`~ginscal.components.physics.sensors.SensorErrors`."""
        return SensorErrors.from_array(self.theta)


class _Controls(NamedTuple):
    """An iterate in normalized coordinates: θ̃ (11), b̃_0 (n_b), ũ (N, n_w + n_b) = [w̃_k, w̃_b,k]."""

    theta: Array
    bias0: Array
    u: Array

    def __add__(self, other: _Controls) -> _Controls:  # type: ignore[override]  # c + α Δ, not tuple concatenation
        return _Controls(self.theta + other.theta, self.bias0 + other.bias0, self.u + other.u)

    def scaled(self, alpha: float) -> "_Controls":
        return _Controls(alpha * self.theta, alpha * self.bias0, alpha * self.u)

    def minus(self, other: _Controls) -> "_Controls":
        return _Controls(self.theta - other.theta, self.bias0 - other.bias0, self.u - other.u)

    def prior_cost(self) -> float:
        """The prior and process terms of (S1): ‖θ̃‖² + ‖b̃_0‖² + Σ‖ũ_k‖² (unit covariances)."""
        return float(self.theta @ self.theta + self.bias0 @ self.bias0 + np.sum(self.u * self.u))


class Linearization(NamedTuple):
    """The linear-Gaussian model (S3) of one iterate, normalized (shapes for N steps, n states, n_u noises).

    Attributes
    ----------
    x : (N+1, 8) the iterate's GINS trajectory.
    top : (N, 8, n) the navigation rows of F̃_k, [Φ̃_k, Γ̃_k D_θ, Γ̃_k E_b σ_b] (D_e-normalized rows).
    g_nav : (N, 8, n_w) the navigation rows of G̃_k, D_e⁻¹ Γ_k E_w √Q_k (the b̃ rows are √(1−a²) I).
    offset : (N, 8) d̃_k of (S3), normalized.
    z : (N+1, 4) the measurement of the linear model, z̃_k = R^{-1/2}(z_k − h̄_k) + ẽ̄_k[:4].
    phi, gamma : (N, 8, 8), (N, 8, 11) the raw Jacobians ∂Ψ/∂x, ∂Ψ/∂θ (SI) at the iterate.
    """

    x: Array
    top: Array
    g_nav: Array
    offset: Array
    z: Array
    phi: Array
    gamma: Array


def _triangular(a: Array) -> Array:
    """R (n, n) upper triangular of the Householder QR of a (m ≥ n, n) (LAPACK dgeqrf; Q never formed)."""
    qr, _, _, info = dgeqrf(np.array(a, order="F"), overwrite_a=True)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqrf failed (info = {info})")
    n = a.shape[1]
    mask = _UPPER.get(n)
    if mask is None:
        mask = _UPPER[n] = np.triu(np.ones((n, n)))
    return cast(Array, qr[:n, :n] * mask)


_UPPER: dict[int, Array] = {}
"""Upper-triangular masks by size (np.triu costs more than the QR at these sizes)."""


class IteratedSmoother:
    """MAP calibration with process noise by the iterated extended Kalman smoother (docs/design.md §4c).

    Construction integrates the true model once; :meth:`estimate` serves any
    number of records of the same test.

    Parameters
    ----------
    site : the test site; x0 : (8,) the initial state of GINS and truth
        (:func:`ginscal.components.physics.ins.initial_state`).
    h : communication step [s]; steps : N (the record has N + 1 samples); substeps : RK4 steps per h.
        With substeps > 1 a white-noise draw is modelled as held over the whole communication step
        (the GinsPlatform draws per sub-step: exact for substeps = 1, the default experiment).
    noise : :class:`NoiseModel` (quanta, random walks, bias instabilities).
    prior_sigma : (11,) prior σ of θ (default Table 1, SI); prior mean 0.
    injections : the velocity injections after t = 0 (:func:`ginscal.components.physics.ins.injection_schedule`).
    tolerance : stop when every |Δθ_i| < tolerance · σ_i; max_iterations : Gauss–Newton step limit.
    """

    def __init__(self, site: Site, x0: Array, h: float, steps: int, substeps: int = 1,
                 noise: NoiseModel = NoiseModel(), prior_sigma: ArrayLike | None = None,
                 injections: tuple[Injection, ...] = (),
                 tolerance: float = 1e-3, max_iterations: int = 20) -> None:
        self.site, self.h, self.steps, self.substeps = site, float(h), int(steps), int(substeps)
        self.x0 = np.asarray(x0, dtype=float)
        self.noise = NoiseModel(*noise)
        self.prior = TABLE1_SIGMA.as_array() if prior_sigma is None else np.asarray(prior_sigma, dtype=float)
        self.injections = tuple(injections)
        self.tolerance, self.max_iterations = float(tolerance), int(max_iterations)
        self.r_diag = measurement_noise(self.noise.position_quantum, self.noise.velocity_quantum)
        self.whiten = 1.0 / np.sqrt(self.r_diag)
        self._site_values = site.as_array()
        # channels: white noise where N > 0, bias instability where σ_b > 0
        white, bias = self.noise.white_sigma(self.h), self.noise.bias_sigma()
        self.white_channels = np.flatnonzero(white > 0.0)
        self.bias_channels = np.flatnonzero(bias > 0.0)
        self.white_scale = white[self.white_channels]                      # √Q_k per active channel
        self.bias_scale = bias[self.bias_channels]                         # σ_b
        self.decay = self.noise.bias_decay(self.h)[self.bias_channels]     # a
        self.bias_gain = np.sqrt(1.0 - self.decay ** 2)                    # √(1 − a²), the normalized increment
        self.nw, self.nb = len(self.white_channels), len(self.bias_channels)
        self.n = N_STATE + N_THETA + self.nb
        # D_e: √R on position and velocity; δq scaled so that its velocity effect (2g δq/ω_s) is √R_v
        schuler = math.sqrt(site.gravity / 6.371e6)
        q_scale = math.sqrt(self.r_diag[2]) * schuler / (2.0 * site.gravity)
        self.nav_scale = np.concatenate([np.sqrt(self.r_diag), np.full(4, q_scale)])
        self._events = np.array([(k + 1, i.v_north, i.v_east) for k in range(self.steps)
                                 for i in due_injections(self.injections, k * self.h, (k + 1) * self.h)],
                                dtype=float).reshape(-1, 3)      # [step, Δ_N, Δ_E] for the compiled runs
        self.truth = scheduled_trajectory(site, self.x0, self.h, self.steps, self.substeps,
                                          np.zeros(N_THETA), self.injections)

    # ---- the iterate: controls → per-step errors → trajectory → cost ---------------------------------
    def _zero_controls(self, theta0: ArrayLike | None = None) -> _Controls:
        t = np.zeros(N_THETA) if theta0 is None else np.asarray(theta0, dtype=float) / self.prior
        return _Controls(t, np.zeros(self.nb), np.zeros((self.steps, self.nw + self.nb)))

    def biases(self, c: _Controls) -> Array:
        """b̃_k (N, n_b) of the controls: b̃_0, b̃_{k+1} = a b̃_k + √(1 − a²) w̃_b,k (normalized).

        Compiled where numba is available (:func:`~ginscal.components.estimation.smoother_kernel.bias_path`,
        the same bits as this numpy loop)."""
        b = np.empty((self.steps, self.nb))
        if self.nb and _COMPILED:
            bias_path(c.bias0, self.decay, self.bias_gain, np.ascontiguousarray(c.u[:, self.nw:]), b)
        elif self.nb:
            gain = self.bias_gain
            b[0] = c.bias0
            for k in range(self.steps - 1):
                b[k + 1] = self.decay * b[k] + gain * c.u[k, self.nw:]
        return b

    def step_errors(self, c: _Controls) -> Array:
        """θ + E (b_k + w_k) (N, 11) [SI], the sensor errors the GINS has over step k (eq. S2)."""
        v = np.broadcast_to(c.theta * self.prior, (self.steps, N_THETA)).copy()
        if self.nw:
            v[:, CHANNEL_SLOTS[self.white_channels]] += c.u[:, :self.nw] * self.white_scale
        if self.nb:
            v[:, CHANNEL_SLOTS[self.bias_channels]] += self.biases(c) * self.bias_scale
        return v

    def trajectory(self, c: _Controls) -> Array:
        """x_k (N+1, 8) of eq. (S2) for the controls (the INS run, injections included).

        One compiled call where numba is available
        (:func:`~ginscal.components.estimation.smoother_kernel.trajectory_run`, the bits of this step loop)."""
        if self.nw + self.nb == 0:
            return scheduled_trajectory(self.site, self.x0, self.h, self.steps, self.substeps,
                                        c.theta * self.prior, self.injections)
        v = self.step_errors(c)
        x = np.empty((self.steps + 1, N_STATE))
        x[0] = self.x0
        if _COMPILED:
            trajectory_run(self.h, self.substeps, self._site_values, v, self._events, x)
            return x
        for k in range(self.steps):
            y = ins_step(x[k].copy(), self.h, self.substeps, self._site_values, v[k])
            x[k + 1] = apply_injections(y, self.injections, k * self.h, (k + 1) * self.h)
        return x

    def cost(self, c: _Controls, z: Array, x: Array | None = None) -> float:
        """J of eq. (S1) at the controls (their trajectory x is integrated if not given)."""
        x = self.trajectory(c) if x is None else x
        r = (z - output_difference(x, self.truth)) * self.whiten
        return float(np.sum(r * r)) + c.prior_cost()

    # ---- linearization (S3) --------------------------------------------------------------------------
    def linearize(self, c: _Controls, z: Array) -> Linearization:
        """The normalized linear model (S3) about the iterate c: one tangent-linear pass of the INS.

        The pass is one compiled call where numba is available
        (:func:`~ginscal.components.estimation.smoother_kernel.tangent_run`, the bits of
        :func:`~ginscal.components.physics.ins_tangent.tangent_step` called step by step)."""
        v = self.step_errors(c)
        b = self.biases(c)
        n, N = self.n, self.steps
        x = np.empty((N + 1, N_STATE))
        phi = np.empty((N, N_STATE, N_STATE))
        gamma = np.empty((N, N_STATE, N_THETA))
        x[0] = self.x0
        if _COMPILED:
            tangent_run(self.h, self.substeps, self._site_values, v, self._events, x, phi, gamma)
        else:
            for k in range(N):
                yk, phi[k], gamma[k] = step_tangent(x[k], self.h, self.substeps, self.site, v[k])
                x[k + 1] = apply_injections(yk, self.injections, k * self.h, (k + 1) * self.h)
        de = self.nav_scale
        e = (x - self.truth) / de                                             # ẽ̄_k (N+1, 8)
        top = np.empty((N, N_STATE, n))
        top[:, :, :N_STATE] = phi * (de[None, None, :] / de[None, :, None])
        top[:, :, N_STATE:N_STATE + N_THETA] = gamma * (self.prior[None, None, :] / de[None, :, None])
        if self.nb:
            top[:, :, N_STATE + N_THETA:] = (gamma[:, :, CHANNEL_SLOTS[self.bias_channels]]
                                             * (self.bias_scale[None, None, :] / de[None, :, None]))
        g_nav = (gamma[:, :, CHANNEL_SLOTS[self.white_channels]]
                 * (self.white_scale[None, None, :] / de[None, :, None]))
        # d̃_k = ẽ̄_{k+1} − F̃_k,nav s̄̃_k − G̃_k,nav ũ_w,k with s̄̃_k = [ẽ̄_k, θ̃, b̃_k]
        s_bar = np.concatenate([e[:N], np.broadcast_to(c.theta, (N, N_THETA)), b], axis=1)
        offset = e[1:] - np.einsum("kij,kj->ki", top, s_bar) - np.einsum("kij,kj->ki", g_nav, c.u[:, :self.nw])
        z_lin = (z - output_difference(x, self.truth)) * self.whiten + e[:, :N_MEAS]
        return Linearization(x, top, g_nav, offset, z_lin, phi, gamma)

    # ---- the linear smoother: square-root filter forward (S4), Bryson–Frazier backward (S5) ----------
    def solve(self, lin: Linearization) -> tuple[_Controls, Array, Array]:
        """The Gauss–Newton point of the linear model: smoothed controls and θ's normalized covariance.

        Returns
        -------
        controls : :class:`_Controls` (θ̃ the filter's at the last sample, b̃_0 and ũ smoothed).
        cov_theta : (11, 11) P̃_θθ, the normalized covariance of θ at the last sample.
        theta_smoothed : (11,) θ̃_{0|N} = P̃_0 ρ_0 from the backward pass (equal to θ̃ to round-off).
        """
        n, nw, nb, N = self.n, self.nw, self.nb, self.steps
        th, bb = slice(N_STATE, N_STATE + N_THETA), slice(N_STATE + N_THETA, n)
        decay, bias_gain = self.decay, self.bias_gain
        s = np.zeros(n)
        low = np.zeros((n, n))                              # L, P̃ = L Lᵀ; the prior: e known, θ̃, b̃ ~ N(0, I)
        low[N_STATE:, N_STATE:] = np.eye(n - N_STATE)
        gains = np.empty((N + 1, n, N_MEAS))
        weighted = np.empty((N + 1, N_MEAS))                # S_k⁻¹ ν_k
        pre = np.zeros((N_MEAS + n, N_MEAS + n))
        pre[:N_MEAS, :N_MEAS] = np.eye(N_MEAS)
        pred = np.zeros((n + nw + nb, n))                   # [F̃ L, G̃]ᵀ
        for k in range(N + 1):
            # update (array algorithm): [[I, H̃L], [0, L]] Θ = [[S^½, 0], [K̄, L⁺]]
            pre[:N_MEAS, N_MEAS:] = low[:N_MEAS]
            pre[N_MEAS:, N_MEAS:] = low
            post = _triangular(pre.T).T
            root, kbar, low = post[:N_MEAS, :N_MEAS], post[N_MEAS:, :N_MEAS], np.ascontiguousarray(post[N_MEAS:, N_MEAS:])
            nu = lin.z[k] - s[:N_MEAS]
            inv_root = np.linalg.inv(root)                  # 4 × 4, S = S^½ S^½ᵀ ≥ I: well conditioned
            a = inv_root @ nu
            s = s + kbar @ a
            weighted[k] = inv_root.T @ a                     # S⁻¹ ν
            gains[k] = kbar @ inv_root                       # K = K̄ S^{-½}
            if k == N:
                break
            # prediction: s̃ ← F̃ s̃ + d̃, L ← tri([F̃ L, G̃]ᵀ)ᵀ
            top = lin.top[k]
            s_nav = top @ s + lin.offset[k]
            s[N_STATE + N_THETA:] *= decay
            s[:N_STATE] = s_nav
            pred[:n, :N_STATE] = (top @ low).T
            pred[:n, th] = low[th].T
            pred[:n, bb] = (low[bb] * decay[:, None]).T
            if nw:
                pred[n:n + nw, :N_STATE] = lin.g_nav[k].T
            if nb:
                pred[n + nw:, bb] = np.diag(bias_gain)
            low = _triangular(pred).T
        cov_theta = low[th] @ low[th].T
        theta = s[th].copy()
        # backward: ρ_k = H̃ᵀ S⁻¹ν_k + (I − K_k H̃)ᵀ F̃_kᵀ ρ_{k+1}; ũ_k = G̃_kᵀ ρ_{k+1}
        u = np.empty((N, nw + nb))
        rho = np.zeros(n)
        rho[:N_MEAS] = weighted[N]
        for k in range(N - 1, -1, -1):
            rho_nav = rho[:N_STATE]
            u[k, :nw] = lin.g_nav[k].T @ rho_nav
            u[k, nw:] = bias_gain * rho[bb]
            g = lin.top[k].T @ rho_nav
            g[th] += rho[th]
            g[bb] += decay * rho[bb]
            g[:N_MEAS] += weighted[k] - gains[k].T @ g
            rho = g
        return _Controls(theta, rho[bb].copy(), u), cov_theta, rho[th].copy()

    def smooth(self, lin: Linearization) -> tuple[_Controls, Array, Array]:
        """:meth:`solve`, compiled where numba is available
        (:func:`~ginscal.components.estimation.smoother_kernel.smoother_pass`: the same equations,
        results within round-off of :meth:`solve`'s); :meth:`solve` itself where it is not."""
        if not _COMPILED:
            return self.solve(lin)
        theta, bias0, u, cov_theta, theta_smoothed = smoother_pass(
            np.ascontiguousarray(lin.top), np.ascontiguousarray(lin.g_nav), np.ascontiguousarray(lin.offset),
            np.ascontiguousarray(lin.z), np.ascontiguousarray(self.decay, dtype=float),
            np.ascontiguousarray(self.bias_gain, dtype=float))
        return _Controls(theta, bias0, u), cov_theta, theta_smoothed

    # ---- Gauss–Newton with a line search (S6) ---------------------------------------------------------
    def estimate(self, z: Array, theta0: ArrayLike | None = None) -> SmootherResult:
        """θ̂, its covariance and the noise path from a measurement record (docs/design.md §4c).

        Parameters
        ----------
        z : (N+1, 4) GINS − true [rad, rad, m/s, m/s] at t = 0, h, …, N h
            (:func:`ginscal.components.estimation.batch.measurement_record`).
        theta0 : (11,) start (SI), default 0 (the noise path starts at 0).

        Returns
        -------
        :class:`SmootherResult`; non-convergence within ``max_iterations`` is
        reported by ``converged = False``, not raised.
        """
        z = np.asarray(z, dtype=float)
        if z.shape != (self.steps + 1, N_MEAS):
            raise ValueError(f"record must be ({self.steps + 1}, {N_MEAS}), got {z.shape}")
        c = self._zero_controls(theta0)
        cost = self.cost(c, z)
        history, iterations, passes, converged = [cost], 0, 0, False
        while True:
            lin = self.linearize(c, z)
            new, cov, _ = self.smooth(lin)
            passes += 1
            sigma = np.sqrt(np.diag(cov))
            step = new.minus(c)
            small = bool(np.all(np.abs(step.theta) < self.tolerance * sigma))
            if not small and iterations == self.max_iterations:
                break
            alpha, accepted = 1.0, False
            for _ in range(1 if small else MAX_HALVINGS):
                trial = c + step.scaled(alpha)
                cost_t = self.cost(trial, z)
                if cost_t <= cost:
                    c, cost, accepted = trial, cost_t, True
                    break
                alpha *= 0.5
            if accepted:
                iterations += not small       # the last, sub-tolerance step is a free polish, not counted
                history.append(cost)
            if small:
                converged = True
                break
            if not accepted:                 # no decrease along the Gauss–Newton direction
                break
        d = self.prior
        covariance = d[:, None] * cov * d[None, :]
        covariance = 0.5 * (covariance + covariance.T)
        noise = np.zeros((self.steps, len(NOISE_CHANNELS)))
        noise[:, self.white_channels] = c.u[:, :self.nw] * self.white_scale
        bias = np.zeros((self.steps, len(NOISE_CHANNELS)))
        bias[:, self.bias_channels] = self.biases(c) * self.bias_scale
        return SmootherResult(c.theta * d, covariance, np.sqrt(np.diag(covariance)), iterations, cost, converged,
                              tuple(history), N_MEAS * (self.steps + 1), passes, noise, bias)
