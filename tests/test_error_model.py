"""Error-state model of the calibration filter against the nonlinear INS (docs/design.md §3, §4).

The analytic F is compared with central-difference Jacobians of the exact
difference "GINS rate − true rate" of :func:`ginscal.components.physics.ins.ins_derivative`
along the paper's trajectory (36.4° N, 127.4° E, −1500 ft/s east).

Tolerances. Each FD entry is (f(x + h e_j) − f(x − h e_j)) / 2h. Truncation:
f is exactly quadratic in δV and δq and linear in the sensor errors, so only
the δL column (trigonometric and radius terms, h = 1e-5 rad) and the case-1
attitude columns (rotation parametrization, h = 1e-5 rad) have O(h²) ≈ 1e-10
relative truncation; round-off: each rate evaluation carries ~4 ε S_i, S_i
the size of the terms of row i (|V|/R for position, g for velocity, the
platform rate for attitude), so the FD error is ≤ 4 ε S_i / h_j. Entries must
agree within 1e-8 |F_ij| + 16 ε S_i / h_j.
"""
import math

import numpy as np
import pytest

from ginscal.components.physics import earth, error_model as em, ins, transform as tf
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, SensorErrors, gyro_drift

EPS = np.finfo(float).eps
SITE = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
SCHULER_PERIOD = 2.0 * math.pi / earth.schuler_frequency(PAPER_LATITUDE)
TIMES = [round(k * SCHULER_PERIOD / 4) for k in range(5)]  # 0, ¼, ½, ¾, 1 Schuler period [s]
SIGMA = TABLE1_SIGMA.as_array()


@pytest.fixture(scope="module")
def trajectory():
    """The true model of the paper's test, 1 s RK4, up to one Schuler period."""
    x0 = ins.initial_state(SITE, 0.0, PAPER_V0_EAST)
    return ins.integrate(x0, 1.0, TIMES[-1], SITE, SensorErrors())


def reference(xt):
    fx, fy, _ = ins.specific_force_platform(xt[4:], SITE.gravity)
    return em.reference_point(SITE, xt[0], xt[2], xt[3], xt[4:], fx, fy)


def conj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def gins_state(xt, dx, case):
    """GINS state and sensor errors for the error state dx about the true state xt."""
    n = len(em.nav_names(case))
    xg = xt.copy()
    xg[:4] += dx[:4]
    if case == 1:  # C(q_G) = (I + [ε×]) C(q_T) to first order
        xg[4:] = tf.quat_product(tf.normalize(np.array([1.0, *(0.5 * dx[4:7])])), xt[4:])
    else:
        xg[4:] += dx[4:8]
    return xg, SensorErrors.from_array(dx[n:])


def exact_error_rate(xt, dx, case):
    """d/dt of the error state: GINS rate minus true rate of the nonlinear model of §3."""
    xg, errors = gins_state(xt, dx, case)
    dg = ins.ins_derivative(xg, SITE, errors)
    dt = ins.ins_derivative(xt, SITE, SensorErrors())
    out = np.zeros(dx.shape[0])
    out[:4] = dg[:4] - dt[:4]
    if case == 1:
        # ε from C_G C_Tᵀ = I + [ε×]. C is quadratic in q, so its rate is a central difference,
        # exact for any spread; an O(1) spread keeps the round-off at ε |q̇| rather than ε
        def dcm_rate(q, qdot):
            k = 1.0 / np.linalg.norm(qdot)
            return (tf.dcm_from_quat(q + k * qdot) - tf.dcm_from_quat(q - k * qdot)) / (2.0 * k)
        rate = dcm_rate(xg[4:], dg[4:]) @ tf.dcm_from_quat(xt[4:]).T \
            + tf.dcm_from_quat(xg[4:]) @ dcm_rate(xt[4:], dt[4:]).T
        out[4:7] = tf.euler_from_small_dcm(rate)
    else:
        out[4:8] = dg[4:] - dt[4:]
    return out


def fd_steps(case):
    n_att = len(em.nav_names(case)) - 4
    return np.concatenate([[1e-5, 1e-5, 1e-2, 1e-2], [1e-5] * n_att, 1e3 * SIGMA])


