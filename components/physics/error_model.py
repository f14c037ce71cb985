"""Error-state dynamics of the calibration filter (docs/design.md §4).

δ means GINS minus true model. Cases 1 and 2: the dynamics linearized about
the true-model trajectory (L, V_N, V_E, q, f^p of the true model, held for
one communication step) at the fixed site of
:class:`~ginscal.components.physics.ins.Site` (:func:`system_matrix`). Case 3: the
exact one-step map of the INS equations and its exact Jacobian
(:func:`exact_error_step`, by :mod:`ginscal.components.physics.ins_tangent`).

State layouts (SI: δL, δl in rad, δV in m/s, sensor errors as in
:mod:`ginscal.components.physics.sensors`, in the order of ``SENSOR_ERROR_NAMES``):

- case 1 (18): ``[δL, δl, δV_N, δV_E, δφ, δθ, δψ, 11 sensor errors]``, ε = [δφ, δθ, δψ]
  the small-angle platform error in n axes, C(q_G) = (I + [ε×]) C(q_T);
- cases 2 and 3 (19): ``[δL, δl, δV_N, δV_E, δq0, δq1, δq2, δq3, 11 sensor errors]``,
  δq = q_G − q_T additive.

The sensor errors are random constants, so the sensor rows of F are zero;
the builders write only the navigation rows (all of them, at every call) of
a preallocated F whose sensor rows stay zero, so F can be reused step after
step.

Radii R_M, R_N are those at the reference latitude plus the site height
(the computer's radii, :func:`ginscal.components.physics.ins.navigation_rates`);
their latitude derivatives are kept (docs/design.md §4).
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from .. import compiled
from ..compiled import Array, IndexArray
from ..linalg import matmul
from . import earth
from .ins import Site, rk4_step, torquing_command
from .ins_tangent import tangent_map
from .sensors import SENSOR_ERROR_NAMES, errors_from_array
from .transform import dcm_from_quat, half_quat_rate_matrix, quat_rate_matrix

N_SENSOR = len(SENSOR_ERROR_NAMES)
"""Number of sensor error states (11)."""

NAV_NAMES_EULER = ("d_latitude", "d_longitude", "d_v_north", "d_v_east", "d_phi", "d_theta", "d_psi")
"""Navigation error states of case 1."""
NAV_NAMES_QUATERNION = ("d_latitude", "d_longitude", "d_v_north", "d_v_east",
                        "d_q0", "d_q1", "d_q2", "d_q3")
"""Navigation error states of cases 2 and 3."""

_B_X = SENSOR_ERROR_NAMES.index("accel_bias_x")
assert SENSOR_ERROR_NAMES[:7] == ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "mass_unbalance_ix",
                                 "mass_unbalance_sx", "mass_unbalance_iy", "mass_unbalance_sy")
assert SENSOR_ERROR_NAMES[_B_X:] == ("accel_bias_x", "accel_bias_y", "accel_scale_x", "accel_scale_y")


def nav_names(case: int) -> tuple[str, ...]:
    """Navigation error state names of filter ``case`` (1, 2 or 3)."""
    return NAV_NAMES_EULER if case == 1 else NAV_NAMES_QUATERNION


def state_names(case: int) -> tuple[str, ...]:
    """All state names of filter ``case``: navigation errors, then the 11 sensor errors."""
    return nav_names(case) + SENSOR_ERROR_NAMES


def vector_groups(case: int) -> IndexArray:
    """Group number of each state, states of one vector quantity sharing one, shape (N,).

    Position (δL, δl), velocity (δV_N, δV_E), attitude (ε or δq); each sensor
    error alone. Used to scale the covariance for its health check
    (:func:`ginscal.components.estimation.kalman.check_covariance`).
    """
    n = len(nav_names(case))
    return np.array([0, 0, 1, 1] + [2] * (n - 4) + list(range(3, 3 + N_SENSOR)))


class Reference(NamedTuple):
    """The true-model quantities at one instant that the error model needs (Python floats).

    Attributes
    ----------
    q : true platform attitude q_p^n (4-tuple).
    fx, fy : true specific force in platform axes [m/s²].
    vn, ve : true (computed) velocity [m/s].
    g : site gravity [m/s²]; n : ω_in^n [rad/s] (3-tuple).
    rm, rn : R_M + h, R_N + h at the reference latitude [m]; drm, drn their
        latitude derivatives [m/rad]; cos_lat, tan_lat.
    coriolis : c = 2Ω sinL + V_E tanL / R_N [rad/s], the factor of V̇_N = f̃_x − c V_E,
        V̇_E = f̃_y + c V_N; dc_dlat = ∂c/∂L [rad/s/rad]; dc_dve = ∂c/∂V_E [1/m].
    w : ω_cmd of the true model [rad/s] (3-tuple), its inertial platform rate ω_ip,T.
    dw_dlat : ∂ω_cmd/∂L [rad/s/rad] (3-tuple, with the radius derivatives).
    """

    q: tuple[float, float, float, float]
    fx: float
    fy: float
    vn: float
    ve: float
    g: float
    n: tuple[float, float, float]
    rm: float
    rn: float
    drm: float
    drn: float
    cos_lat: float
    tan_lat: float
    coriolis: float
    dc_dlat: float
    dc_dve: float
    w: tuple[float, float, float]
    dw_dlat: tuple[float, float, float]


@compiled.jitable
def reference_point(site: Site, lat: float, vn: float, ve: float, q: Array | Sequence[float], fx: float,
                    fy: float) -> Reference:
    """The linearization point from the true model's outputs at one instant.

    Parameters
    ----------
    site : the test site (gravity, ω_in^n, height).
    lat : true-model latitude [rad]; vn, ve : true-model velocity [m/s].
    q : (4,) true-model attitude; fx, fy : true-model specific force [m/s²].
    """
    h = site.height
    rm = earth.meridian_radius(lat) + h
    rn = earth.prime_vertical_radius(lat) + h
    drm = earth.meridian_radius_derivative(lat)
    drn = earth.prime_vertical_radius_derivative(lat)
    s, c = math.sin(lat), math.cos(lat)
    t = s / c
    sec2 = 1.0 / (c * c)
    ve_drn = ve * drn / (rn * rn)
    coriolis = 2.0 * earth.RATE * s + ve * t / rn
    dc_dlat = 2.0 * earth.RATE * c + ve * sec2 / rn - t * ve_drn
    # ω_cmd = [Ω cosL + V_E/R_N, −V_N/R_M, −Ω sinL − V_E tanL/R_N] differentiated in L
    dw_dlat = (-earth.RATE * s - ve_drn, vn * drm / (rm * rm), -earth.RATE * c - ve * sec2 / rn + t * ve_drn)
    return Reference((float(q[0]), float(q[1]), float(q[2]), float(q[3])), float(fx), float(fy), float(vn),
                     float(ve), site.gravity,
                     site.earth_rate, rm, rn, drm, drn, c, t, coriolis, dc_dlat, t / rn,
                     torquing_command(lat, vn, ve, h), dw_dlat)


@compiled.jitable
def rate_error_rows(m: Array, ref: Reference, att: Sequence[Sequence[float]]) -> list[tuple[float, ...]]:
    """Rows of M ∂δω/∂x: the platform rate error δω mapped by a (k, 3) matrix M (docs/design.md §4).

    δω = δω_cmd + δω_sensor: δω_cmd = ∂ω_cmd/∂L δL + [0, −1/R_M, 0] δV_N
    + [1/R_N, 0, −tanL/R_N] δV_E; δω_sensor = the coefficients of
    :func:`ginscal.components.physics.sensors.gyro_drift` at the true f^p
    (w_dx, w_dy, w_dz, m_ix f_x, m_sx f_y, m_iy f_y, m_sy f_x).

    Parameters
    ----------
    m : k rows of 3 (e.g. C(q_T) for ε̇, ½ U(q_T) for δq̇).
    att : k rows for the attitude columns (the rate error itself does not
        depend on the attitude error at first order; the caller puts the
        attitude kinematics there).

    Returns
    -------
    k full rows of F: [δL, δl, δV_N, δV_E, attitude, w_dx, w_dy, w_dz, m_ix, m_sx,
    m_iy, m_sy, and 0 for B_x, B_y, K_x, K_y].
    """
    a, b, c = ref.dw_dlat
    fx, fy, inv_rm, inv_rn, tan_rn = ref.fx, ref.fy, 1.0 / ref.rm, 1.0 / ref.rn, ref.tan_lat / ref.rn
    return [(m[i][0] * a + m[i][1] * b + m[i][2] * c, 0.0, -m[i][1] * inv_rm, m[i][0] * inv_rn - m[i][2] * tan_rn,
             *att[i], m[i][0], m[i][1], m[i][2], m[i][0] * fx, m[i][0] * fy, m[i][1] * fy, m[i][1] * fx,
             0.0, 0.0, 0.0, 0.0)
            for i in range(len(att))]


@compiled.jitable
def navigation_rows(ref: Reference, att_vn: tuple[float, ...], att_ve: tuple[float, ...]) -> list[tuple[float, ...]]:
    """The position and velocity rows of F (docs/design.md §4, with the radius-derivative terms)::

        δL̇   = δV_N / R_M − V_N R_M'/R_M² δL
        δl̇   = δV_E / (R_N cosL) + (V_E tanL/(R_N cosL) − V_E R_N'/(R_N² cosL)) δL
        δV̇_N = δf_x − (c + V_E ∂c/∂V_E) δV_E − ∂c/∂L V_E δL
        δV̇_E = δf_y + c δV_N + V_N ∂c/∂V_E δV_E + ∂c/∂L V_N δL
        δf_x = (attitude term) + B_x + K_x f_x,  δf_y = (attitude term) + B_y + K_y f_y

    with c, ∂c/∂L, ∂c/∂V_E of :class:`Reference`.

    Parameters
    ----------
    att_vn, att_ve : the attitude columns of the δV_N and δV_E rows (case specific:
        :func:`system_matrix_euler`, :func:`system_matrix_quaternion`).

    Returns
    -------
    4 full rows [δL, δl, δV_N, δV_E, attitude, 11 sensor errors].
    """
    rm, rn, vn, ve = ref.rm, ref.rn, ref.vn, ref.ve
    rn_cos = rn * ref.cos_lat
    za = tuple_zeros(att_vn)
    zg = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return [(-vn * ref.drm / (rm * rm), 0.0, 1.0 / rm, 0.0, *za, *zg, 0.0, 0.0, 0.0, 0.0),
            (ve * (ref.tan_lat - ref.drn / rn) / rn_cos, 0.0, 0.0, 1.0 / rn_cos, *za, *zg, 0.0, 0.0, 0.0, 0.0),
            (-ref.dc_dlat * ve, 0.0, 0.0, -(ref.coriolis + ref.dc_dve * ve), *att_vn, *zg, 1.0, 0.0, ref.fx, 0.0),
            (ref.dc_dlat * vn, 0.0, ref.coriolis, ref.dc_dve * vn, *att_ve, *zg, 0.0, 1.0, 0.0, ref.fy)]


@compiled.jitable
def system_matrix_euler(F: Array, ref: Reference) -> Array:
    """Case 1 system matrix (18, 18), written into F and returned (docs/design.md §4).

    ε̇ = −ω_in^n × ε + C(q_T) δω, δω of :func:`rate_error_rows`;
    [δf_x, δf_y] = first two components of C(q_T)ᵀ [g δθ, −g δφ, 0] (+ accelerometer errors).
    """
    g, (n1, n2, n3) = ref.g, ref.n
    c = dcm_from_quat(ref.q)
    c11, c12, c21, c22 = c[0, 0], c[0, 1], c[1, 0], c[1, 1]
    write_rows(F, navigation_rows(ref, (-g * c21, g * c11, 0.0), (-g * c22, g * c12, 0.0))
               + rate_error_rows(c, ref, ((0.0, n3, -n2), (-n3, 0.0, n1), (n2, -n1, 0.0))))
    return F


@compiled.jitable
def quaternion_kinematics_matrix(w: Sequence[float], n: Sequence[float]) -> tuple[tuple[float, ...], ...]:
    """∂q̇/∂q of q̇ = ½ q ⊗ [0, w] − ½ [0, n] ⊗ q, as 4 row tuples (docs/design.md §3).

    Parameters
    ----------
    w : (3,) body rate ω_ip^p [rad/s]; n : (3,) frame rate ω_in^n [rad/s].
    """
    ax, ay, az = 0.5 * (w[0] - n[0]), 0.5 * (w[1] - n[1]), 0.5 * (w[2] - n[2])
    bx, by, bz = 0.5 * (w[0] + n[0]), 0.5 * (w[1] + n[1]), 0.5 * (w[2] + n[2])
    return ((0.0, -ax, -ay, -az), (ax, 0.0, bz, -by), (ay, -bz, 0.0, bx), (az, by, -bx, 0.0))


@compiled.jitable
def tilt_coupling(q: Sequence[float], g: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """∂(−g C31(q))/∂q and ∂(−g C32(q))/∂q, two 4-tuples [m/s²] (docs/design.md §4).

    −g δC31 = 2g (q2 δq0 − q3 δq1 + q0 δq2 − q1 δq3),
    −g δC32 = −2g (q1 δq0 + q0 δq1 + q3 δq2 + q2 δq3).
    Evaluated at q_T it gives the case-1/2 velocity rows.
    """
    q0, q1, q2, q3 = q
    k = 2.0 * g
    return (k * q2, -k * q3, k * q0, -k * q1), (-k * q1, -k * q0, -k * q3, -k * q2)


@compiled.jitable
def tuple_zeros(like: tuple[float, ...]) -> tuple[float, ...]:
    """A tuple of zeros as long as the tuple ``like`` (3 or 4)."""
    return (0.0, 0.0, 0.0) if len(like) == 3 else (0.0, 0.0, 0.0, 0.0)


@compiled.jitable
def write_rows(F: Array, rows: Sequence[Sequence[float]]) -> None:
    """F[i, j] = rows[i][j] for each row tuple of ``rows`` (the leading rows of F)."""
    for i in range(len(rows)):
        row = rows[i]
        for j in range(len(row)):
            F[i, j] = row[j]


@compiled.jitable
def system_matrix_quaternion(F: Array, ref: Reference) -> Array:
    """Cases 2/3 system matrix (19, 19), written into F and returned (docs/design.md §4).

    δq̇ = ½ δq ⊗ [0, ω_ip,T] − ½ [0, ω_in^n] ⊗ δq + ½ U(q_T) δω,
    δf_x = −g δC31 + B_x + K_x f_x, δf_y = −g δC32 + B_y + K_y f_y.
    """
    vn_row, ve_row = tilt_coupling(ref.q, ref.g)
    write_rows(F, navigation_rows(ref, vn_row, ve_row)
               + rate_error_rows(half_quat_rate_matrix(ref.q), ref, quaternion_kinematics_matrix(ref.w, ref.n)))
    return F


@compiled.jitable
def system_matrix(F: Array, ref: Reference, case: int) -> Array:
    """The system matrix of ``case`` (1: Euler, 2 and 3: quaternion) into F (only its first rows are written)."""
    return system_matrix_euler(F, ref) if case == 1 else system_matrix_quaternion(F, ref)


@compiled.jitable
def process_noise_density(ref: Reference, case: int, accel_random_walk: float,
                          gyro_random_walk: float) -> Array:
    """Continuous process-noise density of the navigation states, shape (n_nav, n_nav) (docs/design.md §4).

    The GINS's sensor white noise: N_a² [m²/s³] on each horizontal velocity
    error (accelerometer white noise of ``accel_random_walk`` N_a [m/s/√s]);
    a white platform rate of density N_g² [rad²/s] per platform axis
    (``gyro_random_walk`` N_g [rad/√s]), mapped to ε by C(q_T) (case 1:
    N_g² I₃, C orthogonal) or to δq by ½ U(q_T) (cases 2, 3: ¼ N_g² U Uᵀ).
    """
    n = len(NAV_NAMES_EULER) if case == 1 else len(NAV_NAMES_QUATERNION)
    qc = np.zeros((n, n))
    qc[2, 2] = qc[3, 3] = accel_random_walk ** 2
    if case == 1:
        qc[4:7, 4:7] = gyro_random_walk ** 2 * np.eye(3)
    else:
        u = quat_rate_matrix(ref.q)
        qc[4:8, 4:8] = 0.25 * gyro_random_walk ** 2 * matmul(u, u.T)
    return qc


def exact_error_step(x_true: Array, dx: Array, theta: Array, h: float, substeps: int,
                     site: Site) -> tuple[Array, Array, Array]:
    """Case-3 prediction: the exact one-step map of the error and its Jacobian (docs/design.md §4).

    With Ψ the GINS's own integrator over one communication step
    (:func:`ginscal.components.physics.ins_tangent.step_tangent`: ``substeps`` RK4
    steps, q renormalized after each)::

        δx⁻(t+h) = Ψ(x_T + δx, θ) − Ψ(x_T, 0),   Φ_top = [∂Ψ/∂x, ∂Ψ/∂θ] at (x_T + δx, θ)

    Every product of errors and every in-step variation of the coefficients
    is kept. The attitude part δq = q_G − q_T is the difference of two unit
    quaternions: the renormalization inside Ψ keeps it so, and Φ_top
    includes the renormalization's Jacobian.

    Precision: the difference of two states of size L ≈ 0.64 rad, V ≈ 460 m/s
    loses the digits below their resolution (≈ 1e-16 rad, 6e-14 m/s), as the
    measurement GINS − true itself does.

    Parameters
    ----------
    x_true : (8,) true-model state x_T at t [L, l, V_N, V_E, q0..q3].
    dx : (8,) navigation error estimate δx̂ at t (same layout, GINS minus true).
    theta : (11,) sensor error estimate θ̂ (SI, order of ``SENSOR_ERROR_NAMES``).
    h : communication step [s]; substeps : RK4 sub-steps (:func:`ginscal.components.physics.ins.substep_count`).

    Returns
    -------
    dx_next : (8,) δx⁻(t + h).
    phi_top : (8, 19) the navigation rows of Φ = [[∂Ψ/∂x, ∂Ψ/∂θ], [0, I]].
    gamma : (8, 11) ∂Ψ/∂θ (a view of ``phi_top``), for the process noise.
    """
    dx_next, phi_top = exact_error_map(np.asarray(x_true, dtype=float), np.asarray(dx, dtype=float),
                                       np.asarray(theta, dtype=float), float(h), int(substeps), site)
    return dx_next, phi_top, phi_top[:, 8:]


@compiled.jitable
def exact_error_map(x_true: Array, dx: Array, theta: Array, h: float, substeps: int,
                    site: Any) -> tuple[Array, Array]:
    """(δx⁻, Φ_top) of :func:`exact_error_step` (compiled as is by the kernels; ``site`` a Site or its tuple,
    typed ``Any``: the filters' ``FilterConfig.site`` holds either and is declared ``object``)."""
    y, d = tangent_map(x_true + dx, h, substeps, site, errors_from_array(theta))
    x = x_true
    no_errors = errors_from_array(np.zeros(N_SENSOR))
    for _ in range(substeps):
        x = rk4_step(x, h / substeps, site, no_errors)  # the true model's step
    return y - x, d


_RANDOM_WALK_COLUMNS = np.array([SENSOR_ERROR_NAMES.index(name) for name in (
    "accel_bias_x", "accel_bias_y", "gyro_bias_x", "gyro_bias_y", "gyro_bias_z")])


@compiled.jitable
def exact_process_noise(gamma: Array, h: float, accel_random_walk: float,
                        gyro_random_walk: float) -> Array:
    """Case-3 Q_d (8, 8) of the GINS's sensor white noise over one communication step (docs/design.md §3, §4).

    The GINS adds its white noise as a rate held over the step, N n/√h on the
    accelerometer biases B_x, B_y (N = N_a) and on the gyro biases w_dx, w_dy,
    w_dz (N = N_g), n standard normal. Through the exact step Jacobian Γ =
    ∂Ψ/∂θ that is Q_d = Γ_b diag(N²/h) Γ_bᵀ (Γ_b the five bias columns): exact
    to first order for a draw held over the whole step, and within O(h²/m) of
    the independent draws of m sub-steps. Consistent with Φ by construction
    (the same Jacobian), unlike van Loan's formula with a held F.
    """
    gb = np.ascontiguousarray(gamma[:, _RANDOM_WALK_COLUMNS])
    d = np.array([accel_random_walk, accel_random_walk, gyro_random_walk, gyro_random_walk,
                  gyro_random_walk]) ** 2 / h
    q = matmul(gb * d, np.ascontiguousarray(gb.T))
    return 0.5 * (q + q.T)
