"""Error-state model of the calibration filter against the nonlinear INS (docs/design.md §3, §4).

The analytic F is compared with central-difference Jacobians of the exact
difference "GINS rate − true rate" of :func:`ginscal.components.ins.ins_derivative`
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

from ginscal.components import earth, error_model as em, ins, transform as tf
from ginscal.components.platform_models import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, SensorErrors, gyro_drift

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


# --- case 3: second-order terms ---------------------------------------------

def typical_error(rng, subspace=False):
    """An error state of the size the paper's test produces (δV ~ 1 m/s, δq ~ 1e-3)."""
    dx = np.concatenate([[3e-5, -2e-5, 0.8, -1.3], [-4e-7, 3e-4, -5e-4, 1e-3], 10.0 * SIGMA * rng.normal(size=11)])
    if subspace:  # δL = 0 and no g-sensitive coefficients (m, K)
        dx[0] = 0.0
        dx[8 + 3:8 + 7] = 0.0
        dx[8 + 9:] = 0.0
    return dx


def test_second_order_terms_complete_the_model_where_design_keeps_every_product(trajectory):
    """With δL = 0 and m = K = 0 the exact difference is F δx + s(δx) to round-off.

    There the §3 rates are polynomials of degree 2 in the errors and every
    product is one docs/design.md keeps: −g ΔC, the Coriolis δc δV and ½ δq ⊗ [0, δω].
    """
    rng = np.random.default_rng(3)
    for t in TIMES:
        xt = trajectory[t]
        ref = reference(xt)
        f = em.system_matrix(np.zeros((19, 19)), ref, 2)
        dx = typical_error(rng, subspace=True)
        exact = exact_error_rate(xt, dx, 2)
        linear = f @ dx
        s = em.second_order_terms(dx, ref)
        floor = 16.0 * EPS * row_scales(2, xt)
        assert np.all(np.abs(exact - linear - s) <= floor), (exact - linear - s)
        assert np.all(np.abs(s[2:8]) > 100.0 * floor[2:8])  # not vacuous: s matters there
        assert not s[:2].any() and not s[8:].any()


def test_neglected_products_are_the_sensor_errors_times_the_specific_force_error(trajectory):
    """With δL = 0 but all sensor errors, what case 3 leaves out is K δf and m δf (documented)."""
    rng = np.random.default_rng(4)
    xt = trajectory[TIMES[2]]
    ref = reference(xt)
    dx = typical_error(rng)
    dx[0] = 0.0
    residual = exact_error_rate(xt, dx, 2) - em.system_matrix(np.zeros((19, 19)), ref, 2) @ dx \
        - em.second_order_terms(dx, ref)
    xg, e = gins_state(xt, dx, 2)
    df = np.subtract(ins.specific_force_platform(xg[4:], SITE.gravity)[:2], (ref.fx, ref.fy))
    np.testing.assert_allclose(residual[2:4], [e.accel_scale_x * df[0], e.accel_scale_y * df[1]], rtol=1e-6)
    gyro = (e.mass_unbalance_ix * df[0] + e.mass_unbalance_sx * df[1],
            e.mass_unbalance_iy * df[1] + e.mass_unbalance_sy * df[0], 0.0)
    np.testing.assert_allclose(residual[4:8], 0.5 * tf.quat_rate_matrix(xg[4:]) @ gyro, rtol=1e-6, atol=1e-22)


def test_second_order_terms_are_quadratic():
    ref = reference(ins.initial_state(SITE, 0.0, PAPER_V0_EAST))
    dx = typical_error(np.random.default_rng(5))
    s = em.second_order_terms(dx, ref)
    np.testing.assert_allclose(em.second_order_terms(3.0 * dx, ref), 9.0 * s, rtol=1e-13)
    assert not em.second_order_terms(np.zeros(19), ref).any()
    assert not em.add_second_order_jacobian(np.zeros((19, 19)), np.zeros(19), ref).any()


@pytest.mark.parametrize("t", TIMES[:3])
def test_second_order_jacobian_equals_finite_differences_of_the_terms(trajectory, t):
    """∂s/∂x at an estimate x̂; s is quadratic, so central differences are exact but for round-off."""
    ref = reference(trajectory[t])
    xhat = typical_error(np.random.default_rng(6))
    jac = em.add_second_order_jacobian(np.zeros((19, 19)), xhat, ref)
    steps = np.abs(xhat) + 1e-12
    fd = fd_jacobian(lambda x: em.second_order_terms(x, ref), xhat, steps)
    scale = np.abs(em.second_order_terms(xhat, ref))[:, None] / steps[None, :]
    np.testing.assert_array_less(np.abs(jac - fd), 1e-9 * np.abs(jac) + 1e3 * EPS * scale + 1e-300)
    assert np.count_nonzero(jac) > 40


@pytest.mark.parametrize("t", TIMES[:3])
def test_case3_matrix_is_the_jacobian_of_the_nonlinear_model_at_the_estimate(trajectory, t):
    """F + ∂s/∂x(x̂) equals the Jacobian of the exact difference at x̂ in the kept-product subspace.

    Columns δl, δV, δq and the gyro and accelerometer biases (the exact rates
    are polynomials of degree 2 there, so the FD is exact but for round-off);
    x̂ with δL = 0 and m = K = 0.
    """
    xt = trajectory[t]
    ref = reference(xt)
    xhat = typical_error(np.random.default_rng(7), subspace=True)
    a = em.add_second_order_jacobian(em.system_matrix(np.zeros((19, 19)), ref, 2), xhat, ref)
    steps = fd_steps(2)
    fd = fd_jacobian(lambda dx: exact_error_rate(xt, dx, 2), xhat, steps)
    columns = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 15, 16]
    tol = 1e-8 * np.abs(a) + 16.0 * EPS * row_scales(2, xt)[:, None] / steps[None, :]
    assert np.all(np.abs(fd - a)[:, columns] <= tol[:, columns])
    # and the second-order part is visible at this estimate: F alone misses the tolerance
    f = em.system_matrix(np.zeros((19, 19)), ref, 2)
    assert np.any(np.abs(fd - f)[:, columns] > 1e3 * tol[:, columns])


def test_process_noise_density_maps_the_platform_rate_noise():
    ref = reference(ins.initial_state(SITE, 0.0, PAPER_V0_EAST))
    q1 = em.process_noise_density(ref, 1, 2e-6, 3e-12)
    np.testing.assert_array_equal(np.diag(q1), [0, 0, 2e-6, 2e-6, 3e-12, 3e-12, 3e-12])
    q2 = em.process_noise_density(ref._replace(q=(0.6, 0.0, 0.8, 0.0)), 2, 2e-6, 4e-12)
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
