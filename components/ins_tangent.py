"""Tangent-linear model of the INS step: exact Jacobians of the one-step map (docs/design.md §3, §4).

The GINS and the true model advance the state ``x = [L, l, V_N, V_E, q0, q1,
q2, q3]`` (8,) with :func:`ginscal.components.ins.rk4_step` (RK4, then q
renormalized) for sensor errors θ (11,) in the order of
:data:`~ginscal.components.sensors.SENSOR_ERROR_NAMES`. This module gives the
derivatives of that map, exact to round-off (no finite differences, no held
coefficients):

- :func:`derivative_jacobians`: ẋ = f(x, θ) and A = ∂f/∂x (8, 8), B = ∂f/∂θ (8, 11);
- :func:`rk4_step_tangent`: y = Ψ_h(x, θ) and Φ = ∂y/∂x (8, 8), G = ∂y/∂θ (8, 11)
  of one RK4 step including the renormalization;
- :func:`step_tangent`: the same over a communication step split in equal sub-steps,
  as :class:`~ginscal.components.platform_models.InsModel` steps.

They serve the case-3 extended Kalman filter (prediction and covariance by the
exact discrete Jacobian, docs/design.md §4), and the sensitivities S_k = ∂x_k/∂θ
of the batch estimator and of the Cramér–Rao bound (§4a, §4b):
S_{k+1} = Φ_k S_k + G_k.
"""
from __future__ import annotations

import math

import numpy as np

from . import earth, ins
from .ins import Site
from .sensors import SensorErrors

N_STATE = 8
"""Size of the INS state."""
N_THETA = 11
"""Number of sensor error coefficients."""


