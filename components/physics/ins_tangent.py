"""Tangent-linear model of the INS step: exact Jacobians of the one-step map (docs/design.md §3, §4).

The GINS and the true model advance the state ``x = [L, l, V_N, V_E, q0, q1,
q2, q3]`` (8,) with :func:`ginscal.components.physics.ins.rk4_step` (RK4, then q
renormalized) for sensor errors θ (11,) in the order of
:data:`~ginscal.components.physics.sensors.SENSOR_ERROR_NAMES`. This module gives the
derivatives of that map, exact to round-off (no finite differences, no held
coefficients):

- :func:`derivative_jacobians`: ẋ = f(x, θ) and A = ∂f/∂x (8, 8), B = ∂f/∂θ (8, 11);
- :func:`rk4_step_tangent`: y = Ψ_h(x, θ) and Φ = ∂y/∂x (8, 8), G = ∂y/∂θ (8, 11)
  of one RK4 step including the renormalization;
- :func:`step_tangent`: the same over a communication step split in equal sub-steps,
  as :class:`~ginscal.components.models.platform.InsModel` steps.

They serve the case-3 extended Kalman filter (prediction and covariance by the
exact discrete Jacobian, docs/design.md §4), and the sensitivities S_k = ∂x_k/∂θ
of the batch estimator and of the Cramér–Rao bound (§4a, §4b):
S_{k+1} = Φ_k S_k + G_k.
"""
from __future__ import annotations

import math

import numpy as np

from .. import compiled
from ..compiled import Array
from ..linalg import matmul
from . import earth, ins, sensors
from .ins import Site, site_tuple
from .sensors import SensorErrors, errors_tuple
from .transform import half_quat_rate_matrix

N_STATE = 8
"""Size of the INS state."""
N_THETA = 11
"""Number of sensor error coefficients."""


def derivative_jacobians(x: Array, site: Site, theta: Array) -> tuple[Array, Array, Array]:
    """ẋ = f(x, θ) of :func:`ginscal.components.physics.ins.ins_derivative` and its exact Jacobians.

    With f^p = [−g C31(q), −g C32(q)], f̃ = (1 + K) f + B, c = 2Ω sinL + V_E tanL/R_N,
    ω = ω_cmd(L, V) + δω(θ, f^p) and q̇ = ½ q ⊗ [0, ω] − ½ [0, ω_in^n] ⊗ q
    (docs/design.md §3)::

        ∂L̇/∂L = −V_N R_M'/R_M²,  ∂L̇/∂V_N = 1/R_M
        ∂l̇/∂L = V_E (tanL − R_N'/R_N)/(R_N cosL),  ∂l̇/∂V_E = 1/(R_N cosL)
        ∂V̇_N/∂(L, V_E, q) = (−∂c/∂L V_E, −c − V_E ∂c/∂V_E, (1 + K_x) ∂f_x/∂q)
        ∂V̇_E/∂(L, V_N, V_E, q) = (∂c/∂L V_N, c, V_N ∂c/∂V_E, (1 + K_y) ∂f_y/∂q)
        ∂q̇/∂q = Ω₄(ω) + ½ U(q) ∂δω/∂q,  ∂q̇/∂(L, V) = ½ U(q) ∂ω_cmd/∂(L, V)
        ∂V̇_N/∂(B_x, K_x) = (1, f_x),  ∂V̇_E/∂(B_y, K_y) = (1, f_y),  ∂q̇/∂θ_gyro = ½ U(q) ∂δω/∂θ

    with ∂c/∂L = 2Ω cosL + V_E sec²L/R_N − V_E tanL R_N'/R_N², ∂c/∂V_E = tanL/R_N and
    Ω₄(ω) the 4 × 4 matrix of q ↦ ½ q ⊗ [0, ω] − ½ [0, ω_in^n] ⊗ q.
    The equations are :func:`jacobians_into`.

    Parameters
    ----------
    x : (8,) state; site : the test site; theta : (11,) sensor errors (SI).

    Returns
    -------
    f : (8,) [rad/s, rad/s, m/s², m/s², 1/s]; A : (8, 8); B : (8, 11).
    """
    a = np.empty((N_STATE, N_STATE))
    b = np.empty((N_STATE, N_THETA))
    f = jacobians_into(np.asarray(x, dtype=float), site, SensorErrors.from_array(theta), a, b)
    return f, a, b