def row_scales(case, xt):
    """Size of the terms of each rate row (for the round-off bound)."""
    w = 2.0 * (earth.RATE + np.hypot(xt[2], xt[3]) / earth.A)
    v = np.hypot(xt[2], xt[3]) / earth.A
    n_att = len(em.nav_names(case)) - 4
    return np.array([v, v, SITE.gravity, SITE.gravity] + [w] * n_att + [0.0] * len(SIGMA))


def fd_jacobian(fun, x, steps):
    jac = np.empty((x.shape[0], x.shape[0]))
    for j, h in enumerate(steps):
        d = np.zeros(x.shape[0])
        d[j] = h
        jac[:, j] = (fun(x + d) - fun(x - d)) / (2.0 * h)
    return jac


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("t", TIMES)
def test_system_matrix_equals_jacobian_of_nonlinear_model(trajectory, case, t):
    xt = trajectory[t]
    n = len(em.state_names(case))
    f = em.system_matrix(np.zeros((n, n)), reference(xt), case)
    steps = fd_steps(case)
    jac = fd_jacobian(lambda dx: exact_error_rate(xt, dx, case), np.zeros(n), steps)
    tol = 1e-8 * np.abs(f) + 16.0 * EPS * row_scales(case, xt)[:, None] / steps[None, :]
    bad = np.argwhere(np.abs(jac - f) > tol)
    names = em.state_names(case)
    assert bad.size == 0, "; ".join(
        f"∂{names[i]}˙/∂{names[j]}: F {f[i, j]:.12g} vs FD {jac[i, j]:.12g}" for i, j in bad[:8])
    # where round-off allows it (floor below 1e-8 |F|), the agreement is relative: 1e-8 (docs/design.md §4)
    floor = tol - 1e-8 * np.abs(f)
    measurable = floor < 1e-8 * np.abs(f)
    assert measurable.sum() >= 15
    assert np.max(np.abs(jac - f)[measurable] / np.abs(f[measurable])) < 1e-8


@pytest.mark.parametrize("t", TIMES[1:4])
def test_radius_derivative_terms_matter(trajectory, t):
    """Without R_M', R_N' the δL column misses the Jacobian (docs/design.md §4).

    −V_N R_M'/R_M² is all of ∂L̇/∂L, and the R_N' term is ~0.4 % of ∂l̇/∂L.
    """
    xt = trajectory[t]
    ref = reference(xt)
    f = em.system_matrix(np.zeros((19, 19)), ref, 2)
    no_derivatives = em.system_matrix(np.zeros((19, 19)), ref._replace(drm=0.0, drn=0.0), 2)
    h = fd_steps(2)[0]
    column = fd_jacobian(lambda dx: exact_error_rate(xt, dx, 2), np.zeros(19), [h] + [1.0] * 18)[:, 0]
    tol = 1e-8 * np.abs(f[:, 0]) + 16.0 * EPS * row_scales(2, xt) / h
    assert np.all(np.abs(column - f[:, 0]) <= tol)
    assert no_derivatives[0, 0] == 0.0 and abs(column[0]) > 1e3 * tol[0]
    assert 1e-3 < abs(no_derivatives[1, 0] / column[1] - 1.0) < 1e-2


def test_sensor_columns_are_the_gyro_drift_and_accelerometer_models(trajectory):
    ref = reference(trajectory[TIMES[2]])
    rows = np.array(em.rate_error_rows(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), ref, ((0.0,) * 4,) * 3))
    for j, name in enumerate(SENSOR_ERROR_NAMES):
        unit = SensorErrors(**{name: 1.0})
        expected = gyro_drift(unit, ref.fx, ref.fy)
        np.testing.assert_array_equal(rows[:, 8 + j], expected, err_msg=name)
    f = em.system_matrix(np.zeros((19, 19)), ref, 2)
    np.testing.assert_array_equal(f[2:4, 15:19], [[1.0, 0.0, ref.fx, 0.0], [0.0, 1.0, 0.0, ref.fy]])
    assert not f[8:].any()  # random constants