def derivative_jacobians(x: np.ndarray, site: Site, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ẋ = f(x, θ) of :func:`ginscal.components.ins.ins_derivative` and its exact Jacobians.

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

    Parameters
    ----------
    x : (8,) state; site : the test site; theta : (11,) sensor errors (SI).

    Returns
    -------
    f : (8,) [rad/s, rad/s, m/s², m/s², 1/s]; A : (8, 8); B : (8, 11).
    """
    lat, _, vn, ve, q0, q1, q2, q3 = x.tolist()
    wdx, wdy, wdz, mix, msx, miy, msy, _, _, kx, ky = theta.tolist()
    g, h0 = site.gravity, site.height
    nx, ny, nz = site.earth_rate
    rate = earth.RATE
    s, c = math.sin(lat), math.cos(lat)
    t = s / c
    rm = earth.meridian_radius(lat) + h0
    rn = earth.prime_vertical_radius(lat) + h0
    drm = earth.meridian_radius_derivative(lat)
    drn = earth.prime_vertical_radius_derivative(lat)

    fx = -g * 2.0 * (q1 * q3 - q0 * q2)
    fy = -g * 2.0 * (q2 * q3 + q0 * q1)
    g2 = 2.0 * g
    dfx = (g2 * q2, -g2 * q3, g2 * q0, -g2 * q1)      # ∂f_x/∂q
    dfy = (-g2 * q1, -g2 * q0, -g2 * q3, -g2 * q2)    # ∂f_y/∂q

    cor = 2.0 * rate * s + ve * t / rn
    dcor_dlat = 2.0 * rate * c + ve / (c * c * rn) - ve * t * drn / (rn * rn)
    dcor_dve = t / rn

    cx, cy, cz = ins.torquing_command(lat, vn, ve, h0)
    wx, wy, wz = cx + wdx + mix * fx + msx * fy, cy + wdy + miy * fy + msy * fx, cz + wdz
    # ∂ω/∂(L, V_N, V_E) and ∂ω/∂q
    dw_dlat = (-rate * s - ve * drn / (rn * rn), vn * drm / (rm * rm),
               -rate * c - ve / (c * c * rn) + ve * t * drn / (rn * rn))
    dw_dvn = (0.0, -1.0 / rm, 0.0)
    dw_dve = (1.0 / rn, 0.0, -t / rn)
    dw_dq = (tuple(mix * a + msx * b for a, b in zip(dfx, dfy)),
             tuple(miy * b + msy * a for a, b in zip(dfx, dfy)),
             (0.0, 0.0, 0.0, 0.0))

    ax, ay, az = 0.5 * (wx - nx), 0.5 * (wy - ny), 0.5 * (wz - nz)
    bx_, by_, bz_ = 0.5 * (wx + nx), 0.5 * (wy + ny), 0.5 * (wz + nz)
    omega4 = np.array([(0.0, -ax, -ay, -az), (ax, 0.0, bz_, -by_), (ay, -bz_, 0.0, bx_), (az, by_, -bx_, 0.0)])
    half_u = 0.5 * np.array([[-q1, -q2, -q3], [q0, -q3, q2], [q3, q0, -q1], [-q2, q1, q0]])

    # f itself from the integrator's own derivative, so that the step is the integrator's bit for bit
    f = ins.ins_derivative(x, site, SensorErrors.from_array(theta))

    a = np.zeros((N_STATE, N_STATE))
    a[0, 0] = -vn * drm / (rm * rm)
    a[0, 2] = 1.0 / rm
    a[1, 0] = ve * (t - drn / rn) / (rn * c)
    a[1, 3] = 1.0 / (rn * c)
    a[2, 0] = -dcor_dlat * ve
    a[2, 3] = -cor - ve * dcor_dve
    a[2, 4:] = [(1.0 + kx) * d for d in dfx]
    a[3, 0] = dcor_dlat * vn
    a[3, 2] = cor
    a[3, 3] = vn * dcor_dve
    a[3, 4:] = [(1.0 + ky) * d for d in dfy]
    a[4:, 0] = half_u @ dw_dlat
    a[4:, 2] = half_u @ dw_dvn
    a[4:, 3] = half_u @ dw_dve
    a[4:, 4:] = omega4 + half_u @ np.array(dw_dq)

    b = np.zeros((N_STATE, N_THETA))
    b[2, 7], b[2, 9] = 1.0, fx
    b[3, 8], b[3, 10] = 1.0, fy
    # ∂δω/∂θ for (w_dx, w_dy, w_dz, m_ix, m_sx, m_iy, m_sy): columns of a (3, 7) matrix
    dw_dtheta = np.array([(1.0, 0.0, 0.0, fx, fy, 0.0, 0.0),
                          (0.0, 1.0, 0.0, 0.0, 0.0, fy, fx),
                          (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)])
    b[4:, :7] = half_u @ dw_dtheta
    return f, a, b


def normalization_jacobian(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q/|q| and its Jacobian (I − q̂ q̂ᵀ)/|q|, shapes (4,) and (4, 4).

    The renormalization after each RK4 step projects a perturbation of q onto
    the tangent space of the unit sphere at q̂ (docs/design.md §4).
    """
    norm = math.sqrt(float(q @ q))
    unit = q / norm
    return unit, (np.eye(4) - np.outer(unit, unit)) / norm


def rk4_step_tangent(x: np.ndarray, h: float, site: Site,
                     theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One RK4 step y = Ψ_h(x, θ) and its exact Jacobians (docs/design.md §3, §4).

    The stages X₁ = x, X₂ = x + ½h k₁, X₃ = x + ½h k₂, X₄ = x + h k₃, k_i = f(X_i, θ)
    are differentiated along: with D = ∂/∂(x, θ), Dk_i = A_i DX_i + [0, B_i],
    Dy' = DX₁ + h/6 (Dk₁ + 2Dk₂ + 2Dk₃ + Dk₄), then the q rows of Dy' are
    mapped by :func:`normalization_jacobian`. y agrees with
    :func:`ginscal.components.ins.rk4_step` to round-off.

    Parameters
    ----------
    x : (8,) state at t; h : step [s]; site : the test site; theta : (11,) sensor errors.

    Returns
    -------
    y : (8,) state at t + h; phi : (8, 8) ∂y/∂x; gamma : (8, 11) ∂y/∂θ.
    """
    n = N_STATE
    eye_x = np.hstack([np.eye(n), np.zeros((n, N_THETA))])
    k1, a1, b1 = derivative_jacobians(x, site, theta)
    d1 = a1 @ eye_x
    d1[:, n:] += b1
    x2 = x + (0.5 * h) * k1
    dx2 = eye_x + (0.5 * h) * d1
    k2, a2, b2 = derivative_jacobians(x2, site, theta)
    d2 = a2 @ dx2
    d2[:, n:] += b2
    x3 = x + (0.5 * h) * k2
    dx3 = eye_x + (0.5 * h) * d2
    k3, a3, b3 = derivative_jacobians(x3, site, theta)
    d3 = a3 @ dx3
    d3[:, n:] += b3
    x4 = x + h * k3
    dx4 = eye_x + h * d3
    k4, a4, b4 = derivative_jacobians(x4, site, theta)
    d4 = a4 @ dx4
    d4[:, n:] += b4
    y = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    dy = eye_x + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    y[4:], jn = normalization_jacobian(y[4:])
    dy[4:] = jn @ dy[4:]
    return y, dy[:, :n], dy[:, n:]


def step_tangent(x: np.ndarray, h: float, substeps: int, site: Site,
                 theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``substeps`` RK4 steps of h/substeps and their chained Jacobians.

    Φ = Φ_m ⋯ Φ_1, G = Σ_j Φ_m ⋯ Φ_{j+1} G_j (the chain rule through the sub-steps).

    Returns
    -------
    y : (8,); phi : (8, 8); gamma : (8, 11).
    """
    y, phi, gamma = rk4_step_tangent(x, h / substeps, site, theta)
    for _ in range(substeps - 1):
        y, p, g = rk4_step_tangent(y, h / substeps, site, theta)
        phi, gamma = p @ phi, p @ gamma + g
    return y, phi, gamma