@compiled.jitable
def jacobians_into(x: Array, site: Site, errors: SensorErrors, a: Array, b: Array) -> Array:
    """:func:`derivative_jacobians` with the errors as an object, A and B written into ``a``, ``b``.

    A pure function over arrays and scalars, compiled as is by
    :mod:`ginscal.components.models.warm` (``site`` and ``errors`` may be
    :class:`~ginscal.components.physics.ins.Site` / :class:`~ginscal.components.physics.sensors.SensorErrors`
    or the kernels' tuples with the same attribute names).

    Parameters
    ----------
    x : (8,) state; site : the test site; errors : the 11 sensor errors (SI).
    a : (8, 8), b : (8, 11) float64, overwritten with A = ∂f/∂x and B = ∂f/∂θ.

    Returns
    -------
    f : (8,) ẋ, from :func:`ginscal.components.physics.ins.ins_derivative` itself (so that the
    tangent step's y is the integrator's bit for bit).
    """
    lat, vn, ve, q0, q1, q2, q3 = x[0], x[2], x[3], x[4], x[5], x[6], x[7]
    mix, msx, miy, msy = (errors.mass_unbalance_ix, errors.mass_unbalance_sx,
                          errors.mass_unbalance_iy, errors.mass_unbalance_sy)
    kx, ky = errors.accel_scale_x, errors.accel_scale_y
    g, h0 = site.gravity, site.height
    nx, ny, nz = site.earth_rate
    rate = earth.RATE
    s, c = math.sin(lat), math.cos(lat)
    t = s / c
    rm = earth.meridian_radius(lat) + h0
    rn = earth.prime_vertical_radius(lat) + h0
    drm = earth.meridian_radius_derivative(lat)
    drn = earth.prime_vertical_radius_derivative(lat)

    fx, fy, _ = ins.specific_force_platform(x[4:], g)
    g2 = 2.0 * g
    dfx = (g2 * q2, -g2 * q3, g2 * q0, -g2 * q1)      # ∂f_x/∂q
    dfy = (-g2 * q1, -g2 * q0, -g2 * q3, -g2 * q2)    # ∂f_y/∂q

    cor = 2.0 * rate * s + ve * t / rn
    dcor_dlat = 2.0 * rate * c + ve / (c * c * rn) - ve * t * drn / (rn * rn)
    dcor_dve = t / rn

    cx, cy, cz = ins.torquing_command(lat, vn, ve, h0)
    ex, ey, ez = sensors.gyro_drift(errors, fx, fy)
    wx, wy, wz = cx + ex, cy + ey, cz + ez
    # ∂ω/∂(L, V_N, V_E), and ∂ω_x/∂q, ∂ω_y/∂q (ω_z does not depend on q)
    dw_dlat = (-rate * s - ve * drn / (rn * rn), vn * drm / (rm * rm),
               -rate * c - ve / (c * c * rn) + ve * t * drn / (rn * rn))
    dw_dvn = (0.0, -1.0 / rm, 0.0)
    dw_dve = (1.0 / rn, 0.0, -t / rn)
    dwx_dq = (mix * dfx[0] + msx * dfy[0], mix * dfx[1] + msx * dfy[1],
              mix * dfx[2] + msx * dfy[2], mix * dfx[3] + msx * dfy[3])
    dwy_dq = (miy * dfy[0] + msy * dfx[0], miy * dfy[1] + msy * dfx[1],
              miy * dfy[2] + msy * dfx[2], miy * dfy[3] + msy * dfx[3])

    ax, ay, az = 0.5 * (wx - nx), 0.5 * (wy - ny), 0.5 * (wz - nz)
    bx, by, bz = 0.5 * (wx + nx), 0.5 * (wy + ny), 0.5 * (wz + nz)
    omega4 = ((0.0, -ax, -ay, -az), (ax, 0.0, bz, -by), (ay, -bz, 0.0, bx), (az, by, -bx, 0.0))
    half_u = half_quat_rate_matrix(x[4:])

    a[:] = 0.0
    a[0, 0] = -vn * drm / (rm * rm)
    a[0, 2] = 1.0 / rm
    a[1, 0] = ve * (t - drn / rn) / (rn * c)
    a[1, 3] = 1.0 / (rn * c)
    a[2, 0] = -dcor_dlat * ve
    a[2, 3] = -cor - ve * dcor_dve
    a[3, 0] = dcor_dlat * vn
    a[3, 2] = cor
    a[3, 3] = vn * dcor_dve
    for j in range(4):
        a[2, 4 + j] = (1.0 + kx) * dfx[j]
        a[3, 4 + j] = (1.0 + ky) * dfy[j]

    b[:] = 0.0
    b[2, 7], b[2, 9] = 1.0, fx
    b[3, 8], b[3, 10] = 1.0, fy
    for i in range(4):
        u0, u1, u2 = half_u[i, 0], half_u[i, 1], half_u[i, 2]
        a[4 + i, 0] = u0 * dw_dlat[0] + u1 * dw_dlat[1] + u2 * dw_dlat[2]
        a[4 + i, 2] = u1 * dw_dvn[1]
        a[4 + i, 3] = u0 * dw_dve[0] + u2 * dw_dve[2]
        for j in range(4):
            a[4 + i, 4 + j] = omega4[i][j] + u0 * dwx_dq[j] + u1 * dwy_dq[j]
        # ∂δω/∂θ for (w_dx, w_dy, w_dz, m_ix, m_sx, m_iy, m_sy), through ½ U(q)
        b[4 + i, 0], b[4 + i, 1], b[4 + i, 2] = u0, u1, u2
        b[4 + i, 3], b[4 + i, 4] = u0 * fx, u0 * fy
        b[4 + i, 5], b[4 + i, 6] = u1 * fy, u1 * fx
    return ins.ins_derivative(x, site, errors)