def test_builders_overwrite_every_entry_they_own(trajectory):
    """F is reused step after step: building at t2 over a matrix built at t1 equals building fresh."""
    for case in (1, 2):
        n = len(em.state_names(case))
        reused = em.system_matrix(np.zeros((n, n)), reference(trajectory[TIMES[1]]), case)
        em.system_matrix(reused, reference(trajectory[TIMES[3]]), case)
        fresh = em.system_matrix(np.zeros((n, n)), reference(trajectory[TIMES[3]]), case)
        np.testing.assert_array_equal(reused, fresh)


# --- case 3: the exact step ----------------------------------------------------

def natural_scale(xt):
    """Scale of each navigation error component in which the map's entries are comparable (8,).

    Position × R [m], velocity [m/s], quaternion × 2g/ω_s [m/s]: a tilt δq gives
    the velocity error 2g δq/ω_s over a Schuler period.
    """
    r, g, ws = earth.A, SITE.gravity, earth.schuler_frequency(PAPER_LATITUDE)
    return np.array([r, r * math.cos(xt[0]), 1.0, 1.0] + [2.0 * g / ws] * 4)


def typical_estimate(rng):
    """A case-3 estimate of the size the paper's test produces: δV ~ 1 m/s, δq ~ 1e-4, θ ~ 3σ."""
    dq = 1e-4 * rng.normal(size=4)
    return np.concatenate([[2e-6 * rng.normal(), 2e-6 * rng.normal(), rng.normal(), rng.normal()], dq]), \
        3.0 * SIGMA * rng.normal(size=11)


@pytest.mark.parametrize("t", TIMES[:4])
@pytest.mark.parametrize("substeps", [1, 3])
def test_exact_step_jacobian_equals_central_differences_of_the_map(trajectory, t, substeps):
    """Φ_top = ∂(Ψ(x_T + δx, θ) − Ψ(x_T, 0))/∂(δx, θ) at an estimate, per column, in the natural scaling.

    Fourth-order central differences (Richardson, truncation O(s⁴)) with steps
    of the estimate's own size (1e-6 rad, 1 m/s, 1e-4, 10 σ). Each column must
    agree within 1e-7 of its scaled norm plus what the differences themselves
    cannot resolve: the map's outputs are states of size |L| ≈ 0.64 rad,
    |l| ≈ 2.2 rad, |V| ≈ 460 m/s, |q| = 1 minus states of the same size, so
    each carries ~4ε of them (R·4ε|L| ≈ 1e-9 m scaled), and the difference
    quotient divides that by the step (18/12 s for the Richardson weights).
    The floor matters only for the columns whose effect over one step is
    tiny (m and K while the platform is level, δq along q).
    """
    xt = trajectory[t]
    dx, theta = typical_estimate(np.random.default_rng(t + substeps))
    d = natural_scale(xt)
    y0, phi_top, gamma = em.exact_error_step(xt, dx, theta, 1.0, substeps, SITE)
    assert phi_top.shape == (8, 19) and gamma.shape == (8, 11)
    np.testing.assert_array_equal(gamma, phi_top[:, 8:])
    z = np.concatenate([dx, theta])
    steps = np.concatenate([[1e-6, 1e-6, 1.0, 1.0], [1e-4] * 4, 10.0 * SIGMA])
    resolution = np.linalg.norm(4.0 * EPS * d * np.abs(np.concatenate([xt[:4], [1.0] * 4])))

    def f(v):
        return em.exact_error_step(xt, v[:8], v[8:], 1.0, substeps, SITE)[0]

    for j in range(19):
        e = np.zeros(19)
        e[j] = steps[j]
        fd = (8.0 * (f(z + e) - f(z - e)) - (f(z + 2.0 * e) - f(z - 2.0 * e))) / (12.0 * steps[j])
        col = phi_top[:, j]
        norm = np.linalg.norm(d * col)
        assert norm > 0.0, j
        assert np.linalg.norm(d * (fd - col)) <= 1e-7 * norm + 1.5 * resolution / steps[j], (j, fd, col)


def test_exact_step_from_the_truth_with_no_errors_is_zero(trajectory):
    """Ψ(x_T, 0) − Ψ(x_T, 0) = 0 to the resolution of the states.

    Not bit for bit: the tangent-linear step forms tan L as sin L / cos L,
    :func:`ginscal.components.physics.ins.rk4_step` calls tan (measured: 1.7e-18 m/s
    in V_N at t = 0, 3e-5 of the resolution of V).
    """
    for t in TIMES:
        xt = trajectory[t]
        dx, _, _ = em.exact_error_step(xt, np.zeros(8), np.zeros(11), 1.0, 2, SITE)
        assert np.all(np.abs(dx) <= 4.0 * EPS * np.abs(np.concatenate([xt[:4], [1.0] * 4])))