@compiled.jitable
def normalization_jacobian(q: Array) -> tuple[Array, Array]:
    """q/|q| and its Jacobian (I − q̂ q̂ᵀ)/|q|, shapes (4,) and (4, 4).

    The renormalization after each RK4 step projects a perturbation of q onto
    the tangent space of the unit sphere at q̂ (docs/design.md §4).
    """
    norm = math.sqrt(float(matmul(q, q)))
    unit = q / norm
    return unit, (np.eye(4) - np.expand_dims(unit, 1) * unit) / norm  # compiled, np.outer is slower


def rk4_step_tangent(x: Array, h: float, site: Site,
                     theta: Array) -> tuple[Array, Array, Array]:
    """One RK4 step y = Ψ_h(x, θ) and its exact Jacobians (docs/design.md §3, §4).

    The stages X₁ = x, X₂ = x + ½h k₁, X₃ = x + ½h k₂, X₄ = x + h k₃, k_i = f(X_i, θ)
    are differentiated along: with D = ∂/∂(x, θ), Dk_i = A_i DX_i + [0, B_i],
    Dy' = DX₁ + h/6 (Dk₁ + 2Dk₂ + 2Dk₃ + Dk₄), then the q rows of Dy' are
    mapped by :func:`normalization_jacobian`. y agrees with
    :func:`ginscal.components.physics.ins.rk4_step` to round-off. The equations are
    :func:`rk4_tangent`.

    Parameters
    ----------
    x : (8,) state at t; h : step [s]; site : the test site; theta : (11,) sensor errors.

    Returns
    -------
    y : (8,) state at t + h; phi : (8, 8) ∂y/∂x; gamma : (8, 11) ∂y/∂θ.
    """
    y, d = rk4_tangent(np.asarray(x, dtype=float), float(h), site, SensorErrors.from_array(theta))
    return y, np.ascontiguousarray(d[:, :N_STATE]), np.ascontiguousarray(d[:, N_STATE:])


@compiled.jitable
def _stage_derivative(x: Array, c: float, d_prev: Array | None, site: Site,
                      errors: SensorErrors) -> tuple[Array, Array]:
    """k = f(X) and Dk = ∂k/∂(x, θ) (8, 19) of the RK4 stage X = x + c k_prev, DX = [I 0] + c Dk_prev.

    Dk = A DX + [0, B] = [A, B] + c A Dk_prev, A and B of :func:`jacobians_into` at X
    (``d_prev`` None: the first stage, DX = [I 0], Dk = [A, B]).
    """
    ab = np.empty((N_STATE, N_STATE + N_THETA))
    k = jacobians_into(x, site, errors, ab[:, :N_STATE], ab[:, N_STATE:])
    if d_prev is None:
        return k, ab
    return k, ab + c * matmul(np.ascontiguousarray(ab[:, :N_STATE]), d_prev)