@pytest.mark.parametrize("h, max_step, count", [(1.0, 1.0, 1), (1.0, 0.25, 4), (1.0, 0.3, 4), (0.9, 1.0, 1),
                                                (3.0, 1.0, 3), (0.0, 1.0, 1), (1.0 - 1e-12, 1e-1, 10)])
def test_substep_count(h, max_step, count):
    assert ins.substep_count(h, max_step) == count


def test_exact_process_noise_is_the_bias_columns_of_the_step_jacobian(trajectory):
    """Q_d = Γ_b diag(N²/h) Γ_bᵀ; velocity variance N_a² h to first order, symmetric, zero without noise."""
    xt = trajectory[TIMES[2]]
    _, _, gamma = em.exact_error_step(xt, np.zeros(8), np.zeros(11), 1.0, 1, SITE)
    na, ng = 1e-4, 1e-6
    q = em.exact_process_noise(gamma, 1.0, na, ng)
    np.testing.assert_array_equal(q, q.T)
    qa = em.exact_process_noise(gamma, 1.0, na, 0.0)
    np.testing.assert_allclose(np.diag(qa)[2:4], na ** 2, rtol=1e-5)  # ∂V/∂B = h (+ Coriolis, Schuler: ~1e-6)
    np.testing.assert_allclose(q, qa + em.exact_process_noise(gamma, 1.0, 0.0, ng), rtol=1e-14, atol=1e-30)
    assert not em.exact_process_noise(gamma, 1.0, 0.0, 0.0).any()
    qg = em.exact_process_noise(gamma, 1.0, 0.0, ng)
    u = tf.quat_rate_matrix(xt[4:])
    # the continuous ¼ N_g² U Uᵀ, to the rotation of δq over the step (≤ 2e-3 rad, kalman.RATE_BOUND h)
    np.testing.assert_allclose(qg[4:, 4:], 0.25 * ng ** 2 * u @ u.T, rtol=0.0, atol=2e-3 * 0.25 * ng ** 2)


def test_process_noise_density_maps_the_platform_rate_noise():
    ref = reference(ins.initial_state(SITE, 0.0, PAPER_V0_EAST))
    """N_a² on δV, N_g² on ε (case 1) and ¼ N_g² U Uᵀ on δq (cases 2, 3) (docs/design.md §4)."""
    q1 = em.process_noise_density(ref, 1, math.sqrt(2e-6), math.sqrt(3e-12))
    np.testing.assert_allclose(np.diag(q1), [0, 0, 2e-6, 2e-6, 3e-12, 3e-12, 3e-12], rtol=1e-15)
    q2 = em.process_noise_density(ref._replace(q=(0.6, 0.0, 0.8, 0.0)), 2, math.sqrt(2e-6), 2e-6)
    u = tf.quat_rate_matrix(np.array([0.6, 0.0, 0.8, 0.0]))
    np.testing.assert_allclose(q2[4:, 4:], 1e-12 * u @ u.T, rtol=1e-15, atol=1e-27)
    np.testing.assert_allclose(q2[4:, 4:] @ [0.6, 0.0, 0.8, 0.0], 0.0, atol=1e-28)  # no noise along q_T


def test_state_layout():
    assert em.state_names(1)[:7] == em.NAV_NAMES_EULER and len(em.state_names(1)) == 18
    assert em.state_names(3) == em.state_names(2) and len(em.state_names(2)) == 19
    assert em.state_names(2)[8:] == SENSOR_ERROR_NAMES
    np.testing.assert_array_equal(em.vector_groups(2)[:10], [0, 0, 1, 1, 2, 2, 2, 2, 3, 4])
    np.testing.assert_array_equal(em.vector_groups(1)[:9], [0, 0, 1, 1, 2, 2, 2, 3, 4])
    assert len(em.vector_groups(1)) == 18 and em.vector_groups(2)[-1] == 13