@compiled.jitable
def rk4_tangent(x: Array, h: float, site: Site, errors: SensorErrors) -> tuple[Array, Array]:
    """y and D = [∂y/∂x, ∂y/∂θ] (8, 19) of :func:`rk4_step_tangent`, errors as an object (compiled as is)."""
    k1, d1 = _stage_derivative(x, 0.0, None, site, errors)
    k2, d2 = _stage_derivative(x + (0.5 * h) * k1, 0.5 * h, d1, site, errors)
    k3, d3 = _stage_derivative(x + (0.5 * h) * k2, 0.5 * h, d2, site, errors)
    k4, d4 = _stage_derivative(x + h * k3, h, d3, site, errors)
    y = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    dy = (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    for i in range(N_STATE):
        dy[i, i] += 1.0  # DX₁ = [I 0]
    unit, jn = normalization_jacobian(y[4:])
    y[4:] = unit
    dy[4:] = matmul(jn, dy[4:])
    return y, dy


def step_tangent(x: Array, h: float, substeps: int, site: Site,
                 theta: Array) -> tuple[Array, Array, Array]:
    """``substeps`` RK4 steps of h/substeps and their chained Jacobians.

    Φ = Φ_m ⋯ Φ_1, G = Σ_j Φ_m ⋯ Φ_{j+1} G_j (the chain rule through the sub-steps).
    The equations are :func:`tangent_map`.

    Returns
    -------
    y : (8,); phi : (8, 8); gamma : (8, 11).
    """
    return tangent_steps(np.asarray(x, dtype=float), float(h), int(substeps), site, SensorErrors.from_array(theta))


@compiled.jitable
def tangent_steps(x: Array, h: float, substeps: int, site: Site,
                  errors: SensorErrors) -> tuple[Array, Array, Array]:
    """:func:`step_tangent` with the errors as an object (compiled as is by the kernels)."""
    y, d = tangent_map(x, h, substeps, site, errors)
    return y, np.ascontiguousarray(d[:, :N_STATE]), np.ascontiguousarray(d[:, N_STATE:])


@compiled.jitable
def tangent_map(x: Array, h: float, substeps: int, site: Site,
                errors: SensorErrors) -> tuple[Array, Array]:
    """y and D = [Φ, G] (8, 19) of :func:`step_tangent`: D ← Φ_j D + [0, G_j] sub-step by sub-step."""
    y, d = rk4_tangent(x, h / substeps, site, errors)
    for _ in range(substeps - 1):
        y, e = rk4_tangent(y, h / substeps, site, errors)
        chained = matmul(np.ascontiguousarray(e[:, :N_STATE]), d)
        chained[:, N_STATE:] += e[:, N_STATE:]
        d = chained
    return y, d


# --- compiled kernels (docs/design.md §4a, §4b) ---------------------------------------------------------

@compiled.jit
def tangent_step(x: Array, h: float, n_sub: int, site_values: Array, theta: Array, y: Array, phi: Array,
                 gamma: Array) -> None:
    """:func:`step_tangent` into preallocated arrays, compiled (docs/design.md §3, §4).

    Parameters
    ----------
    x : (8,) float64 state at t; h : communication step [s]; n_sub : RK4 sub-steps (≥ 1).
    site_values : (7,) :meth:`~.ins.Site.as_array`; theta : (11,) sensor errors (SI).
    y : (8,), phi : (8, 8), gamma : (8, 11) float64, written with the state at t + h,
        ∂y/∂x and ∂y/∂θ.
    """
    yy, p, g = tangent_steps(x, h, n_sub, site_tuple(site_values), errors_tuple(theta))
    y[:] = yy
    phi[:] = p
    gamma[:] = g


@compiled.jit
def sensitivity_run(h: float, steps: int, n_sub: int, site_values: Array, theta: Array, x: Array,
                    s: Array) -> None:
    """The trajectory and sensitivities of :func:`~ginscal.components.estimation.observability.sensitivities`
    in one call.

    x_{k+1}, Φ_k, G_k = :func:`step_tangent` (x_k), S_{k+1} = Φ_k S_k + G_k,
    from x_0 = x[0] and S_0 = s[0] as given (docs/design.md §4a, §4b).

    Parameters
    ----------
    h : step [s]; steps : N; n_sub : RK4 sub-steps per step.
    site_values : (7,); theta : (11,).
    x : (N+1, 8), s : (N+1, 8, 11) float64: rows 1 … N written from row 0.
    """
    site, errors = site_tuple(site_values), errors_tuple(theta)
    for k in range(steps):
        y, phi, gamma = tangent_steps(x[k], h, n_sub, site, errors)
        x[k + 1] = y
        s[k + 1] = matmul(phi, s[k]) + gamma
